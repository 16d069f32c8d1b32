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
# autograd only: the step's optimizer, torch.optim's rule applied to the taken action's slice
# of each run, its state kept per slice (mixfs_torch/models/optim.py)
optimizer: sgd          # sgd | adam | rmsprop (sgd with lr = alpha: the plain autograd step)
lr: ${alpha}            # its learning rate, a key of its own
betas: [0.9, 0.999]     # adam
eps: 1.0e-08            # adam, rmsprop
rms_decay: 0.99         # rmsprop's smoothing constant
