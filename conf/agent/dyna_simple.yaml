# @package _global_
# Dyna-MG with the Simple dynamics model.
defaults:
  - override /planner: dyna_mg
  - override /model: simple
