# Stock SB3 PPO with sb3_branching.BranchingPolicy (no per-branch loss, standard GAE), in rl-zoo3 format:
#   python -m sb3_branching train --algo ppo --env ID
# or with rl-zoo3 itself:
#   python -m rl_zoo3.train --algo ppo --env sb3_branching/DoomNavigateDense-v0 --gym-packages sb3_branching \
#       -conf hyperparams/ppo.yml
# "<env id>:<variant>" keys need `python -m sb3_branching train --variant NAME`.
# Values: the thesis' PPO values (4.3.3) where they apply. The Doom entries run in benchmarks/experiments.py (results in
# benchmarks/RESULTS.md): BranchingPolicy with the thesis network and (:default-network) the default one, and the
# relaxed variants as the stock reference; the reduced variant is not part of the campaign. MineRL entries were not run here (no Minecraft).
# Continuous branches act in [-1, 1] (HybridActionWrapper's default): the learned std of the Doom entries starts at
# 1 = 10 degrees per step. The 16k-step runs (benchmarks/results/RESULTS-16k.md) predate normalisation: 1 degree
# (log_std_init=0 in degrees; in normalised units log_std_init = log(0.1) = -2.303, or HybridActionWrapper with
# normalize: false); the relaxed variants' stock Gaussian is likewise std 1 over [-1, 1] now, over [-10, 10] then.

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

# Network: preset="thesis" (as in benchmarks/RESULTS.md); rollouts: 8 envs x 128 steps (RESULTS-16k.md: 1 x 1024)
sb3_branching/DoomNavigateDense-v0: &doom
  # --vec-env ray: a Doom engine that hangs for a minute is replaced (its episode truncated) instead of blocking the run
  ray_vec_env_kwargs: {step_timeout: 60}
  n_timesteps: 200000
  policy: sb3_branching.BranchingPolicy
  env_wrapper: sb3_branching.HybridActionWrapper
  monitor_kwargs: "dict(info_keywords=('is_success',))"
  n_envs: 8                 # batched rollouts (faster per env step; benchmarks/throughput.py)
  n_steps: 128              # per env: rollouts of 8 x 128 = 1024 transitions
  batch_size: 64
  n_epochs: 4
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  clip_range: 0.2
  ent_coef: 0.01
  policy_kwargs: "dict(preset='thesis')"  # the thesis network (4.3): sb3_branching/common/presets.py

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
  policy_kwargs: "dict()"  # SB3's own MultiInputPolicy and network (no preset)
  env_wrapper:
    - sb3_branching.HybridActionWrapper
    - sb3_branching.ContinuousRelaxation

# issue 13's default: SB3's MultiInputPolicy-sized network (the package default) instead of the thesis network
# (benchmarks/experiments.py, section extra)
"sb3_branching/DoomNavigateDense-v0:default-network":
  <<: *doom
  policy_kwargs: "dict(preset='sb3')"

sb3_branching/DoomNavigate-v0:
  <<: *doom

sb3_branching/DoomAttack-v0: &doom-attack
  <<: *doom
  monitor_kwargs: "dict()"

sb3_branching/DoomChop-v0: &doom-chop
  <<: *doom-attack
  monitor_kwargs: "dict(info_keywords=('is_success',))"

"sb3_branching/DoomChop-v0:relaxed":
  <<: *doom-chop
  policy: MultiInputPolicy
  policy_kwargs: "dict()"  # SB3's own MultiInputPolicy and network (no preset)
  env_wrapper:
    - sb3_branching.HybridActionWrapper
    - sb3_branching.ContinuousRelaxation

"sb3_branching/DoomAttack-v0:relaxed":
  <<: *doom-attack
  policy: MultiInputPolicy
  policy_kwargs: "dict()"  # SB3's own MultiInputPolicy and network (no preset)
  env_wrapper:
    - sb3_branching.HybridActionWrapper
    - sb3_branching.ContinuousRelaxation

sb3_branching/MineRLNavigateDense-v0: &minerl
  # --vec-env ray: one Minecraft (a ~2 GB JVM) per actor and CPU; a game that hangs for 2 minutes is replaced
  ray_vec_env_kwargs: {envs_per_actor: 1, step_timeout: 120, reset_timeout: 600, actor_options: {num_cpus: 1, memory: 4294967296}}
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
  # Thesis: Gaussian std fixed at 1, i.e. 1 degree of camera yaw/pitch per step. HybridActionWrapper presents the
  # camera's [-180, 180] degrees in [-1, 1] (its default), so the same Gaussian is std 1/180 = 0.0055556 normalised.
  # Only the head's mean differs: it is in normalised units too, so an optimizer step moves it 180x as far in
  # degrees. For the thesis' raw parametrisation itself: HybridActionWrapper with normalize: false and fixed_std=1.0.
  policy_kwargs: "dict(preset='thesis', fixed_std=0.0055556)"  # 1/180

"sb3_branching/MineRLNavigateDense-v0:reduced":
  <<: *minerl
  env_wrapper:
    - sb3_branching.envs.minerl.ReduceActionDims
    - sb3_branching.HybridActionWrapper

sb3_branching/MineRLNavigate-v0:
  <<: *minerl

sb3_branching/MineRLTreechop-v0:
  <<: *minerl
