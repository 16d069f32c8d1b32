# @package _global_
# CartPole-v1 through the Gymnasium bridge, as the classic-control suite runs it: the box its
# observations keep to (cart position, cart velocity, pole angle, pole angular velocity; the
# velocities are unbounded, and an episode terminates at |position| 2.4 or |angle| 0.2095),
# 5 units per axis (5^4 = 625), the failure signal (-1 when the pole falls, 0 otherwise) and the
# task's discount. Its score is Gymnasium's return, the episode's length (at most 500).
#   python -m mixfs_torch.control env=cartpole agent=dyna_simple runs=5 episodes=20
# The package is global so that the task can set gamma; everything else lives under env.
defaults:
  - /env/gym@env
  - _self_

env:
  id: CartPole-v1
  reward: failure     # the learner's signal; with gymnasium's +1 per step the zero start is
                      # pessimistic, and the Boltzmann policy commits to its first action
  low: [-2.4, -3.0, -0.21, -3.0]
  high: [2.4, 3.0, 0.21, 3.0]
  features:
    n_per_axis: 5

gamma: 0.99           # the task's discount; the other agent values are the paper's
