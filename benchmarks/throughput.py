"""
Throughput of ``learn()`` (issue 2/6): every figure against baselines measured in the same run.

(a) Default network: stock PPO + ``BranchingPolicy`` and BPPO with the default (``preset="sb3"``) network against
    stock ``PPO("MultiInputPolicy")`` on the all-continuous relaxation (``ContinuousRelaxation``) of the same task.
    Target: >= 0.95x. ``--thesis-network`` adds the same comparison at the thesis network's size (``preset="thesis"``
    against a stock PPO of the same size), and the Doom tasks a BDQ row (the sb3_branching/hyperparams/bdq.yml settings).
(b) BPPO with ``preset="thesis"`` on DoomNavigateDense-v0 (the sb3_branching/hyperparams/bppo.yml settings: rollouts of 1,024
    transitions, T = 8, 4 epochs of batch 64): float32, one env, one torch thread (the configuration of the thesis
    experiments) against bf16, batched rollouts (``n_envs`` envs of ``1024 / n_envs`` steps each: the same rollout
    size and N x T = 128 x 8 segments) in a ``DummyVecEnv`` or a ``SubprocVecEnv``, and 2 torch threads. Target:
    >= 2.5x. Each line splits the time into env (``VecEnv.step``), inference (the rest of ``collect_rollouts``:
    the policy's forward passes and the buffer) and update (``train``).
(c) Env-only steps/s of one core (random actions, one env); the ``of env`` column of (a) and (b) is each
    configuration's fraction of it (moonshot: BPPO training at >= 40%).

All models of a part run in one process, interleaved over the repeats; the figure per model is the median steps/s of
its ``learn(steps)`` calls (construction, and the start of a ``SubprocVecEnv``, not timed). Usage::

    OMP_NUM_THREADS=1 python benchmarks/throughput.py                       # (a), (b), (c) on DoomNavigateDense-v0
    OMP_NUM_THREADS=1 python benchmarks/throughput.py --quick               # one short repeat of each (~2 minutes)
    OMP_NUM_THREADS=1 python benchmarks/throughput.py --parts a --tasks pixels vector doom-navigate doom-attack
    OMP_NUM_THREADS=1 python benchmarks/throughput.py --parts a --tasks doom-navigate --bc --steps 6144 --repeats 1
    OMP_NUM_THREADS=1 python benchmarks/throughput.py --parts b --n-envs 4 8 --vec-envs dummy --steps 4096
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from dataclasses import dataclass
from typing import Any, Callable

import gymnasium as gym
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

import sb3_branching  # noqa: F401  (registers the env ids)
from sb3_branching import (
    BDQ,
    BPPO,
    BranchingPolicy,
    ContinuousRelaxation,
    DiscretizeActions,
    HybridActionWrapper,
    InterleavedBC,
    load_demonstrations,
    record_demonstrations,
)
from sb3_branching.common.demonstrations import Demonstrations
from sb3_branching.common.torch_layers import BranchingCombinedExtractor
from sb3_branching.envs.toy import HybridTargetEnv

DOOM_IDS = {"doom-navigate": "sb3_branching/DoomNavigateDense-v0", "doom-attack": "sb3_branching/DoomAttack-v0"}
TASK_TITLES = {
    "pixels": "toy task, 64x64x3 pov + vector",
    "vector": "toy task, flat vector",
    "doom-navigate": "DoomNavigateDense-v0, 64x64x3 pov + vector, 10 branches",
    "doom-attack": "DoomAttack-v0, 64x64x3 pov, 10 branches",
}
VEC_ENVS: dict[str, type[VecEnv]] = {"dummy": DummyVecEnv, "subproc": SubprocVecEnv}
#: rollout and update sizes of the Doom entries of sb3_branching/hyperparams/bppo.yml (a rollout of ROLLOUT transitions)
ROLLOUT = 1024
DOOM_PPO = dict(batch_size=64, n_epochs=4, learning_rate=2.5e-4, gamma=0.99, clip_range=0.2, ent_coef=0.01)


def make_env(task: str, relaxed: bool = False) -> gym.Env:
    """The task's env with the HybridBox action space (``relaxed``: presented as a plain Box)."""
    if task in DOOM_IDS:
        env: gym.Env = HybridActionWrapper(gym.make(DOOM_IDS[task]))
    else:
        env = HybridActionWrapper(HybridTargetEnv(obs_mode="dict" if task == "pixels" else "vector"))
    return ContinuousRelaxation(env) if relaxed else env


@dataclass
class Config:
    """One line of a table: how to build the model, with how many torch threads it learns."""

    name: str
    build: Callable[[], BaseAlgorithm]
    threads: int = 1
    callback: Callable[[], BaseCallback] | None = None


@dataclass
class Measurement:
    """The ``learn()`` calls of one configuration: steps/s and the share of env, inference and update time."""

    rates: list[float]
    shares: list[dict[str, float]]
    n_params: int = 0

    @property
    def rate(self) -> float:
        return statistics.median(self.rates)

    def share(self, phase: str) -> float:
        return statistics.median(s[phase] for s in self.shares)


class _PhaseTimer:
    """
    Accumulates the wall time of a model's ``collect_rollouts`` and ``train``, of its VecEnv's ``step_async`` +
    ``step_wait``, and (on-policy models) of the rollout buffer's ``add`` and ``compute_returns_and_advantage``
    (BPPO's segmented GAE) and of the update's forward passes (``evaluate_actions`` / ``evaluate_branches``) and
    optimizer steps (patched on the instances).
    """

    def __init__(self, model: BaseAlgorithm, callback: BaseCallback | None = None):
        self.times = dict.fromkeys(("collect_rollouts", "train", "env", "buffer", "forward", "step", "bc"), 0.0)
        if callback is not None and hasattr(callback, "run_phase"):  # InterleavedBC: its phases, at rollout starts
            setattr(callback, "run_phase", self._timed("bc", callback.run_phase))  # noqa: B010
        for name in ("collect_rollouts", "train"):
            setattr(model, name, self._timed(name, getattr(model, name)))
        env = model.get_env()
        assert env is not None
        for name in ("step_async", "step_wait"):
            setattr(env, name, self._timed("env", getattr(env, name)))
        buffer = getattr(model, "rollout_buffer", None)
        if buffer is not None:
            for name in ("add", "compute_returns_and_advantage"):
                setattr(buffer, name, self._timed("buffer", getattr(buffer, name)))
            for name in ("evaluate_actions", "evaluate_branches"):
                if hasattr(model.policy, name):
                    setattr(model.policy, name, self._timed("forward", getattr(model.policy, name)))
            optimizer = model.policy.optimizer
            optimizer.step = self._timed("step", optimizer.step)  # type: ignore[method-assign]

    def _timed(self, phase: str, method: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return method(*args, **kwargs)
            finally:
                self.times[phase] += time.perf_counter() - start

        return wrapper

    def shares(self, wall: float) -> dict[str, float]:
        """
        Fractions of ``wall``: env; inference (collecting minus env, buffer and BC: the policy's forward passes and
        SB3's bookkeeping); buffer (add and advantages); update (train), split into its forward passes, its optimizer
        steps and the rest (backward passes, gradient clipping, the loss arithmetic, logging); bc (InterleavedBC's
        phases, which run at the start of a rollout).
        """
        t = self.times
        return {
            "env": t["env"] / wall,
            "inference": (t["collect_rollouts"] - t["env"] - t["buffer"] - t["bc"]) / wall,
            "buffer": t["buffer"] / wall,
            "update": t["train"] / wall,
            "forward": t["forward"] / wall,
            "step": t["step"] / wall,
            "backward": (t["train"] - t["forward"] - t["step"]) / wall,
            "bc": t["bc"] / wall,
        }


def measure(configs: list[Config], steps: int, repeats: int) -> dict[str, Measurement]:
    """``learn(steps)`` of every configuration, ``repeats`` times, interleaved."""
    results = {c.name: Measurement([], []) for c in configs}
    for _ in range(repeats):
        for config in configs:
            model = config.build()
            th.set_num_threads(config.threads)
            callback = None if config.callback is None else config.callback()
            timer = _PhaseTimer(model, callback)
            start = time.perf_counter()
            model.learn(steps, callback=callback)
            wall = time.perf_counter() - start
            result = results[config.name]
            result.rates.append(model.num_timesteps / wall)  # learn() finishes its last rollout
            result.shares.append(timer.shares(wall))
            result.n_params = sum(p.numel() for p in model.policy.parameters())
            env = model.get_env()
            assert env is not None
            env.close()
    return results


def env_only(task: str, steps: int) -> float:
    """Steps/s of the task's env alone, random actions, in this process (one core)."""
    env = make_env(task)
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    env.close()
    return steps / (time.perf_counter() - start)


def print_table(title: str, results: dict[str, Measurement], reference: str, env_rate: float, target: str) -> None:
    ref = results[reference].rate
    print(f"\n## {title}")
    header = f"{'configuration':50s} {'params':>10s} {'steps/s':>8s} {'runs':>16s} {'ratio':>6s} {'of env':>7s}"
    print(header + f" {'env':>5s} {'infer':>6s} {'buffer':>6s} {'update':>6s} {'fwd':>5s} {'bwd':>5s} {'step':>5s} {'bc':>5s}")
    for name, m in results.items():
        runs = ", ".join(f"{v:.0f}" for v in m.rates)
        phases = ("env", "inference", "buffer", "update", "forward", "backward", "step", "bc")
        widths = (5, 6, 6, 6, 5, 5, 5, 5)
        split = " ".join(f"{m.share(phase):>{width}.0%}" for phase, width in zip(phases, widths))
        figures = f"{m.rate:>8.0f} {runs:>16s} {m.rate / ref:>6.2f} {m.rate / env_rate:>7.1%}"
        print(f"{name:50s} {m.n_params:>10,d} {figures} {split}")
    print(f"ratio: against '{reference}' of this run ({target}); of env: against the env-only steps/s of one core;")
    print("shares of learn() time: env = VecEnv.step; infer = the rest of collect_rollouts but the buffer (the policy's")
    print("forward passes, SB3's bookkeeping); buffer = rollout buffer add + advantages (GAE); update = train, split into")
    print("fwd = its forward passes (evaluate_actions/branches), step = optimizer steps, bwd = the rest (backward passes,")
    print("gradient clipping, loss arithmetic, logging); bc = InterleavedBC's phases; off-policy rows: buffer, fwd and")
    print("step are not split out (0%)")


# --- (a) the default network against stock PPO ------------------------------------------------------------------------
def expert_demonstrations(task: str, episodes: int = 2) -> Demonstrations:
    """``episodes`` episodes of the task's scripted expert, recorded and read back as BPPO_DEMO reads them."""
    from sb3_branching.envs.vizdoom import DoomNavigateExpert

    env = make_env(task)
    with tempfile.TemporaryDirectory() as out:
        record_demonstrations(env, DoomNavigateExpert(noise=0.0, seed=1234), episodes, out, "expert", seed=1234)
        demonstrations = load_demonstrations(out, "expert", env=env)
    env.close()
    return demonstrations


def bc_config(task: str, kwargs: dict[str, Any]) -> Config:
    """BPPO with the thesis' interleaved BC phases (c = 2 episodes, m = 500 steps of batch 32) on expert demonstrations."""
    demonstrations = expert_demonstrations(task)
    return Config(
        "BPPO (default) + InterleavedBC (c=2, m=500)",
        lambda: BPPO("MultiInputPolicy", make_env(task), **kwargs),
        callback=lambda: InterleavedBC(demonstrations, every_episodes=2, gradient_steps=500, batch_size=32),
    )


def network_configs(task: str, thesis_network: bool, bc: bool = False) -> list[Config]:
    """Stock PPO on the relaxation (reference), stock PPO + BranchingPolicy and BPPO, default network (+ thesis)."""
    kwargs: dict[str, Any] = dict(
        n_steps=ROLLOUT if task in DOOM_IDS else 512, batch_size=64, n_epochs=4, seed=0, device="cpu"
    )
    stock_policy = "MlpPolicy" if task == "vector" else "MultiInputPolicy"
    configs = [
        Config("stock PPO relaxed, SB3 default (reference)", lambda: PPO(stock_policy, make_env(task, True), **kwargs)),
        Config("stock PPO + BranchingPolicy (default)", lambda: PPO(BranchingPolicy, make_env(task), **kwargs)),
        Config("BPPO (default)", lambda: BPPO("MultiInputPolicy", make_env(task), **kwargs)),
        # one clip of the summed gradient (SB3's): the cost of BPPO without the per-term clip's second backward pass
        Config(
            "BPPO (default), grad_clip='total'",
            lambda: BPPO("MultiInputPolicy", make_env(task), grad_clip="total", **kwargs),
        ),
    ]
    if bc and task == "doom-navigate":
        configs.append(bc_config(task, kwargs))
    if thesis_network and task != "vector":
        # the thesis network beside a stock PPO of its size: 3200 features, value 3200 -> 128, heads 3200 -> 128 each
        n_branches = make_env(task).action_space.shape[0]
        stock_thesis = dict(
            features_extractor_class=BranchingCombinedExtractor,
            net_arch=dict(pi=[128 * n_branches], vf=[128]),
            activation_fn=th.nn.ReLU,
        )
        thesis = dict(policy_kwargs=dict(preset="thesis"))
        configs += [
            Config(
                "stock PPO relaxed, thesis-size network",
                lambda: PPO("MultiInputPolicy", make_env(task, True), policy_kwargs=stock_thesis, **kwargs),
            ),
            Config(
                "stock PPO + BranchingPolicy (preset=thesis)", lambda: PPO(BranchingPolicy, make_env(task), **thesis, **kwargs)
            ),
            Config("BPPO (preset=thesis)", lambda: BPPO("MultiInputPolicy", make_env(task), **thesis, **kwargs)),
        ]
    if task in DOOM_IDS:
        # BDQ as in sb3_branching/hyperparams/bdq.yml (prioritized replay, one gradient step per 8 env steps, batch 32),
        # without the frame stack; SB3's DQN has no MultiDiscrete support: BDQ against DQN is benchmarks/bdq.py
        configs.append(
            Config(
                "BDQ (PER, train_freq 8, default network)",
                lambda: BDQ(
                    "MultiInputPolicy",
                    DiscretizeActions(make_env(task), bins=[-10, 0, 10]),
                    buffer_size=20_000,
                    learning_starts=256,
                    batch_size=32,
                    train_freq=8,
                    seed=0,
                    device="cpu",
                ),
            )
        )
    return configs


# --- (b) BPPO preset="thesis": bf16 and batched rollouts --------------------------------------------------------------
def bppo_thesis(precision: str, n_envs: int, vec_env: str) -> BPPO:
    """BPPO with the thesis network and the sb3_branching/hyperparams/bppo.yml Doom settings, on ``n_envs`` navigation envs."""
    venv = make_vec_env(
        DOOM_IDS["doom-navigate"], n_envs=n_envs, seed=0, vec_env_cls=VEC_ENVS[vec_env], wrapper_class=HybridActionWrapper
    )
    return BPPO(
        "MultiInputPolicy",
        venv,
        n_steps=ROLLOUT // n_envs,
        segment_length=8,
        policy_kwargs=dict(preset="thesis", precision=precision),
        seed=0,
        device="cpu",
        **DOOM_PPO,  # type: ignore[arg-type]
    )


def fast_path_configs(n_envs_list: list[int], vec_envs: list[str], threads: int) -> list[Config]:
    """The reference, each speed-up alone (bf16; batched rollouts; threads), then bf16 + batched rollouts + threads."""

    def config(precision: str, n: int, vec_env: str, n_threads: int) -> Config:
        envs = "1 env" if n == 1 else f"{n} envs ({VEC_ENVS[vec_env].__name__})"
        name = f"{precision}, {envs}, {n_threads} thread{'s' if n_threads > 1 else ''}"
        return Config(name, lambda: bppo_thesis(precision, n, vec_env), n_threads)

    most = max(n_envs_list)
    configs = [
        config("fp32", 1, "dummy", 1),
        config("bf16", 1, "dummy", 1),
        config("fp32", most, "dummy", 1),
        config("bf16", most, "dummy", 1),
        config("fp32", 1, "dummy", threads),
    ]
    configs += [config("bf16", n, vec_env, threads) for vec_env in vec_envs for n in n_envs_list]
    unique = {c.name: c for c in configs}  # e.g. --threads 1 repeats the single-thread lines
    return list(unique.values())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--parts", nargs="+", default=["a", "b", "c"], choices=["a", "b", "c"])
    parser.add_argument("--steps", type=int, default=2 * ROLLOUT, help="env steps per learn() call")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats per configuration")
    parser.add_argument("--quick", action="store_true", help=f"one repeat of {ROLLOUT} steps (one rollout, one update)")
    parser.add_argument("--tasks", nargs="+", default=["doom-navigate"], choices=list(TASK_TITLES), help="tasks of (a)")
    parser.add_argument("--thesis-network", action="store_true", help="(a) also at the thesis network's size")
    parser.add_argument(
        "--bc",
        action="store_true",
        help="(a) doom-navigate: also BPPO with InterleavedBC phases (one after every 2 finished episodes of ~500 steps: "
        "use --steps 6144 or more)",
    )
    parser.add_argument("--threads", type=int, default=2, help="torch threads of the fast configurations of (b)")
    parser.add_argument("--n-envs", nargs="+", type=int, default=[2, 4, 8], help="env counts of (b)")
    parser.add_argument("--vec-envs", nargs="+", default=["dummy", "subproc"], choices=list(VEC_ENVS), help="VecEnvs of (b)")
    args = parser.parse_args()
    if args.quick:
        args.steps, args.repeats = ROLLOUT, 1
    bad = [n for n in args.n_envs if n < 1 or ROLLOUT % n]
    if bad:
        parser.error(f"--n-envs must divide the rollout of {ROLLOUT} transitions, got {bad}")
    print(f"torch {th.__version__}, {args.steps} steps x {args.repeats} repeats per configuration")
    env_tasks = set(args.tasks) if "a" in args.parts else set()
    if {"b", "c"} & set(args.parts):
        env_tasks.add("doom-navigate")
    env_rates = {task: env_only(task, 1000 if args.quick else 5000) for task in sorted(env_tasks)}
    if "c" in args.parts:
        print("\n## (c) env only (random actions, one env, one core)")
        for task, rate in env_rates.items():
            print(f"{TASK_TITLES[task]}: {rate:,.0f} steps/s (moonshot: BPPO training at >= {0.4 * rate:,.0f} steps/s)")
    if "a" in args.parts:
        th.set_num_threads(1)
        for task in args.tasks:
            results = measure(network_configs(task, args.thesis_network, args.bc), args.steps, args.repeats)
            title = f"(a) {task}: {TASK_TITLES[task]}, 1 thread"
            print_table(title, results, "stock PPO relaxed, SB3 default (reference)", env_rates[task], "target >= 0.95")
    if "b" in args.parts:
        results = measure(fast_path_configs(args.n_envs, args.vec_envs, args.threads), args.steps, args.repeats)
        title = "(b) BPPO preset='thesis', DoomNavigateDense-v0, bf16 and batched rollouts"
        print_table(title, results, "fp32, 1 env, 1 thread", env_rates["doom-navigate"], "the reference; target >= 2.5")


if __name__ == "__main__":
    main()
