# @package _global_
# As experiment=mountain_car, through the Gymnasium bridge: R copies of gymnasium's own
# MountainCar-v0, to hold the twin against it. The runs' start states come from other
# generators, so the two agree in distribution (AUCs within their intervals), not run by run.
#   python -m mixfs_torch.control -m experiment=mountain_car_bridge
defaults:
  - override /env: gym
  - override /hydra/launcher: local

env:
  id: MountainCar-v0
  action_repeat: 4

gamma: 0.99   # as env=mountain_car sets it

hydra:
  sweeper:
    params:
      agent: q0,dyna_simple,dyna_mixfs
