"""
A before/after probe of the Platform exploration trap (issue 31); its default seeds lie outside the table's.

With the package defaults, every PPO-family column of ``benchmarks/parameterised.py`` ends Platform seed 0 at the same
deterministic return (0.904: the episode that dies on the last gap) while BDQ reaches 0.985. The suspected mechanism:
the Gaussian mean of the chosen option's parameter drifts far outside its ``[-1, 1]`` bound (SB3 clips the sampled
action to the bound before ``env.step``), so almost every sample is clipped to the same maximal hop and no rollout
tries a shorter one; and with ``ent_coef=0`` the discrete branch collapses too. This script trains arms that differ in
one thing on the same seeds and prints, for each run, the final deterministic return (100 episodes) and the trap's
signature measured on the states of 20 deterministic episodes of the trained policy:

* ``p_choice``: mean probability of the chosen option (1.0: the discrete branch has collapsed);
* ``|mean|>1``: fraction of steps where the chosen option's parameter mean lies outside ``[-1, 1]``;
* ``p_inside``: mean probability that a sample of the chosen parameter falls inside ``[-1, 1]`` (below ~0.1: a
  sampled rollout almost never tries anything but the bound).

Arms (``--arms``):

* ``default``: the package defaults (``PPO(BranchingPolicy, HybridActionWrapper(env, bind={"0": "1"}))``, or BPPO);
* ``tanh-mean``: the same with each Gaussian mean bounded to ``(-1, 1)`` by ``tanh`` of the head's output (the
  policy then cannot put its mean outside the action bounds; the std is unchanged);
* ``ent-0.01``: the defaults with ``ent_coef=0.01``.

``--layout bound independent`` runs each arm on the table's bound and independent columns; ``--stability`` adds,
over the second half of each run's updates, the median and max ``approx_kl``, the median clip fraction, the number of
updates that take the deterministic return (10 episodes after each update) from at least 0.85 to below, and their
median ``approx_kl`` (:class:`UpdateStability`; the run trains as it does without it).

Usage::

    OMP_NUM_THREADS=1 python benchmarks/platform_probe.py --algo ppo --arms default tanh-mean --replicates 10 11 12
    OMP_NUM_THREADS=1 python benchmarks/platform_probe.py --arms default --layout bound independent --replicates 2 --stability

Each run takes ~5 min on an idle core (100,000 env steps; ~11 min beside two campaign jobs).

**Measured** (``benchmarks/results/parameterised/platform_probe.txt``, every run beside one or two campaign jobs):

* With the defaults, over 14 seeds (0 and 2000 to 14000; ``--arms default``), a run ends in one of three states:
  it solves the task, 8 of 14 (0.984 to 1.000: seeds 7000 to 14000); it settles on the policy that dies at the last
  gap, 0.905 (seeds 0 and 6000; 5000: 0.948); or it ends far below, 0.247 to 0.666 (seeds 2000, 3000, 4000; the
  table's seed-2000 run was at 0.904 at 90,000 env steps: one of the last updates). Seeds 10000 to 14000 solving
  5 of 5 was a streak. None of the table's seeds solves it through the probe: 0, 2000, 3000 and 4000 end at
  0.905, 0.549, 0.666 and 0.247 (1000 not run), so the table's bound columns cannot reach 0.95 on them; a mean of 0.95
  over 5 seeds needs about every seed to solve the task.
* On the table's seed 0 the probe gives the table's result, 0.905 (``--replicates 0``; the same training, another
  set of evaluation episodes), so the table's periodic evaluation is not the difference. No signature column
  separates the states: ``p_choice`` is 0.999 in the two 0.905 runs (the discrete branch has collapsed) but also
  0.997 in seed 14000's, which solves the task (the others: 0.92 to 0.97); ``|mean|>1`` and ``p_inside`` are 0.45
  to 0.63 and 0.37 to 0.51 in the solved runs, and seed 6000's 0.905 run lies inside both ranges (0.514, 0.404;
  seed 0: 0.857, 0.185). tanh-mean, seed 10000: 0.992.
* Neither one-thing change escapes it on seed 0. tanh-mean keeps every mean inside (``|mean|>1`` 0.000,
  ``p_inside`` 0.528) and still ends at 0.905 with ``p_choice`` 1.000; ent-0.01 keeps the discrete branch open
  (``p_choice`` 0.948) and ends at 0.867 with every mean outside. ent-0.01 escapes on seed 1000 (1.000; the table's
  defaults: 0.897).

* The outcome follows the seed's size: every seed from 0 to 6000 fails (seed 1000 through the table: 0.897) and
  every seed from 7000 to 14000 solves. Were the seed a fair lottery this would be 1 arrangement in 6,435; SB3 seeds
  torch, NumPy and the env from it, and we know no way its size could matter, so this is noted, not explained.
* Bound runs are less stable late, and their updates move the policy further (``--layout bound independent
  --stability``, seed 2000): median ``approx_kl`` over the second half of the updates 0.088 (bound) against 0.018
  (independent), max 0.33 and 0.32, median clip fraction 0.14 and 0.15, 8 dips against 4 (their median
  ``approx_kl``: 0.16 and 0.09); final return 0.549 and 0.905. Seed 4000, read from SB3's ``progress.csv`` of the
  same two runs before ``--stability`` existed: median ``approx_kl`` over updates 25-48 0.031 and 0.012, clip
  fraction 0.08 and 0.12, and the bound run's deterministic return dips after its updates 30, 34, 45 and 49 (the
  last: 0.905 to 0.247; update 30's ``approx_kl``: 0.41) where the independent run's dips once. The table agrees: of
  the 35 evaluations at 40k env steps or later, ppo-bound's are below 0.85 in 6 and ppo-independent's in none. A
  candidate reason, not isolated: the independent layout's ratio also carries the densities of the two parameters
  the env ignores, so the same clip range lets a bound update move the part of the policy that acts further.

So the parameter's mean outside its bound is not, by itself, the trap, and no single arm fixes it; no default was
changed. ``ent_coef`` is SB3's ``PPO`` argument, not this package's default, in any case.
"""

from __future__ import annotations

import argparse
import time
from functools import partial
from typing import Any

import numpy as np
import torch as th
from parameterised import Job, make_env
from parameterised import make_model as table_model
from parameterised_tasks import TASKS
from stable_baselines3.common.callbacks import BaseCallback

from sb3_branching.common.distributions import HybridDistribution

ARMS = ("default", "tanh-mean", "ent-0.01")
#: ``--stability``: an update "dips" when it takes the deterministic return from at least this to below it
DIP = 0.85


class TanhMeanDistribution(HybridDistribution):
    """:class:`HybridDistribution` whose Gaussian means are ``tanh`` of the head's outputs (the probe's ``tanh-mean``)."""

    def proba_distribution(self, action_params: th.Tensor, log_std: th.Tensor | None = None) -> Any:
        super().proba_distribution(action_params, log_std)
        if self.n_continuous:
            self.mean = th.tanh(self.mean)
        return self


def make_model(job: Job, arm: str, env: Any) -> Any:
    """The table's model of ``job`` (``parameterised.make_model``: the package defaults), changed as ``arm`` says."""
    model = table_model(job, env)
    if arm == "ent-0.01":
        model.ent_coef = 0.01  # read by every PPO update
    elif arm == "tanh-mean":
        model.policy.action_dist.__class__ = TanhMeanDistribution
    return model


def trap_signature(model: Any, env: Any, n_episodes: int = 20, seed: int = 0) -> dict[str, float]:
    """The trap's signature (see the module docstring) over the states of ``n_episodes`` deterministic episodes."""
    from math import erf, sqrt

    def cdf(x: float) -> float:
        return 0.5 * (1.0 + erf(x / sqrt(2.0)))

    policy = model.policy
    assert len(policy.nvec) == 1, "the probe reads one discrete branch (Platform's option)"
    p_choice: list[float] = []
    outside: list[float] = []
    inside: list[float] = []
    obs, _ = env.reset(seed=seed)
    done_episodes = 0
    while done_episodes < n_episodes:
        with th.no_grad():
            dist = policy.get_distribution(policy.obs_to_tensor(obs)[0])
        probs = dist.log_probs_table[0, 0].exp().numpy()
        choice = int(probs.argmax())
        mean = float(dist.mean[0, choice])
        std = float(dist.std[choice])
        p_choice.append(float(probs[choice]))
        outside.append(float(abs(mean) > 1.0))
        inside.append(float(cdf((1.0 - mean) / std) - cdf((-1.0 - mean) / std)))
        action, _ = model.predict(obs, deterministic=True)
        obs, _reward, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            done_episodes += 1
            obs, _ = env.reset()
    return {
        "p_choice": float(np.mean(p_choice)),
        "mean_outside": float(np.mean(outside)),
        "p_inside": float(np.mean(inside)),
    }


def act(model: Any, obs: Any) -> Any:
    """The model's deterministic action."""
    return model.predict(obs, deterministic=True)[0]


class UpdateStability(BaseCallback):
    """
    After every update: its ``approx_kl`` and ``clip_fraction`` (the values SB3's PPO and BPPO hand their logger) and
    the deterministic return over ``n_episodes`` episodes of the policy it left, on an env of its own (the training
    env and its random stream are untouched, so the run trains as it does without this callback). Call
    :meth:`finish` after ``learn`` to add the last update.

    :param env: the evaluation env
    :param seed: its seed (each evaluation replays the same episodes)
    :param n_episodes: episodes per evaluation
    """

    def __init__(self, env: Any, seed: int, n_episodes: int = 10):
        super().__init__()
        self.env, self.seed, self.n_episodes = env, seed, n_episodes
        self.rows: list[dict[str, float]] = []

    def _record(self) -> None:
        from sb3_branching.common.evaluation import rollout_episodes

        values = self.model.logger.name_to_value
        episodes = rollout_episodes(self.env, partial(act, self.model), self.n_episodes, seed=self.seed)
        self.rows.append(
            {
                "approx_kl": float(values.get("train/approx_kl", np.nan)),
                "clip_fraction": float(values.get("train/clip_fraction", np.nan)),
                "det_return": float(episodes["r"].mean()),
            }
        )

    def _on_rollout_start(self) -> None:
        if self.num_timesteps > 0:  # an update has just finished
            self._record()

    def _on_step(self) -> bool:
        return True

    def finish(self) -> dict[str, float]:
        """Adds the last update and returns :func:`stability_summary` of the updates."""
        self._record()
        return stability_summary(self.rows)


def stability_summary(rows: list[dict[str, float]]) -> dict[str, float]:
    """
    ``--stability``'s figures over the second half of the updates ``rows`` (:class:`UpdateStability`'s, in order):
    median and max ``approx_kl``, median ``clip_fraction``, the number of dips (updates after which the deterministic
    return is below :data:`DIP` where the update before left it at or above) and the dips' median ``approx_kl``.

    :param rows: one dict per update with ``approx_kl``, ``clip_fraction`` and ``det_return``
    """
    half = len(rows) // 2
    late = rows[half:]
    kl = np.array([r["approx_kl"] for r in late])
    dips = [r for r, before in zip(late, rows[half - 1 :]) if r["det_return"] < DIP <= before["det_return"]] if half else []
    return {
        "updates": float(len(rows)),
        "kl_median": float(np.median(kl)),
        "kl_max": float(kl.max()),
        "clip_median": float(np.median([r["clip_fraction"] for r in late])),
        "dips": float(len(dips)),
        "kl_dip": float(np.median([r["approx_kl"] for r in dips])) if dips else float("nan"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algo", choices=("ppo", "bppo"), default="ppo")
    parser.add_argument("--arms", nargs="+", choices=ARMS, default=["default", "tanh-mean"])
    parser.add_argument("--replicates", nargs="+", type=int, default=[10, 11, 12], help="seed = 1000 * replicate")
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--task", default="platform", choices=("platform", "catch-point", "moving", "sliding"))
    parser.add_argument(
        "--layout", nargs="+", choices=("bound", "independent"), default=["bound"], help="the table's columns run"
    )
    parser.add_argument(
        "--stability",
        action="store_true",
        help="also print, over the second half of each run's updates: median and max approx_kl, median clip "
        f"fraction, the updates that dip (deterministic return over 10 episodes from >= {DIP} to below) and their "
        "median approx_kl",
    )
    args = parser.parse_args()
    if args.stability and args.task != "platform":
        parser.error(f"--stability: its dip threshold {DIP} is a Platform return (in [0, 1]); got --task {args.task}")
    from sb3_branching.common.evaluation import rollout_episodes

    th.set_num_threads(1)
    head: tuple[str, ...] = ("return100", "success", "p_choice", "|mean|>1", "p_inside")
    if args.stability:
        head += ("kl_med", "kl_max", "clip_med", "dips", "kl_dip")
    print(f"{'arm':10s} {'layout':11s} {'seed':>6s} " + " ".join(f"{h:>9s}" for h in head) + f" {'s':>5s}")
    for replicate in args.replicates:
        for arm, layout in ((a, lay) for a in args.arms for lay in args.layout):
            job = Job(args.task, f"{args.algo}-{layout}", replicate, args.steps)
            start = time.perf_counter()
            model = make_model(job, arm, make_env(job))
            stability = UpdateStability(make_env(job), seed=job.seed + 3) if args.stability else None
            model.learn(args.steps, callback=stability)
            extra = ""
            if stability is not None:
                st = stability.finish()
                extra = "".join(f" {st[k]:9.3f}" for k in ("kl_median", "kl_max", "clip_median", "dips", "kl_dip"))
            env = make_env(job)
            episodes = rollout_episodes(env, partial(act, model), 100, seed=job.seed + 1)
            has_success = TASKS[args.task].success and "is_success" in episodes
            success = f"{episodes['is_success'].mean():9.2f}" if has_success else f"{'-':>9s}"
            sig = trap_signature(model, make_env(job), seed=job.seed + 2)
            print(
                f"{arm:10s} {layout:11s} {job.seed:6d} {episodes['r'].mean():9.3f} {success} {sig['p_choice']:9.3f} "
                f"{sig['mean_outside']:9.3f} {sig['p_inside']:9.3f}{extra} {time.perf_counter() - start:5.0f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
