# @package model
# The autograd rule's step by torch.optim's RMSprop, its average per (run, action) slice.
#   python -m mixfs_torch.accuracy model=mixfs_autograd optimizer=rmsprop
optimizer: rmsprop
lr: 0.01
rms_decay: 0.99
eps: 1.0e-08
