"""
The thesis' experiments (4.4: Tables 4.1/4.2, Figures 4.7-4.11) on the ViZDoom tasks, through the same code path a
MineRL user runs: ``python -m sb3_branching train`` with the entries of ``sb3_branching/hyperparams/`` (only the env
id differs).

Steps (each resumable)::

    python benchmarks/experiments.py list                # every job, what is done, the time estimate
    python benchmarks/experiments.py record              # expert demonstrations, recorded once (fixed seeds)
    python benchmarks/experiments.py train --workers 2   # every training job (see JOBS), 2 at a time
    python benchmarks/experiments.py test                # navigation agents, dense and sparse DoomNavigate-v0 (left over)
    python benchmarks/experiments.py report              # tables + plots, the thesis' tables beside (thesis_report.py)
    python benchmarks/experiments.py report --results benchmarks/RESULTS.md   # and regenerate its report blocks
    python benchmarks/experiments.py all --workers 2     # record, train, test, report in a row

Tasks (``--tasks``, default ``nav chop``): ``nav`` = DoomNavigateDense-v0 (MineRLNavigateDense), ``chop`` = the sparse
DoomChop-v0 (MineRLTreechop: +1 per log after a run of hits on the tree), ``attack`` = DoomAttack-v0 (kept, not in the
default campaign). Jobs are grouped in sections: ``main`` (BPPO, BPPO_DEMO, BDQ, BDQ_DEMO and the stock references PPO
relaxed and A2C + BranchingPolicy), ``reduced`` (BPPO, BPPO_DEMO on the reduced action space), ``ablation`` (joint
and summed branch losses beside the thesis' mean, a learned std, the default network instead of the thesis' (all
seeds); navigation) and ``extra`` (stock PPO +
BranchingPolicy with the thesis network, one seed per task, and on navigation all seeds and the default
network, all seeds). ``--sections``, ``--tasks``, ``--seeds``, ``--steps`` (default 250,000 env steps per run)
and ``--only`` (substring of the job name) select what runs.

Every job is one ``python -m sb3_branching train ... --checkpoint-every N`` process (``--checkpoint-every``, default
25,000 env steps), writing its rl-zoo3 run folder under ``<root>/runs/<section>/<job>/`` and its console output to
``<job>.log``. A finished job (``<job>.done``) is skipped; an interrupted one (killed, crashed, Ctrl-C) is resumed
from its last checkpoint with ``python -m sb3_branching train --resume RUN_DIR`` (:mod:`sb3_branching.zoo.resume`:
same run folder, Monitor logs cut back to the checkpoint, step count and schedules continued, no second
pretraining); one that died before its first checkpoint starts again. Beside its Monitor logs, the run folder
``<root>/runs/<section>/<job>/<algo>/<env>_1/`` holds ``progress.csv``, the SB3 logger's records of the run (one row
per dump: ``train/*`` losses, clip fraction, explained variance and the policy std per branch ``train/std/<branch>``,
``rollout/*``, the demonstration variants' ``pretrain/*`` and ``bc/*`` losses; cut back to the checkpoint and continued
on a resume), so that a run's training can be audited. When a job finishes, its Monitor logs and its progress log are
gzip-compressed (``*.monitor.csv.gz``, ``progress.csv.gz``, which the report reads: training curves, and the std and
BC-loss plots ``std_<env>.png``, ``bc_loss_<env>.png``), so that the run folders can be committed, and its
training wall time (all segments) goes to ``<root>/jobs.csv``; a navigation run of the four thesis models is then
tested on the dense and the sparse task (thesis Figure 4.9; deterministic and stochastic actions) at once, while its
model zip is there (zips are not committed, so a checkout holds only the models trained in it; ``test`` runs the
tests a stopped driver left over).
``list`` and ``train`` print the estimated time of what is left from measured env steps/s (:data:`RATES`, replaced
by the rates of this root's finished jobs).
"""

from __future__ import annotations

import argparse
import csv
import glob
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass

from thesis_report import model_of, report

NAV = "sb3_branching/DoomNavigateDense-v0"
SPARSE = "sb3_branching/DoomNavigate-v0"
ATTACK = "sb3_branching/DoomAttack-v0"
CHOP = "sb3_branching/DoomChop-v0"
TASKS = {"nav": NAV, "attack": ATTACK, "chop": CHOP}
#: the tasks of the campaign (issue 17): dense navigation and the sparse Treechop analogue
DEFAULT_TASKS = ["nav", "chop"]
DEFAULT_STEPS = 250_000
DEFAULT_CHECKPOINT_EVERY = 25_000
#: replicate ``k`` (job name ``...-seed<k>``) trains with ``--seed SEED_STRIDE * k``: rl-zoo3 seeds env ``i`` of a run
#: with ``seed + i``, so seeds 0, 1, 2 with 8 envs would share 7 of their 8 env streams, and on Doom navigation the
#: env stream (where the goal is) sets most of an episode's return (measured on two 250k BPPO runs with seeds 0 and 1:
#: the per-env mean returns agreed within 1-6 where the env seeds matched), so the seeds would not be independent
SEED_STRIDE = 1000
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
ABLATION_MODELS = [
    ("bppo-joint", "bppo", "joint", False),
    ("bppo-sum", "bppo", "sum", False),
    ("bppo-learned-std", "bppo", "learned-std", False),
    ("bppo-default-network", "bppo", "default-network", False),
]
#: stock PPO with this package's BranchingPolicy: the sb3_branching/hyperparams/ppo.yml entries (thesis network) on
#: every task, one seed (every seed on navigation), and with the default network (``preset="sb3"``) on navigation, every
#: seed: issue 13's default-vs-thesis comparison for stock PPO (3 seeds) at the campaign's budget
EXTRA_MODELS = [("ppo-branching", "ppo", None, False), ("ppo-default-network", "ppo", "default-network", False)]
#: the ablation run at every seed rather than the ablation seeds: BPPO with the default network is also issue 13's
#: default-vs-thesis comparison for BPPO (3 seeds, against the main BPPO runs)
EVERY_SEED_ABLATIONS = {"bppo-default-network"}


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
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY
    #: torch threads of the run (``--num-threads``; the campaign's 1, one core per job)
    threads: int = 1

    @property
    def name(self) -> str:
        return f"{self.task}-{self.model}-seed{self.seed}"

    @property
    def env_id(self) -> str:
        return TASKS[self.task]

    @property
    def train_seed(self) -> int:
        """The ``--seed`` of the run (:data:`SEED_STRIDE`: replicates with disjoint env seeds)."""
        return SEED_STRIDE * self.seed

    def folder(self, root: str) -> str:
        return os.path.join(root, "runs", self.section, self.name)

    def pretrain_checkpoint(self, root: str) -> str | None:
        """
        The checkpoint file of the job's demonstration pretraining (``train --pretrain-checkpoint``; BPPO_DEMO's
        M = 50,000 BC steps take hours), beside the job's folder so that a restart keeps it; ``None`` for jobs
        without actor-critic pretraining (BDQ's DQfD pretrains in its replay buffer).
        """
        if not self.demos or self.algo != "bppo":
            return None
        return os.path.join(root, "runs", self.section, f"checkpoint-pretrain-{self.name}.pt")

    def command(self, root: str) -> list[str]:
        """The command that starts the job."""
        cmd = [sys.executable, "-m", "sb3_branching", "train", "--algo", self.algo, "--env", self.env_id]
        cmd += ["-n", str(self.steps), "--seed", str(self.train_seed), "--num-threads", str(self.threads)]
        cmd += ["-f", self.folder(root)]
        cmd += ["--eval-freq", "-1", "--save-freq", "-1", "--checkpoint-every", str(self.checkpoint_every)]
        if self.variant:
            cmd += ["--variant", self.variant]
        if self.demos:
            cmd += ["--demos", demo_dir(root, self.task)]
        pretrain = self.pretrain_checkpoint(root)
        if pretrain is not None:
            cmd += ["--pretrain-checkpoint", pretrain]
        return cmd

    def checkpoint(self, root: str) -> tuple[str, dict] | None:
        """The run folder of an interrupted start of this job and its checkpoint state (``None``: none)."""
        from sb3_branching.common.checkpoints import STATE_FILE, read_checkpoint

        for path in sorted(glob.glob(os.path.join(self.folder(root), self.algo, "*", STATE_FILE))):
            state = read_checkpoint(os.path.dirname(path))
            if state is not None:
                return os.path.dirname(path), state
        return None

    def remaining(self, root: str) -> int:
        """Env steps the job has still to train (0 when done)."""
        if os.path.exists(_done_marker(self, root)):
            return 0
        found = self.checkpoint(root)
        return max(self.steps - (found[1]["num_timesteps"] if found else 0), 0)


def pretrained_steps(job: Job, root: str) -> int | None:
    """The BC steps done at the job's pretraining checkpoint (``None``: no checkpoint, or an unreadable one)."""
    import torch as th

    path = job.pretrain_checkpoint(root)
    if path is None or not os.path.exists(path):
        return None
    try:
        return int(th.load(path, map_location="cpu", weights_only=True)["steps_done"])
    except Exception:
        return None


def demo_dir(root: str, task: str) -> str:
    return os.path.join(root, "demos", task)


def jobs(
    sections: Sequence[str],
    seeds: Sequence[int],
    steps: int,
    ablation_seeds: Sequence[int],
    tasks: Sequence[str] = DEFAULT_TASKS,
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY,
    threads: int = 1,
) -> list[Job]:
    """The job list, in the order they are started (seed by seed; within a seed, task by task as in ``tasks``);
    each run with ``threads`` torch threads."""
    out: list[Job] = []
    plan = {
        "main": [(task, m, seeds) for task in tasks for m in MAIN_MODELS],
        "reduced": [(task, m, ablation_seeds) for task in tasks for m in REDUCED_MODELS],
        "ablation": [("nav", m, seeds if m[0] in EVERY_SEED_ABLATIONS else ablation_seeds) for m in ABLATION_MODELS]
        if "nav" in tasks
        else [],
        "extra": [("nav", m, seeds) for m in EXTRA_MODELS if "nav" in tasks]
        + [(task, EXTRA_MODELS[0], seeds[:1]) for task in tasks if task != "nav"],
    }
    for section in sections:
        # seed by seed, so that a partial run has every model at the first seeds
        for seed in sorted({s for _, _, job_seeds in plan[section] for s in job_seeds}):
            for task, (model, algo, variant, demos), job_seeds in plan[section]:
                if seed in job_seeds:
                    out.append(Job(section, task, model, algo, variant, demos, seed, steps, checkpoint_every, threads))
    return out


# --- record ---------------------------------------------------------------------------------------------------------
def record(root: str, episodes: int, tasks: Sequence[str] = DEFAULT_TASKS) -> None:
    """Record ``episodes`` episodes of each scripted expert in MineRL's dataset format (skipped when present)."""
    import gymnasium as gym

    import sb3_branching  # noqa: F401  (registers the ids)
    from sb3_branching import HybridActionWrapper, load_demonstrations, record_demonstrations
    from sb3_branching.envs import vizdoom

    experts = {
        "nav": (NAV, {}, lambda: vizdoom.DoomNavigateExpert(noise=0.0, seed=1234)),
        "attack": (ATTACK, {"expert_info": True}, lambda: vizdoom.DoomAttackExpert(seed=1234)),
        "chop": (CHOP, {}, lambda: vizdoom.DoomChopExpert(seed=1234)),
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
#: env steps/s of one job (one torch thread) on the 2-core build machine (AMD EPYC, AVX2) with the other core busy:
#: BPPO and stock PPO + BranchingPolicy with the thesis network, and BPPO with the default network, from the 150k-step
#: runs of benchmarks/results/defaults/jobs.csv (8 envs x 128 steps); BDQ, PPO_RELAXED and A2C from the 16k-step runs
#: of benchmarks/results/RESULTS-16k.md (nav rows); the demonstration variants: the base rate over the wall-time ratio of those
#: 16k runs (interleaved BC / DQfD batches, the pretraining amortised). :func:`rates` replaces them by the rates of
#: this root's finished jobs.
RATES = {
    "bppo": 84.0,
    "bdq": 43.0,
    "ppo-relaxed": 207.0,
    "a2c-branching": 108.0,
    "ppo-branching": 74.0,
    "bppo-default-network": 220.0,
}
RATES.update({"bppo-demo": RATES["bppo"] / 1.64, "bdq-demo": RATES["bdq"] / 1.5})
RATES.update({"bppo-reduced": RATES["bppo"], "bppo-demo-reduced": RATES["bppo-demo"]})
RATES.update({name: RATES["bppo"] for name in ("bppo-joint", "bppo-sum", "bppo-learned-std")})
RATES.update({"ppo-default-network": RATES["bppo-default-network"]})
#: finished jobs shorter than this are left out of the measured rates (their fixed costs dominate)
MIN_MEASURED_STEPS = 50_000


def _done_marker(job: Job, root: str) -> str:
    return job.folder(root) + ".done"


def rates(root: str) -> dict[str, float]:
    """
    Env steps/s per model: :data:`RATES`, replaced by the mean rate of this root's finished jobs (``jobs.csv``). A job
    counts with its last row only, and only while it is finished (its ``.done`` marker is there): a job rerun in a
    new configuration (issue 30's reruns delete the marker) leaves its old row in ``jobs.csv``, which would otherwise
    give the new run the old configuration's speed.
    """
    out = dict(RATES)
    path = os.path.join(root, "jobs.csv")
    latest: dict[tuple[str, str], list[str]] = {}
    if os.path.exists(path):
        with open(path, newline="") as fh:
            for row in csv.reader(fh):
                if len(row) >= 8 and row[6] == "0":
                    latest[(row[0], row[1])] = row
    measured: dict[str, list[float]] = {}
    for (section, name), row in latest.items():
        finished = os.path.exists(os.path.join(root, "runs", section, name + ".done"))
        if finished and int(row[5]) >= MIN_MEASURED_STEPS and float(row[7]) > 0:
            measured.setdefault(model_of(name), []).append(int(row[5]) / float(row[7]))
    out.update({model: sum(values) / len(values) for model, values in measured.items()})
    return out


def estimate(job_list: list[Job], root: str, workers: int) -> str:
    """One line: what is done, what is left and how long it takes with ``workers`` jobs at a time."""
    rate = rates(root)
    left = {job.name: job.remaining(root) for job in job_list}
    done = sum(os.path.exists(_done_marker(j, root)) for j in job_list)
    resumed = sum(0 < left[j.name] < j.steps for j in job_list)
    seconds = sum(left[j.name] / rate[j.model] for j in job_list) / max(workers, 1)
    return (
        f"{len(job_list)} jobs: {done} done, {resumed} to resume from a checkpoint, {len(job_list) - done - resumed} "
        f"to start; {sum(left.values()):,} env steps to go; estimate {seconds / 3600:.1f} h with {workers} workers "
        "(measured env steps/s per job: " + ", ".join(f"{m} {rate[m]:.0f}" for m in sorted({j.model for j in job_list})) + ")"
    )


def campaign_status(job_list: list[Job], root: str, workers: int) -> str:
    """Today's date, what :func:`estimate` says, then the jobs not finished yet by section and run (``nav-bdq seeds 1, 2``)."""
    todo: dict[tuple[str, str], list[int]] = {}
    for job in job_list:
        if job.remaining(root) > 0:
            todo.setdefault((job.section, f"{job.task}-{job.model}"), []).append(job.seed)
    left = "; ".join(f"{sec} {run} seed{'s' * (len(s) > 1)} {', '.join(map(str, s))}" for (sec, run), s in todo.items())
    head = f"{time.strftime('%Y-%m-%d')}: " + estimate(job_list, root, workers)
    return head + (f". Not finished yet: {left}." if todo else ". Every job is finished.")


def run_job(job: Job, root: str, test_episodes: int = 0) -> tuple[Job, int, float]:
    """
    Run one job: skipped when its ``.done`` marker exists, resumed from its checkpoint when it has one, else started
    (again: a start that died before its first checkpoint is removed first; one that died in its demonstration
    pretraining continues the pretraining from :meth:`Job.pretrain_checkpoint`, its progress log from there). A job
    that finished has its Monitor logs and its progress log compressed
    (:func:`~sb3_branching.common.checkpoints.compress_run_logs`), its pretraining checkpoint removed and its
    ``.done`` marker written, and, when :func:`tested`, is tested ``test_episodes`` episodes
    (:func:`test_commands`; while its model is still there). Returns (job, exit code, training wall seconds of all
    segments).
    """
    from sb3_branching.common.checkpoints import compress_run_logs

    marker = _done_marker(job, root)
    if os.path.exists(marker):
        return job, 0, 0.0
    if job.demos and not os.path.isdir(demo_dir(root, job.task)):
        print(f"{job.name}: no demonstrations in {demo_dir(root, job.task)} (run the 'record' step first)")
        return job, 2, 0.0
    os.makedirs(os.path.dirname(marker), exist_ok=True)
    found = job.checkpoint(root)
    if found is not None:
        run_dir, state = found
        cmd, wall_before = [sys.executable, "-m", "sb3_branching", "train", "--resume", run_dir], float(state["wall_s"])
    else:
        if os.path.isdir(job.folder(root)):
            shutil.rmtree(job.folder(root))  # a start without checkpoint: its logs would be counted twice
        cmd, wall_before = job.command(root), 0.0
    env = dict(os.environ, OMP_NUM_THREADS=str(job.threads), MKL_NUM_THREADS=str(job.threads))
    # idle OpenMP threads sleep instead of spinning (no effect with one thread; a resumed job keeps its thread count):
    # a spinning thread takes the core the Doom engine's own process steps on (a BPPO iteration of the thesis network,
    # 2 threads on 2 cores: 26 s spinning, 14 s passive)
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    start = time.perf_counter()
    with open(job.folder(root) + ".log", "a") as log:
        log.write(" ".join(cmd) + "\n")
        log.flush()
        rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
    wall = wall_before + time.perf_counter() - start
    if rc == 0:
        if job.checkpoint(root) is not None or not glob.glob(os.path.join(job.folder(root), job.algo, "*", "*.zip")):
            rc = 3  # (never: train exits 130 when it stops early and removes its checkpoint when it finishes)
        else:
            compress_run_logs(job.folder(root))
            with open(marker, "w") as fh:
                fh.write(f"{wall:.1f}\n")
            pretrain = job.pretrain_checkpoint(root)
            if pretrain is not None and os.path.exists(pretrain):
                os.remove(pretrain)  # (model weights: never committed)
    with open(os.path.join(root, "jobs.csv"), "a", newline="") as fh:
        csv.writer(fh).writerow([job.section, job.name, job.algo, job.variant or "", job.seed, job.steps, rc, f"{wall:.1f}"])
    if rc == 0 and test_episodes > 0 and tested(job):
        for cmd in test_commands(job.folder(root), job.algo, test_episodes):
            if play(cmd) != 0:
                print(f"{job.name}: test failed (see {job.folder(root)}.log); 'test' tries again", flush=True)
    return job, rc, wall


def train(root: str, job_list: list[Job], workers: int, test_episodes: int = 0) -> int:
    """Run the unfinished jobs, ``workers`` at a time (each tested as :func:`run_job` says); returns the number of
    failed jobs."""
    failed = 0
    todo = [j for j in job_list if not os.path.exists(_done_marker(j, root))]
    print(estimate(job_list, root, workers), flush=True)
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for future in as_completed([pool.submit(run_job, j, root, test_episodes) for j in todo]):
            job, rc, wall = future.result()
            status = "ok" if rc == 0 else f"FAILED (rc {rc}, see {job.folder(root)}.log)"
            print(f"{time.strftime('%H:%M:%S')} {job.section}/{job.name}: {status}, {wall:.0f} s", flush=True)
            failed += rc != 0
    return failed


def _logged_episodes(folders: list[str]) -> int:
    """Finished episodes in the Monitor logs of these folders (an incomplete last line is no episode; a folder without
    logs, e.g. of a test killed before its first episode, has none)."""
    from sb3_branching.common.checkpoints import MONITOR_SUFFIX
    from sb3_branching.report import load_episodes

    return sum(len(load_episodes(folder)) for folder in folders if glob.glob(os.path.join(folder, f"*{MONITOR_SUFFIX}*")))


# --- test on the sparse task ----------------------------------------------------------------------------------------
#: the models whose navigation runs are tested on the sparse task (thesis Figure 4.9 shows the four thesis models)
TESTED_MODELS = ("bppo", "bppo-demo", "bdq", "bdq-demo")


def tested(job: Job) -> bool:
    """Whether the job is a navigation run of :data:`TESTED_MODELS` (tested when it finishes)."""
    return job.section == "main" and job.task == "nav" and job.model in TESTED_MODELS


def test_commands(run_dir: str, algo: str, episodes: int) -> list[list[str]]:
    """
    The ``enjoy`` commands that test one finished navigation run ``episodes`` episodes on the training task (dense)
    and on the sparse ``DoomNavigate-v0`` (the same map and goal, +100 on reaching it only), each with deterministic
    actions (test name: the env's) and with actions sampled from the policy (``<env>-stochastic``: a policy trained
    with an entropy bonus may loop when it always takes its likeliest action), leaving out the tests already logged.
    """
    commands = []
    for name, kwargs in ((NAV.split("/")[-1], []), (SPARSE.split("/")[-1], ["--env-kwargs", "dense:False"])):
        for suffix, mode in (("", "--deterministic"), ("-stochastic", "--stochastic")):
            if _logged_episodes(glob.glob(os.path.join(run_dir, algo, "*", "tests", name + suffix))) >= episodes:
                continue
            cmd = [sys.executable, "-m", "sb3_branching", "enjoy", "--algo", algo, "--env", NAV, "-f", run_dir]
            cmd += ["--episodes", str(episodes), *kwargs, "--test-name", name + suffix, "--seed", "10000"]
            commands.append(cmd + ["--num-threads", "1", mode, "--verbose", "0"])
    return commands


def play(cmd: list[str]) -> int:
    """Run one test command (its console output to ``<job>.log``); a finished test's Monitor log is compressed, to be
    committed with the run. Returns the exit code."""
    from sb3_branching.common.checkpoints import compress_monitor_logs

    run_dir, name = cmd[cmd.index("-f") + 1], cmd[cmd.index("--test-name") + 1]
    print(" ".join(cmd), flush=True)
    with open(os.path.normpath(run_dir) + ".log", "a") as log:
        log.write(" ".join(cmd) + "\n")
        log.flush()
        rc = subprocess.call(cmd, env=dict(os.environ, OMP_NUM_THREADS="1"), stdout=log, stderr=subprocess.STDOUT)
    if rc == 0:
        for folder in glob.glob(os.path.join(run_dir, "*", "*", "tests", name)):
            compress_monitor_logs(folder)
    return rc


def test(root: str, episodes: int, workers: int) -> int:
    """
    Test every finished navigation run of :data:`TESTED_MODELS` (thesis Figure 4.9) that is not tested yet: see
    :func:`test_commands`. ``train`` does it as each of these runs finishes, because the model zips are not committed
    (a run whose model is gone, e.g. trained in an earlier checkout, is reported and left out). Returns the number of
    runs left untested for that reason plus the number of test commands that failed.
    """
    commands, untestable = [], 0
    for job_dir in sorted(glob.glob(os.path.join(root, "runs", "main", "nav-*-seed*"))):
        model = model_of(os.path.basename(job_dir))
        if model not in TESTED_MODELS or not os.path.exists(job_dir + ".done"):
            continue
        algo = next(a for m, a, _, _ in MAIN_MODELS if m == model)
        todo = test_commands(job_dir, algo, episodes)
        if todo and not glob.glob(os.path.join(job_dir, algo, "*", "*.zip")):
            print(f"{job_dir}: not tested, its model zip is gone (not committed; only a retraining can test it)")
            untestable += 1
            continue
        commands += todo
    with ThreadPoolExecutor(max_workers=workers) as pool:
        untestable += sum(rc != 0 for rc in pool.map(play, commands))
    return untestable


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("step", choices=["record", "train", "test", "report", "all", "list"])
    parser.add_argument("--root", default="logs/experiments", help="demonstrations, runs and jobs.csv go here")
    parser.add_argument("--out", default="benchmarks/results", help="report folder (tables, PNGs)")
    parser.add_argument(
        "--results", default=None, help="report: regenerate the <!-- report:NAME --> blocks of this file (RESULTS.md)"
    )
    parser.add_argument("--sections", nargs="+", default=["main", "reduced", "ablation", "extra"])
    parser.add_argument(
        "--tasks", nargs="+", default=DEFAULT_TASKS, choices=list(TASKS), help="tasks of the jobs and of 'record'"
    )
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--ablation-seeds", nargs="+", type=int, default=[0, 1], help="seeds of reduced/ablation")
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="env steps per training run")
    parser.add_argument("--checkpoint-every", type=int, default=DEFAULT_CHECKPOINT_EVERY, help="env steps between checkpoints")
    parser.add_argument("--workers", type=int, default=2, help="training jobs at a time (one core each)")
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads per new job (1: one core each; jobs run with OMP_WAIT_POLICY=PASSIVE unless set). On an idle "
        "2-core machine one BPPO update of the thesis network takes 6.0 s with 2 threads, 9.3 s with 1 "
        "(benchmarks/optimizer_speed.py): one job alone with 2 finishes sooner. A resumed job keeps its thread count",
    )
    parser.add_argument("--only", default=None, help="only jobs whose name contains this")
    parser.add_argument("--demo-episodes", type=int, default=30, help="expert episodes per task")
    parser.add_argument(
        "--test-episodes", type=int, default=50, help="test episodes per navigation run, task and action mode (0: none)"
    )
    args = parser.parse_args(argv)
    if args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    job_list = jobs(
        args.sections, args.seeds, args.steps, args.ablation_seeds, args.tasks, args.checkpoint_every, args.threads
    )
    if args.only:
        job_list = [j for j in job_list if args.only in j.name]
    if args.step == "list":
        for job in job_list:
            left = job.remaining(args.root)
            found = None if left == 0 else job.checkpoint(args.root)
            status, cmd = ("done" if left == 0 else "new"), job.command(args.root)
            if found is not None:
                status = f"resume at {found[1]['num_timesteps']:,}"
                cmd = [sys.executable, "-m", "sb3_branching", "train", "--resume", found[0]]
            elif left > 0 and (pretrained := pretrained_steps(job, args.root)) is not None:
                status = f"pretrained {pretrained:,}"
            print(f"{job.section:8s} {job.name:32s} {status:18s} {left:>9,d} to go  {' '.join(cmd)}")
        print(estimate(job_list, args.root, args.workers))
        return 0
    failed = 0
    if args.step in ("record", "all"):
        record(args.root, args.demo_episodes, args.tasks)
    if args.step in ("train", "all"):
        failed = train(args.root, job_list, args.workers, args.test_episodes)
    if args.step in ("test", "all"):
        failed += test(args.root, args.test_episodes, args.workers)
    if args.step in ("report", "all"):
        report(args.root, args.out, list(TASKS), args.results, campaign_status(job_list, args.root, args.workers))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
