"""
The parameterised-action benchmark driver ``benchmarks/parameterised.py`` with tiny budgets: training writes the
Monitor logs, ``eval.csv`` and the ``.done`` markers, a second ``train`` skips the finished jobs, a killed job starts
again, the workers die with a driver stopped by a signal, and ``report`` writes the numbers of the logs and names the
missing runs.
"""

from __future__ import annotations

import csv
import gzip
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from script_helpers import BENCHMARKS, load_benchmark

from sb3_branching.report import load_episodes

bench = load_benchmark("parameterised")
STEPS, EVERY = 2000, 1000
#: two tasks, two trained columns (ppo-bound on both, the masked BPPO on Switches) and random play, one seed
SMALL = ["--tasks", "catch-point", "switches", "--columns", "ppo-bound", "bppo-masked", "random"]
SMALL += ["--steps", str(STEPS), "--eval-every", str(EVERY), "--eval-episodes", "2", "--final-episodes", "3"]


def _eval_rows(folder: Path) -> list[dict[str, str]]:
    with open(folder / "eval.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _folder(root: Path, task: str, column: str) -> Path:
    """The folder of the first job of ``column`` on ``task``."""
    return Path(bench.jobs([task], [column], 1, STEPS)[0].folder(str(root)))


def _jobs_rows(root: Path) -> list[list[str]]:
    with open(root / "jobs.csv", newline="") as fh:
        return list(csv.reader(fh))


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small benchmark trained once (one seed) into a fresh root."""
    root = tmp_path_factory.mktemp("parameterised")
    assert bench.main(["train", "--root", str(root), "--seeds", "1", *SMALL]) == 0
    return root


def test_the_job_list_is_the_benchmark() -> None:
    job_list = bench.jobs()
    names = [j.name for j in job_list]
    assert len(names) == len(set(names))
    # random once per task; 5 columns x 5 seeds on four tasks, 9 columns x 5 seeds on Switches
    assert sum(j.column == "random" for j in job_list) == 5
    assert len(job_list) == 5 + 5 * (4 * 5 + 9)
    assert sorted({j.seed for j in job_list if j.column != "random"}) == [0, 1000, 2000, 3000, 4000]
    assert {j.steps for j in job_list if j.column != "random"} == {100_000}
    switches = {j.column for j in job_list if j.task == "switches"}
    assert {"maskable-ppo", "ppo-discretized", "bppo-masked", "bdq-masked"} <= switches
    assert not {"maskable-ppo", "bdq-masked"} & {j.column for j in job_list if j.task == "moving"}


def test_train_writes_the_logs_and_done_markers(trained: Path) -> None:
    job_list = bench.jobs(["catch-point", "switches"], ["ppo-bound", "bppo-masked", "random"], 1, STEPS, EVERY, 2, 3)
    assert [j.name for j in job_list] == [
        "catch-point-random-seed0",
        "switches-random-seed0",
        "catch-point-ppo-bound-seed0",
        "switches-ppo-bound-seed0",
        "switches-bppo-masked-seed0",
    ]
    for job in job_list:
        folder = Path(job.folder(str(trained)))
        assert (folder.parent / f"{job.name}.done").is_file()
        rows = _eval_rows(folder)
        assert rows[-1]["final"] == "1" and int(rows[-1]["n_episodes"]) == 3
        if job.column == "random":
            assert len(rows) == 1 and rows[0]["timesteps"] == "0"
            continue
        # evaluations at 0 and every 1000 env steps (2 episodes), the final one after training (PPO: 2048 steps)
        assert [int(r["timesteps"]) for r in rows] == [0, 1000, 2048]
        assert [int(r["n_episodes"]) for r in rows] == [2, 2, 3]
        assert (rows[0]["success_rate"] != "") == (job.task == "catch-point")  # Switches gives no is_success
        # the Monitor log, compressed; no uncompressed one and no model in the committed files' place
        assert not (folder / "train.monitor.csv").exists()
        episodes = load_episodes(str(folder / "train.monitor.csv.gz"))
        assert 0 < episodes["l"].sum() <= 2048
        assert (folder / "model.zip").is_file()
    rows = _jobs_rows(trained)
    assert [r[1] for r in rows] == [j.name for j in job_list] and {r[6] for r in rows} == {"0"}


def test_a_masked_column_never_pays_the_penalty(trained: Path) -> None:
    """BPPO with masks trains on Switches without an invalid choice: its Monitor rewards are never below 0 per step."""
    folder = _folder(trained, "switches", "bppo-masked")
    with gzip.open(folder / "train.monitor.csv.gz", "rt") as fh:
        assert fh.readline().startswith("#")
    episodes = load_episodes(str(folder))
    assert (episodes["r"] >= 0).all()  # a match is in [0, 1] per step; only invalid choices cost


def test_a_second_train_skips_the_finished_jobs(trained: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = {p: p.stat().st_mtime_ns for p in (trained / "runs").rglob("*")}
    rows = _jobs_rows(trained)
    assert bench.main(["train", "--root", str(trained), "--seeds", "1", *SMALL]) == 0
    assert "5 done, 0 to run" in capsys.readouterr().out
    assert {p: p.stat().st_mtime_ns for p in (trained / "runs").rglob("*")} == before
    assert _jobs_rows(trained) == rows
    assert bench.main(["list", "--root", str(trained), "--seeds", "2", *SMALL]) == 0
    listing = capsys.readouterr().out
    assert "switches-ppo-bound-seed0" in listing and "switches-ppo-bound-seed1" in listing
    assert "8 jobs: 5 done, 3 to run" in listing  # random play has one job per task


def test_a_killed_job_starts_again(tmp_path: Path) -> None:
    """A job without its ``.done`` (killed mid-way) is started from scratch: what it left is removed first."""
    args = ["--root", str(tmp_path), "--tasks", "switches", "--columns", "random", "--final-episodes", "4"]
    job = bench.jobs(["switches"], ["random"], final_episodes=4)[0]
    folder = Path(job.folder(str(tmp_path)))
    folder.mkdir(parents=True)
    (folder / "left-over.txt").write_text("from a killed start")
    assert bench.main(["train", *args]) == 0
    assert not (folder / "left-over.txt").exists() and (folder.parent / f"{job.name}.done").is_file()
    assert _eval_rows(folder)[0]["n_episodes"] == "4"


def test_report_holds_the_numbers_of_the_logs_and_names_missing_runs(trained: Path) -> None:
    out = trained / "REPORT.md"
    # two seeds asked for, one trained: the second is missing
    assert bench.main(["report", "--root", str(trained), "--out", str(out), "--seeds", "2", *SMALL]) == 0
    text = out.read_text()
    switches = text.split("## switches", 1)[1]
    row = next(line for line in switches.splitlines() if line.startswith("| ppo-bound |"))
    evals = _eval_rows(_folder(trained, "switches", "ppo-bound"))
    final = float(evals[-1]["mean_return"])
    at_half = float(next(r["mean_return"] for r in evals if r["timesteps"] == str(STEPS // 2)))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[:4] == ["ppo-bound", "1/2 (missing seed1)", f"{final:.2f}", f"{at_half:.2f}"], row
    episodes = load_episodes(str(_folder(trained, "switches", "ppo-bound"))).sort_values("t")
    ends = episodes["l"].cumsum()
    first, last = episodes["l"][ends <= STEPS / 5].mean(), episodes["l"][ends > 4 * STEPS / 5].mean()
    assert cells[4] == f"{len(episodes)} (length {first:.0f} -> {last:.0f})", row
    # the masked BPPO column and random play (100 episodes asked: here 3, over episodes)
    assert "| bppo-masked | 1/2 (missing seed1) |" in switches
    random = _eval_rows(_folder(trained, "switches", "random"))[0]
    assert f"| random | 3 episodes, no training | {float(random['mean_return']):.2f} ± " in switches
    # catch-point has a success rate; the final success of the one seed
    catch = next(line for line in text.split("## catch-point", 1)[1].splitlines() if line.startswith("| ppo-bound |"))
    success = float(_eval_rows(_folder(trained, "catch-point", "ppo-bound"))[-1]["success_rate"])
    assert f"| {100 * success:.2f}% |" in catch
    # figures under <root>/figures/, referenced relative to the report
    for name in ("switches_eval.png", "switches_train.png", "catch-point_eval.png"):
        assert (trained / "figures" / name).is_file()
        assert f"](figures/{name})" in text
    # the targets: undecided, runs missing; the published figures
    assert "Undecided (runs missing): 1 (Platform), 2 (bound >= independent), 3 (masks)." in text
    assert "| Platform | 0.987 | mean return | about 20k episodes |" in text
    assert "| switches-ppo-bound | 1 | 2000 |" in text  # the wall times, from jobs.csv


def test_report_of_an_empty_root_shows_every_run_missing(tmp_path: Path) -> None:
    out = tmp_path / "PARAMETERISED.md"
    assert bench.main(["report", "--root", str(tmp_path / "none"), "--out", str(out)]) == 0
    text = out.read_text()
    assert "* **Runs:** 0 of 150 finished." in text
    assert text.count("(no finished training runs yet: no figures)") == 5
    assert "| ppo-bound | 0/5 (missing seed0, seed1, seed2, seed3, seed4) | not run yet |" in text
    assert "| maskable-ppo (0/5 seeds) |" in text and "| platform | PPO | - (0/5 seeds) |" in text
    assert "Hold: none. Do not hold: none." in text
    # each task's diagnosis under its own section, and only there
    notes = load_benchmark("parameterised_report").DIAGNOSES
    for task, note in notes.items():
        assert text.count(note) == 1 and note in text.split(f"## {task} (`", 1)[1].split("\n## ", 1)[0]
    assert not (tmp_path / "none" / "figures").exists()


def test_targets_are_computed_from_the_data() -> None:
    """The verdicts on hand-made cells: the Platform threshold, bound >= independent, the masking area."""
    report = load_benchmark("parameterised_report")
    points = np.array([0, 50, 100])

    def cell(finals: list[float], curve: list[float] | None = None) -> object:
        c = report.Cell(list(range(len(finals))))
        for k, value in enumerate(finals):
            c.finals[k] = (value, 0.0, 100, float("nan"))
            c.curves[k] = (points, np.array(curve or [0.0, value, value]))
        return c

    cells = {
        ("platform", "ppo-bound"): cell([0.96, 0.99]),
        ("platform", "bppo-bound"): cell([0.90, 0.98]),
        ("platform", "ppo-independent"): cell([0.5, 0.6]),
        ("platform", "bppo-independent"): cell([0.99, 0.99]),
        ("switches", "maskable-ppo"): cell([10.0], [5.0, 9.0, 10.0]),
        ("switches", "ppo-discretized"): cell([11.0], [5.0, 6.0, 11.0]),
    }
    lines, verdicts = report.targets(cells, 100, 50)
    assert verdicts == {"platform": False, "bound": False, "masks": True}
    text = "\n".join(lines)
    assert "Met by: ppo-bound." in text
    assert "| platform | BPPO | 0.94 (2/2 seeds) | 0.99 (2/2 seeds) | no |" in text
    assert "at 1 of the 2 points after 0" in text  # the area says faster, one point of two agrees
    cells[("switches", "ppo-discretized")].finals.pop(0)
    assert report.targets(cells, 100, 50)[1]["masks"] is None  # a missing seed: undecided


def test_the_training_episodes_cell_gives_the_count_and_the_lengths_of_the_first_and_last_fifth() -> None:
    """Hand-made Monitor frames of two seeds (100 env steps, fifths of 20): the mean count over the seeds, and the
    mean episode length of the episodes ending in the first and in the last fifth, averaged over the seeds."""
    import pandas as pd

    report = load_benchmark("parameterised_report")

    def frame(lengths: list[int]) -> pd.DataFrame:
        return pd.DataFrame({"r": 0.0, "l": lengths, "t": np.arange(len(lengths), dtype=float)})

    # seed A ends episodes at steps 10, 20, 50, 100: first fifth 10 and 10, last fifth 50
    # seed B at 20 and 100: first fifth 20, last fifth 80
    assert report.training_episodes([frame([10, 10, 30, 50]), frame([20, 80])], 100) == "3 (length 15 -> 65)"
    assert report.training_episodes([], 100) == "-"


def test_the_platform_observation() -> None:
    pytest.importorskip("gym_platform")
    from sb3_branching import HybridActionWrapper

    job = bench.jobs(["platform"], ["ppo-bound"], 1, 10)[0]
    env = bench.make_env(job)
    assert isinstance(env, HybridActionWrapper) and env.observation_space.shape == (10,)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (10,) and obs[-1] == 0.0 and env.observation_space.contains(obs)
    obs, *_ = env.step(env.action_space.sample())
    assert obs[-1] == pytest.approx(1 / 200) and env.observation_space.contains(obs)
    assert env.branch_names[0] == "0" and all("|0=" in name for name in env.branch_names[1:])


def test_train_runs_jobs_in_parallel_processes(tmp_path: Path) -> None:
    args = ["--root", str(tmp_path), "--tasks", "catch-point", "switches", "--columns", "random", "--final-episodes", "2"]
    cmd = [sys.executable, str(BENCHMARKS / "parameterised.py"), "train", "--workers", "2", *args]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert done.returncode == 0, done.stdout + done.stderr
    assert len(list(tmp_path.glob("runs/*/*.done"))) == 2 and len(_jobs_rows(tmp_path)) == 2


def _stat(pid: int | str) -> list[str]:
    """The fields of ``/proc/<pid>/stat`` after the command's name (state, parent id, ...); ``[]`` when it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return []


def _alive(pid: int) -> bool:
    """Whether process ``pid`` still runs (a zombie has exited)."""
    fields = _stat(pid)
    return bool(fields) and fields[0] not in ("Z", "X")


def _children(pid: int) -> list[int]:
    """The live processes whose parent is ``pid``."""
    stats = {int(e): _stat(e) for e in os.listdir("/proc") if e.isdigit()}
    return [p for p, fields in stats.items() if fields and fields[0] not in ("Z", "X") and int(fields[1]) == pid]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the workers die with the driver through prctl")
def test_workers_die_with_a_driver_stopped_by_a_signal(tmp_path: Path) -> None:
    args = ["--root", str(tmp_path), "--tasks", "catch-point", "--columns", "ppo-bound", "ppo-independent"]
    args += ["--seeds", "1", "--steps", "10000000", "--eval-every", "5000000"]
    cmd = [sys.executable, str(BENCHMARKS / "parameterised.py"), "train", "--workers", "2", *args]
    driver = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 240
        while len(list(tmp_path.glob("runs/catch-point/*"))) < 2 and time.monotonic() < deadline:
            time.sleep(0.5)  # both workers have started their jobs (each makes its folder first)
        workers = _children(driver.pid)
        assert len(list(tmp_path.glob("runs/catch-point/*"))) == 2 and len(workers) >= 2, workers
        driver.terminate()  # SIGTERM, as `pkill -f parameterised.py` sends
        assert driver.wait(timeout=30) != 0
        deadline = time.monotonic() + 30
        while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        alive = [pid for pid in workers if _alive(pid)]
        assert not alive, f"workers {alive} outlived their driver"
        assert not list(tmp_path.glob("runs/*/*.done"))
    finally:
        if driver.poll() is None:
            driver.kill()
        for pid in workers:  # orphans, where the driver did not take them with it
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_the_platform_probe_bounds_the_mean_in_its_tanh_arm_and_reads_a_fresh_policy() -> None:
    """``benchmarks/platform_probe.py``: the tanh-mean arm's means are ``tanh`` of the head outputs (and its density
    is centred there), and the trap signature of an untrained PPO on Platform is that of means near 0 with std 1:
    no mean outside the bound, a sample inside ``[-1, 1]`` with probability erf(1/sqrt 2) = 0.683."""
    import math

    import torch as th
    from stable_baselines3 import PPO

    from sb3_branching import BranchingPolicy

    probe = load_benchmark("platform_probe")
    dist = probe.TanhMeanDistribution([3], 3)
    raw = th.tensor([[0.0, 0.0, 0.0, 5.0, -5.0, 0.3]])
    dist.proba_distribution(raw, th.zeros(3))
    assert th.allclose(dist.mean, th.tanh(raw[:, 3:]))
    centred = th.tensor([[1.0, *th.tanh(raw[0, 3:]).tolist()]])
    assert float(dist.log_prob(centred)) > float(dist.log_prob(centred + th.tensor([[0.0, 0.5, 0.0, 0.0]])))
    env = load_benchmark("parameterised").make_env(bench.Job("platform", "ppo-bound", 0, 0))
    model = PPO(BranchingPolicy, env, seed=0)
    signature = probe.trap_signature(model, env, n_episodes=2, seed=0)
    assert signature["mean_outside"] == 0.0
    assert signature["p_inside"] == pytest.approx(math.erf(1 / math.sqrt(2)), abs=0.01)
    assert 1 / 3 <= signature["p_choice"] <= 1.0


def test_the_platform_probe_stability_callback_records_every_update_without_changing_training() -> None:
    """``platform_probe.UpdateStability`` records one row per update, the last one through ``finish``, with the
    ``approx_kl`` PPO logged for it, and evaluates on its own env: a run with it ends with the parameters of the same
    run without it. ``stability_summary`` counts a dip only where an update takes the return from >= ``DIP`` to
    below, over the second half of the updates."""
    import torch as th
    from stable_baselines3 import PPO

    from sb3_branching import BranchingPolicy

    probe = load_benchmark("platform_probe")
    job = bench.Job("platform", "ppo-bound", 0, 0)
    kwargs = {"n_steps": 64, "batch_size": 32, "n_epochs": 2, "seed": 3}
    plain = PPO(BranchingPolicy, bench.make_env(job), **kwargs)
    plain.learn(192)
    watched = PPO(BranchingPolicy, bench.make_env(job), **kwargs)
    callback = probe.UpdateStability(bench.make_env(job), seed=5, n_episodes=2)
    watched.learn(192, callback=callback)
    summary = callback.finish()
    for a, b in zip(plain.policy.parameters(), watched.policy.parameters()):
        assert th.equal(a, b)
    assert summary["updates"] == 3 and len(callback.rows) == 3
    assert callback.rows[-1]["approx_kl"] == pytest.approx(float(watched.logger.name_to_value["train/approx_kl"]))
    assert all(0.0 <= row["det_return"] <= 1.0 and row["approx_kl"] >= 0.0 for row in callback.rows)

    def row(kl: float, ret: float) -> dict[str, float]:
        return {"approx_kl": kl, "clip_fraction": kl / 2, "det_return": ret}

    # the first half (its drop from 0.9 to 0.2 is not counted), then the second: 0.9 -> 0.3 (a dip, kl 0.4),
    # 0.3 -> 0.2 (not one: already below), 0.2 -> 0.9, 0.9 -> 0.84 (a dip, kl 0.2)
    rows = [row(0.01, 0.9), row(0.5, 0.2), row(0.01, 0.9), row(0.01, 0.9)]
    rows += [row(0.4, 0.3), row(0.02, 0.2), row(0.03, 0.9), row(0.2, 0.84)]
    summary = probe.stability_summary(rows)
    assert summary["dips"] == 2 and summary["kl_dip"] == pytest.approx(0.3)
    assert summary["kl_max"] == 0.4 and summary["kl_median"] == pytest.approx(0.115)
    assert summary["clip_median"] == pytest.approx(0.0575)


def test_the_platform_probe_refuses_stability_off_platform() -> None:
    """``--stability`` counts dips against a Platform return threshold: on another task the probe exits with an
    error naming the argument, before training anything."""
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "platform_probe.py"
    result = subprocess.run(
        [sys.executable, str(script), "--task", "moving", "--stability", "--steps", "10"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=script.parent,
    )
    assert result.returncode == 2
    assert "--stability" in result.stderr and "--task moving" in result.stderr
