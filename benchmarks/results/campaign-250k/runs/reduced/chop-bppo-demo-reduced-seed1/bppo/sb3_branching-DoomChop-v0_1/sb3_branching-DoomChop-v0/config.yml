!!python/object/apply:collections.OrderedDict
- - - batch_size
    - 64
  - - branch_loss
    - mean
  - - callback
    - - sb3_branching.callbacks.LearnFromDemonstrations:
          batch_size: 64
          data_dir: /work/main/benchmarks/results/campaign-250k/demos/chop
          env_name: DoomChop-v0
          every_episodes: 8
          gradient_steps: 50
          pretrain_steps: 1000
  - - clip_range
    - 0.2
  - - ent_coef
    - 0.01
  - - env_wrapper
    - - sb3_branching.envs.minerl.ReduceActionDims
      - sb3_branching.HybridActionWrapper
  - - gamma
    - 0.99
  - - learning_rate
    - 0.00025
  - - monitor_kwargs
    - dict(info_keywords=('is_success',))
  - - n_envs
    - 8
  - - n_epochs
    - 4
  - - n_steps
    - 128
  - - n_timesteps
    - 200000
  - - policy
    - MultiInputPolicy
  - - policy_kwargs
    - dict(preset='thesis')
  - - segment_length
    - 8
