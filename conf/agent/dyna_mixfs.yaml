# @package _global_
# Dyna-MG with the MixFS dynamics model (two-step rule).
defaults:
  - override /planner: dyna_mg
  - override /model: mixfs
