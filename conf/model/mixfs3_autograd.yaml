# MixFS3 learned by full autograd: one SGD step on 0.5 |phi' - f_a(phi, x)|^2 over dF, W, d, A
# (A's step scaled by a_rate).
defaults:
  - mixfs3
  - _self_

update_rule: autograd
