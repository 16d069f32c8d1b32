# The cluster path (submitit) on one machine: each job a local subprocess, no SLURM needed.
#   python -m mixfs_torch.navigate -m hydra/launcher=local_submitit seed=0,1
# (Not named submitit_local: that is the plugin's own config, which this one extends.)
# submitit's local executor starts every job of the sweep at once, with no limit: use it to try
# a small sweep, and hydra/launcher=local to run a large one here.
defaults:
  - submitit_local
  - _self_

timeout_min: 60
cpus_per_task: 1         # one core a job, matching the apps' `threads: 1`
tasks_per_node: 1
nodes: 1
# submitit's pickles and logs, kept with the jobs they belong to
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
