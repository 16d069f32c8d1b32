# Dyna with uniform random search control: n_plan backups per real step at features
# drawn uniformly from the run's own stream, the same backup as Dyna-MG, no queue. Its values
# are the top-level keys (n_plan, gamma, alpha, seed, first_run: set those; one value, one key).
defaults:
  - dyna_random_schema
  - _self_

_target_: mixfs_torch.agent.DynaRandom
n_plan: ${n_plan}
gamma: ${gamma}
alpha: ${alpha}
seed: ${seed}
first_run: ${first_run}
