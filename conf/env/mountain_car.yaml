# @package _global_
# Mountain Car: Gymnasium's MountainCar-v0 as a batched torch twin, each decision
# of the agent repeated for 4 Gymnasium steps, with the task's own discount. The package is
# global so that the task can set gamma; everything else lives under env.
#   python -m mixfs_torch.control env=mountain_car
#   python -m mixfs_torch.control -m experiment=mountain_car   # Q(0), Dyna-MG(Simple), Dyna-MG(MixFS)
defaults:
  - /env/mountain_car_schema@env
  - _self_

env:
  _target_: mixfs_torch.envs.mountain_car.BatchedMountainCar
  action_repeat: 4    # Gymnasium steps per decision (1: the one-step motion is far smaller than a unit)
  max_steps: 200      # Gymnasium steps before truncation (MountainCar-v0's TimeLimit)
  features:
    n_per_axis: 8     # 8 x 8 units over (position, velocity) in [-1.2, 0.6] x [-0.07, 0.07]
    std_scale: 0.4
    noise: 1.0
    max_units: 1024

gamma: 0.99           # the task's discount; the other agent values are the paper's
