"""
Throughput of ``learn()``: stock PPO + BranchingPolicy and BPPO against stock PPO on the all-continuous relaxation.

All three run on the same hybrid task with the same network size, in one process, interleaved over several
repeats; the figure per model is the median steps/s. Usage::

    python benchmarks/throughput.py                 # pixel task (thesis trunk) and vector task
    python benchmarks/throughput.py --steps 4096 --repeats 5 --tasks pixels
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any, Callable

import gymnasium as gym
import torch as th
from stable_baselines3 import PPO

from sb3_branching import BPPO, BranchingPolicy, ContinuousRelaxation, HybridActionWrapper
from sb3_branching.common.torch_layers import BranchingCombinedExtractor
from sb3_branching.envs.toy import HybridTargetEnv


def make_env(obs_mode: str, relaxed: bool) -> gym.Env:
    env: gym.Env = HybridActionWrapper(HybridTargetEnv(obs_mode=obs_mode))
    return ContinuousRelaxation(env) if relaxed else env


def builders(obs_mode: str, ppo_kwargs: dict[str, Any]) -> dict[str, Callable[[], PPO]]:
    n_branches = make_env(obs_mode, False).action_space.shape[0]
    if obs_mode == "dict":
        # thesis network: 3200 features, value 3200->128->1, branches 3200->128->out
        branch_kwargs: dict[str, Any] = {}
        stock_kwargs = dict(
            features_extractor_class=BranchingCombinedExtractor,
            net_arch=dict(pi=[128 * n_branches], vf=[128]),
            activation_fn=th.nn.ReLU,
        )
        stock_policy = "MultiInputPolicy"
    else:
        # SB3 MlpPolicy defaults on both sides (separate 64-64 Tanh MLPs)
        branch_kwargs = {}
        stock_kwargs = {}
        stock_policy = "MlpPolicy"
    return {
        "stock PPO relaxed (reference)": lambda: PPO(
            stock_policy, make_env(obs_mode, True), policy_kwargs=stock_kwargs, **ppo_kwargs
        ),
        "stock PPO + BranchingPolicy": lambda: PPO(
            BranchingPolicy, make_env(obs_mode, False), policy_kwargs=branch_kwargs, **ppo_kwargs
        ),
        "BPPO branch_loss=mean": lambda: BPPO(
            "MultiInputPolicy", make_env(obs_mode, False), policy_kwargs=branch_kwargs, **ppo_kwargs
        ),
    }


def n_params(model: PPO) -> int:
    return sum(p.numel() for p in model.policy.parameters())


def env_only(obs_mode: str, steps: int) -> float:
    env = make_env(obs_mode, False)
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - start)


def run(task: str, steps: int, repeats: int) -> None:
    obs_mode = "dict" if task == "pixels" else "vector"
    ppo_kwargs = dict(n_steps=512, batch_size=64, n_epochs=4, seed=0, device="cpu")
    models = builders(obs_mode, ppo_kwargs)
    rates: dict[str, list[float]] = {name: [] for name in models}
    sizes: dict[str, int] = {}
    for _ in range(repeats):
        for name, build in models.items():
            model = build()
            sizes[name] = n_params(model)
            start = time.perf_counter()
            model.learn(steps)
            rates[name].append(steps / (time.perf_counter() - start))
    ref = statistics.median(rates["stock PPO relaxed (reference)"])
    print(f"\n## task: {task} ({'64x64x3 pov + vector, thesis trunk' if task == 'pixels' else 'flat vector, MLP'})")
    print(f"env only (random actions): {env_only(obs_mode, 5000):,.0f} steps/s")
    print(f"{'model':34s} {'params':>10s} {'steps/s (median)':>18s} {'runs':>24s} {'ratio':>7s}")
    for name, values in rates.items():
        med = statistics.median(values)
        runs = ", ".join(f"{v:.0f}" for v in values)
        print(f"{name:34s} {sizes[name]:>10,d} {med:>18.0f} {runs:>24s} {med / ref:>7.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2048, help="env steps per learn() call")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats per model")
    parser.add_argument("--tasks", nargs="+", default=["pixels", "vector"], choices=["pixels", "vector"])
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    print(f"torch {th.__version__}, {args.threads} thread(s), {args.steps} steps x {args.repeats} repeats per model")
    for task in args.tasks:
        run(task, args.steps, args.repeats)


if __name__ == "__main__":
    main()
