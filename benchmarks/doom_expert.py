"""
Success rate and return of the scripted ViZDoom navigation expert (and of a uniformly random policy, for scale).

Usage::

    OMP_NUM_THREADS=1 python benchmarks/doom_expert.py --episodes 50 --seed 0
    python benchmarks/doom_expert.py --env sb3_branching/DoomNavigate-v0 --random-episodes 0
"""

from __future__ import annotations

import argparse
import time
from typing import Any, Callable

import gymnasium as gym
import numpy as np

import sb3_branching  # noqa: F401  (registers the ids)
from sb3_branching.common.evaluation import rollout_episodes
from sb3_branching.envs.vizdoom import DoomNavigateExpert


def run_episodes(env: gym.Env, policy: Callable[[gym.Env], Any], n_episodes: int, seed: int) -> dict[str, float]:
    """
    Roll out ``policy(env) -> native action`` for ``n_episodes`` episodes (the first reset seeded with ``seed``).

    :param env: the environment
    :param policy: callable returning the next native action for the env's current state
    :param n_episodes: number of episodes
    :param seed: seed of the first reset
    :return: success rate, mean/std/min/max return, mean length and environment steps per second
    """
    start = time.perf_counter()
    episodes = rollout_episodes(env, lambda _obs: policy(env), n_episodes, seed)
    elapsed = time.perf_counter() - start
    returns, lengths, successes, steps = episodes["r"], episodes["l"], episodes["is_success"], int(episodes["l"].sum())
    r = np.asarray(returns)
    return {
        "episodes": n_episodes,
        "success_rate": float(np.mean(successes)),
        "mean_return": float(r.mean()),
        "std_return": float(r.std()),
        "min_return": float(r.min()),
        "max_return": float(r.max()),
        "mean_length": float(np.mean(lengths)),
        "steps_per_second": steps / elapsed,
    }


def _print(name: str, stats: dict[str, float]) -> None:
    print(
        f"{name:>7}: episodes {stats['episodes']:d}  success rate {stats['success_rate']:.3f}  "
        f"mean return {stats['mean_return']:.2f} +- {stats['std_return']:.2f} "
        f"[{stats['min_return']:.2f}, {stats['max_return']:.2f}]  mean length {stats['mean_length']:.1f} steps  "
        f"{stats['steps_per_second']:.0f} steps/s"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="sb3_branching/DoomNavigateDense-v0", help="a DoomNavigate env id")
    parser.add_argument("--episodes", type=int, default=50, help="expert episodes")
    parser.add_argument("--random-episodes", type=int, default=10, help="random-policy episodes (0: skip)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--noise", type=float, default=0.0, help="expert's random-action probability")
    parser.add_argument("--frame-skip", type=int, default=4)
    parser.add_argument("--turn-limit", type=float, default=10.0)
    args = parser.parse_args()

    env = gym.make(args.env, frame_skip=args.frame_skip, turn_limit=args.turn_limit)
    print(f"{args.env} (frame_skip={args.frame_skip}, turn_limit={args.turn_limit}, seed={args.seed})")
    expert = DoomNavigateExpert(noise=args.noise, seed=args.seed)
    _print("expert", run_episodes(env, expert, args.episodes, args.seed))
    if args.random_episodes > 0:
        env.action_space.seed(args.seed)
        _print("random", run_episodes(env, lambda e: e.action_space.sample(), args.random_episodes, args.seed + 1))
    env.close()


if __name__ == "__main__":
    main()
