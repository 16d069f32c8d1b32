# The MixFS dynamics model (eqs. 10-11), learned by Alg. 2's two-step rule.
# The basis and the number of actions come from the environment at run time.
defaults:
  - mixfs_schema
  - _self_

_target_: mixfs_torch.models.MixFS
alpha: ${alpha}      # set it as alpha=... (one value, one key)
update_rule: two_step   # two_step (Alg. 2) | autograd (one SGD step through phi)
lambda_x: 0.0           # autograd only: weight of the state-error term of the loss
constrain: true         # section 3.3.2 on the transition matrix
