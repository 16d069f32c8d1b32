# @package _global_
# Ablation of the MixFS update rule: Alg. 2's two-step rule against one autograd SGD
# step through phi. The one preset serves both apps, so it sweeps only a key both have, `model`;
# each app keeps its own defaults (env, runs, N_smp1, episodes). In the navigation app the default
# planner is Dyna-MG, so the sweep is Dyna-MG(MixFS) against Dyna-MG(MixFS, autograd), and the
# accuracy app has no `reward_sources` key, so Figs. 4 and 5 are swept on its command line:
#   python -m mixfs_torch.accuracy -m experiment=ablation_update_rule \
#       hydra.sweep.dir=outputs/multirun/abl_acc                                 # Fig. 2: 2 jobs
#   python -m mixfs_torch.navigate -m experiment=ablation_update_rule reward_sources=false,true \
#       hydra.sweep.dir=outputs/multirun/abl_nav                                 # Figs. 4, 5: 4 jobs
#   python -m mixfs_torch.analysis ablation outputs/multirun/abl_acc outputs/multirun/abl_nav --out outputs/ablation.png
# Runs with the same seed and run index share their basis and random streams whatever the rule,
# so the plot script also reports the per-run paired difference autograd - two-step.
# The autograd rule amplifies a change in the last bit of its parameters about 1e10-fold in 90
# steps (tests/test_kernels.py), so its curves are those of the torch path only on that path:
# the preset keeps it, and its numbers in the README bit for bit (kernels=compiled runs its
# jobs about 2.3x as fast, with other curves of the same distribution).
kernels: torch

hydra:
  sweeper:
    params:
      model: mixfs,mixfs_autograd
