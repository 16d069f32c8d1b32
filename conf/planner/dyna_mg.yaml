# MG prioritized sweeping (Alg. 1 lines 15-24); its values are the top-level keys (n_plan, th1,
# th2, gamma, alpha: set those, not these copies; one value, one key).
defaults:
  - dyna_mg_schema
  - _self_

_target_: mixfs_torch.agent.DynaMG
n_plan: ${n_plan}
th1: ${th1}
th2: ${th2}
gamma: ${gamma}
alpha: ${alpha}
order: sequential   # sequential (Alg. 1, the definition) | parallel (all at once, approximate)
                    # | reference (Alg. 1 written out j by j: the plain twin of sequential, slow)
