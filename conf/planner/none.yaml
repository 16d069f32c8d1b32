# Q(0)-learning: no planning (Alg. 1 with N_plan = 0), so no model is learned either.
defaults:
  - none_schema
  - _self_

_target_: null
