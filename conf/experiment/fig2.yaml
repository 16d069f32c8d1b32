# @package _global_
# Fig. 2: Simple, MixFS and MixFS-autograd on the 1-D system, 10 runs each, N_smp1 = 10..2000.
#   python -m mixfs_torch.accuracy -m experiment=fig2 hydra.sweep.dir=outputs/multirun/fig2
#   python -m mixfs_torch.analysis fig2 outputs/multirun/fig2 --out outputs/fig2.png
defaults:
  - override /env: line1d

hydra:
  sweeper:
    params:
      model: simple,mixfs,mixfs_autograd

runs: 10
n_samples: ${mixfs.range:10,2000,10}
