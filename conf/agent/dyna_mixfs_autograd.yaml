# @package _global_
# Dyna-MG with MixFS learned by full autograd.
defaults:
  - override /planner: dyna_mg
  - override /model: mixfs_autograd
