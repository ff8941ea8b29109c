"""
Cost of one policy update with Adam's fused kernel against its per-tensor loop (issue 30: the campaign's BPPO_DEMO
runs must fit a working period).

One rollout of DoomNavigateDense-v0 is collected with the campaign's BPPO settings (sb3_branching/hyperparams/bppo.yml:
the thesis network, 1,024 transitions, T = 8, 4 epochs of batch 32, per-term gradient clipping). Then ``train()`` runs
on that same rollout from the same weights and the same mini-batch order, alternately with ``fused=True`` (the
default of ``BranchingPolicy`` since issue 30) and ``fused=False`` (Adam's per-tensor loop, SB3's), and with stock
``PPO(BranchingPolicy)`` on the same rollout settings. It prints the median seconds per update of each, the spread
(min-max) over the repeats, the ratio, and how far the weights after one update differ between the two against how far
the update moved them (L2 norms over every weight; the same algorithm: float rounding, compounded over the update's
128 Adam steps). Usage::

    OMP_NUM_THREADS=1 python benchmarks/optimizer_speed.py               # 5 repeats (~5 minutes on one core)
    OMP_NUM_THREADS=1 python benchmarks/optimizer_speed.py --repeats 2
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env

import sb3_branching  # noqa: F401  (registers the env ids)
from sb3_branching import BPPO, BranchingPolicy, HybridActionWrapper

ENV_ID = "sb3_branching/DoomNavigateDense-v0"
SETTINGS = dict(n_steps=1024, batch_size=32, n_epochs=4, learning_rate=2.5e-4, ent_coef=0.01, gamma=0.99, clip_range=0.2)


def build(algo: str, seed: int) -> BaseAlgorithm:
    """A model with the campaign's settings whose rollout buffer holds one real rollout."""
    env = make_vec_env(ENV_ID, n_envs=1, seed=seed, wrapper_class=HybridActionWrapper)
    policy_kwargs = dict(preset="thesis", fixed_std=0.1)
    if algo == "bppo":
        model: BaseAlgorithm = BPPO(
            "MultiInputPolicy", env, segment_length=8, grad_clip="per_term", policy_kwargs=policy_kwargs, seed=seed, **SETTINGS
        )
    else:
        model = PPO(BranchingPolicy, env, policy_kwargs=policy_kwargs, seed=seed, **SETTINGS)
    model.learn(SETTINGS["n_steps"])  # one rollout (and one update, which warms the kernels up)
    return model


def timed_update(model: BaseAlgorithm, weights: dict[str, th.Tensor], fused: bool, seed: int) -> tuple[float, th.Tensor]:
    """Seconds of one ``train()`` from ``weights`` with a fresh Adam (``fused`` or not), and the weights after it."""
    policy = model.policy
    policy.load_state_dict(weights)
    kwargs = {**policy.optimizer_kwargs, "fused": fused}
    policy.optimizer = policy.optimizer_class(policy.parameters(), lr=SETTINGS["learning_rate"], **kwargs)
    np.random.seed(seed)  # the rollout buffer's mini-batch order
    th.manual_seed(seed)
    start = time.perf_counter()
    model.train()
    elapsed = time.perf_counter() - start
    return elapsed, th.nn.utils.parameters_to_vector(policy.parameters()).detach().clone()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5, help="updates per configuration (interleaved)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the campaign runs with 1)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    th.set_num_threads(args.threads)
    print(f"{ENV_ID}, thesis network, {SETTINGS['n_steps']} transitions, {SETTINGS['n_epochs']} epochs of batch "
          f"{SETTINGS['batch_size']}, {args.threads} torch thread(s), {args.repeats} repeats")  # fmt: skip
    print(f"{'model':<24}{'fused s/update':>16}{'loop s/update':>16}{'loop/fused':>12}{'|w diff|':>12}{'|update|':>12}")
    for algo in ("bppo", "ppo"):
        model = build(algo, args.seed)
        weights = {k: v.clone() for k, v in model.policy.state_dict().items()}
        start = th.nn.utils.parameters_to_vector(model.policy.parameters()).detach().clone()
        times: dict[bool, list[float]] = {True: [], False: []}
        ends: dict[bool, th.Tensor] = {}
        for _ in range(args.repeats):
            for fused in (True, False):
                elapsed, ends[fused] = timed_update(model, weights, fused, args.seed)
                times[fused].append(elapsed)
        fused_s, loop_s = statistics.median(times[True]), statistics.median(times[False])
        spread = {k: f"{min(v):.2f}-{max(v):.2f}" for k, v in times.items()}
        diff = float(th.linalg.vector_norm(ends[True] - ends[False]))
        moved = float(th.linalg.vector_norm(ends[True] - start))
        name = "BPPO (per-term clip)" if algo == "bppo" else "PPO(BranchingPolicy)"
        print(f"{name:<24}{fused_s:>16.2f}{loop_s:>16.2f}{loop_s / fused_s:>11.2f}x{diff:>12.1e}{moved:>12.1e}")
        print(f"{'':<24}{spread[True]:>16}{spread[False]:>16}   (min-max)")
        model.env.close()


if __name__ == "__main__":
    main()
