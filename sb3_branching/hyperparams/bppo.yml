# Branching PPO (sb3_branching.BPPO) in rl-zoo3 format:  python -m sb3_branching train --algo bppo --env ID
# Keys are env ids; "<env id>:<variant>" keys are selected with --variant NAME (reduced, demo, demo-reduced);
# --demos DIR selects the "demo" variant and fills the data_dir of its LearnFromDemonstrations callback.
#
# MineRL entries: the thesis' values (4.3.3 BPPO, 4.3.4 BPPO_DEMO, 4.3.5 reduced action space): batch 32,
# gamma 0.99, lr 2.5e-4, clip 0.2, T = 8 steps per segment, N = 128 segments (n_steps = N x T = 1024 in one
# env), Gaussian std fixed at 1 degree (1/180 in the [-1, 1] encoding), pretraining M = 50,000 steps, c = 2,
# m = 500. Not in the thesis (our choice): n_epochs, ent_coef, gae_lambda (SB3 default 0.95), n_timesteps,
# BPPO's grad_clip="per_term" default (see the ViZDoom entries), fit_value (pretraining also fits the critic) and
# the demo entries' RL learning rate 2.5e-5 after BC (thesis 2.5e-4; BC keeps 2.5e-4: see the Doom demo note;
# measured on Doom with std 0.1, not on MineRL, whose std of 1/180 makes a step of the mean cost more KL still).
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
# The entries the experiments of benchmarks/experiments.py run (results: benchmarks/RESULTS.md): the thesis' values
# (4.3.3, 4.3.4), as the MineRL entries below. Continuous branches act in [-1, 1] (HybridActionWrapper's default):
# the Doom turn/look deltas span [-10, 10] degrees per step, so the thesis' fixed std of 1 degree is 0.1 here.
# Not in the thesis (our choices): n_epochs, ent_coef, gae_lambda (SB3 default 0.95), grad_clip (per_term: the
# policy and the value gradients clipped to max_grad_norm = 0.5 separately; benchmarks/gradient_probe.py measured
# that SB3's one clip of their sum scales the thesis' mean loss's policy gradient by 0.26 on a fresh network, which
# halved its update (median |delta theta| / lr of the branch heads 0.47 vs 1.02 per term, joint loss 1.10)).
# Before issue 30 these entries ran 8 envs x 128 steps, batch 64, a learned std initialised at 1 (the whole range),
# one shared clip and a lighter demo schedule (M = 1000, c = 8, m = 50): the runs of the 250k campaign before its
# issue-30 rerun (git history of benchmarks/results/campaign-250k) and of benchmarks/results/RESULTS-16k.md.
sb3_branching/DoomNavigateDense-v0: &doom-navigate
  # --vec-env ray: a Doom engine that hangs for a minute is replaced (its episode truncated) instead of blocking the run
  ray_vec_env_kwargs: {step_timeout: 60}
  n_timesteps: 250000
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
  grad_clip: per_term       # not in the thesis (see above)
  policy_kwargs: "dict(preset='thesis', fixed_std=0.1)"  # the thesis network (4.3) and std (1 degree = 0.1)

"sb3_branching/DoomNavigateDense-v0:reduced": &doom-navigate-reduced
  <<: *doom-navigate
  env_wrapper:
    - sb3_branching.envs.minerl.ReduceActionDims
    - sb3_branching.HybridActionWrapper

# ablations (thesis 4.2.2): one joint clipped ratio instead of the mean of per-branch losses, and the sum of the
# per-branch losses (N x the mean: the per-branch structure at the joint loss's gradient scale)
"sb3_branching/DoomNavigateDense-v0:joint":
  <<: *doom-navigate
  branch_loss: joint

"sb3_branching/DoomNavigateDense-v0:sum":
  <<: *doom-navigate
  branch_loss: sum

# ablation: a learned std instead of the thesis' fixed one, starting at the thesis' 0.1 (log -2.303) and kept
# within [0.01, 0.5] (log_std_bounds, smooth: std 0.5 is a quarter of the [-1, 1] range, so the Gaussian never covers
# the whole range as the learned std initialised at 1 of the entries before issue 30 did)
"sb3_branching/DoomNavigateDense-v0:learned-std":
  <<: *doom-navigate
  policy_kwargs: "dict(preset='thesis', log_std_init=-2.303, log_std_bounds=(-4.605, -0.693))"

# ablation (issue 13's default): SB3's MultiInputPolicy-sized network instead of the thesis network
"sb3_branching/DoomNavigateDense-v0:default-network":
  <<: *doom-navigate
  policy_kwargs: "dict(preset='sb3', fixed_std=0.1)"

# BPPO_DEMO's handover (issue 30, benchmarks/results/issue30/handover.md): BC runs at the thesis' learning rate
# 2.5e-4 (the callback's learning_rate), RL after it at 2.5e-5, not the thesis' 2.5e-4. Measured on navigation from
# 5,000 BC steps: at 2.5e-4 one Adam step of RL moves the cloned policy by approx_kl 2.3 and the first update by 105
# (from scratch the thesis configuration's first updates are 0.07-0.16), and 10 updates end at deterministic success
# 0.00 from 0.63 (0.47 with the thesis' interleaved BC); at 2.5e-5 the updates stay at 0.06-0.54. These entries
# (tests/test_handover.py, 10 updates with the interleaved BC): navigation success 0.63 -> 0.60 deterministic,
# 0.63 -> 0.73 sampled; chop logs per episode 1.10 -> 1.43 and 0.10 -> 0.33.
# demonstrations: benchmarks/experiments.py records them with the scripted DoomNavigateExpert
# (or examples/record_demonstrations.py); pass the folder with --demos DIR
"sb3_branching/DoomNavigateDense-v0:demo":
  <<: *doom-navigate
  learning_rate: !!float 2.5e-5   # RL after BC: not the thesis' 2.5e-4 (see the demo note above)
  callback: &doom-navigate-demo
    - sb3_branching.callbacks.LearnFromDemonstrations:
        data_dir: null            # --demos DIR (else $MINERL_DATA_ROOT)
        env_name: DoomNavigateDense-v0
        pretrain_steps: 50000     # M
        batch_size: 32
        every_episodes: 2         # c
        gradient_steps: 500       # m
        fit_value: true           # not in the thesis: pretraining also fits the critic (RESULTS.md, issue 30)
        learning_rate: !!float 2.5e-4   # BC (pretraining and interleaved phases): the thesis'

"sb3_branching/DoomNavigateDense-v0:demo-reduced":
  <<: *doom-navigate-reduced
  learning_rate: !!float 2.5e-5   # RL after BC: not the thesis' 2.5e-4 (see the demo note above)
  callback: *doom-navigate-demo

# training on the sparse task itself: not part of the measured experiments (the thesis trains on the dense one)
sb3_branching/DoomNavigate-v0:
  <<: *doom-navigate

"sb3_branching/DoomNavigate-v0:demo":
  <<: *doom-navigate
  learning_rate: !!float 2.5e-5   # RL after BC: not the thesis' 2.5e-4 (see the demo note above)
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
  learning_rate: !!float 2.5e-5   # RL after BC: not the thesis' 2.5e-4 (see the demo note above)
  callback: &doom-attack-demo
    - sb3_branching.callbacks.LearnFromDemonstrations:
        data_dir: null
        env_name: DoomAttack-v0
        pretrain_steps: 50000
        batch_size: 32
        every_episodes: 2
        gradient_steps: 500
        fit_value: true
        learning_rate: !!float 2.5e-4   # BC (pretraining and interleaved phases): the thesis'

"sb3_branching/DoomAttack-v0:demo-reduced":
  <<: *doom-attack-reduced
  learning_rate: !!float 2.5e-5   # RL after BC: not the thesis' 2.5e-4 (see the demo note above)
  callback: *doom-attack-demo

# the sparse Treechop analogue: +1 per log after 8 consecutive hits on the tree (DoomChopExpert's demonstrations)
sb3_branching/DoomChop-v0: &doom-chop
  <<: *doom-attack
  monitor_kwargs: "dict(info_keywords=('is_success',))"

"sb3_branching/DoomChop-v0:demo":
  <<: *doom-chop
  learning_rate: !!float 2.5e-5   # RL after BC: not the thesis' 2.5e-4 (see the demo note above)
  callback: &doom-chop-demo
    - sb3_branching.callbacks.LearnFromDemonstrations:
        data_dir: null
        env_name: DoomChop-v0
        pretrain_steps: 50000
        batch_size: 32
        every_episodes: 2
        gradient_steps: 500
        fit_value: true
        learning_rate: !!float 2.5e-4   # BC (pretraining and interleaved phases): the thesis'

"sb3_branching/DoomChop-v0:reduced": &doom-chop-reduced
  <<: *doom-chop
  env_wrapper:
    - sb3_branching.envs.minerl.ReduceActionDims
    - sb3_branching.HybridActionWrapper

"sb3_branching/DoomChop-v0:demo-reduced":
  <<: *doom-chop-reduced
  learning_rate: !!float 2.5e-5   # RL after BC: not the thesis' 2.5e-4 (see the demo note above)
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
  learning_rate: !!float 2.5e-5   # RL after BC: not the thesis' 2.5e-4 (see the demo note above)
  callback: &minerl-demo-navigate
    - sb3_branching.callbacks.LearnFromDemonstrations:
        data_dir: null            # --demos DIR (else $MINERL_DATA_ROOT): the MineRL dataset root
        env_name: MineRLNavigateDense-v0
        pretrain_steps: 50000     # M
        batch_size: 32
        every_episodes: 2         # c
        gradient_steps: 500       # m
        fit_value: true           # not in the thesis: pretraining also fits the critic (RESULTS.md, issue 30)
        learning_rate: !!float 2.5e-4   # BC (pretraining and interleaved phases): the thesis'

"sb3_branching/MineRLNavigateDense-v0:demo-reduced":
  <<: *minerl-reduced
  learning_rate: !!float 2.5e-5   # RL after BC: not the thesis' 2.5e-4 (see the demo note above)
  callback: *minerl-demo-navigate

sb3_branching/MineRLNavigate-v0:
  <<: *minerl

sb3_branching/MineRLTreechop-v0: &treechop
  <<: *minerl

"sb3_branching/MineRLTreechop-v0:reduced": &treechop-reduced
  <<: *minerl-reduced

"sb3_branching/MineRLTreechop-v0:demo":
  <<: *treechop
  learning_rate: !!float 2.5e-5   # RL after BC: not the thesis' 2.5e-4 (see the demo note above)
  callback: &minerl-demo-treechop
    - sb3_branching.callbacks.LearnFromDemonstrations:
        data_dir: null
        env_name: MineRLTreechop-v0
        pretrain_steps: 50000
        batch_size: 32
        every_episodes: 2
        gradient_steps: 500
        fit_value: true
        learning_rate: !!float 2.5e-4   # BC (pretraining and interleaved phases): the thesis'

"sb3_branching/MineRLTreechop-v0:demo-reduced":
  <<: *treechop-reduced
  learning_rate: !!float 2.5e-5   # RL after BC: not the thesis' 2.5e-4 (see the demo note above)
  callback: *minerl-demo-treechop
