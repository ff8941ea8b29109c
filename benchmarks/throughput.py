"""
Throughput of ``learn()``: stock PPO + BranchingPolicy and BPPO against stock PPO on the all-continuous relaxation,
at the same network size, on the toy tasks and on the ViZDoom tasks (plus BDQ with prioritized replay and the
env-only speed of each Doom task, the machine's limit).

All models of a task run in one process, interleaved over several repeats; the figure per model is the median
steps/s, the ratio is against the relaxed stock PPO measured in the same run. For BPPO the share of time spent
collecting rollouts (env + inference) vs updating is printed too. Usage::

    python benchmarks/throughput.py                 # pixel task (thesis trunk) and vector task
    python benchmarks/throughput.py --steps 4096 --repeats 5 --tasks pixels
    python benchmarks/throughput.py --tasks doom-navigate doom-attack --steps 2048 --repeats 3
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any, Callable

import gymnasium as gym
import torch as th
from stable_baselines3 import PPO

import sb3_branching  # noqa: F401  (registers the env ids)
from sb3_branching import BDQ, BPPO, BranchingPolicy, ContinuousRelaxation, DiscretizeActions, HybridActionWrapper
from sb3_branching.common.torch_layers import BranchingCombinedExtractor
from sb3_branching.envs.toy import HybridTargetEnv

DOOM_IDS = {"doom-navigate": "sb3_branching/DoomNavigateDense-v0", "doom-attack": "sb3_branching/DoomAttack-v0"}


def make_env(task: str, relaxed: bool) -> gym.Env:
    """The task's env with the HybridBox action space (``relaxed``: presented as a plain Box)."""
    if task in DOOM_IDS:
        env: gym.Env = HybridActionWrapper(gym.make(DOOM_IDS[task]))
    else:
        env = HybridActionWrapper(HybridTargetEnv(obs_mode="dict" if task == "pixels" else "vector"))
    return ContinuousRelaxation(env) if relaxed else env


def builders(task: str, ppo_kwargs: dict[str, Any]) -> dict[str, Callable[[], Any]]:
    n_branches = make_env(task, False).action_space.shape[0]
    if task != "vector":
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
    models: dict[str, Callable[[], Any]] = {
        "stock PPO relaxed (reference)": lambda: PPO(
            stock_policy, make_env(task, True), policy_kwargs=stock_kwargs, **ppo_kwargs
        ),
        "stock PPO + BranchingPolicy": lambda: PPO(
            BranchingPolicy, make_env(task, False), policy_kwargs=branch_kwargs, **ppo_kwargs
        ),
        "BPPO branch_loss=mean": lambda: BPPO(
            "MultiInputPolicy", make_env(task, False), policy_kwargs=branch_kwargs, **ppo_kwargs
        ),
    }
    if task in DOOM_IDS:
        # BDQ as in hyperparams/bdq.yml (prioritized replay, one gradient step per 8 env steps, batch 32), without
        # the frame stack: the same single-frame trunk as the PPO models. SB3's DQN has no MultiDiscrete support, so
        # it is compared in benchmarks/bdq.py on a one-branch task instead.
        models["BDQ (PER, train_freq 8)"] = lambda: BDQ(
            "MultiInputPolicy",
            DiscretizeActions(make_env(task, False), bins=[-10, 0, 10]),
            buffer_size=20_000,
            learning_starts=256,
            batch_size=32,
            train_freq=8,
            seed=0,
            device="cpu",
        )
    return models


class _PhaseTimer:
    """Accumulates the wall time of a model's ``collect_rollouts`` and ``train`` (patched on the instance)."""

    def __init__(self, model: Any):
        self.times = {"collect_rollouts": 0.0, "train": 0.0}
        for name in self.times:
            setattr(model, name, self._timed(name, getattr(model, name)))

    def _timed(self, name: str, method: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return method(*args, **kwargs)
            finally:
                self.times[name] += time.perf_counter() - start

        return wrapper


def n_params(model: PPO) -> int:
    return sum(p.numel() for p in model.policy.parameters())


def env_only(task: str, steps: int) -> float:
    env = make_env(task, False)
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - start)


TASK_TITLES = {
    "pixels": "toy task, 64x64x3 pov + vector, thesis trunk",
    "vector": "toy task, flat vector, MLP",
    "doom-navigate": "DoomNavigateDense-v0, 64x64x3 pov + vector, thesis trunk, 10 branches",
    "doom-attack": "DoomAttack-v0, 64x64x3 pov, thesis trunk, 10 branches",
}


def run(task: str, steps: int, repeats: int) -> None:
    # the Doom tasks use the rollout/update sizes of hyperparams/bppo.yml
    n_steps = 1024 if task in DOOM_IDS else 512
    ppo_kwargs = dict(n_steps=n_steps, batch_size=64, n_epochs=4, seed=0, device="cpu")
    models = builders(task, ppo_kwargs)
    rates: dict[str, list[float]] = {name: [] for name in models}
    shares: dict[str, list[float]] = {name: [] for name in models}
    sizes: dict[str, int] = {}
    for _ in range(repeats):
        for name, build in models.items():
            model = build()
            sizes[name] = n_params(model)
            timer = _PhaseTimer(model)
            start = time.perf_counter()
            model.learn(steps)
            wall = time.perf_counter() - start
            rates[name].append(model.num_timesteps / wall)  # learn() finishes its last rollout
            shares[name].append(timer.times["collect_rollouts"] / wall)
            model.get_env().close()
    ref = statistics.median(rates["stock PPO relaxed (reference)"])
    env_rate = env_only(task, 5000)
    print(f"\n## task: {task} ({TASK_TITLES[task]})")
    print(f"env only (random actions): {env_rate:,.0f} steps/s")
    header = f"{'model':34s} {'params':>10s} {'steps/s (median)':>18s} {'runs':>24s} {'ratio':>7s} {'of env':>7s}"
    print(header + f" {'rollout share':>14s}")
    for name, values in rates.items():
        med = statistics.median(values)
        runs = ", ".join(f"{v:.0f}" for v in values)
        share = statistics.median(shares[name])
        figures = f"{med:>18.0f} {runs:>24s} {med / ref:>7.3f} {med / env_rate:>7.1%} {share:>14.0%}"
        print(f"{name:34s} {sizes[name]:>10,d} {figures}")
    print("ratio: against the relaxed stock PPO of this run; of env: against env-only steps/s; rollout share: time in")
    print("collect_rollouts (env + inference + buffer) / learn() time, the rest is the gradient updates")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2048, help="env steps per learn() call")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats per model")
    parser.add_argument("--tasks", nargs="+", default=["pixels", "vector"], choices=list(TASK_TITLES))
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    print(f"torch {th.__version__}, {args.threads} thread(s), {args.steps} steps x {args.repeats} repeats per model")
    for task in args.tasks:
        run(task, args.steps, args.repeats)


if __name__ == "__main__":
    main()
