# @package _global_
# The classic-control suite, beyond two dimensions: Q(0), Dyna-MG(Simple), Dyna-MG(MixFS) and
# Dyna-MG(MixFS3) on CartPole-v1 (4-D, 5^4 = 625 units, the failure signal) and Acrobot-v1
# (6-D, 3^6 = 729 units) through the Gymnasium bridge, and on Mountain Car (2-D, the batched
# twin, 8 x 8 units), 25 runs each, gamma 0.99 (each task's) and the paper's other values.
# 12 jobs, two at a time; does the paper's ordering, MixFS over Simple over Q(0), hold?
#   python -m mixfs_torch.control -m experiment=classic_control hydra.sweep.dir=outputs/multirun/classic_control
#   python -m mixfs_torch.analysis suite outputs/multirun/classic_control --out outputs/classic_control.png
# A reduced form, to try it end to end (a few minutes):
#   python -m mixfs_torch.control -m experiment=classic_control runs=3 episodes=3 hydra.sweep.dir=outputs/multirun/classic_control_small
defaults:
  # its jobs in parallel, one core each (hydra/launcher=basic: one after the other)
  - override /hydra/launcher: local

hydra:
  sweeper:
    params:
      env: cartpole,acrobot,mountain_car
      agent: q0,dyna_simple,dyna_mixfs,dyna_mixfs3

# The episodes per run of each task: the one place to set them (episodes=N on the command line
# sets every task's). A task's episodes differ in cost: CartPole's end after tens of decisions,
# Acrobot's take up to 500 at K = 729, Mountain Car's at most 50 at K = 64. These fit about
# 30 minutes on 2 cores (docs/results.md has the costs measured).
episodes: ${mixfs.by_env:${hydra:runtime.choices.env},{cartpole:200,acrobot:50,mountain_car:300}}
