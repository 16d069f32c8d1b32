# Figs. 4 and 5: learning in the 2-D maze (section 5). The project's main job.
# python -m mixfs_torch.navigate is python -m mixfs_torch.control under the maze's name: the same
# app, the same keys (conf/control.yaml), its jobs in outputs/navigate/.
#   python -m mixfs_torch.navigate                          # Dyna-MG(MixFS), 25 runs, 300 episodes
#   python -m mixfs_torch.navigate planner=none             # Q(0)-learning
#   python -m mixfs_torch.navigate model=simple reward_sources=true env.map=open
#   python -m mixfs_torch.navigate -m experiment=fig4       # the three agents of Fig. 4
defaults:
  - control
  - _self_
