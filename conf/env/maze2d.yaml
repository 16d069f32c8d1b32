# The 2-D navigation task of section 5 and its 8 x 8 NGnet.
defaults:
  - maze2d_schema
  - _self_

_target_: mixfs_torch.envs.maze2d.BatchedMaze2D
map: wall           # wall | open
walls: null         # a list of [x1, y1, x2, y2] segments replaces the map's walls
start: [-0.8, 0.1]
goal: [0.75, 0.0]
goal_radius: 0.15
substep: 0.03       # one action: n_substeps sub-steps of this length
n_substeps: 10
max_steps: 100      # truncation after this many actions
goal_reward: 1.0
out_reward: -0.5
action_cost: -0.003
bound: 1.0          # the area is [-bound, bound]^2
features:
  n_per_axis: [8, 8]
  std_scale: 0.4    # base standard deviation, in grid spacings
  noise: 1.0        # 1: the paper's noise on centres and covariances; 0: the clean grid
  max_units: 1024   # at most this many units (n_per_axis^D): the K x K matrices must fit
