# MixFS3 (the authors' later variant): MixFS with a linear state term,
# f_a(phi, x) = dF_a phi + phi(x + A_a x + W_a phi + d_a), A learned at a_rate * alpha.
defaults:
  - mixfs3_schema
  - _self_

_target_: mixfs_torch.models.MixFS3
alpha: ${alpha}      # set it as alpha=... (one value, one key)
update_rule: two_step   # two_step (Alg. 2, A from the state error) | autograd
lambda_x: 0.0           # autograd only: weight of the state-error term of the loss
constrain: true         # section 3.3.2 on the transition matrix
# autograd only: the step's optimizer, torch.optim's rule applied to the taken action's slice
# of each run, its state kept per slice (mixfs_torch/models/optim.py)
optimizer: sgd          # sgd | adam | rmsprop (sgd with lr = alpha: the plain autograd step)
lr: ${alpha}            # its learning rate, a key of its own
betas: [0.9, 0.999]     # adam
eps: 1.0e-08            # adam, rmsprop
rms_decay: 0.99         # rmsprop's smoothing constant
a_rate: 0.1             # A_a's step, relative to alpha (0: MixFS)
