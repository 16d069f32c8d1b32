# @package _global_
# Beyond the paper, on Mountain Car: the agents of experiment=beyond_paper.
#   python -m mixfs_torch.control -m experiment=beyond_paper_mountain_car
defaults:
  - override /env: mountain_car
  - override /hydra/launcher: local

hydra:
  sweeper:
    params:
      agent: q0,dyna_simple,dyna_mixfs,dyna_mixfs3,dyna_random_simple,dyna_random_mixfs
