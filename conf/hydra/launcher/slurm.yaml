# A sweep as a SLURM job array, one task per job (Hydra's submitit launcher).
#   python -m mixfs_torch.navigate -m hydra/launcher=slurm seed=0,1,2
#   python -m mixfs_torch.navigate -m hydra/launcher=slurm hydra.launcher.partition=cpu \
#       hydra.launcher.timeout_min=240 experiment=fig4
# One core a job, matching the apps' `threads: 1`; raise cpus_per_task together with threads.
defaults:
  - submitit_slurm
  - _self_

partition: null          # the cluster's default partition
timeout_min: 120         # per job; the full navigation job (25 runs x 300 episodes) fits
cpus_per_task: 1
mem_gb: 4
nodes: 1
tasks_per_node: 1
array_parallelism: 64    # jobs of the array running at once
# submitit's pickles and logs, kept with the jobs they belong to
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
