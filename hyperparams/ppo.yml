# Stock SB3 PPO with sb3_branching.BranchingPolicy (no per-branch loss, standard GAE), in rl-zoo3 format:
#   python -m sb3_branching train --algo ppo --env ID
# or with rl-zoo3 itself:
#   python -m rl_zoo3.train --algo ppo --env sb3_branching/DoomNavigateDense-v0 --gym-packages sb3_branching \
#       -conf hyperparams/ppo.yml
# "<env id>:<variant>" keys need `python -m sb3_branching train --variant NAME`.
# Values: the thesis' PPO values (4.3.3) where they apply. The Doom entries (BranchingPolicy, one seed per task; the
# relaxed variants, three seeds) ran in benchmarks/experiments.py: results in benchmarks/RESULTS.md; the reduced
# variant was not part of those runs. MineRL entries were not run here (no Minecraft).

sb3_branching/HybridTarget-v0:
  n_timesteps: 20000
  policy: sb3_branching.BranchingPolicy
  env_wrapper: sb3_branching.HybridActionWrapper
  n_envs: 1
  n_steps: 256
  batch_size: 64
  n_epochs: 4
  learning_rate: !!float 1e-3
  gamma: 0.9
  ent_coef: 0.0

sb3_branching/DoomNavigateDense-v0: &doom
  n_timesteps: 200000
  policy: sb3_branching.BranchingPolicy
  env_wrapper: sb3_branching.HybridActionWrapper
  monitor_kwargs: "dict(info_keywords=('is_success',))"
  n_envs: 1
  n_steps: 1024
  batch_size: 64
  n_epochs: 4
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  clip_range: 0.2
  ent_coef: 0.01

"sb3_branching/DoomNavigateDense-v0:reduced":
  <<: *doom
  env_wrapper:
    - sb3_branching.envs.minerl.ReduceActionDims
    - sb3_branching.HybridActionWrapper

# The stock reference of the experiments (benchmarks/experiments.py): PPO("MultiInputPolicy") with SB3's defaults
# (NatureCNN + 64-64) on the all-continuous relaxation (one diagonal Gaussian over all 10 coordinates; the
# HybridActionWrapper rounds the button coordinates)
"sb3_branching/DoomNavigateDense-v0:relaxed":
  <<: *doom
  policy: MultiInputPolicy
  env_wrapper:
    - sb3_branching.HybridActionWrapper
    - sb3_branching.ContinuousRelaxation

sb3_branching/DoomNavigate-v0:
  <<: *doom

sb3_branching/DoomAttack-v0: &doom-attack
  <<: *doom
  monitor_kwargs: "dict()"

"sb3_branching/DoomAttack-v0:relaxed":
  <<: *doom-attack
  policy: MultiInputPolicy
  env_wrapper:
    - sb3_branching.HybridActionWrapper
    - sb3_branching.ContinuousRelaxation

sb3_branching/MineRLNavigateDense-v0: &minerl
  n_timesteps: !!float 1e6
  policy: sb3_branching.BranchingPolicy
  env_wrapper: sb3_branching.HybridActionWrapper
  monitor_kwargs: "dict(info_keywords=('is_success',))"
  n_envs: 1
  n_steps: 1024
  batch_size: 32
  n_epochs: 4
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  clip_range: 0.2
  ent_coef: 0.01
  policy_kwargs: "dict(fixed_std=1.0)"

"sb3_branching/MineRLNavigateDense-v0:reduced":
  <<: *minerl
  env_wrapper:
    - sb3_branching.envs.minerl.ReduceActionDims
    - sb3_branching.HybridActionWrapper

sb3_branching/MineRLNavigate-v0:
  <<: *minerl

sb3_branching/MineRLTreechop-v0:
  <<: *minerl
