# @package _global_
# Dyna-Random (uniform search control, SPEC 10) with MixFS.
defaults:
  - override /planner: dyna_random
  - override /model: mixfs
