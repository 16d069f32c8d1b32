# @package model
# The autograd rule's step by torch.optim's Adam, its moments per (run, action) slice
# (mixfs_torch/models/optim.py). lr 0.01: of 0.001, 0.01 and 0.1, the one with the lowest
# final RMS on Fig. 2 (0.074, 0.031, 0.206 at N_smp1 = 2000; see the README's ablation).
#   python -m mixfs_torch.accuracy model=mixfs_autograd optimizer=adam
optimizer: adam
lr: 0.01
betas: [0.9, 0.999]
eps: 1.0e-08
