"""
Learning curves behind the defaults of issue 2/6: the default network (``preset="sb3"``, SB3's cost) against the
thesis network (``preset="thesis"``), and ``precision="bf16"`` against float32, per env step.

Sections (``--sections``; 3 seeds each, ``--seeds``):

* ``network``: DoomNavigateDense-v0, ``--steps`` env steps (default 150,000), stock PPO + BranchingPolicy
  (the ``sb3_branching/hyperparams/ppo.yml`` entry) and BPPO (``bppo.yml``), each with the default and the thesis
  network. The default must not learn worse per env step.
* ``heads``: the same budget, stock PPO + BranchingPolicy with a candidate default of SB3's cost: SB3's extractor
  with the thesis' heads (:data:`SB3_EXTRACTOR_THESIS_HEADS`), compared with the ``network`` section's PPO rows.
* ``precision``: BPPO with the thesis network in bf16 on DoomNavigateDense-v0 (same budget; its float32 twin is the
  ``network`` section's ``bppo-thesis``), and BPPO fp32 / bf16 on the toy task with pixels
  (``HybridTargetPixels-v0``, the ``HybridTarget-v0`` entry, ``--toy-steps``, default 20,000).

Steps (each resumable)::

    OMP_NUM_THREADS=1 python benchmarks/defaults.py list                 # jobs, what is done, the time estimate
    OMP_NUM_THREADS=1 python benchmarks/defaults.py train --workers 2    # every job, 2 at a time (one core each)
    OMP_NUM_THREADS=1 python benchmarks/defaults.py report               # tables + curves (sb3_branching.report)

Each job is one process: ``<root>/runs/<section>/<job>/`` holds its Monitor logs (``*.monitor.csv``, gzip-compressed
to ``*.monitor.csv.gz`` when the job is finished), ``<env>/args.yml`` and ``config.yml`` (what the report reads),
and while it runs a checkpoint every ``--checkpoint-every`` env steps (the model, taken between rollouts, and the size
of every Monitor log then: :mod:`sb3_branching.common.checkpoints`, shared with ``python -m sb3_branching train
--checkpoint-every``). A finished job (``<job>.done``) is skipped; an interrupted one resumes from its
checkpoint, its Monitor logs cut back to the checkpoint (episodes in progress at a checkpoint are not logged, so the
curves' x-axis, env steps of finished episodes, runs slightly behind the true count after a resume). Wall times go
to ``<root>/jobs.csv``; the report to ``<out>/<comparison>/`` and ``<out>/tables.md``.
"""

from __future__ import annotations

import argparse
import csv
import glob
import importlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from typing import Any

from thesis_report import wall_times  # the jobs.csv table of the thesis experiments

from sb3_branching.common.checkpoints import (
    TrainingCheckpoints,
    compress_monitor_logs,
    cut_monitor_logs,
    read_checkpoint,
    remove_checkpoints,
)

NAV = "sb3_branching/DoomNavigateDense-v0"
TOY = "sb3_branching/HybridTarget-v0"
TOY_PIXELS = "sb3_branching/HybridTargetPixels-v0"
ROOT = "benchmarks/results/defaults"
#: policy_kwargs of the "heads" candidate (JSON: the activation by its import path, see :func:`_policy_kwargs`)
SB3_EXTRACTOR_THESIS_HEADS = {
    "preset": "sb3",
    "net_arch": {"pi": [], "vf": [128]},
    "activation_fn": "torch.nn.ReLU",
    "branch_net_arch": [128],
}
#: (job model name, algo, hyperparameter entry's env id, env id, policy_kwargs over the entry's, report name)
MODELS = {
    "network": [
        ("ppo-default", "ppo", NAV, NAV, {"preset": "sb3"}, "PPO + BranchingPolicy (default network)"),
        ("ppo-thesis", "ppo", NAV, NAV, {"preset": "thesis"}, "PPO + BranchingPolicy (preset=thesis)"),
        ("bppo-default", "bppo", NAV, NAV, {"preset": "sb3"}, "BPPO (default network)"),
        ("bppo-thesis", "bppo", NAV, NAV, {"preset": "thesis"}, "BPPO (preset=thesis)"),
    ],
    # a candidate default of SB3's cost: SB3's extractor (NatureCNN -> 256) with the thesis' heads (ReLU, a hidden
    # layer of 128 per branch and for the value, no shared MLP), which cost ~0.4M multiply-adds against the CNN's 3.4M
    "heads": [
        ("ppo-sb3-heads", "ppo", NAV, NAV, SB3_EXTRACTOR_THESIS_HEADS, "PPO + BranchingPolicy (SB3 extractor, thesis heads)"),
    ],
    "precision": [
        ("bppo-thesis-bf16", "bppo", NAV, NAV, {"preset": "thesis", "precision": "bf16"}, "BPPO (preset=thesis, bf16)"),
        ("toy-bppo-fp32", "bppo", TOY, TOY_PIXELS, {"precision": "fp32"}, "BPPO (pixels, fp32)"),
        ("toy-bppo-bf16", "bppo", TOY, TOY_PIXELS, {"precision": "bf16"}, "BPPO (pixels, bf16)"),
    ],
}
#: the report's comparisons: name -> job model names
COMPARISONS = {
    "nav-network": ["ppo-default", "ppo-thesis", "bppo-default", "bppo-thesis"],
    "nav-precision": ["bppo-thesis", "bppo-thesis-bf16"],
    "toy-precision": ["toy-bppo-fp32", "toy-bppo-bf16"],
    "nav-heads": ["ppo-default", "ppo-thesis", "ppo-sb3-heads"],
}
#: env steps/s of one job on an idle core of the 2-core build machine (for the estimate; thesis network, 8 envs)
RATES = {"ppo-default": 260.0, "bppo-default": 230.0, "ppo-thesis": 120.0, "bppo-thesis": 115.0}
RATES.update({"bppo-thesis-bf16": 140.0, "toy-bppo-fp32": 300.0, "toy-bppo-bf16": 280.0, "ppo-sb3-heads": 250.0})


@dataclass
class Job:
    """One training run."""

    section: str
    model: str
    algo: str
    entry: str
    env_id: str
    policy_kwargs: dict[str, Any]
    label: str
    seed: int
    steps: int
    checkpoint_every: int = 25_000
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return f"{self.model}-seed{self.seed}"

    def folder(self, root: str) -> str:
        return os.path.join(root, "runs", self.section, self.name)


def jobs(sections: Sequence[str], seeds: Sequence[int], steps: int, toy_steps: int, checkpoint_every: int) -> list[Job]:
    """The jobs, seed by seed (a partial run has every model at the first seeds)."""
    out = []
    for seed in seeds:
        for section in sections:
            for model, algo, entry, env_id, policy_kwargs, label in MODELS[section]:
                budget = toy_steps if entry == TOY else steps
                out.append(Job(section, model, algo, entry, env_id, policy_kwargs, label, seed, budget, checkpoint_every))
    return out


# --- one job (in its own process) -------------------------------------------------------------------------------------
def _hyperparams(job: Job) -> tuple[dict[str, Any], dict[str, Any]]:
    """The entry's constructor keywords (with the job's policy_kwargs over its own) and its zoo keys."""
    from sb3_branching.zoo import registry

    _, entry = registry.resolve_hyperparams(registry.default_hyperparams_file(job.algo), job.entry)
    zoo_keys = {k: entry.pop(k) for k in list(entry) if k in registry.ZOO_KEYS}
    entry.pop(registry.RAY_ENTRY_KEY, None)  # RayVecEnv's arguments (--vec-env ray), not the model's
    given = entry.get("policy_kwargs", {})
    policy_kwargs = registry.parse_literal(given) if isinstance(given, str) else dict(given)
    entry["policy_kwargs"] = {**policy_kwargs, **_policy_kwargs(job.policy_kwargs)}
    if job.env_id == TOY_PIXELS:
        entry["policy"] = "MultiInputPolicy"  # the toy entry's MlpPolicy on the Dict observations of its pixel twin
    if "." in str(entry.get("policy", "")):  # a class path (ppo.yml: sb3_branching.BranchingPolicy)
        module, name = entry["policy"].rsplit(".", 1)
        entry["policy"] = getattr(importlib.import_module(module), name)
    return entry, zoo_keys


def _policy_kwargs(given: dict[str, Any]) -> dict[str, Any]:
    """The job's policy_kwargs with ``activation_fn`` given by its import path (``"torch.nn.ReLU"``) resolved."""
    out = dict(given)
    if isinstance(out.get("activation_fn"), str):
        module, name = out["activation_fn"].rsplit(".", 1)
        out["activation_fn"] = getattr(importlib.import_module(module), name)
    return out


def _make_env(job: Job, zoo_keys: dict[str, Any], segment: int) -> Any:
    """The entry's envs behind Monitors writing ``s<segment>-e<rank>.monitor.csv`` into the job's folder."""
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_branching import HybridActionWrapper
    from sb3_branching.zoo import registry

    if zoo_keys.get("env_wrapper") not in (None, "sb3_branching.HybridActionWrapper"):
        raise ValueError(f"{job.entry}: only HybridActionWrapper entries are supported, got {zoo_keys['env_wrapper']}")
    monitor_kwargs = zoo_keys.get("monitor_kwargs") or {}
    monitor_kwargs = registry.parse_literal(monitor_kwargs) if isinstance(monitor_kwargs, str) else dict(monitor_kwargs)
    folder = job.folder(job.extra["root"])

    def factory(rank: int) -> Any:
        def make() -> gym.Env:
            env = Monitor(gym.make(job.env_id), os.path.join(folder, f"s{segment}-e{rank}"), **monitor_kwargs)
            env.reset(seed=job.seed * 1000 + segment * 100 + rank)
            return HybridActionWrapper(env)

        return make

    return DummyVecEnv([factory(rank) for rank in range(int(zoo_keys.get("n_envs", 1)))])


def _write_run_files(job: Job, hyperparams: dict[str, Any], zoo_keys: dict[str, Any]) -> None:
    """``<env>/args.yml`` and ``config.yml`` as rl-zoo3 writes them (what ``sb3_branching.report`` reads)."""
    import yaml

    sub = os.path.join(job.folder(job.extra["root"]), job.env_id.replace("/", "-"))
    os.makedirs(sub, exist_ok=True)
    with open(os.path.join(sub, "args.yml"), "w") as fh:
        yaml.safe_dump({"algo": job.algo, "env": job.env_id, "seed": job.seed, "n_timesteps": job.steps}, fh)
    config = {**{k: v for k, v in zoo_keys.items() if k != "callback"}, **hyperparams}
    with open(os.path.join(sub, "config.yml"), "w") as fh:
        yaml.safe_dump(json.loads(json.dumps(config, default=str)), fh)


def _restore_monitor_logs(folder: str, state: dict[str, Any]) -> int:
    """Cut the Monitor logs back to the checkpoint's sizes (later episodes are trained again); the next segment."""
    sizes = state["monitor_bytes"]
    cut_monitor_logs(folder, sizes)
    return 1 + max((int(name.split("-")[0][1:]) for name in sizes), default=-1)


def run_one(job: Job) -> None:
    """Train ``job`` (resuming from its checkpoint), then compress its Monitor logs and mark it done."""
    import torch as th

    from sb3_branching.zoo import registry

    th.set_num_threads(1)
    folder = job.folder(job.extra["root"])
    os.makedirs(folder, exist_ok=True)
    hyperparams, zoo_keys = _hyperparams(job)
    cls = registry.algorithm_class(job.algo)  # the CLI's classes (atomic saves)
    state = read_checkpoint(folder)
    if state is None:
        for stale in glob.glob(os.path.join(folder, "*.monitor.csv")):
            os.unlink(stale)  # a start that died before its first checkpoint
        segment = 0
        _write_run_files(job, hyperparams, zoo_keys)
        model = cls(env=_make_env(job, zoo_keys, segment), seed=job.seed, device="cpu", **hyperparams)
        wall_before = 0.0
    else:
        segment = _restore_monitor_logs(folder, state)
        model = cls.load(os.path.join(folder, state["zip"]), env=_make_env(job, zoo_keys, segment), device="cpu")
        wall_before = float(state["wall_s"])
        print(f"{job.name}: resuming at {model.num_timesteps} steps (segment {segment})", flush=True)
    callback = TrainingCheckpoints(folder, job.checkpoint_every, wall_before)  # checkpoint-<N>/ + checkpoint.json
    model.learn(max(job.steps - model.num_timesteps, 0), callback=callback, reset_num_timesteps=False)
    env = model.get_env()
    assert env is not None
    env.close()  # flushes and closes the Monitor logs
    wall = callback.wall_s()
    compress_monitor_logs(folder, recursive=False)
    remove_checkpoints(folder, state=True)
    with open(folder + ".done", "w") as fh:
        fh.write(f"{wall:.1f}\n")
    with open(os.path.join(job.extra["root"], "jobs.csv"), "a", newline="") as fh:
        csv.writer(fh).writerow(
            [job.section, job.name, job.algo, json.dumps(job.policy_kwargs), job.seed, job.steps, 0, f"{wall:.1f}"]
        )


# --- train: the jobs, N at a time -------------------------------------------------------------------------------------
def remaining_steps(job: Job, root: str) -> int:
    if os.path.exists(job.folder(root) + ".done"):
        return 0
    state = read_checkpoint(job.folder(root))
    return job.steps - (state["num_timesteps"] if state else 0)


def estimate(job_list: list[Job], root: str, workers: int) -> float:
    """Seconds the remaining jobs take with ``workers`` at a time (from :data:`RATES`)."""
    return sum(remaining_steps(j, root) / RATES[j.model] for j in job_list) / max(workers, 1)


def train(root: str, job_list: list[Job], workers: int) -> int:
    """Run the unfinished jobs, ``workers`` at a time, each in its own process; returns the number that failed."""
    todo = [j for j in job_list if remaining_steps(j, root) > 0]
    print(f"{len(job_list)} jobs, {len(job_list) - len(todo)} done, {len(todo)} to run with {workers} workers")
    left = sum(remaining_steps(j, root) for j in todo)
    print(f"estimate: {estimate(todo, root, workers) / 3600:.1f} h on idle cores ({left:,} env steps)")
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")

    def launch(job: Job) -> tuple[Job, int, float]:
        os.makedirs(os.path.dirname(job.folder(root)), exist_ok=True)
        start = time.perf_counter()
        with open(job.folder(root) + ".log", "a") as log:
            cmd = [sys.executable, os.path.abspath(__file__), "_run", json.dumps(asdict(job))]
            rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
        return job, rc, time.perf_counter() - start

    failed = 0
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for future in as_completed([pool.submit(launch, j) for j in todo]):
            job, rc, wall = future.result()
            status = "ok" if rc == 0 else f"FAILED (rc {rc}, see {job.folder(root)}.log)"
            print(f"{time.strftime('%H:%M:%S')} {job.section}/{job.name}: {status}, {wall:.0f} s", flush=True)
            failed += rc != 0
    return failed


# --- report -------------------------------------------------------------------------------------------------------
def report(root: str, out: str) -> None:
    """One :func:`sb3_branching.report.write_report` per comparison over the finished runs (it reads their
    ``*.monitor.csv.gz``), and ``tables.md`` with every summary and the wall times."""
    from sb3_branching.report import write_report

    labels_of = {model: label for models in MODELS.values() for model, *_, label in models}
    finished = [done[: -len(".done")] for done in sorted(glob.glob(os.path.join(root, "runs", "*", "*.done")))]
    parts = []
    for name, models in COMPARISONS.items():
        runs = [run for run in finished if os.path.basename(run).rsplit("-seed", 1)[0] in models]
        if not runs:
            print(f"{name}: no finished runs")
            continue
        labels = {run: labels_of[os.path.basename(run).rsplit("-seed", 1)[0]] for run in runs}
        result = write_report(runs, os.path.join(out, name), smooth=20, labels=labels)
        print(f"{name}: {len(result['runs'])} runs ({len(result['failed'])} without episodes) -> {os.path.join(out, name)}")
        with open(os.path.join(out, name, "summary.md")) as fh:
            parts.append(f"## {name}\n\n" + fh.read().split("\n", 1)[1].strip() + "\n")
    parts.append("## Wall time per run (s)\n\n" + wall_times(root) + "\n")
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "tables.md"), "w") as fh:
        fh.write("# Default network and precision (written by benchmarks/defaults.py report)\n\n" + "\n".join(parts))
    print(f"wrote {os.path.join(out, 'tables.md')}")


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["_run"]:  # one job, in the process train() started
        spec = json.loads(argv[1])
        run_one(Job(**spec))
        return 0
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("step", choices=["list", "train", "report", "all"])
    parser.add_argument("--root", default=ROOT, help="runs and jobs.csv go here")
    parser.add_argument("--out", default=ROOT, help="report folder (tables, PNGs)")
    parser.add_argument("--sections", nargs="+", default=list(MODELS), choices=list(MODELS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=150_000, help="env steps of the Doom runs")
    parser.add_argument("--toy-steps", type=int, default=20_000, help="env steps of the toy runs")
    parser.add_argument("--checkpoint-every", type=int, default=25_000, help="env steps between checkpoints")
    parser.add_argument("--workers", type=int, default=2, help="jobs at a time (one core each)")
    parser.add_argument("--only", default=None, help="only jobs whose name contains this")
    parser.add_argument("--skip", nargs="+", default=[], help="leave out jobs whose name contains any of these")
    args = parser.parse_args(argv)
    job_list = jobs(args.sections, args.seeds, args.steps, args.toy_steps, args.checkpoint_every)
    for job in job_list:
        job.extra["root"] = args.root
    if args.only:
        job_list = [j for j in job_list if args.only in j.name]
    job_list = [j for j in job_list if not any(part in j.name for part in args.skip)]
    failed = 0
    if args.step == "list":
        for job in job_list:
            left = remaining_steps(job, args.root)
            kwargs = json.dumps(job.policy_kwargs)
            print(f"{job.section:9s} {job.name:24s} {job.algo:4s} {job.env_id:35s} {kwargs:41s} {left:>7,d} to go")
        print(f"estimate: {estimate(job_list, args.root, args.workers) / 3600:.1f} h with {args.workers} workers (idle cores)")
    if args.step in ("train", "all"):
        failed = train(args.root, job_list, args.workers)
    if args.step in ("report", "all"):
        report(args.root, args.out)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
