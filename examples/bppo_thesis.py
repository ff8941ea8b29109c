"""Branching PPO with the thesis' per-branch loss and segmented advantages (T = 8 "simulated processes").

python examples/bppo_thesis.py --toy
"""

import argparse

import gymnasium as gym
from stable_baselines3.common.evaluation import evaluate_policy

import sb3_branching  # noqa: F401
from sb3_branching import BPPO, HybridActionWrapper

parser = argparse.ArgumentParser()
parser.add_argument("--toy", action="store_true", help="use sb3_branching/HybridTarget-v0")
parser.add_argument("--timesteps", type=int, default=20_000)
args = parser.parse_args()

env_id = "sb3_branching/HybridTarget-v0" if args.toy else "sb3_branching/DoomNavigateDense-v0"
# BPPO wraps Dict/Tuple action spaces itself; evaluation envs must be wrapped the same way.
model = BPPO(
    "MultiInputPolicy",
    env_id,
    branch_loss="mean",
    segment_length=8,
    n_steps=1024,
    batch_size=64,
    learning_rate=2.5e-4,
    verbose=1,
)
model.learn(args.timesteps, progress_bar=True)
mean, std = evaluate_policy(model, HybridActionWrapper(gym.make(env_id)), n_eval_episodes=5)
print(f"mean return {mean:.2f} +- {std:.2f}")
