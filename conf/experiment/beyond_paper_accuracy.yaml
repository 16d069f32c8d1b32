# @package _global_
# Fig. 2's accuracy with MixFS3 (the authors' later variant) added: Simple, MixFS and MixFS3,
# both update rules, 10 runs, N_smp1 = 10..2000.
#   python -m mixfs_torch.accuracy -m experiment=beyond_paper_accuracy hydra.sweep.dir=outputs/multirun/beyond_paper_acc
#   python -m mixfs_torch.analysis fig2 outputs/multirun/beyond_paper_acc
defaults:
  - override /env: line1d

hydra:
  sweeper:
    params:
      model: simple,mixfs,mixfs_autograd,mixfs3,mixfs3_autograd

runs: 10
n_samples: ${mixfs.range:10,2000,10}
