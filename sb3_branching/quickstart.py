"""
The default training job (``make train``): BPPO on a hybrid-action task, Monitor log and zip under ``--out``.

    python -m sb3_branching.quickstart                                   # BPPO on DoomNavigateDense-v0
    python -m sb3_branching.quickstart --env sb3_branching/HybridTarget-v0 --timesteps 20000
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium as gym
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import sb3_branching  # noqa: F401  (registers the env ids)
from sb3_branching import BPPO, HybridActionWrapper
from sb3_branching.common.evaluation import rollout_episodes

DEFAULT_ENV = "sb3_branching/DoomNavigateDense-v0"


def make_env(env_id: str, monitor_file: str | None = None) -> gym.Env:
    """Monitor (inner) + HybridActionWrapper (outermost action wrapper)."""
    return HybridActionWrapper(Monitor(gym.make(env_id), filename=monitor_file))


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default=DEFAULT_ENV, help="gymnasium id of a hybrid-action env")
    parser.add_argument("--timesteps", type=int, default=30_000, help="env steps to train")
    parser.add_argument("--out", default="logs/", help="output folder (Monitor csv, model zip)")
    parser.add_argument("--n-envs", type=int, default=8, help="envs stepped together (batched inference)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--eval-episodes", type=int, default=5)
    args = parser.parse_args(argv)
    if args.timesteps <= 0:
        parser.error(f"--timesteps must be positive, got {args.timesteps}")
    if args.n_envs <= 0:
        parser.error(f"--n-envs must be positive, got {args.n_envs}")
    th.set_num_threads(args.threads)
    run_dir = os.path.join(args.out, "bppo", args.env.split("/")[-1] + f"_{args.seed}")
    os.makedirs(run_dir, exist_ok=True)
    # the batched fast path: n_envs envs stepped together, one policy forward pass for all of them
    env = make_vec_env(args.env, n_envs=args.n_envs, seed=args.seed, monitor_dir=run_dir, wrapper_class=HybridActionWrapper)
    # thesis values (4.3.3): lr 2.5e-4, gamma 0.99, clip 0.2, T=8 segments; 1024 steps per update (as the thesis'
    # single env), bigger minibatches and fewer epochs to fit a 2-core CPU
    model = BPPO(
        "MultiInputPolicy" if isinstance(env.observation_space, gym.spaces.Dict) else "MlpPolicy",
        env,
        branch_loss="mean",
        segment_length=8,
        n_steps=max(1, 1024 // args.n_envs),
        batch_size=128,
        n_epochs=4,
        learning_rate=2.5e-4,
        gamma=0.99,
        clip_range=0.2,
        ent_coef=0.01,
        seed=args.seed,
        verbose=1,
    )
    start = time.time()
    model.learn(args.timesteps, progress_bar=True)
    path = os.path.join(run_dir, "model.zip")
    model.save(path)
    elapsed = time.time() - start
    eval_env = make_env(args.env)
    mean, std = evaluate_policy(model, eval_env, n_eval_episodes=args.eval_episodes)  # floats (return_episode_rewards=False)
    assert isinstance(mean, float) and isinstance(std, float)
    eval_env.action_space.seed(args.seed)
    random_returns = rollout_episodes(eval_env, lambda _: eval_env.action_space.sample(), args.eval_episodes, args.seed)["r"]
    eval_env.close()
    random_mean = float(random_returns.mean())
    print(
        f"trained {args.timesteps} steps in {elapsed:.0f} s (saved {path}): return {mean:.2f} +- {std:.2f} vs "
        f"{random_mean:.2f} for random actions: {mean - random_mean:+.2f} better than random ({args.eval_episodes} episodes)"
    )
    return path


if __name__ == "__main__":
    main()
