batch_size: 64
branch_loss: mean
ent_coef: 0.0
env_wrapper: sb3_branching.HybridActionWrapper
gamma: 0.9
learning_rate: 0.001
n_envs: 1
n_epochs: 4
n_steps: 256
n_timesteps: 20000
policy: MultiInputPolicy
policy_kwargs:
  precision: bf16
segment_length: 8
