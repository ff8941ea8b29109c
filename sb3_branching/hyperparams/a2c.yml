# Stock SB3 A2C with sb3_branching.BranchingPolicy, in rl-zoo3 format (the second stock reference of the
# experiments in benchmarks/RESULTS.md):  python -m sb3_branching train --algo a2c --env ID
# SB3's A2C defaults (RMSprop, lr 7e-4, gae_lambda 1) except n_steps 16 and ent_coef 0.01.
# Continuous branches act in [-1, 1] (HybridActionWrapper's default): the learned std of the Doom entries starts at
# 1 = 10 degrees per step. The 16k-step runs (benchmarks/results/RESULTS-16k.md) predate normalisation: 1 degree
# (log_std_init=0 in degrees; in normalised units log_std_init = log(0.1) = -2.303, or HybridActionWrapper with
# normalize: false).

sb3_branching/HybridTarget-v0:
  n_timesteps: 20000
  policy: sb3_branching.BranchingPolicy
  env_wrapper: sb3_branching.HybridActionWrapper
  n_envs: 1
  n_steps: 8
  gamma: 0.9
  ent_coef: 0.0

sb3_branching/DoomNavigateDense-v0: &doom
  # --vec-env ray: a Doom engine that hangs for a minute is replaced (its episode truncated) instead of blocking the run
  ray_vec_env_kwargs: {step_timeout: 60}
  n_timesteps: 200000
  policy: sb3_branching.BranchingPolicy
  env_wrapper: sb3_branching.HybridActionWrapper
  monitor_kwargs: "dict(info_keywords=('is_success',))"
  n_envs: 1
  n_steps: 16
  gamma: 0.99
  ent_coef: 0.01
  policy_kwargs: "dict(preset='thesis')"  # the thesis network (4.3): sb3_branching/common/presets.py

sb3_branching/DoomNavigate-v0:
  <<: *doom

sb3_branching/DoomAttack-v0:
  <<: *doom
  monitor_kwargs: "dict()"

# the sparse Treechop analogue (+1 per log after a run of hits on the tree; is_success: every log felled)
sb3_branching/DoomChop-v0:
  <<: *doom

sb3_branching/MineRLNavigateDense-v0: &minerl
  # --vec-env ray: one Minecraft (a ~2 GB JVM) per actor and CPU; a game that hangs for 2 minutes is replaced
  ray_vec_env_kwargs: {envs_per_actor: 1, step_timeout: 120, reset_timeout: 600, actor_options: {num_cpus: 1, memory: 4294967296}}
  n_timesteps: !!float 1e6
  policy: sb3_branching.BranchingPolicy
  env_wrapper: sb3_branching.HybridActionWrapper
  monitor_kwargs: "dict(info_keywords=('is_success',))"
  n_envs: 1
  n_steps: 16
  gamma: 0.99
  ent_coef: 0.01
  # Thesis: Gaussian std fixed at 1, i.e. 1 degree of camera yaw/pitch per step. HybridActionWrapper presents the
  # camera's [-180, 180] degrees in [-1, 1] (its default), so the same Gaussian is std 1/180 = 0.0055556 normalised.
  # Only the head's mean differs: it is in normalised units too, so an optimizer step moves it 180x as far in
  # degrees. For the thesis' raw parametrisation itself: HybridActionWrapper with normalize: false and fixed_std=1.0.
  policy_kwargs: "dict(preset='thesis', fixed_std=0.0055556)"  # 1/180

sb3_branching/MineRLNavigate-v0:
  <<: *minerl

sb3_branching/MineRLTreechop-v0:
  <<: *minerl
  monitor_kwargs: "dict()"
