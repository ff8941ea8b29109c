"""
The thesis' experiments (4.4: Tables 4.1/4.2, Figures 4.7-4.11) on the ViZDoom tasks, through the same code path a
MineRL user runs: ``python -m sb3_branching train`` with the entries of ``sb3_branching/hyperparams/`` (only the env
id differs).

Steps (each resumable: finished jobs are skipped, so an interrupted run continues where it stopped)::

    python benchmarks/experiments.py record              # expert demonstrations, recorded once (fixed seeds)
    python benchmarks/experiments.py train --workers 2   # every training job (see JOBS), 2 at a time
    python benchmarks/experiments.py test                # navigation *_DEMO agents, dense and sparse DoomNavigate-v0
    python benchmarks/experiments.py report              # tables + plots (sb3_branching.report), thesis names
    python benchmarks/experiments.py all --workers 2     # the four in a row

Jobs are grouped in sections: ``main`` (BPPO, BPPO_DEMO, BDQ, BDQ_DEMO and the stock references PPO relaxed and
A2C + BranchingPolicy on DoomNavigateDense-v0 and DoomAttack-v0), ``reduced`` (BPPO, BPPO_DEMO on the reduced action
space), ``ablation`` (joint branch loss, fixed std) and ``extra`` (stock PPO + BranchingPolicy, one seed).
``--sections``, ``--seeds``, ``--steps`` and ``--only`` (substring of the job name) select what runs. Every job
writes its rl-zoo3 log folder under ``<root>/runs/<section>/<job>/``, its console output to ``<job>.log`` and its
wall time to ``<root>/jobs.csv``.
"""

from __future__ import annotations

import argparse
import csv
import glob
import os
import re
import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass

NAV = "sb3_branching/DoomNavigateDense-v0"
SPARSE = "sb3_branching/DoomNavigate-v0"
ATTACK = "sb3_branching/DoomAttack-v0"
TASKS = {"nav": NAV, "attack": ATTACK}
#: (model name, algo, variant or None, uses demonstrations)
MAIN_MODELS = [
    ("bppo", "bppo", None, False),
    ("bppo-demo", "bppo", "demo", True),
    ("bdq", "bdq", None, False),
    ("bdq-demo", "bdq", "demo", True),
    ("ppo-relaxed", "ppo", "relaxed", False),
    ("a2c-branching", "a2c", None, False),
]
REDUCED_MODELS = [("bppo-reduced", "bppo", "reduced", False), ("bppo-demo-reduced", "bppo", "demo-reduced", True)]
ABLATION_MODELS = [("bppo-joint", "bppo", "joint", False), ("bppo-fixed-std", "bppo", "fixed-std", False)]
#: stock PPO with this package's BranchingPolicy (the sb3_branching/hyperparams/ppo.yml entries), one seed per task
EXTRA_MODELS = [("ppo-branching", "ppo", None, False)]
#: the thesis' name of each model above, in the tables and plots (the report adds " (reduced)" for the runs on the
#: reduced action space, which it recognises by their ReduceActionDims wrapper)
THESIS_NAMES = {
    "bppo": "BPPO",
    "bppo-demo": "BPPO_DEMO",
    "bdq": "BDQ",
    "bdq-demo": "BDQ_DEMO",
    "ppo-relaxed": "PPO_RELAXED",
    "a2c-branching": "A2C",
    "bppo-reduced": "BPPO",
    "bppo-demo-reduced": "BPPO_DEMO",
    "bppo-joint": "BPPO (joint loss)",
    "bppo-fixed-std": "BPPO (fixed std)",
    "ppo-branching": "PPO",
}


@dataclass
class Job:
    """One training run."""

    section: str
    task: str
    model: str
    algo: str
    variant: str | None
    demos: bool
    seed: int
    steps: int

    @property
    def name(self) -> str:
        return f"{self.task}-{self.model}-seed{self.seed}"

    @property
    def env_id(self) -> str:
        return TASKS[self.task]

    def folder(self, root: str) -> str:
        return os.path.join(root, "runs", self.section, self.name)

    def command(self, root: str) -> list[str]:
        cmd = [sys.executable, "-m", "sb3_branching", "train", "--algo", self.algo, "--env", self.env_id]
        cmd += ["-n", str(self.steps), "--seed", str(self.seed), "--num-threads", "1", "-f", self.folder(root)]
        cmd += ["--eval-freq", "-1", "--save-freq", "-1"]
        if self.variant:
            cmd += ["--variant", self.variant]
        if self.demos:
            cmd += ["--demos", demo_dir(root, self.task)]
        return cmd


def demo_dir(root: str, task: str) -> str:
    return os.path.join(root, "demos", task)


def jobs(sections: Sequence[str], seeds: Sequence[int], steps: int, ablation_seeds: Sequence[int]) -> list[Job]:
    """The job list, in the order they are started (demonstration-free navigation jobs first)."""
    out: list[Job] = []
    plan = {
        "main": [(task, m, seeds) for task in TASKS for m in MAIN_MODELS],
        "reduced": [(task, m, ablation_seeds) for task in TASKS for m in REDUCED_MODELS],
        "ablation": [("nav", m, ablation_seeds) for m in ABLATION_MODELS],
        "extra": [(task, m, seeds[:1]) for task in TASKS for m in EXTRA_MODELS],
    }
    for section in sections:
        # seed by seed, so that a partial run has every model at the first seeds
        for seed in sorted({s for _, _, job_seeds in plan[section] for s in job_seeds}):
            for task, (model, algo, variant, demos), job_seeds in plan[section]:
                if seed in job_seeds:
                    out.append(Job(section, task, model, algo, variant, demos, seed, steps))
    return out


# --- record ---------------------------------------------------------------------------------------------------------
def record(root: str, episodes: int, tasks: Sequence[str] = tuple(TASKS)) -> None:
    """Record ``episodes`` episodes of each scripted expert in MineRL's dataset format (skipped when present)."""
    import gymnasium as gym

    import sb3_branching  # noqa: F401  (registers the ids)
    from sb3_branching import HybridActionWrapper, load_demonstrations, record_demonstrations
    from sb3_branching.envs import vizdoom

    experts = {
        "nav": (NAV, {}, lambda: vizdoom.DoomNavigateExpert(noise=0.0, seed=1234)),
        "attack": (ATTACK, {"expert_info": True}, lambda: vizdoom.DoomAttackExpert(seed=1234)),
    }
    for task in tasks:
        env_id, kwargs, make_expert = experts[task]
        out = demo_dir(root, task)
        name = env_id.split("/")[-1]
        if glob.glob(os.path.join(out, name, "*", "metadata.json")):
            print(f"{out}: already recorded")
            continue
        start = time.perf_counter()
        env = HybridActionWrapper(gym.make(env_id, **kwargs))
        record_demonstrations(env, make_expert(), episodes, out, name, seed=1234, progress_bar=True)
        demos = load_demonstrations(out, name, env=env)
        env.close()
        n_episodes = int(demos.episode_starts.sum())
        print(
            f"{task}: {n_episodes} expert episodes, {len(demos)} transitions, return per episode "
            f"{demos.rewards.sum() / max(n_episodes, 1):.1f}, {time.perf_counter() - start:.0f} s -> {out}"
        )


# --- train ----------------------------------------------------------------------------------------------------------
def _done_marker(job: Job, root: str) -> str:
    return job.folder(root) + ".done"


def run_job(job: Job, root: str) -> tuple[Job, int, float]:
    """Run one job (skipped when its ``.done`` marker exists); returns (job, exit code, wall seconds)."""
    marker = _done_marker(job, root)
    if os.path.exists(marker):
        return job, 0, 0.0
    if job.demos and not os.path.isdir(demo_dir(root, job.task)):
        print(f"{job.name}: no demonstrations in {demo_dir(root, job.task)} (run the 'record' step first)")
        return job, 2, 0.0
    os.makedirs(os.path.dirname(marker), exist_ok=True)
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    start = time.perf_counter()
    with open(job.folder(root) + ".log", "w") as log:
        log.write(" ".join(job.command(root)) + "\n")
        log.flush()
        rc = subprocess.call(job.command(root), stdout=log, stderr=subprocess.STDOUT, env=env)
    wall = time.perf_counter() - start
    if rc == 0:
        with open(marker, "w") as fh:
            fh.write(f"{wall:.1f}\n")
    with open(os.path.join(root, "jobs.csv"), "a", newline="") as fh:
        csv.writer(fh).writerow([job.section, job.name, job.algo, job.variant or "", job.seed, job.steps, rc, f"{wall:.1f}"])
    return job, rc, wall


def train(root: str, job_list: list[Job], workers: int) -> int:
    """Run the jobs, ``workers`` at a time; returns the number of failed jobs."""
    failed = 0
    todo = [j for j in job_list if not os.path.exists(_done_marker(j, root))]
    print(f"{len(job_list)} jobs, {len(job_list) - len(todo)} already done, {len(todo)} to run with {workers} workers")
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for future in as_completed([pool.submit(run_job, j, root) for j in todo]):
            job, rc, wall = future.result()
            status = "ok" if rc == 0 else f"FAILED (rc {rc}, see {job.folder(root)}.log)"
            print(f"{time.strftime('%H:%M:%S')} {job.section}/{job.name}: {status}, {wall:.0f} s", flush=True)
            failed += rc != 0
    return failed


def _logged_episodes(folders: list[str]) -> int:
    """Finished episodes in the Monitor logs of these folders (an incomplete last line is no episode)."""
    from sb3_branching.report import load_episodes

    return sum(len(load_episodes(folder)) for folder in folders)


# --- test on the sparse task ----------------------------------------------------------------------------------------
def test(root: str, episodes: int, workers: int) -> None:
    """
    The navigation-trained BPPO_DEMO and BDQ_DEMO agents (thesis Figure 4.9), ``episodes`` episodes each on the
    training task (dense) and on the sparse ``DoomNavigate-v0`` (the same map and goal, +100 on reaching it only).
    """
    commands = []
    for run_dir in sorted(glob.glob(os.path.join(root, "runs", "main", "nav-b*-demo-seed*"))):
        if not os.path.exists(run_dir + ".done"):
            continue
        algo = "bppo" if "-bppo-" in run_dir else "bdq"
        for name, kwargs in ((NAV.split("/")[-1], []), (SPARSE.split("/")[-1], ["--env-kwargs", "dense:False"])):
            if _logged_episodes(glob.glob(os.path.join(run_dir, algo, "*", "tests", name))) >= episodes:
                continue
            cmd = [sys.executable, "-m", "sb3_branching", "enjoy", "--algo", algo, "--env", NAV, "-f", run_dir]
            cmd += ["--episodes", str(episodes), *kwargs, "--test-name", name, "--seed", "10000", "--num-threads", "1"]
            commands.append(cmd + ["--deterministic", "--verbose", "0"])

    def play(cmd: list[str]) -> None:
        print(" ".join(cmd), flush=True)
        subprocess.check_call(cmd, env=dict(os.environ, OMP_NUM_THREADS="1"), stdout=subprocess.DEVNULL)

    with ThreadPoolExecutor(max_workers=workers) as pool:
        list(pool.map(play, commands))


# --- report ---------------------------------------------------------------------------------------------------------
def thesis_labels(job_folders: Sequence[str]) -> dict[str, str]:
    """
    The thesis' model name of each job folder (``<root>/runs/<section>/<task>-<model>-seed<n>``), as the report's
    ``labels`` (keyed by folder: every run under it gets the name).
    """
    labels = {}
    for folder in job_folders:
        job = os.path.basename(os.path.normpath(folder))
        model = re.sub(r"-seed\d+$", "", job.split("-", 1)[1])
        labels[folder] = THESIS_NAMES[model]
    return labels


def report(root: str, out: str) -> None:
    """:func:`sb3_branching.report.write_report` per task and comparison into ``out/<name>/``, with the thesis' names."""
    from sb3_branching.report import write_report

    runs = os.path.join(root, "runs")
    groups = {
        task: sorted(glob.glob(os.path.join(runs, "main", f"{task}-*")) + glob.glob(os.path.join(runs, "extra", f"{task}-*")))
        for task in TASKS
    }
    for task in TASKS:
        originals = glob.glob(os.path.join(runs, "main", f"{task}-bppo-seed*")) + glob.glob(
            os.path.join(runs, "main", f"{task}-bppo-demo-seed*")
        )
        groups[f"{task}-reduced"] = sorted(originals + glob.glob(os.path.join(runs, "reduced", f"{task}-*")))
    groups["nav-ablation"] = sorted(
        glob.glob(os.path.join(runs, "main", "nav-bppo-seed*")) + glob.glob(os.path.join(runs, "ablation", "nav-*"))
    )
    parts = []
    for name, dirs in groups.items():
        dirs = [d for d in dirs if os.path.isdir(d) and os.path.exists(d + ".done")]
        if not dirs:
            print(f"{name}: no finished runs")
            continue
        result = write_report(dirs, os.path.join(out, name), smooth=20, labels=thesis_labels(dirs))
        print(f"{name}: {len(result['runs'])} runs, {len(result['failed'])} failed -> {os.path.join(out, name)}")
        with open(os.path.join(out, name, "summary.md")) as fh:
            parts.append(f"## {name}\n\n" + fh.read().split("\n", 1)[1].strip() + "\n")
    parts.append("## Wall time per training run (s)\n\n" + wall_times(root) + "\n")
    with open(os.path.join(out, "tables.md"), "w") as fh:
        fh.write("# Tables (written by benchmarks/experiments.py report)\n\n" + "\n".join(parts))
    print(f"wrote {os.path.join(out, 'tables.md')}")


def wall_times(root: str) -> str:
    """Markdown table of the wall time of each (section, task, model) over seeds, from ``jobs.csv``."""
    import pandas as pd

    path = os.path.join(root, "jobs.csv")
    if not os.path.exists(path):
        return "(no jobs.csv)"
    df = pd.read_csv(path, names=["section", "job", "algo", "variant", "seed", "steps", "rc", "wall_s"])
    df = df[df["rc"] == 0].drop_duplicates("job", keep="last")
    df["run"] = df["job"].str.replace(r"-seed\d+$", "", regex=True)
    table = df.groupby(["section", "run"]).agg(
        seeds=("seed", "count"), steps=("steps", "first"), mean_s=("wall_s", "mean"), total_s=("wall_s", "sum")
    )
    lines = ["| Section | Run | Seeds | Env steps | Mean wall s | Total wall s |", "|---|---|---|---|---|---|"]
    for (section, run), row in table.iterrows():
        lines.append(f"| {section} | {run} | {int(row.seeds)} | {int(row.steps)} | {row.mean_s:.0f} | {row.total_s:.0f} |")
    lines.append(f"| all | | {len(df)} | | | {df['wall_s'].sum():.0f} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("step", choices=["record", "train", "test", "report", "all", "list"])
    parser.add_argument("--root", default="logs/experiments", help="demonstrations, runs and jobs.csv go here")
    parser.add_argument("--out", default="benchmarks/results", help="report folder (tables, PNGs)")
    parser.add_argument("--sections", nargs="+", default=["main", "reduced", "ablation", "extra"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--ablation-seeds", nargs="+", type=int, default=[0, 1], help="seeds of reduced/ablation")
    parser.add_argument("--steps", type=int, default=16384, help="env steps per training run")
    parser.add_argument("--workers", type=int, default=2, help="training jobs at a time (one core each)")
    parser.add_argument("--only", default=None, help="only jobs whose name contains this")
    parser.add_argument("--demo-episodes", type=int, default=30, help="expert episodes per task")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS), help="tasks of 'record'")
    parser.add_argument("--test-episodes", type=int, default=50)
    args = parser.parse_args(argv)
    job_list = jobs(args.sections, args.seeds, args.steps, args.ablation_seeds)
    if args.only:
        job_list = [j for j in job_list if args.only in j.name]
    if args.step == "list":
        for job in job_list:
            print(job.section, " ".join(job.command(args.root)))
        return 0
    failed = 0
    if args.step in ("record", "all"):
        record(args.root, args.demo_episodes, args.tasks)
    if args.step in ("train", "all"):
        failed = train(args.root, job_list, args.workers)
    if args.step in ("test", "all"):
        test(args.root, args.test_episodes, args.workers)
    if args.step in ("report", "all"):
        report(args.root, args.out)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
