batch_size: 64
clip_range: 0.2
ent_coef: 0.01
env_wrapper: sb3_branching.HybridActionWrapper
gamma: 0.99
learning_rate: 0.00025
monitor_kwargs: dict(info_keywords=('is_success',))
n_envs: 8
n_epochs: 4
n_steps: 128
n_timesteps: 200000
policy: <class 'sb3_branching.common.policies.BranchingPolicy'>
policy_kwargs:
  activation_fn: <class 'torch.nn.modules.activation.ReLU'>
  branch_net_arch:
  - 128
  net_arch:
    pi: []
    vf:
    - 128
  preset: sb3
