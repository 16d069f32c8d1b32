# Parallel jobs on this machine, each in its own process (Hydra's joblib launcher).
#   python -m mixfs_torch.navigate -m hydra/launcher=local seed=0,1,2
#   python -m mixfs_torch.navigate -m hydra/launcher=local hydra.launcher.n_jobs=8 experiment=fig4
# n_jobs jobs run at once, and each uses one core as long as the apps' `threads: 1` holds:
# keep n_jobs x threads at or below the machine's cores, or the jobs oversubscribe them and
# every one of them slows down.
defaults:
  - joblib
  - _self_

n_jobs: 2          # jobs at once (2 = the cores of the machines this project is developed on)
backend: loky      # one worker process per job slot, none of them the launching process
