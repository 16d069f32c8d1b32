# @package _global_
# Fig. 4: Q(0), Dyna-MG(Simple) and Dyna-MG(MixFS) on map `wall`, 25 runs x 300 episodes.
#   python -m mixfs_torch.navigate -m experiment=fig4 hydra.sweep.dir=outputs/multirun/fig4
#   python -m mixfs_torch.analysis navigation outputs/multirun/fig4 --out outputs/fig4.png
defaults:
  - override /env: maze2d
  # its jobs in parallel, one core each (hydra/launcher=basic: one after the other)
  - override /hydra/launcher: local

hydra:
  sweeper:
    params:
      agent: q0,dyna_simple,dyna_mixfs
