"""
A benchmark of parameterised-action tasks (one discrete choice, continuous parameters that count only for the choice
made): Platform, Catch Point, Moving, Sliding and Switches, every model with the package's (or SB3's) defaults, no
tuning. The report, ``benchmarks/PARAMETERISED.md``, is regenerated from the committed logs.

Steps (each resumable)::

    python benchmarks/parameterised.py list                # every job, what is done, the time estimate
    python benchmarks/parameterised.py train --workers 2   # every unfinished job, 2 at a time
    python benchmarks/parameterised.py report              # benchmarks/PARAMETERISED.md and its figures

Tasks (``--tasks``, ``parameterised_tasks.TASKS``): ``platform`` (``Platform-v0`` of the PyPI package
``hybrid-platform``, the ``platform`` extra, behind ``parameterised_tasks.PlatformObservation``), ``catch-point``,
``moving``, ``sliding`` (the package's re-implementations, ``layout="tuple"``) and ``switches`` (the package's task
with invalid choices). Columns (``--columns``, ``parameterised_tasks.COLUMNS``): stock PPO + ``BranchingPolicy`` and
BPPO, each with the parameters ``bound`` to their choice (``HybridActionWrapper(env, bind=...)``) or ``independent``
(no ``bind``), BDQ on the bound layout discretised (``DiscretizeActions(bins=11)``); on Switches also the masked
models (BPPO and BDQ reading ``action_masks()``, stock ``MaskablePPO`` + ``MaskableBranchingPolicy``) and
``ppo-discretized``, stock PPO on ``MaskablePPO``'s action space without the masks; and ``random``, uniformly random
actions of the native env (``final_episodes`` episodes, no training; one job per task).

Every job runs in one process (``--workers N``: N processes), with one torch thread, ``n_envs=1`` and the seed
``SEED_STRIDE * k`` for replicate ``k`` (``--seeds N``: replicates 0 to N-1, as ``benchmarks/experiments.py``). It
writes ``<root>/runs/<task>/<task>-<column>-seed<k>/``: ``train.monitor.csv`` (SB3's ``Monitor`` of the training
env, gzip-compressed when the job finishes), ``eval.csv`` (:data:`EVAL_COLUMNS`: an evaluation of ``--eval-episodes``
episodes with deterministic actions on a separate env at 0 env steps and every ``--eval-every`` env steps, then
``--final-episodes`` episodes after training; masked columns evaluate under the masks) and ``model.zip`` (not
committed: ``.gitignore``). A finished job gets ``<job>.done`` (its wall seconds) and a row in ``<root>/jobs.csv``
(the format of ``benchmarks/experiments.py``, which ``thesis_report.wall_times`` reads); a job without ``.done`` (killed
mid-way: they are short) starts again from scratch, a ``.done`` job is skipped. ``list`` and ``train`` estimate the
time left from measured env steps/s (:data:`RATES`, replaced by the rates of this root's finished jobs).
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from experiments import SEED_STRIDE, _done_marker
from parameterised_tasks import BINS, COLUMNS, TASKS

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_ROOT = os.path.join(HERE, "results", "parameterised")
DEFAULT_OUT = os.path.join(HERE, "PARAMETERISED.md")
DEFAULT_STEPS = 100_000
DEFAULT_SEEDS = 5
DEFAULT_EVAL_EVERY = 10_000
DEFAULT_EVAL_EPISODES = 20
DEFAULT_FINAL_EPISODES = 100
#: the eval env of replicate ``k`` is seeded with ``SEED_STRIDE * k + EVAL_SEED_OFFSET`` (its own stream)
EVAL_SEED_OFFSET = 1_000_000
#: the columns of ``eval.csv`` (``success_rate`` empty where the env gives no ``info["is_success"]``; ``final``: 1 for
#: the evaluation after training)
EVAL_COLUMNS = ("timesteps", "mean_return", "std_return", "n_episodes", "success_rate", "final")
#: the file name of the training env's Monitor log (``Monitor`` adds ``.monitor.csv``)
MONITOR_NAME = "train"
EVAL_FILE = "eval.csv"
MODEL_FILE = "model.zip"


RATES = {
    "ppo-independent": 620.0,
    "ppo-bound": 600.0,
    "bppo-independent": 600.0,
    "bppo-bound": 520.0,
    "bppo-masked": 525.0,
    "bdq": 650.0,
    "bdq-masked": 505.0,
    "maskable-ppo": 545.0,
    "ppo-discretized": 700.0,
}
#: the rate of a task relative to :data:`RATES` (Platform: 300-325 env steps/s for PPO and BPPO, 210 for BDQ)
TASK_RATE_FACTOR = {"platform": 0.5}
#: finished jobs shorter than this are left out of the measured rates (their fixed costs dominate)
MIN_MEASURED_STEPS = 20_000


@dataclass(frozen=True)
class Job:
    """
    One run: a column on a task, one replicate.

    :param task: key of :data:`TASKS`
    :param column: key of :data:`COLUMNS`
    :param replicate: ``k`` of the name (``...-seed<k>``); the run's seed is ``SEED_STRIDE * k``
    :param steps: env steps of training (0 for ``random``)
    :param eval_every: env steps between two evaluations
    :param eval_episodes: episodes of an evaluation during training
    :param final_episodes: episodes of the evaluation after training (and of ``random``)
    """

    task: str
    column: str
    replicate: int
    steps: int
    eval_every: int = DEFAULT_EVAL_EVERY
    eval_episodes: int = DEFAULT_EVAL_EPISODES
    final_episodes: int = DEFAULT_FINAL_EPISODES

    @property
    def name(self) -> str:
        return f"{self.task}-{self.column}-seed{self.replicate}"

    @property
    def seed(self) -> int:
        return SEED_STRIDE * self.replicate

    def folder(self, root: str) -> str:
        return os.path.join(root, "runs", self.task, self.name)

    def done(self, root: str) -> bool:
        return os.path.exists(_done_marker(self, root))


def jobs(
    tasks: Sequence[str] = tuple(TASKS),
    columns: Sequence[str] | None = None,
    seeds: int = DEFAULT_SEEDS,
    steps: int = DEFAULT_STEPS,
    eval_every: int = DEFAULT_EVAL_EVERY,
    eval_episodes: int = DEFAULT_EVAL_EPISODES,
    final_episodes: int = DEFAULT_FINAL_EPISODES,
) -> list[Job]:
    """
    The job list, seed by seed (so that a partial run has every column at the first seeds), task by task; ``random``
    once per task, first.

    :param tasks: keys of :data:`TASKS`
    :param columns: keys of :data:`COLUMNS` (``None``: all); a column a task does not run is left out there
    :param seeds: number of replicates (seeds ``0, SEED_STRIDE, ...``)
    :param steps: env steps per training run
    :param eval_every: env steps between evaluations
    :param eval_episodes: episodes per evaluation during training
    :param final_episodes: episodes of the final evaluation and of ``random``
    """
    wanted = [c for c in COLUMNS if columns is None or c in columns]
    every = (eval_every, eval_episodes, final_episodes)
    out = [Job(t, "random", 0, 0, *every) for t in tasks if "random" in wanted and "random" in TASKS[t].columns]
    for k in range(seeds):
        for task in tasks:
            out += [Job(task, c, k, steps, *every) for c in wanted if c != "random" and c in TASKS[task].columns]
    return out


# --- envs and models ------------------------------------------------------------------------------------------------
def make_env(job: Job, monitor_file: str | None = None) -> gym.Env:
    """
    The env a job trains or evaluates on: the native env, SB3's ``Monitor`` (writing ``monitor_file`` when given,
    with ``is_success`` where the env gives it), ``HybridActionWrapper`` (the task's ``bind`` for the bound
    columns) and, for the discretised columns, ``DiscretizeActions(bins=BINS)``. ``random`` gets the native env.

    :param job: the job
    :param monitor_file: the Monitor log's path (``None``: no file)
    """
    from stable_baselines3.common.monitor import Monitor

    from sb3_branching import DiscretizeActions, HybridActionWrapper

    task, column = TASKS[job.task], COLUMNS[job.column]
    env = Monitor(task.make(), monitor_file, info_keywords=("is_success",) if task.success else ())
    if column.algo == "random":
        return env
    env = HybridActionWrapper(env, bind=task.bind) if column.bound else HybridActionWrapper(env)
    return DiscretizeActions(env, bins=BINS) if column.discretized else env


def make_model(job: Job, env: gym.Env) -> Any:
    """The job's model with the defaults (``seed=`` the run's seed); BPPO and BDQ get ``use_masking=`` the column's
    masking only on a task with masks (elsewhere it changes nothing)."""
    from stable_baselines3 import PPO

    from sb3_branching import BDQ, BPPO, BranchingPolicy, MaskableBranchingPolicy

    column = COLUMNS[job.column]
    masking = {"use_masking": column.masked} if TASKS[job.task].masks else {}
    if column.algo == "ppo":
        return PPO(BranchingPolicy, env, seed=job.seed, verbose=0)
    if column.algo == "bppo":
        return BPPO("MlpPolicy", env, seed=job.seed, verbose=0, **masking)
    if column.algo == "bdq":
        return BDQ("MlpPolicy", env, seed=job.seed, verbose=0, **masking)
    if column.algo == "maskable-ppo":
        from sb3_contrib import MaskablePPO

        return MaskablePPO(MaskableBranchingPolicy, env, seed=job.seed, verbose=0)
    raise ValueError(f"{job.name}: column {job.column!r} trains no model")


# --- evaluation -----------------------------------------------------------------------------------------------------
class Evaluator:
    """
    Evaluations of one run on its own env, written to ``eval.csv`` (:data:`EVAL_COLUMNS`) after each: deterministic
    actions; a masked column under the env's masks (``MaskablePPO``: sb3-contrib's maskable ``evaluate_policy``;
    BPPO and BDQ: ``model.predict(obs, action_masks=env.action_masks())``). The env is seeded at the first
    evaluation; later ones continue its random stream.

    :param job: the job
    :param model: its model (``None`` for ``random``)
    :param env: the evaluation env (:func:`make_env` without a Monitor file)
    :param path: the ``eval.csv`` to write
    """

    def __init__(self, job: Job, model: Any, env: gym.Env, path: str):
        self.job, self.model, self.env, self.path = job, model, env, path
        self.rows: list[dict[str, Any]] = []
        self._seed: int | None = job.seed + EVAL_SEED_OFFSET
        self._vec_env: Any = None

    def _episodes(self, n_episodes: int) -> tuple[np.ndarray, np.ndarray]:
        """Returns and success flags (``nan`` where the env gives none) of ``n_episodes`` episodes."""
        from sb3_branching.common.evaluation import rollout_episodes

        column, seed, self._seed = COLUMNS[self.job.column], self._seed, None
        if column.algo == "maskable-ppo":
            return self._maskable_episodes(n_episodes, seed)
        if column.algo == "random":
            if seed is not None:
                self.env.action_space.seed(seed)
            act: Callable[[Any], Any] = lambda _obs: self.env.action_space.sample()
        elif column.masked:
            act = lambda obs: self.model.predict(obs, deterministic=True, action_masks=self.env.action_masks())[0]
        else:
            act = lambda obs: self.model.predict(obs, deterministic=True)[0]
        episodes = rollout_episodes(self.env, act, n_episodes, seed=seed)
        success = episodes["is_success"].to_numpy(dtype=np.float64)
        return episodes["r"].to_numpy(dtype=np.float64), success if TASKS[self.job.task].success else success * np.nan

    def _maskable_episodes(self, n_episodes: int, seed: int | None) -> tuple[np.ndarray, np.ndarray]:
        from sb3_contrib.common.maskable.evaluation import evaluate_policy
        from stable_baselines3.common.vec_env import DummyVecEnv

        if self._vec_env is None:
            self._vec_env = DummyVecEnv([lambda: self.env])
        if seed is not None:
            self._vec_env.seed(seed)
        successes: list[float] = []

        def collect(local: dict[str, Any], _globals: dict[str, Any]) -> None:
            if local["done"] and "episode" in local["info"]:
                successes.append(float(local["info"].get("is_success", np.nan)))

        rewards, _ = evaluate_policy(
            self.model, self._vec_env, n_episodes, deterministic=True, return_episode_rewards=True, callback=collect
        )
        success = np.asarray(successes[:n_episodes], dtype=np.float64)
        return np.asarray(rewards, dtype=np.float64), success if TASKS[self.job.task].success else success * np.nan

    def __call__(self, timesteps: int, n_episodes: int, final: bool = False) -> dict[str, Any]:
        """Evaluate ``n_episodes`` episodes at ``timesteps`` env steps and rewrite ``eval.csv``; returns the row."""
        returns, success = self._episodes(n_episodes)
        row = {
            "timesteps": int(timesteps),
            "mean_return": float(returns.mean()),
            "std_return": float(returns.std()),
            "n_episodes": len(returns),
            "success_rate": float(np.nanmean(success)) if np.isfinite(success).any() else "",
            "final": int(final),
        }
        self.rows.append(row)
        tmp = self.path + ".tmp"
        with open(tmp, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=EVAL_COLUMNS)
            writer.writeheader()
            writer.writerows(self.rows)
        os.replace(tmp, self.path)
        return row


def evaluation_callback(evaluate: Evaluator, every: int, episodes: int, stop: int) -> Any:
    """An SB3 callback that calls ``evaluate(num_timesteps, episodes)`` every ``every`` env steps before ``stop``
    (``n_envs=1``: ``num_timesteps`` passes every multiple)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class PeriodicEvaluation(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % every == 0 and self.num_timesteps < stop:
                evaluate(self.num_timesteps, episodes)
            return True

    return PeriodicEvaluation()


# --- train ----------------------------------------------------------------------------------------------------------
def train_one(job: Job, folder: str) -> None:
    """Train (or, for ``random``, play) one job into ``folder``: its Monitor log, ``eval.csv`` and ``model.zip``."""
    evaluate_env = make_env(job)
    if COLUMNS[job.column].algo == "random":
        Evaluator(job, None, evaluate_env, os.path.join(folder, EVAL_FILE))(0, job.final_episodes, final=True)
        return
    model = make_model(job, make_env(job, os.path.join(folder, MONITOR_NAME)))
    evaluate = Evaluator(job, model, evaluate_env, os.path.join(folder, EVAL_FILE))
    evaluate(0, job.eval_episodes)
    model.learn(job.steps, callback=evaluation_callback(evaluate, job.eval_every, job.eval_episodes, job.steps))
    evaluate(model.num_timesteps, job.final_episodes, final=True)
    model.save(os.path.join(folder, MODEL_FILE))
    model.get_env().close()


def run_job(job: Job, root: str) -> tuple[Job, int, float]:
    """
    Run one job: skipped when its ``.done`` marker exists, else started from scratch (a folder left by a killed start
    is removed first). A finished job has its Monitor log compressed and its ``.done`` marker written (its wall
    seconds). Returns (job, exit code: 0 or 1 for an exception, printed; wall seconds).
    """
    import torch as th

    from sb3_branching.common.checkpoints import compress_monitor_logs

    if job.done(root):
        return job, 0, 0.0
    folder = job.folder(root)
    if os.path.isdir(folder):
        shutil.rmtree(folder)
    os.makedirs(folder)
    th.set_num_threads(1)
    start = time.perf_counter()
    try:
        train_one(job, folder)
        compress_monitor_logs(folder)
    except Exception:
        print(f"{job.name}: failed\n{traceback.format_exc()}", file=sys.stderr, flush=True)
        return job, 1, time.perf_counter() - start
    wall = time.perf_counter() - start
    with open(_done_marker(job, root), "w") as fh:
        fh.write(f"{wall:.1f}\n")
    return job, 0, wall


def rates(root: str) -> dict[tuple[str, str], float]:
    """Env steps/s per (task, column): the mean rate of this root's finished jobs of at least
    :data:`MIN_MEASURED_STEPS` (``jobs.csv``); pairs without one are left out (:data:`RATES` applies)."""
    path = os.path.join(root, "jobs.csv")
    measured: dict[tuple[str, str], list[float]] = {}
    if os.path.exists(path):
        with open(path, newline="") as fh:
            for row in csv.reader(fh):
                if len(row) >= 8 and row[6] == "0" and int(row[5]) >= MIN_MEASURED_STEPS and float(row[7]) > 0:
                    measured.setdefault((row[0], row[2]), []).append(int(row[5]) / float(row[7]))
    return {key: sum(values) / len(values) for key, values in measured.items()}


def rate(job: Job, measured: dict[tuple[str, str], float]) -> float:
    """The env steps/s of ``job``: measured (:func:`rates`), else :data:`RATES` times :data:`TASK_RATE_FACTOR`."""
    return measured.get((job.task, job.column), RATES.get(job.column, 100.0) * TASK_RATE_FACTOR.get(job.task, 1.0))


def estimate(job_list: Sequence[Job], root: str, workers: int) -> str:
    """One line: what is done, what is left and how long it takes with ``workers`` jobs at a time."""
    measured = rates(root)
    todo = [j for j in job_list if not j.done(root)]
    seconds = sum(j.steps / rate(j, measured) for j in todo if j.steps)
    seconds += 5.0 * len(todo)  # start-up, the random plays
    used = {(j.task, j.column) for j in todo if j.steps}
    known = sorted(used & set(measured))
    return (
        f"{len(job_list)} jobs: {len(job_list) - len(todo)} done, {len(todo)} to run; "
        f"{sum(j.steps for j in todo):,} env steps to go; estimate {seconds / 3600 / max(workers, 1):.1f} h with "
        f"{workers} workers (env steps/s per job measured here for {len(known)} of the {len(used)} (task, column) pairs "
        "left, else parameterised.RATES"
        + (f"; measured: {', '.join(f'{t}/{c} {measured[(t, c)]:.0f}' for t, c in known)}" if known else "")
        + ")"
    )


def _log_row(root: str, job: Job, rc: int, wall: float) -> None:
    with open(os.path.join(root, "jobs.csv"), "a", newline="") as fh:
        csv.writer(fh).writerow([job.task, job.name, job.column, "", job.replicate, job.steps, rc, f"{wall:.1f}"])


def _die_with_driver(driver_pid: int) -> None:
    """
    A worker's initializer: on Linux, ask the kernel to send the worker SIGTERM when the driver that spawned it dies
    (``prctl(PR_SET_PDEATHSIG)``), so that a driver stopped by a signal (``pkill -f parameterised.py``, the end of a
    session) takes its workers with it instead of leaving them to write into job folders that the next driver runs
    again. A worker whose driver is already gone exits. Elsewhere: nothing (stop the workers with the driver).

    :param driver_pid: the driver's process id
    """
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGTERM), 0, 0, 0)
    if os.getppid() != driver_pid:
        os._exit(1)


def train(root: str, job_list: Sequence[Job], workers: int = 1) -> int:
    """
    Run the unfinished jobs, ``workers`` at a time (``1``: in this process; more: spawned processes, which die with
    this one: :func:`_die_with_driver`), each finished or failed one appended to ``jobs.csv``. Returns the number of
    failed jobs.
    """
    os.makedirs(root, exist_ok=True)
    todo = [j for j in job_list if not j.done(root)]
    print(estimate(job_list, root, workers), flush=True)
    failed = 0

    def report(job: Job, rc: int, wall: float) -> None:
        nonlocal failed
        _log_row(root, job, rc, wall)
        status = "ok" if rc == 0 else "FAILED (see the traceback above)"
        print(f"{time.strftime('%H:%M:%S')} {job.name}: {status}, {wall:.0f} s", flush=True)
        failed += rc != 0

    if workers <= 1:
        for job in todo:
            report(*run_job(job, root))
        return failed
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, context, initializer=_die_with_driver, initargs=(os.getpid(),)) as pool:
        futures = {pool.submit(run_job, job, root): job for job in todo}
        for future in as_completed(futures):
            try:
                report(*future.result())
            except Exception as exc:  # a worker process that died (killed, out of memory): the job runs again next time
                print(f"{futures[future].name}: its worker died ({exc!r})", file=sys.stderr, flush=True)
                report(futures[future], 1, 0.0)
    return failed


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("step", choices=["list", "train", "report"])
    parser.add_argument("--root", default=DEFAULT_ROOT, help="runs, jobs.csv and figures/ go here")
    parser.add_argument("--out", default=DEFAULT_OUT, help="report: the Markdown file written")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--columns", nargs="+", default=list(COLUMNS), choices=list(COLUMNS))
    parser.add_argument("--seeds", type=int, default=DEFAULT_SEEDS, help="replicates (seeds 0, 1000, ...)")
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="env steps per training run")
    parser.add_argument("--eval-every", type=int, default=DEFAULT_EVAL_EVERY, help="env steps between evaluations")
    parser.add_argument("--eval-episodes", type=int, default=DEFAULT_EVAL_EPISODES, help="episodes per evaluation")
    parser.add_argument(
        "--final-episodes", type=int, default=DEFAULT_FINAL_EPISODES, help="episodes after training, and of random"
    )
    parser.add_argument("--workers", type=int, default=1, help="jobs at a time (one process and core each)")
    parser.add_argument("--only", default=None, help="only jobs whose name contains this")
    args = parser.parse_args(argv)
    every = (args.eval_every, args.eval_episodes, args.final_episodes)
    job_list = jobs(args.tasks, args.columns, args.seeds, args.steps, *every)
    if args.only:
        job_list = [j for j in job_list if args.only in j.name]
    if args.step == "list":
        measured = rates(args.root)
        for job in job_list:
            left = f"{job.steps / rate(job, measured) / 60:5.1f} min" if job.steps and not job.done(args.root) else ""
            print(f"{job.name:36s} {'done' if job.done(args.root) else 'to run':7s} {job.steps:>9,d} env steps {left}")
        print(estimate(job_list, args.root, args.workers))
        return 0
    if args.step == "train":
        return 1 if train(args.root, job_list, args.workers) else 0
    from parameterised_report import report

    print(f"wrote {report(args.root, args.out, job_list, TASKS, COLUMNS, estimate(job_list, args.root, 2))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
