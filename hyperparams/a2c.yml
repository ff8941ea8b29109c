# Stock SB3 A2C with sb3_branching.BranchingPolicy, in rl-zoo3 format (the second stock reference of the
# experiments in benchmarks/RESULTS.md):  python -m sb3_branching train --algo a2c --env ID
# SB3's A2C defaults (RMSprop, lr 7e-4, gae_lambda 1) except n_steps 16 and ent_coef 0.01.

sb3_branching/HybridTarget-v0:
  n_timesteps: 20000
  policy: sb3_branching.BranchingPolicy
  env_wrapper: sb3_branching.HybridActionWrapper
  n_envs: 1
  n_steps: 8
  gamma: 0.9
  ent_coef: 0.0

sb3_branching/DoomNavigateDense-v0: &doom
  n_timesteps: 200000
  policy: sb3_branching.BranchingPolicy
  env_wrapper: sb3_branching.HybridActionWrapper
  monitor_kwargs: "dict(info_keywords=('is_success',))"
  n_envs: 1
  n_steps: 16
  gamma: 0.99
  ent_coef: 0.01

sb3_branching/DoomNavigate-v0:
  <<: *doom

sb3_branching/DoomAttack-v0:
  <<: *doom
  monitor_kwargs: "dict()"

sb3_branching/MineRLNavigateDense-v0: &minerl
  n_timesteps: !!float 1e6
  policy: sb3_branching.BranchingPolicy
  env_wrapper: sb3_branching.HybridActionWrapper
  monitor_kwargs: "dict(info_keywords=('is_success',))"
  n_envs: 1
  n_steps: 16
  gamma: 0.99
  ent_coef: 0.01
  policy_kwargs: "dict(fixed_std=1.0)"

sb3_branching/MineRLNavigate-v0:
  <<: *minerl

sb3_branching/MineRLTreechop-v0:
  <<: *minerl
  monitor_kwargs: "dict()"
