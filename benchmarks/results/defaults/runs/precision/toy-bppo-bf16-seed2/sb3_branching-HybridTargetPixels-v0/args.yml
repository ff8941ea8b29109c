algo: bppo
env: sb3_branching/HybridTargetPixels-v0
n_timesteps: 20000
seed: 2
