# @package _global_
# Dyna-MG with the MixFS3 dynamics model (the authors' later variant, with a linear state term).
defaults:
  - override /planner: dyna_mg
  - override /model: mixfs3
