"""
Return of the scripted ViZDoom experts (and of a uniformly random policy, for scale): the navigation expert's
success rate and return (``--task navigate``, the default), the attack expert's kills (``--task attack``), or the
chop expert's logs and success rate on the sparse Treechop analog (``--task chop``).

Usage::

    OMP_NUM_THREADS=1 python benchmarks/doom_expert.py --episodes 50 --seed 0
    python benchmarks/doom_expert.py --env sb3_branching/DoomNavigate-v0 --random-episodes 0
    OMP_NUM_THREADS=1 python benchmarks/doom_expert.py --task attack --episodes 30 --seed 0
    OMP_NUM_THREADS=1 python benchmarks/doom_expert.py --task chop --episodes 100 --seed 0
"""

from __future__ import annotations

import argparse
import time
from typing import Any, Callable

import gymnasium as gym
import numpy as np

import sb3_branching  # noqa: F401  (registers the ids)
from sb3_branching.common.evaluation import rollout_episodes
from sb3_branching.envs.vizdoom import DoomAttackExpert, DoomChopExpert, DoomNavigateExpert

DEFAULT_ENVS = {
    "navigate": "sb3_branching/DoomNavigateDense-v0",
    "attack": "sb3_branching/DoomAttack-v0",
    "chop": "sb3_branching/DoomChop-v0",
}


class _EpisodeKills(gym.Wrapper):
    """Keeps ``info["kills"]`` of every finished episode in :attr:`kills`."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.kills: list[int] = []

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            self.kills.append(int(info["kills"]))
        return obs, reward, terminated, truncated, info


def run_episodes(env: gym.Env, policy: Callable[[gym.Env], Any], n_episodes: int, seed: int) -> dict[str, float]:
    """
    Roll out ``policy(env) -> native action`` for ``n_episodes`` episodes (the first reset seeded with ``seed``).

    :param env: the environment (wrapped in ``_EpisodeKills`` for the attack task: then ``mean_kills`` is set too)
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
    stats = {
        "episodes": n_episodes,
        "success_rate": float(np.mean(successes)),
        "mean_return": float(r.mean()),
        "std_return": float(r.std()),
        "min_return": float(r.min()),
        "max_return": float(r.max()),
        "mean_length": float(np.mean(lengths)),
        "steps_per_second": steps / elapsed,
    }
    if isinstance(env, _EpisodeKills):
        stats["mean_kills"] = float(np.mean(env.kills[-n_episodes:]))
    return stats


def _print(name: str, stats: dict[str, float]) -> None:
    if "mean_kills" in stats:
        print(
            f"{name:>7}: episodes {stats['episodes']:d}  mean return (kills) {stats['mean_return']:.2f} +- "
            f"{stats['std_return']:.2f} [{stats['min_return']:.0f}, {stats['max_return']:.0f}]  "
            f"mean kills {stats['mean_kills']:.2f}  mean length {stats['mean_length']:.1f} steps  "
            f"{stats['steps_per_second']:.0f} steps/s"
        )
        return
    print(
        f"{name:>7}: episodes {stats['episodes']:d}  success rate {stats['success_rate']:.3f}  "
        f"mean return {stats['mean_return']:.2f} +- {stats['std_return']:.2f} "
        f"[{stats['min_return']:.2f}, {stats['max_return']:.2f}]  mean length {stats['mean_length']:.1f} steps  "
        f"{stats['steps_per_second']:.0f} steps/s"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=sorted(DEFAULT_ENVS), default="navigate", help="which expert")
    parser.add_argument("--env", default=None, help="a DoomNavigate / DoomAttack env id (default: the task's)")
    parser.add_argument("--episodes", type=int, default=50, help="expert episodes")
    parser.add_argument(
        "--random-episodes",
        type=int,
        default=None,
        help="random-policy episodes (0: skip; default 10, attack and chop: --episodes)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--noise", type=float, default=0.0, help="expert's random-action probability")
    parser.add_argument("--frame-skip", type=int, default=4)
    parser.add_argument("--turn-limit", type=float, default=10.0)
    args = parser.parse_args()

    env_id = args.env or DEFAULT_ENVS[args.task]
    random_episodes = args.random_episodes
    if random_episodes is None:
        random_episodes = args.episodes if args.task in ("attack", "chop") else 10
    kwargs: dict[str, Any] = {"frame_skip": args.frame_skip, "turn_limit": args.turn_limit}
    if args.task == "attack":
        env: gym.Env = _EpisodeKills(gym.make(env_id, expert_info=True, **kwargs))
        expert: Callable[[gym.Env], Any] = DoomAttackExpert(noise=args.noise, seed=args.seed)
    elif args.task == "chop":
        env = gym.make(env_id, **kwargs)
        expert = DoomChopExpert(noise=args.noise, seed=args.seed)
    else:
        env = gym.make(env_id, **kwargs)
        expert = DoomNavigateExpert(noise=args.noise, seed=args.seed)
    print(f"{env_id} (frame_skip={args.frame_skip}, turn_limit={args.turn_limit}, seed={args.seed})")
    _print("expert", run_episodes(env, expert, args.episodes, args.seed))
    if random_episodes > 0:
        env.action_space.seed(args.seed)
        _print("random", run_episodes(env, lambda e: e.action_space.sample(), random_episodes, args.seed + 1))
    env.close()


if __name__ == "__main__":
    main()
