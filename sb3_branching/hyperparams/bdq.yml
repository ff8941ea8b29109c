# Branching Dueling Q-Network (sb3_branching.BDQ) in rl-zoo3 format:  python -m sb3_branching train --algo bdq --env ID
# BDQ acts on MultiDiscrete actions: HybridActionWrapper, then DiscretizeActions for the continuous coordinates
# (thesis 4.3: 36 points over [-180, 180] for MineRL; the 3-point {-10, 0, 10} variant for the +-10 degree Doom
# turn/look). "<env id>:<variant>" keys are selected with --variant NAME; --demos DIR selects "demo".
# bins are native values (degrees) whatever the HybridBox's units: HybridActionWrapper's default [-1, 1] encoding
# changes nothing here (BDQ acts on bin indices; bins: 36 is 36 points over each coordinate's native range).
#
# MineRL entries: the thesis' values (4.3.1 BDQ): 4 stacked frames, batch 32, gamma 0.99, lr 2.5e-4, prioritized
# replay eps 1e-4, epsilon annealed over 1e6 steps (to 0.1), buffer 1e6 (lazy frame storage: frame_stack=4).
# BDQ_DEMO (4.3.2, DQfD): pretraining 50,000 steps (the LearnFromDemonstrations callback stores the demonstrations in
# the replay buffer and pretrains); DQfD loss weights as BDQ keyword arguments: lambda_n (l1) = 0, lambda_margin
# (l2) = 1, l2_coef (l3) = 1e-5, margin 0.8, n_step_horizon 10, demo_priority_eps 0.01, agent_priority_eps 1e-4.
# Doom entries: the values of the experiments in benchmarks/RESULTS.md; the toy entry is for tests.

sb3_branching/HybridTarget-v0:
  n_timesteps: 5000
  policy: MlpPolicy
  env_wrapper:
    - sb3_branching.HybridActionWrapper
    - sb3_branching.common.wrappers.DiscretizeActions:
        bins: 5
  buffer_size: 10000
  learning_starts: 200
  batch_size: 32
  learning_rate: !!float 1e-3
  gamma: 0.9
  train_freq: 1
  target_update_interval: 250
  exploration_fraction: 0.3
  exploration_final_eps: 0.05

# --- ViZDoom ---------------------------------------------------------------------------------------------------------
# The entries benchmarks/experiments.py runs (results: benchmarks/RESULTS.md): the thesis' BDQ values scaled to a
# 50,000-transition buffer; demo variants: DQfD with its exploration epsilon 0.01 and a 1000-step pretraining.
sb3_branching/DoomNavigateDense-v0: &doom
  # --vec-env ray: a Doom engine that hangs for a minute is replaced (its episode truncated) instead of blocking the run
  ray_vec_env_kwargs: {step_timeout: 60}
  n_timesteps: 200000
  policy: MultiInputPolicy
  env_wrapper: &doom-wrappers
    - sb3_branching.HybridActionWrapper
    - sb3_branching.common.wrappers.DiscretizeActions:
        bins: [-10, 0, 10]
  monitor_kwargs: "dict(info_keywords=('is_success',))"
  frame_stack: 4
  replay_buffer_kwargs: "dict(frame_stack=4)"
  buffer_size: 50000
  learning_starts: 1000
  batch_size: 32
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  train_freq: 8             # one gradient step per 8 env steps: what fits the CPU budget
  target_update_interval: 1000
  exploration_fraction: 0.5
  exploration_final_eps: 0.05
  policy_kwargs: "dict(preset='thesis')"  # the thesis network (4.3): sb3_branching/common/presets.py

# reduced variants and sparse-task training entries: built and smoke-tested, not part of the measured experiments
"sb3_branching/DoomNavigateDense-v0:reduced": &doom-reduced
  <<: *doom
  env_wrapper: &doom-reduced-wrappers
    - sb3_branching.envs.minerl.ReduceActionDims
    - sb3_branching.HybridActionWrapper
    - sb3_branching.common.wrappers.DiscretizeActions:
        bins: [-10, 0, 10]

"sb3_branching/DoomNavigateDense-v0:demo": &doom-demo
  <<: *doom
  # DQfD (thesis 4.3.2; n_step_horizon, margin and epsilon 0.01 from Hester et al. 2018)
  n_step_horizon: 10
  lambda_n: 0.0
  lambda_margin: 1.0
  l2_coef: !!float 1e-5
  margin: 0.8
  demo_priority_eps: 0.01
  agent_priority_eps: !!float 1e-4
  exploration_initial_eps: 0.01
  exploration_final_eps: 0.01
  callback: &doom-demo-navigate
    - sb3_branching.callbacks.LearnFromDemonstrations:
        data_dir: null            # --demos DIR (else $MINERL_DATA_ROOT)
        env_name: DoomNavigateDense-v0
        pretrain_steps: 1000      # DQfD pretraining phase
        batch_size: 32
        every_episodes: 0         # DQfD keeps the demonstrations in the replay buffer instead

"sb3_branching/DoomNavigateDense-v0:demo-reduced":
  <<: *doom-demo
  env_wrapper: *doom-reduced-wrappers

sb3_branching/DoomNavigate-v0:
  <<: *doom

"sb3_branching/DoomNavigate-v0:demo":
  <<: *doom-demo

sb3_branching/DoomAttack-v0: &doom-attack
  <<: *doom
  monitor_kwargs: "dict()"

"sb3_branching/DoomAttack-v0:reduced":
  <<: *doom-attack
  env_wrapper: *doom-reduced-wrappers

"sb3_branching/DoomAttack-v0:demo": &doom-attack-demo
  <<: *doom-demo
  monitor_kwargs: "dict()"
  callback:
    - sb3_branching.callbacks.LearnFromDemonstrations:
        data_dir: null
        env_name: DoomAttack-v0
        pretrain_steps: 1000
        batch_size: 32
        every_episodes: 0

"sb3_branching/DoomAttack-v0:demo-reduced":
  <<: *doom-attack-demo
  env_wrapper: *doom-reduced-wrappers

# the sparse Treechop analogue (DoomChopExpert's demonstrations)
sb3_branching/DoomChop-v0: &doom-chop
  <<: *doom-attack
  monitor_kwargs: "dict(info_keywords=('is_success',))"

"sb3_branching/DoomChop-v0:demo":
  <<: *doom-attack-demo
  monitor_kwargs: "dict(info_keywords=('is_success',))"
  callback:
    - sb3_branching.callbacks.LearnFromDemonstrations:
        data_dir: null
        env_name: DoomChop-v0
        pretrain_steps: 1000
        batch_size: 32
        every_episodes: 0

# --- MineRL (thesis values) -------------------------------------------------------------------------------------------
sb3_branching/MineRLNavigateDense-v0: &minerl
  # --vec-env ray: one Minecraft (a ~2 GB JVM) per actor and CPU; a game that hangs for 2 minutes is replaced
  ray_vec_env_kwargs: {envs_per_actor: 1, step_timeout: 120, reset_timeout: 600, actor_options: {num_cpus: 1, memory: 4294967296}}
  n_timesteps: !!float 1e6
  policy: MultiInputPolicy
  env_wrapper:
    - sb3_branching.HybridActionWrapper
    - sb3_branching.common.wrappers.DiscretizeActions:
        bins: 36
  monitor_kwargs: "dict(info_keywords=('is_success',))"
  frame_stack: 4
  replay_buffer_kwargs: "dict(frame_stack=4, priority_eps=1e-4)"
  buffer_size: 1000000
  learning_starts: 10000    # not in the thesis
  batch_size: 32
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  train_freq: 4             # not in the thesis
  target_update_interval: 10000   # not in the thesis
  exploration_fraction: 1.0       # 1e6 annealing steps of 1e6
  exploration_final_eps: 0.1
  policy_kwargs: "dict(preset='thesis')"  # the thesis network (4.3): sb3_branching/common/presets.py

"sb3_branching/MineRLNavigateDense-v0:reduced": &minerl-reduced
  <<: *minerl
  env_wrapper:
    - sb3_branching.envs.minerl.ReduceActionDims
    - sb3_branching.HybridActionWrapper
    - sb3_branching.common.wrappers.DiscretizeActions:
        bins: 36

"sb3_branching/MineRLNavigateDense-v0:demo":
  <<: *minerl
  # DQfD (thesis 4.3.2; n_step_horizon and margin from Hester et al. 2018)
  n_step_horizon: 10
  lambda_n: 0.0
  lambda_margin: 1.0
  l2_coef: !!float 1e-5
  margin: 0.8
  demo_priority_eps: 0.01
  agent_priority_eps: !!float 1e-4
  callback: &minerl-demo-navigate
    - sb3_branching.callbacks.LearnFromDemonstrations:
        data_dir: null
        env_name: MineRLNavigateDense-v0
        pretrain_steps: 50000
        batch_size: 32
        every_episodes: 0

"sb3_branching/MineRLNavigateDense-v0:demo-reduced":
  <<: *minerl-reduced
  # DQfD (thesis 4.3.2; n_step_horizon and margin from Hester et al. 2018)
  n_step_horizon: 10
  lambda_n: 0.0
  lambda_margin: 1.0
  l2_coef: !!float 1e-5
  margin: 0.8
  demo_priority_eps: 0.01
  agent_priority_eps: !!float 1e-4
  callback: *minerl-demo-navigate

sb3_branching/MineRLNavigate-v0:
  <<: *minerl

sb3_branching/MineRLTreechop-v0: &treechop
  <<: *minerl

"sb3_branching/MineRLTreechop-v0:reduced":
  <<: *minerl-reduced

"sb3_branching/MineRLTreechop-v0:demo":
  <<: *treechop
  # DQfD (thesis 4.3.2; n_step_horizon and margin from Hester et al. 2018)
  n_step_horizon: 10
  lambda_n: 0.0
  lambda_margin: 1.0
  l2_coef: !!float 1e-5
  margin: 0.8
  demo_priority_eps: 0.01
  agent_priority_eps: !!float 1e-4
  callback: &minerl-demo-treechop
    - sb3_branching.callbacks.LearnFromDemonstrations:
        data_dir: null
        env_name: MineRLTreechop-v0
        pretrain_steps: 50000
        batch_size: 32
        every_episodes: 0

"sb3_branching/MineRLTreechop-v0:demo-reduced":
  <<: *minerl-reduced
  # DQfD (thesis 4.3.2; n_step_horizon and margin from Hester et al. 2018)
  n_step_horizon: 10
  lambda_n: 0.0
  lambda_margin: 1.0
  l2_coef: !!float 1e-5
  margin: 0.8
  demo_priority_eps: 0.01
  agent_priority_eps: !!float 1e-4
  callback: *minerl-demo-treechop
