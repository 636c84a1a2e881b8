# The fast-profile policies of the paper's claims, each trained with 3 seeds (docs/sweeps.md):
#   ckmtool sweep sweeps/seeds.yaml --jobs 2            # -> artifacts/sweeps/seeds/
#   ckmtool sweep sweeps/seeds.yaml --engine ray        # the same trials as Ray tasks
# 21 trials; each trains one policy (the fast profile's warm start + PPO) and evaluates it on the
# 500 common layouts of evaluate.layout_seed. Needs the base artifacts of `make fast`'s first half:
# artifacts/data/ and the maps artifacts/ckm/robust-cep5 and artifacts/ckm/plain.
kind: policy
profile: fast
artifacts: artifacts
grid:
  # (knowledge, CEP [m]) varied together: the runs of the claims (the damaged-city pair needs two
  # runs in one folder, so `ckmtool evaluate` flies it, not a trial)
  train_policy.knowledge,train_policy.cep_m:
    - [oracle, 0]
    - [los, 5]
    - [ckm, 0]
    - [ckm, 5]
    - [ckm, 10]
    - [pec, 5]
    - [os, 5]
  train_policy.seed: [0, 1, 2]   # the training seed (policy/<run>-seed<s>, as evaluate.policy_seeds)
over: train_policy.seed
