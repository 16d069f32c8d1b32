# @package model
# The autograd rule's step by torch.optim's SGD, lr = alpha: SPEC 5's autograd rule.
#   python -m mixfs_torch.accuracy model=mixfs_autograd optimizer=sgd
optimizer: sgd
lr: ${alpha}
