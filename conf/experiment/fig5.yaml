# @package _global_
# Fig. 5: as Fig. 4, the two Dyna agents starting from reward sources (section 5.3).
# Q(0) has no reward model, so it is exactly the agent of Fig. 4.
#   python -m mixfs_torch.navigate -m experiment=fig5 hydra.sweep.dir=outputs/multirun/fig5
#   python -m mixfs_torch.analysis navigation outputs/multirun/fig5 --out outputs/fig5.png
defaults:
  - override /env: maze2d
  # its jobs in parallel, one core each (hydra/launcher=basic: one after the other)
  - override /hydra/launcher: local

hydra:
  sweeper:
    params:
      agent: q0,dyna_simple,dyna_mixfs

reward_sources: true
