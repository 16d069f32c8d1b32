# @package _global_
# Dyna-Random (uniform search control, SPEC 10) with the Simple model.
defaults:
  - override /planner: dyna_random
  - override /model: simple
