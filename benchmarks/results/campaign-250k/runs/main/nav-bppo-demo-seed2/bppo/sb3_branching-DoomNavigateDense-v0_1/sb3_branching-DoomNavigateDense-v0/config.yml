!!python/object/apply:collections.OrderedDict
- - - batch_size
    - 32
  - - branch_loss
    - mean
  - - callback
    - - sb3_branching.callbacks.LearnFromDemonstrations:
          batch_size: 32
          data_dir: /tmp/camp/benchmarks/results/campaign-250k/demos/nav
          env_name: DoomNavigateDense-v0
          every_episodes: 2
          fit_value: true
          gradient_steps: 500
          learning_rate: 0.00025
          pretrain_checkpoint: /tmp/camp/benchmarks/results/campaign-250k/runs/main/checkpoint-pretrain-nav-bppo-demo-seed2.pt
          pretrain_steps: 50000
  - - clip_range
    - 0.2
  - - ent_coef
    - 0.01
  - - env_wrapper
    - sb3_branching.HybridActionWrapper
  - - gamma
    - 0.99
  - - grad_clip
    - per_term
  - - learning_rate
    - 2.5e-05
  - - monitor_kwargs
    - dict(info_keywords=('is_success',))
  - - n_envs
    - 1
  - - n_epochs
    - 4
  - - n_steps
    - 1024
  - - n_timesteps
    - 250000
  - - policy
    - MultiInputPolicy
  - - policy_kwargs
    - dict(preset='thesis', fixed_std=0.1)
  - - segment_length
    - 8
