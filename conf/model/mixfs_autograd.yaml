# MixFS learned by full autograd: one SGD step on 0.5 |phi' - f_a(phi, x)|^2 over dF, W, d.
defaults:
  - mixfs
  - _self_

update_rule: autograd
