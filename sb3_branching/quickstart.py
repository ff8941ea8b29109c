"""
The default training job (``make train``): BPPO_DEMO (thesis 4.2.5) on Doom navigation, in about four minutes on
2 cores. It records a scripted expert's episodes in MineRL's dataset format, pretrains the actor on them (behaviour
cloning), trains BPPO with the thesis' interleaved behaviour cloning, saves the Monitor logs and the zip under
``--out``, and ends with one line that compares the agent with random actions on the same seeded episodes.

    python -m sb3_branching.quickstart                                   # BPPO_DEMO on DoomNavigateDense-v0
    python -m sb3_branching.quickstart --demo-episodes 0 --timesteps 61440   # BPPO alone, from scratch
    python -m sb3_branching.quickstart --env sb3_branching/HybridTarget-v0 --timesteps 20000
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any, Callable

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
#: the learning rate of behaviour cloning, and of RL without demonstrations (the thesis' 2.5e-4, 4.3.3)
BC_LEARNING_RATE = 2.5e-4
#: the learning rate of RL after behaviour cloning: the ``:demo`` entries' handover (sb3_branching/hyperparams/bppo.yml;
#: thesis 2.5e-4, which erases the cloned policy within 10 updates here: benchmarks/results/issue30/handover.md)
RL_AFTER_BC_LEARNING_RATE = 2.5e-5


def scripted_expert(env_id: str) -> Callable[[int], Any] | None:
    """
    The scripted expert of a Doom task, for recording demonstrations.

    :param env_id: a gymnasium id
    :return: ``seed -> expert`` for the Doom navigation and chop tasks, ``None`` for any other env
    """
    from sb3_branching.envs import vizdoom

    experts: dict[str, Callable[[int], Any]] = {
        "sb3_branching/DoomNavigateDense-v0": lambda seed: vizdoom.DoomNavigateExpert(seed=seed),
        "sb3_branching/DoomNavigate-v0": lambda seed: vizdoom.DoomNavigateExpert(seed=seed),
        "sb3_branching/DoomChop-v0": lambda seed: vizdoom.DoomChopExpert(seed=seed),
    }
    return experts.get(env_id)


def make_env(env_id: str, monitor_file: str | None = None) -> gym.Env:
    """Monitor (inner) + HybridActionWrapper (outermost action wrapper)."""
    return HybridActionWrapper(Monitor(gym.make(env_id), filename=monitor_file))


def record(env_id: str, expert: Any, n_episodes: int, out_dir: str, seed: int) -> None:
    """
    Record ``n_episodes`` of ``expert`` in MineRL's dataset format under ``out_dir`` (an env of its own, so that the
    training Monitor logs only the agent's episodes); a folder recorded before is replaced.

    :param env_id: the env's id
    :param expert: the scripted expert (``expert(env)`` returns a native action)
    :param n_episodes: episodes to record
    :param out_dir: the dataset root
    :param seed: the first reset's seed
    """
    import shutil

    from sb3_branching.envs.minerl import record_demonstrations

    shutil.rmtree(out_dir, ignore_errors=True)
    env = make_env(env_id)
    print(f"recording {n_episodes} episodes of the scripted expert into {out_dir}")
    record_demonstrations(env, expert, n_episodes, out_dir, env_id.split("/")[-1], seed=seed, progress_bar=True)
    env.close()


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
        "--timesteps", type=int, default=6_144, help="RL env steps after the pretraining (6 updates of 1024 steps)"
    )
    parser.add_argument(
        "--demo-episodes",
        type=int,
        default=None,
        help="scripted-expert episodes to record and learn from (default: 30 where the env has a scripted expert, "
        "the Doom navigation and chop tasks; 0: BPPO from scratch, no demonstrations)",
    )
    parser.add_argument(
        "--pretrain-steps", type=int, default=3_000, help="behaviour-cloning gradient steps before RL (thesis M: 50,000)"
    )
    parser.add_argument("--out", default="logs/", help="output folder (Monitor csv, model zip, demonstrations)")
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
    for flag, value in (("--demo-episodes", args.demo_episodes), ("--pretrain-steps", args.pretrain_steps)):
        if value is not None and value < 0:
            parser.error(f"{flag} must be >= 0, got {value}")
    expert = scripted_expert(args.env)
    if args.demo_episodes is None:
        args.demo_episodes = 30 if expert is not None else 0
    elif args.demo_episodes > 0 and expert is None:
        parser.error(
            f"--demo-episodes: {args.env} has no scripted expert (the Doom navigation and chop tasks have one); pass 0"
        )
    th.set_num_threads(args.threads)
    run_dir = os.path.join(args.out, "bppo", args.env.split("/")[-1] + f"_{args.seed}")
    os.makedirs(run_dir, exist_ok=True)
    start = time.time()
    demo_dir = os.path.join(run_dir, "demonstrations")
    if args.demo_episodes > 0:
        assert expert is not None
        record(args.env, expert(args.seed + 1234), args.demo_episodes, demo_dir, args.seed + 1234)
    # one game, as in the thesis' experiments (4.2.4: N = 128 processes simulated by T = 8 segments of its 1024 steps)
    env = make_vec_env(
        args.env,
        n_envs=args.n_envs,
        seed=args.seed,
        monitor_dir=run_dir,
        wrapper_class=HybridActionWrapper,
    )
    # the thesis' values (4.3.3): gamma 0.99, clip 0.2, batch 32, T = 8 segments of 1024 steps per update, the Gaussian
    # std fixed at 1 degree (0.1); with demonstrations BC at the thesis' 2.5e-4 and the thesis' interleaved BC (c = 2
    # episodes, m = 500 steps). Not the thesis': SB3's default network (thesis: its larger network, preset="thesis";
    # in the 250k campaign 355 against 83 env steps/s per job), 3,000 pretraining steps (thesis M = 50,000: 64
    # passes over the 30 episodes' ~1,500 steps; the whole job fits about four minutes on a 2-core CPU),
    # RL after BC at 2.5e-5 (the :demo entries' handover, benchmarks/results/issue30/handover.md: at the thesis'
    # 2.5e-4 RL erases the clone), n_epochs=4 and ent_coef=0.01 (the thesis gives none); grad_clip="per_term"
    # (BPPO's default, issue 30). The sb3_branching/hyperparams/bppo.yml entries "...:default-network" and "...:demo".
    model = BPPO(
        "MultiInputPolicy" if isinstance(env.observation_space, gym.spaces.Dict) else "MlpPolicy",
        env,
        branch_loss="mean",
        segment_length=8,
        n_steps=max(8, 1024 // args.n_envs // 8 * 8),
        batch_size=32,
        n_epochs=4,
        learning_rate=RL_AFTER_BC_LEARNING_RATE if args.demo_episodes > 0 else BC_LEARNING_RATE,
        gamma=0.99,
        clip_range=0.2,
        ent_coef=0.01,
        policy_kwargs=dict(preset="sb3", fixed_std=0.1),
        seed=args.seed,
        verbose=1,
    )
    callback = None
    if args.demo_episodes > 0:
        from sb3_branching import load_demonstrations
        from sb3_branching.callbacks import LearnFromDemonstrations

        task = args.env.split("/")[-1]
        demos = load_demonstrations(demo_dir, task, env=env.envs[0])  # type: ignore[attr-defined]
        print(f"pretraining on {len(demos.rewards)} demonstration steps ({args.pretrain_steps} gradient steps)")
        model.pretrain(
            demos, gradient_steps=args.pretrain_steps, batch_size=32, learning_rate=BC_LEARNING_RATE, progress_bar=True
        )
        callback = LearnFromDemonstrations(
            data_dir=demo_dir,
            env_name=task,
            pretrain_steps=0,
            every_episodes=2,
            gradient_steps=500,
            learning_rate=BC_LEARNING_RATE,
            verbose=0,
        )
    model.learn(args.timesteps, callback=callback, progress_bar=True)
    path = os.path.join(run_dir, "model.zip")
    model.save(path)
    elapsed = time.time() - start
    comparison = compare_with_random(model, args.env, args.eval_episodes, args.seed, args.eval_mode == "deterministic")
    what = f"{args.demo_episodes} expert episodes, {args.pretrain_steps} BC steps, " if args.demo_episodes else ""
    print(f"trained ({what}{args.timesteps} RL steps) in {elapsed:.0f} s (saved {path}): {comparison}")
    return path


if __name__ == "__main__":
    main()
