# @package _global_
# Mountain Car: Q(0), Dyna-MG(Simple) and Dyna-MG(MixFS), 25 runs x 300 episodes, on
# the batched twin of MountainCar-v0 (action repeat 4, gamma 0.99, an 8 x 8 NGnet).
#   python -m mixfs_torch.control -m experiment=mountain_car hydra.sweep.dir=outputs/multirun/mountain_car
#   python -m mixfs_torch.analysis navigation outputs/multirun/mountain_car --out outputs/mountain_car.png
defaults:
  - override /env: mountain_car
  # its jobs in parallel, one core each (hydra/launcher=basic: one after the other)
  - override /hydra/launcher: local

hydra:
  sweeper:
    params:
      agent: q0,dyna_simple,dyna_mixfs
