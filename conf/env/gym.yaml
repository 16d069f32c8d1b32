# Any Gymnasium env with a Box observation and Discrete actions, one copy per run
# (env=cartpole and env=acrobot: the two below, with the classic-control suite's settings).
#   python -m mixfs_torch.control env=gym                       # MountainCar-v0, 8 x 8 units
#   python -m mixfs_torch.control env=gym env.id=Acrobot-v1 env.features.n_per_axis=3
#   python -m mixfs_torch.control env=gym env.id=CartPole-v1 'env.low=[-2.4,-3,-0.21,-3]' 'env.high=[2.4,3,0.21,3]' env.features.n_per_axis=5 env.reward=failure
#   python -m mixfs_torch.control env=gym env.id=my_module:MyEnv-v0 +env.kwargs.size=5   # your own module's env
defaults:
  - gym_schema
  - _self_

_target_: mixfs_torch.envs.gym_bridge.GymBridge
id: MountainCar-v0    # any id gymnasium.make knows; module:Id imports the module first
kwargs: {}            # the env's keyword arguments
action_repeat: 1      # Gymnasium steps per decision
reward: gymnasium     # what the learner learns from: gymnasium (the env's reward) | failure (-1 on
                      # termination, 0 otherwise: CartPole's failure signal); either way an
                      # episode's score (its returns) is the env's own return
low: null             # the box the features cover (null: the observation space's bounds,
high: null            # which must then be finite)
features:
  n_per_axis: 8       # one count for every axis, or a list with one per axis
  std_scale: 0.4
  noise: 1.0
  max_units: 1024     # at most this many units (n_per_axis^D): the K x K matrices must fit
                      # (3^6 = 729 for Acrobot's 6 axes, 5^4 = 625 for CartPole's 4)
