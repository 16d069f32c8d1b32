# @package _global_
# Dyna-Random (uniform random search control, Dyna-MG's backup) with MixFS.
defaults:
  - override /planner: dyna_random
  - override /model: mixfs
