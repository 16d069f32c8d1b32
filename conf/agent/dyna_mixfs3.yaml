# @package _global_
# Dyna-MG with the MixFS3 dynamics model (SPEC 9).
defaults:
  - override /planner: dyna_mg
  - override /model: mixfs3
