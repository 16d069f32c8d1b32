# The 1-D system of section 4: x' = clip(1.2 x + 0.5, -1, 2), one action (eq. 12),
# with 5 NGnet units at -2, -1, 0, 1, 2 of variance 1/9.
defaults:
  - line1d_schema
  - _self_

system:
  _target_: mixfs_torch.envs.line1d.Line1D
  slope: 1.2
  offset: 0.5
  low: -1.0
  high: 2.0
  sample_low: -2.5    # training states x ~ U(sample_low, sample_high)
  sample_high: 2.5
  grid_step: 0.02     # evaluation grid sample_low, sample_low + grid_step, ..., sample_high
features:
  centres: [[-2.0], [-1.0], [0.0], [1.0], [2.0]]
  sigma: 0.1111111111111111   # the variance 1/9, the same for every unit
