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
import pandas as pd
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_branching  # noqa: F401  (registers the env ids)
from sb3_branching import BPPO, HybridActionWrapper
from sb3_branching.common.evaluation import evaluate_episodes, rollout_episodes

DEFAULT_ENV = "sb3_branching/DoomNavigateDense-v0"


def make_env(env_id: str, monitor_file: str | None = None) -> gym.Env:
    """Monitor (inner) + HybridActionWrapper (outermost action wrapper)."""
    return HybridActionWrapper(Monitor(gym.make(env_id), filename=monitor_file))


def _summary(trained: pd.DataFrame, random: pd.DataFrame) -> tuple[str, str]:
    """The success rates to print beside the two mean returns (empty where the env reports no ``info["is_success"]``)."""
    if trained["is_success"].isna().all():
        return "", ""
    return (f" (success {100 * trained['is_success'].mean():.0f}%)", f" (success {100 * random['is_success'].mean():.0f}%)")


def compare_with_random(model: BPPO, env_id: str, n_episodes: int, seed: int, deterministic: bool = True) -> str:
    """
    Play ``n_episodes`` episodes with ``model`` and as many with uniformly random actions, on the same sequence of
    episodes (the env's first reset seeded with ``seed + 1000`` both times, so that the two face the same starts),
    and say how much better the model did.

    :param model: the trained model
    :param env_id: its env's id
    :param n_episodes: episodes of each
    :param seed: the run's seed
    :param deterministic: the model's modes instead of samples
    :return: the line that compares the mean returns (and the success rates where the env reports them)
    """
    eval_env = make_env(env_id)
    vec_env = DummyVecEnv([lambda: eval_env])
    vec_env.seed(seed + 1000)  # the first reset's seed
    trained = evaluate_episodes(model, vec_env, n_episodes=n_episodes, deterministic=deterministic)
    eval_env.action_space.seed(seed)
    random = rollout_episodes(eval_env, lambda _: eval_env.action_space.sample(), n_episodes, seed + 1000)
    eval_env.close()
    trained_success, random_success = _summary(trained, random)
    return (
        f"return {trained['r'].mean():.2f} +- {trained['r'].std(ddof=0):.2f}{trained_success} vs "
        f"{random['r'].mean():.2f}{random_success} for random actions: "
        f"{trained['r'].mean() - random['r'].mean():+.2f} better than random ({n_episodes} episodes each)"
    )


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default=DEFAULT_ENV, help="gymnasium id of a hybrid-action env")
    parser.add_argument(
        "--timesteps", type=int, default=61_440, help="env steps to train (60 updates of 1024 steps, ~8 minutes on 2 cores)"
    )
    parser.add_argument("--out", default="logs/", help="output folder (Monitor csv, model zip)")
    parser.add_argument("--n-envs", type=int, default=1, help="envs stepped together (batched inference)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (1: with another process busy on one of 2 cores, 2 threads ran 2x slower than 1)",
    )
    parser.add_argument(
        "--eval-episodes", type=int, default=50, help="episodes of the trained agent and of random actions (thesis 4.4.3: 50)"
    )
    parser.add_argument(
        "--eval-mode",
        choices=["deterministic", "sampled"],
        default="deterministic",
        help="the trained agent's actions in the evaluation: drawn from the policy, or its modes",
    )
    args = parser.parse_args(argv)
    for flag, value in (
        ("--timesteps", args.timesteps),
        ("--n-envs", args.n_envs),
        ("--threads", args.threads),
        ("--eval-episodes", args.eval_episodes),
    ):
        if value <= 0:
            parser.error(f"{flag} must be positive, got {value}")
    th.set_num_threads(args.threads)
    run_dir = os.path.join(args.out, "bppo", args.env.split("/")[-1] + f"_{args.seed}")
    os.makedirs(run_dir, exist_ok=True)
    # one game, as in the thesis' experiments (4.2.4: N = 128 processes simulated by T = 8 segments of its 1024 steps)
    env = make_vec_env(args.env, n_envs=args.n_envs, seed=args.seed, monitor_dir=run_dir, wrapper_class=HybridActionWrapper)
    # the thesis' values (4.3.3): lr 2.5e-4, gamma 0.99, clip 0.2, batch 32, T = 8 segments of 1024 steps per update,
    # the Gaussian std fixed at 1 degree (0.1). Not the thesis': SB3's default network (thesis: its larger network,
    # preset="thesis"; in the 250k campaign 355 against 83 env steps/s per job, and its training returns ahead of the
    # thesis network's in the first 50k steps of ablation 4, benchmarks/RESULTS.md), so that the run fits about ten
    # minutes on a 2-core CPU; n_epochs=4 and ent_coef=0.01 (the thesis gives none); grad_clip="per_term" (BPPO's
    # default, issue 30). The sb3_branching/hyperparams/bppo.yml entry "sb3_branching/DoomNavigateDense-v0:default-network".
    model = BPPO(
        "MultiInputPolicy" if isinstance(env.observation_space, gym.spaces.Dict) else "MlpPolicy",
        env,
        branch_loss="mean",
        segment_length=8,
        n_steps=max(8, 1024 // args.n_envs // 8 * 8),
        batch_size=32,
        n_epochs=4,
        learning_rate=2.5e-4,
        gamma=0.99,
        clip_range=0.2,
        ent_coef=0.01,
        policy_kwargs=dict(preset="sb3", fixed_std=0.1),
        seed=args.seed,
        verbose=1,
    )
    start = time.time()
    model.learn(args.timesteps, progress_bar=True)
    path = os.path.join(run_dir, "model.zip")
    model.save(path)
    elapsed = time.time() - start
    comparison = compare_with_random(model, args.env, args.eval_episodes, args.seed, args.eval_mode == "deterministic")
    print(f"trained {args.timesteps} steps in {elapsed:.0f} s (saved {path}): {comparison}")
    return path


if __name__ == "__main__":
    main()
