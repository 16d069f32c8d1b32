# @package _global_
# Acrobot-v1 through the Gymnasium bridge, as the classic-control suite runs it: its own bounded
# observation space (cos and sin of both angles, both angular velocities), 3 units per axis
# (3^6 = 729), Gymnasium's reward (-1 a step until the tip swings up, at most 500 steps: the zero
# start is optimistic, so the Boltzmann policy keeps exploring) and the task's discount.
#   python -m mixfs_torch.control env=acrobot agent=q0 runs=2 episodes=3
# The package is global so that the task can set gamma; everything else lives under env.
defaults:
  - /env/gym@env
  - _self_

env:
  id: Acrobot-v1
  features:
    n_per_axis: 3

gamma: 0.99           # the task's discount; the other agent values are the paper's
