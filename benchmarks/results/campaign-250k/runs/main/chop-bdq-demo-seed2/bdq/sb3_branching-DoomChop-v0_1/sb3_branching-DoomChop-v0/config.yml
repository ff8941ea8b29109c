!!python/object/apply:collections.OrderedDict
- - - agent_priority_eps
    - 0.0001
  - - batch_size
    - 32
  - - buffer_size
    - 50000
  - - callback
    - - sb3_branching.callbacks.LearnFromDemonstrations:
          batch_size: 32
          data_dir: /work/main/benchmarks/results/campaign-250k/demos/chop
          env_name: DoomChop-v0
          every_episodes: 0
          pretrain_steps: 1000
  - - demo_priority_eps
    - 0.01
  - - env_wrapper
    - - sb3_branching.HybridActionWrapper
      - sb3_branching.common.wrappers.DiscretizeActions:
          bins:
          - -10
          - 0
          - 10
  - - exploration_final_eps
    - 0.01
  - - exploration_fraction
    - 0.5
  - - exploration_initial_eps
    - 0.01
  - - frame_stack
    - 4
  - - gamma
    - 0.99
  - - l2_coef
    - 1.0e-05
  - - lambda_margin
    - 1.0
  - - lambda_n
    - 0.0
  - - learning_rate
    - 0.00025
  - - learning_starts
    - 1000
  - - margin
    - 0.8
  - - monitor_kwargs
    - dict(info_keywords=('is_success',))
  - - n_step_horizon
    - 10
  - - n_timesteps
    - 200000
  - - policy
    - MultiInputPolicy
  - - policy_kwargs
    - dict(preset='thesis')
  - - replay_buffer_kwargs
    - dict(frame_stack=4)
  - - target_update_interval
    - 1000
  - - train_freq
    - 8
