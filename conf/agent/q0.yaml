# @package _global_
# Q(0)-learning: no planning, so no model is learned.
defaults:
  - override /planner: none
