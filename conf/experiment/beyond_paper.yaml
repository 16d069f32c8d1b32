# @package _global_
# Beyond the paper, on the maze (map wall, without and with reward sources): Q(0); Dyna-MG with
# Simple, MixFS and MixFS3 (MixFS with a linear state term); Dyna-Random (uniform random search
# control) with Simple and MixFS. 25 runs x 300 episodes each; Q(0) has no reward model, so its
# two jobs are the same runs.
#   python -m mixfs_torch.control -m experiment=beyond_paper hydra.sweep.dir=outputs/multirun/beyond_paper
#   python -m mixfs_torch.analysis sweep outputs/multirun/beyond_paper
#   python -m mixfs_torch.analysis paired outputs/multirun/beyond_paper --by reward_sources \
#       --pair agent=dyna_mixfs agent=dyna_random_mixfs --pair agent=dyna_mixfs agent=dyna_mixfs3
defaults:
  - override /env: maze2d
  # its jobs in parallel, one core each (hydra/launcher=basic: one after the other)
  - override /hydra/launcher: local

hydra:
  sweeper:
    params:
      agent: q0,dyna_simple,dyna_mixfs,dyna_mixfs3,dyna_random_simple,dyna_random_mixfs
      reward_sources: false,true
