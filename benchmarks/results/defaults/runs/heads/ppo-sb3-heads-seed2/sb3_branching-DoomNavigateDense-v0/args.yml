algo: ppo
env: sb3_branching/DoomNavigateDense-v0
n_timesteps: 150000
seed: 2
