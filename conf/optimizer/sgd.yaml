# @package model
# The autograd rule's step by torch.optim's SGD, lr = alpha: the plain autograd rule (one SGD
# step of size alpha).
#   python -m mixfs_torch.accuracy model=mixfs_autograd optimizer=sgd
optimizer: sgd
lr: ${alpha}
