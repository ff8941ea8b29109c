# Branching PPO (sb3_branching.BPPO) in rl-zoo3 format:  python -m sb3_branching train --algo bppo --env ID
# Keys are env ids; "<env id>:<variant>" keys are selected with --variant NAME (reduced, demo, demo-reduced);
# --demos DIR selects the "demo" variant and fills the data_dir of its LearnFromDemonstrations callback.
#
# MineRL entries: the thesis' values (4.3.3 BPPO, 4.3.4 BPPO_DEMO, 4.3.5 reduced action space): batch 32,
# gamma 0.99, lr 2.5e-4, clip 0.2, T = 8 steps per segment, N = 128 segments (n_steps = N x T = 1024 in one
# env), Gaussian std fixed at 1 degree (1/180 in the [-1, 1] encoding), pretraining M = 50,000 steps, c = 2,
# m = 500. Not in the thesis (our choice): n_epochs, ent_coef, gae_lambda (SB3 default 0.95), n_timesteps.
# Doom entries: the values the experiments of benchmarks/RESULTS.md run with; the toy entry is for tests and demos.

sb3_branching/HybridTarget-v0:
  n_timesteps: 20000
  policy: MlpPolicy
  env_wrapper: sb3_branching.HybridActionWrapper
  n_envs: 1
  n_steps: 256
  batch_size: 64
  n_epochs: 4
  segment_length: 8
  branch_loss: mean
  learning_rate: !!float 1e-3
  gamma: 0.9
  ent_coef: 0.0

# --- ViZDoom ---------------------------------------------------------------------------------------------------------
# The entries the experiments of benchmarks/experiments.py run (results: benchmarks/RESULTS.md). The thesis values,
# except: learned Gaussian std (the "fixed-std" variant is the thesis' std 1), and for the demo variants a shorter
# pretraining (M = 1000) and lighter interleaving (c = 8, m = 50) because Doom episodes are 50-525 steps long
# (MineRL's are thousands: c = 2, m = 500 would spend most of the time in behaviour cloning here).
# Continuous branches act in [-1, 1] (HybridActionWrapper's default): the learned std starts at 1 = 10 degrees per
# step. The 16k-step runs (benchmarks/results/RESULTS-16k.md) predate normalisation: 1 degree (log_std_init=0 in degrees;
# in normalised units log_std_init = log(0.1) = -2.303, or HybridActionWrapper with normalize: false).
# Network: preset="thesis" (thesis 4.3). Rollouts: 8 envs x 128 steps (RESULTS-16k.md: 1 env x 1024 steps; the same
# rollout size and N x T = 128 x 8 segments, faster per env step); python -m sb3_branching train ... --vec-env subproc
# steps the 8 games in parallel processes.
sb3_branching/DoomNavigateDense-v0: &doom-navigate
  n_timesteps: 200000
  policy: MultiInputPolicy
  env_wrapper: sb3_branching.HybridActionWrapper
  monitor_kwargs: "dict(info_keywords=('is_success',))"
  n_envs: 8                 # batched rollouts: 1.14x the env steps/s of 1 env (DummyVecEnv, 1 thread, fp32)
  n_steps: 128              # per env: rollouts of 8 x 128 = 1024 transitions, N x T = 128 x 8 segments
  segment_length: 8
  batch_size: 64
  n_epochs: 4
  branch_loss: mean
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  clip_range: 0.2
  ent_coef: 0.01
  policy_kwargs: "dict(preset='thesis')"  # the thesis network (4.3): sb3_branching/common/presets.py

"sb3_branching/DoomNavigateDense-v0:reduced": &doom-navigate-reduced
  <<: *doom-navigate
  env_wrapper:
    - sb3_branching.envs.minerl.ReduceActionDims
    - sb3_branching.HybridActionWrapper

# ablations (thesis 4.2.2): one joint clipped ratio instead of the mean of per-branch losses; std fixed at the
# thesis' 1 degree: the turn/look deltas span [-10, 10] degrees per step, presented in [-1, 1], so 1 degree is 0.1
"sb3_branching/DoomNavigateDense-v0:joint":
  <<: *doom-navigate
  branch_loss: joint

"sb3_branching/DoomNavigateDense-v0:fixed-std":
  <<: *doom-navigate
  policy_kwargs: "dict(preset='thesis', fixed_std=0.1)"

# ablation (issue 13's default): SB3's MultiInputPolicy-sized network instead of the thesis network
"sb3_branching/DoomNavigateDense-v0:default-network":
  <<: *doom-navigate
  policy_kwargs: "dict(preset='sb3')"

# demonstrations: benchmarks/experiments.py records them with the scripted DoomNavigateExpert
# (or examples/record_demonstrations.py); pass the folder with --demos DIR
"sb3_branching/DoomNavigateDense-v0:demo":
  <<: *doom-navigate
  callback: &doom-navigate-demo
    - sb3_branching.callbacks.LearnFromDemonstrations:
        data_dir: null            # --demos DIR (else $MINERL_DATA_ROOT)
        env_name: DoomNavigateDense-v0
        pretrain_steps: 1000      # M
        batch_size: 64
        every_episodes: 8         # c
        gradient_steps: 50        # m

"sb3_branching/DoomNavigateDense-v0:demo-reduced":
  <<: *doom-navigate-reduced
  callback: *doom-navigate-demo

# training on the sparse task itself: not part of the measured experiments (the thesis trains on the dense one)
sb3_branching/DoomNavigate-v0:
  <<: *doom-navigate

"sb3_branching/DoomNavigate-v0:demo":
  <<: *doom-navigate
  callback: *doom-navigate-demo

sb3_branching/DoomAttack-v0: &doom-attack
  <<: *doom-navigate
  monitor_kwargs: "dict()"

"sb3_branching/DoomAttack-v0:reduced": &doom-attack-reduced
  <<: *doom-attack
  env_wrapper:
    - sb3_branching.envs.minerl.ReduceActionDims
    - sb3_branching.HybridActionWrapper

# demonstrations of the scripted DoomAttackExpert (benchmarks/experiments.py records them)
"sb3_branching/DoomAttack-v0:demo":
  <<: *doom-attack
  callback: &doom-attack-demo
    - sb3_branching.callbacks.LearnFromDemonstrations:
        data_dir: null
        env_name: DoomAttack-v0
        pretrain_steps: 1000
        batch_size: 64
        every_episodes: 8
        gradient_steps: 50

"sb3_branching/DoomAttack-v0:demo-reduced":
  <<: *doom-attack-reduced
  callback: *doom-attack-demo

# the sparse Treechop analogue: +1 per log after 8 consecutive hits on the tree (DoomChopExpert's demonstrations)
sb3_branching/DoomChop-v0: &doom-chop
  <<: *doom-attack
  monitor_kwargs: "dict(info_keywords=('is_success',))"

"sb3_branching/DoomChop-v0:demo":
  <<: *doom-chop
  callback: &doom-chop-demo
    - sb3_branching.callbacks.LearnFromDemonstrations:
        data_dir: null
        env_name: DoomChop-v0
        pretrain_steps: 1000
        batch_size: 64
        every_episodes: 8
        gradient_steps: 50

"sb3_branching/DoomChop-v0:reduced": &doom-chop-reduced
  <<: *doom-chop
  env_wrapper:
    - sb3_branching.envs.minerl.ReduceActionDims
    - sb3_branching.HybridActionWrapper

"sb3_branching/DoomChop-v0:demo-reduced":
  <<: *doom-chop-reduced
  callback: *doom-chop-demo

# --- MineRL (thesis values) -------------------------------------------------------------------------------------------
sb3_branching/MineRLNavigateDense-v0: &minerl
  # --vec-env ray: one Minecraft (a ~2 GB JVM) per actor and CPU; a game that hangs for 2 minutes is replaced
  ray_vec_env_kwargs: {envs_per_actor: 1, step_timeout: 120, reset_timeout: 600, actor_options: {num_cpus: 1, memory: 4294967296}}
  n_timesteps: !!float 1e6
  policy: MultiInputPolicy
  env_wrapper: sb3_branching.HybridActionWrapper
  monitor_kwargs: "dict(info_keywords=('is_success',))"
  n_envs: 1                 # one game: N processes are simulated with segment_length (4.2.4)
  n_steps: 1024             # N x T = 128 x 8
  segment_length: 8         # T
  batch_size: 32
  n_epochs: 4               # not in the thesis
  branch_loss: mean
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  clip_range: 0.2
  ent_coef: 0.01            # not in the thesis
  # Thesis: Gaussian std fixed at 1, i.e. 1 degree of camera yaw/pitch per step. HybridActionWrapper presents the
  # camera's [-180, 180] degrees in [-1, 1] (its default), so the same Gaussian is std 1/180 = 0.0055556 normalised.
  # Only the head's mean differs: it is in normalised units too, so an optimizer step moves it 180x as far in
  # degrees. For the thesis' raw parametrisation itself: HybridActionWrapper with normalize: false and fixed_std=1.0.
  policy_kwargs: "dict(preset='thesis', fixed_std=0.0055556)"  # 1/180

"sb3_branching/MineRLNavigateDense-v0:reduced": &minerl-reduced
  <<: *minerl
  env_wrapper:
    - sb3_branching.envs.minerl.ReduceActionDims
    - sb3_branching.HybridActionWrapper

"sb3_branching/MineRLNavigateDense-v0:demo":
  <<: *minerl
  callback: &minerl-demo-navigate
    - sb3_branching.callbacks.LearnFromDemonstrations:
        data_dir: null            # --demos DIR (else $MINERL_DATA_ROOT): the MineRL dataset root
        env_name: MineRLNavigateDense-v0
        pretrain_steps: 50000     # M
        batch_size: 32
        every_episodes: 2         # c
        gradient_steps: 500       # m

"sb3_branching/MineRLNavigateDense-v0:demo-reduced":
  <<: *minerl-reduced
  callback: *minerl-demo-navigate

sb3_branching/MineRLNavigate-v0:
  <<: *minerl

sb3_branching/MineRLTreechop-v0: &treechop
  <<: *minerl

"sb3_branching/MineRLTreechop-v0:reduced": &treechop-reduced
  <<: *minerl-reduced

"sb3_branching/MineRLTreechop-v0:demo":
  <<: *treechop
  callback: &minerl-demo-treechop
    - sb3_branching.callbacks.LearnFromDemonstrations:
        data_dir: null
        env_name: MineRLTreechop-v0
        pretrain_steps: 50000
        batch_size: 32
        every_episodes: 2
        gradient_steps: 500

"sb3_branching/MineRLTreechop-v0:demo-reduced":
  <<: *treechop-reduced
  callback: *minerl-demo-treechop
