# The Simple dynamics model: phi' ~ F_a phi (Alg. 1 lines 13-14).
# The basis and the number of actions come from the environment at run time.
defaults:
  - simple_schema
  - _self_

_target_: mixfs_torch.models.SimpleDynamics
alpha: ${alpha}      # set it as alpha=... (one value, one key)
constrain: false    # use F_a as learned (no constraint); true applies section 3.3.2
