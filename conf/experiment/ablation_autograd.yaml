# @package _global_
# What in the autograd rule hurts planning: MixFS learned by autograd with the state-error weight
# model.lambda_x in {0, 0.1, 1, 10} and the optimizer sgd (lr = alpha: the plain autograd step)
# or adam, beside the two-step rule (the MixFS jobs of experiment=fig2, fig4 and fig5: the same seeds and bases).
# The preset serves both apps; Figs. 4 and 5 are swept on the navigation app's command line:
#   python -m mixfs_torch.accuracy -m experiment=ablation_autograd              # 8 jobs
#   python -m mixfs_torch.navigate -m experiment=ablation_autograd reward_sources=false,true
#                                                                               # 16 jobs
# On the torch path, as experiment=ablation_update_rule and for its reason: the autograd rule
# turns the compiled path's other last bits into other curves.
kernels: torch

defaults:
  - override /model: mixfs_autograd
  # its jobs in parallel, one core each (hydra/launcher=basic: one after the other)
  - override /hydra/launcher: local

hydra:
  sweeper:
    params:
      model.lambda_x: 0,0.1,1,10
      optimizer: sgd,adam
