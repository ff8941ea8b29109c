"""
The campaign driver ``benchmarks/experiments.py`` with real processes: a job killed by a signal resumes from its
checkpoint (its Monitor and progress logs compressed when it finishes), a finished navigation run is tested at once
on the dense and the sparse task, and a run whose model is gone is reported as untestable.
"""

from __future__ import annotations

import glob
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from script_helpers import BENCHMARKS, load_benchmark

from sb3_branching.report import load_episodes, read_progress_log

pytest.importorskip("vizdoom")
STEPS, EVERY = 3072, 1024  # BPPO's Doom entry: rollouts of 1 env x 1024 steps
JOB = ["--sections", "main", "--tasks", "nav", "--seeds", "0", "--only", "nav-bppo-seed", "--steps", str(STEPS)]


def _driver(root: Path, step: str, *extra: str) -> list[str]:
    return [sys.executable, str(BENCHMARKS / "experiments.py"), step, "--root", str(root), *JOB, *extra]


def _wait_for_checkpoint(root: Path, proc: subprocess.Popen, timeout: float = 600.0) -> None:
    """Until the job's first checkpoint is committed (``checkpoint.json``)."""
    deadline = time.monotonic() + timeout
    pattern = str(root / "runs" / "main" / "nav-bppo-seed0" / "bppo" / "*" / "checkpoint.json")
    while not glob.glob(pattern):
        assert proc.poll() is None, f"the driver ended (rc {proc.returncode}) before the first checkpoint"
        assert time.monotonic() < deadline, "no checkpoint in time"
        time.sleep(0.5)


@pytest.mark.slow
def test_a_killed_job_resumes_and_a_finished_navigation_run_is_tested(tmp_path) -> None:
    root = tmp_path / "campaign"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    start = subprocess.Popen(
        _driver(root, "train", "--checkpoint-every", str(EVERY), "--test-episodes", "2"),
        env=env,
        start_new_session=True,  # its own process group: the kill below takes the driver and its training child
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        _wait_for_checkpoint(root, start)
        os.killpg(start.pid, signal.SIGKILL)  # as a lost machine: no handler runs
    finally:
        start.wait(timeout=60)
    job_dir = root / "runs" / "main" / "nav-bppo-seed0"
    assert not (root / "runs" / "main" / "nav-bppo-seed0.done").exists()
    listing = subprocess.run(_driver(root, "list"), env=env, capture_output=True, text=True, check=True).stdout
    assert "nav-bppo-seed0" in listing and "resume at " in listing and "--resume" in listing, listing

    finish = subprocess.run(
        _driver(root, "train", "--checkpoint-every", str(EVERY), "--test-episodes", "2"),
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert finish.returncode == 0, finish.stdout + finish.stderr
    assert (root / "runs" / "main" / "nav-bppo-seed0.done").is_file()
    (run,) = glob.glob(str(job_dir / "bppo" / "*"))
    # resumed, not restarted: the first segment's logs are kept (<rank>.s0) beside the second's, all compressed, and
    # no checkpoint is left
    assert len(glob.glob(os.path.join(run, "*.s0.monitor.csv.gz"))) == 1, os.listdir(run)  # the entry runs one env
    assert os.path.isfile(os.path.join(run, "0.monitor.csv.gz")), os.listdir(run)
    assert not glob.glob(os.path.join(run, "*.monitor.csv")) and not glob.glob(os.path.join(run, "checkpoint*"))
    assert load_episodes(run)["l"].sum() <= STEPS  # no episode logged twice
    # the run's logger records, one file over both segments, compressed too
    assert os.path.isfile(os.path.join(run, "progress.csv.gz")) and not os.path.exists(os.path.join(run, "progress.csv"))
    steps = read_progress_log(os.path.join(run, "progress.csv.gz"))["time/total_timesteps"]
    assert steps.is_unique and steps.is_monotonic_increasing and steps.iloc[-1] == STEPS
    rows = (root / "jobs.csv").read_text().splitlines()
    assert len(rows) == 1 and rows[0].startswith("main,nav-bppo-seed0,bppo,,0,3072,0,"), rows
    # tested on the dense training task and on the sparse one, deterministic and stochastic, 2 episodes each, logs
    # compressed for the commit
    for name in ("DoomNavigateDense-v0", "DoomNavigate-v0", "DoomNavigateDense-v0-stochastic", "DoomNavigate-v0-stochastic"):
        tests = os.path.join(run, "tests", name)
        assert glob.glob(os.path.join(tests, "*.monitor.csv.gz")), f"{tests} holds no compressed test log"
        assert len(load_episodes(tests)) == 2

    # a second 'test' has nothing left to do; with the model gone (a later checkout) an untested run is reported
    experiments = load_benchmark("experiments")
    assert experiments.test(str(root), episodes=2, workers=1) == 0
    for path in glob.glob(os.path.join(run, "*.zip")):
        os.remove(path)
    assert experiments.test(str(root), episodes=2, workers=1) == 0  # tests already logged: the zip is not needed
    for path in glob.glob(os.path.join(run, "tests", "DoomNavigate-v0", "*")):
        os.remove(path)
    assert experiments.test(str(root), episodes=2, workers=1) == 1


def test_replicates_train_on_disjoint_env_seeds() -> None:
    """rl-zoo3 seeds env i with seed + i: the replicates' env seed ranges (all n_envs of each entry) never overlap."""
    import yaml

    from sb3_branching.zoo.registry import HYPERPARAMS_DIR

    experiments = load_benchmark("experiments")
    job_list = experiments.jobs(["main", "reduced", "ablation", "extra"], [0, 1, 2], 1000, [0, 1])
    for model in {job.model for job in job_list}:
        replicates = [job for job in job_list if job.model == model and job.task == "nav"]
        cmds = [job.command("root") for job in replicates]
        seeds = sorted(int(cmd[cmd.index("--seed") + 1]) for cmd in cmds)
        assert seeds == [experiments.SEED_STRIDE * job.seed for job in sorted(replicates, key=lambda j: j.seed)]
        with open(os.path.join(HYPERPARAMS_DIR, f"{replicates[0].algo}.yml")) as fh:
            entries = yaml.safe_load(fh)
        n_envs = max(entry.get("n_envs", 1) for entry in entries.values())
        env_seeds = [set(range(seed, seed + n_envs)) for seed in seeds]
        assert all(a.isdisjoint(b) for i, a in enumerate(env_seeds) for b in env_seeds[i + 1 :]), (model, seeds)


def test_status_names_the_jobs_not_finished(tmp_path) -> None:
    """The status block of RESULTS.md: the estimate, then what is left by section and run, with the seeds."""
    experiments = load_benchmark("experiments")
    job_list = experiments.jobs(["main"], [0, 1], 1000, [0], ["nav"])
    for job in job_list:
        if job.name in ("nav-bppo-seed0", "nav-bppo-seed1", "nav-bdq-seed0"):
            os.makedirs(job.folder(str(tmp_path)))
            Path(job.folder(str(tmp_path)) + ".done").write_text("1.0\n")
    text = experiments.campaign_status(job_list, str(tmp_path), 2)
    assert text.startswith(time.strftime("%Y-%m-%d") + ": 12 jobs: 3 done, 0 to resume from a checkpoint, 9 to start; 9,000")
    assert text.endswith(
        ". Not finished yet: main nav-bppo-demo seeds 0, 1; main nav-bdq-demo seeds 0, 1; main nav-ppo-relaxed seeds 0, 1;"
        " main nav-a2c-branching seeds 0, 1; main nav-bdq seed 1."
    )
    done = [job for job in job_list if job.name in ("nav-bppo-seed0", "nav-bdq-seed0")]
    assert experiments.campaign_status(done, str(tmp_path), 2).endswith(". Every job is finished.")


def test_default_vs_thesis_comparisons_run_at_every_seed() -> None:
    """Issue 13's pairs (stock PPO with either network, BPPO with the default network) get every campaign seed; the
    other ablations and the reduced runs keep the ablation seeds."""
    experiments = load_benchmark("experiments")
    job_list = experiments.jobs(["main", "reduced", "ablation", "extra"], [0, 1, 2], 1000, [0, 1], ["nav", "chop"])
    seeds: dict[str, set[int]] = {}
    for job in job_list:
        seeds.setdefault(f"{job.task}-{job.model}", set()).add(job.seed)
    for name in ("nav-ppo-branching", "nav-ppo-default-network", "nav-bppo-default-network", "nav-bppo"):
        assert seeds[name] == {0, 1, 2}, name
    for name in ("nav-bppo-joint", "nav-bppo-sum", "nav-bppo-learned-std", "nav-bppo-reduced", "chop-bppo-demo-reduced"):
        assert seeds[name] == {0, 1}, name
    assert seeds["chop-ppo-branching"] == {0}
    assert len(job_list) == 60


def test_the_estimate_measures_each_finished_job_by_its_last_row(tmp_path) -> None:
    """A job rerun in a new configuration leaves its old row in jobs.csv: its rate is the last row's, and only once
    the rerun is finished (its .done marker); unfinished jobs' rows count for nothing."""
    experiments = load_benchmark("experiments")
    runs = tmp_path / "runs" / "main"
    runs.mkdir(parents=True)
    rows = [
        "main,nav-bppo-demo-seed0,bppo,demo,0,250000,0,2500.0",  # before the rerun: 100 env steps/s
        "main,nav-bppo-demo-seed1,bppo,demo,1,250000,0,2500.0",  # not rerun yet: its marker is gone
        "main,nav-bppo-demo-seed0,bppo,demo,0,250000,0,10000.0",  # the rerun: 25 env steps/s
        "main,nav-bdq-seed0,bdq,,0,250000,1,10.0",  # a failed job: never measured
    ]
    (tmp_path / "jobs.csv").write_text("\n".join(rows) + "\n")
    assert experiments.rates(str(tmp_path))["bppo-demo"] == experiments.RATES["bppo-demo"]  # nothing finished
    (runs / "nav-bppo-demo-seed0.done").touch()
    (runs / "nav-bdq-seed0.done").touch()
    measured = experiments.rates(str(tmp_path))
    assert measured["bppo-demo"] == pytest.approx(25.0)
    assert measured["bdq"] == experiments.RATES["bdq"]


def test_threads_reach_every_new_job_and_bad_counts_are_refused() -> None:
    """``--threads N`` gives each new job ``--num-threads N``; 0 is refused, naming the flag."""
    experiments = load_benchmark("experiments")
    for threads in (1, 2):
        for job in experiments.jobs(["main", "ablation"], [0], 1000, [0], threads=threads):
            cmd = job.command("root")
            assert cmd[cmd.index("--num-threads") + 1] == str(threads), (job.name, cmd)
    refused = subprocess.run(
        [sys.executable, str(BENCHMARKS / "experiments.py"), "list", "--threads", "0"], capture_output=True, text=True
    )
    assert refused.returncode == 2 and "--threads must be >= 1, got 0" in refused.stderr, refused.stderr
