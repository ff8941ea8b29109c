"""
``python -m sb3_branching train --checkpoint-every N`` and ``--resume RUN_DIR``: real training processes killed with
``SIGKILL`` after a checkpoint and resumed (no mocks), the Monitor logs and the progress log cut back to the
checkpoint, and the compressed logs of finished runs read by the report.
"""

from __future__ import annotations

import glob
import gzip
import json
import os
import warnings

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import yaml
from run_helpers import TOY, exit_message, kill_after_checkpoint, model_zip_stub, train_process

import sb3_branching  # noqa: F401  (registers the ids)
from sb3_branching.common.checkpoints import (
    STATE_FILE,
    CheckpointError,
    compress_monitor_logs,
    cut_monitor_logs,
    monitor_sizes,
)
from sb3_branching.common.progress_log import PROGRESS_FILE, TIMESTEPS_KEY
from sb3_branching.report import load_episodes, read_progress_log
from sb3_branching.zoo import cli

PIXELS = "sb3_branching/HybridTargetPixels-v0"
EPISODE = 8  # HybridTargetEnv's episode length: every episode is 8 steps


def _resume(cwd, run_dir: str, log: str) -> str:
    proc = train_process(cwd, ["--resume", run_dir], log)
    assert proc.wait(300) == 0, open(os.path.join(cwd, log)).read()[-3000:]
    return open(os.path.join(cwd, log)).read()


def _strict_episodes(run_dir: str):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an incomplete (spliced) line would be a warning
        return load_episodes(run_dir)


def _final_model(algo: str, run_dir: str, env_name: str):
    from sb3_branching.bdq import BDQ
    from sb3_branching.bppo import BPPO

    return {"bppo": BPPO, "bdq": BDQ}[algo].load(os.path.join(run_dir, f"{env_name}.zip"))


# --- kill and resume ---------------------------------------------------------------------------------------------------
RUNS = {
    # algo: (budget, checkpoint interval, extra flags, gradient updates an uninterrupted run makes)
    "bppo": (2048, 512, ["-params", "n_steps:128", "n_epochs:2"], 2048 // 128 * 2),
    "bdq": (1024, 256, ["-params", "learning_starts:100", "train_freq:2"], (1024 - 100) // 2),
}


@pytest.mark.parametrize("algo", sorted(RUNS))
def test_killed_run_resumes_to_its_budget(algo: str, tmp_path) -> None:
    """SIGKILL after a checkpoint, resume: the budget is reached, the schedules go on, every episode is logged once."""
    budget, every, flags, updates = RUNS[algo]
    args = ["--algo", algo, "--env", TOY, "-n", str(budget), "--seed", "3", "-f", "logs", "--eval-freq", "-1"]
    proc = train_process(tmp_path, [*args, *flags, "--checkpoint-every", str(every), "--verbose", "0"], "start.log")
    run_dir = f"logs/{algo}/sb3_branching-HybridTarget-v0_1"
    state = kill_after_checkpoint(proc, str(tmp_path / run_dir), progress=True)
    assert state["num_timesteps"] % every == 0 and 0 < state["num_timesteps"] < budget
    killed_progress = read_progress_log(str(tmp_path / run_dir / PROGRESS_FILE))
    killed_log = (tmp_path / run_dir / "0.monitor.csv").read_bytes()
    size = state["monitor_bytes"]["0.monitor.csv"]
    assert len(killed_log) > size  # episodes finished after the checkpoint: logged twice unless cut back

    out = _resume(tmp_path, run_dir, "resume.log")
    assert f"Resuming {run_dir} at {state['num_timesteps']} env steps (segment 1" in out
    folder = tmp_path / run_dir
    assert (folder / "0.s0.monitor.csv").read_bytes() == killed_log[:size]  # the start's log, cut at the checkpoint
    model = _final_model(algo, str(folder), "sb3_branching-HybridTarget-v0")
    assert model.num_timesteps == budget
    assert model._n_updates == updates  # learning_starts, the update count and the schedules went on from the checkpoint
    assert model._current_progress_remaining == pytest.approx(0.0, abs=1e-9)
    episodes = _strict_episodes(str(folder))
    assert (episodes["l"] == EPISODE).all() and len(episodes) == budget // EPISODE  # none lost, none twice
    assert int(episodes["l"].sum()) == budget
    assert np.all(np.diff(episodes["t"]) >= 0)
    assert not (folder / STATE_FILE).exists() and not glob.glob(str(folder / "checkpoint-*"))  # removed at the end
    config = folder / "sb3_branching-HybridTarget-v0" / "config.yml"
    assert "checkpoint" not in config.read_text()
    _check_resumed_progress(algo, killed_progress, read_progress_log(str(folder / PROGRESS_FILE)), state, budget)


def _check_resumed_progress(algo: str, killed: pd.DataFrame, resumed: pd.DataFrame, state: dict, budget: int) -> None:
    """The progress log of a resumed run: the killed segment's rows up to the checkpoint, as they were, then the
    resumed segment's rows only (each env-step count once, the update keys there)."""
    steps, at = resumed[TIMESTEPS_KEY], state["num_timesteps"]
    kept = killed[killed[TIMESTEPS_KEY] <= at]
    assert (killed[TIMESTEPS_KEY] > at).any() and 0 < len(kept) < len(resumed)  # rows after the checkpoint were cut
    pd.testing.assert_frame_equal(resumed[list(kept.columns)].iloc[: len(kept)], kept)
    assert steps.is_monotonic_increasing and steps.is_unique and (steps.iloc[len(kept) :] > at).all()
    keys = {"bppo": ["train/loss", "train/clip_fraction", "train/explained_variance"], "bdq": ["train/loss", "train/td_error"]}
    assert resumed[keys[algo]].iloc[len(kept) + 1 :].notna().all().all()
    if algo == "bppo":  # on-policy: SB3 counts the iterations of each learn() call, one row each
        assert resumed["time/iterations"].iloc[len(kept)] == 1 and steps.iloc[-1] == budget
        assert resumed[keys[algo]].iloc[len(kept)].isna().all()  # (dumped before the segment's first update)


@pytest.mark.slow
def test_twice_killed_run_keeps_each_segment(tmp_path) -> None:
    """Killed, resumed, killed again, resumed: three segments, each cut at its checkpoint, and the budget reached."""
    budget = 6144
    args = ["--algo", "bppo", "--env", TOY, "-n", str(budget), "--seed", "0", "-f", "logs", "--eval-freq", "-1"]
    args += ["-params", "n_steps:128", "n_epochs:1", "--checkpoint-every", "512", "--verbose", "0"]
    run_dir = "logs/bppo/sb3_branching-HybridTarget-v0_1"
    first = kill_after_checkpoint(train_process(tmp_path, args, "start.log"), str(tmp_path / run_dir))
    resumed = train_process(tmp_path, ["--resume", run_dir], "resume1.log")
    second = kill_after_checkpoint(resumed, str(tmp_path / run_dir), after=first["num_timesteps"])
    assert second["segment"] == 1 and second["num_timesteps"] > first["num_timesteps"]
    assert second["monitor_bytes"]["0.s0.monitor.csv"] == first["monitor_bytes"]["0.monitor.csv"]
    out = _resume(tmp_path, run_dir, "resume2.log")
    assert "(segment 2, seed 200006)" in out
    folder = tmp_path / run_dir
    assert sorted(os.path.basename(p) for p in glob.glob(str(folder / "*.monitor.csv"))) == [
        "0.monitor.csv",
        "0.s0.monitor.csv",
        "0.s1.monitor.csv",
    ]
    assert os.path.getsize(folder / "0.s1.monitor.csv") == second["monitor_bytes"]["0.monitor.csv"]
    episodes = _strict_episodes(str(folder))
    assert len(episodes) == budget // EPISODE and int(episodes["l"].sum()) == budget
    assert _final_model("bppo", str(folder), "sb3_branching-HybridTarget-v0").num_timesteps == budget


# --- demonstrations are not pretrained again ---------------------------------------------------------------------------
def _record_random_demos(root: str, n_episodes: int = 2) -> None:
    from sb3_branching import HybridActionWrapper
    from sb3_branching.envs.minerl import record_demonstrations

    env = HybridActionWrapper(gym.make(PIXELS))
    env.action_space.seed(0)

    class Random:
        def predict(self, obs, deterministic=True):
            return env.action_space.sample(), None

    record_demonstrations(env, Random(), n_episodes, root, "HybridTargetPixels-v0", seed=0)
    env.close()


DEMO_ENTRIES = {
    "bppo": {
        "n_timesteps": 1024,
        "policy": "MultiInputPolicy",
        "env_wrapper": "sb3_branching.HybridActionWrapper",
        "n_steps": 128,
        "batch_size": 64,
        "n_epochs": 1,
        "callback": [
            {
                "sb3_branching.callbacks.LearnFromDemonstrations": {
                    "pretrain_steps": 5,
                    "batch_size": 8,
                    "every_episodes": 4,
                    "gradient_steps": 2,
                }
            }
        ],
    },
    "bdq": {
        "n_timesteps": 1024,
        "policy": "MultiInputPolicy",
        "env_wrapper": ["sb3_branching.HybridActionWrapper", {"sb3_branching.common.wrappers.DiscretizeActions": {"bins": 3}}],
        "buffer_size": 2000,
        "learning_starts": 600,  # pretraining makes it 0; a resume must not bring the entry's value back
        "train_freq": 4,
        "batch_size": 8,
        "callback": [
            {"sb3_branching.callbacks.LearnFromDemonstrations": {"pretrain_steps": 5, "batch_size": 8, "every_episodes": 0}}
        ],
    },
}


@pytest.mark.parametrize("algo", sorted(DEMO_ENTRIES))
def test_resumed_demo_run_is_not_pretrained_again(algo: str, tmp_path) -> None:
    """A demonstration variant pretrains at its start only; DQfD's learning_starts stays 0 after the resume."""
    pytest.importorskip("av")
    _record_random_demos(str(tmp_path / "demos"))
    (tmp_path / "demo.yml").write_text(yaml.safe_dump({f"{PIXELS}:demo": DEMO_ENTRIES[algo]}))
    args = ["--algo", algo, "--env", PIXELS, "-conf", "demo.yml", "--demos", "demos", "--seed", "0", "-f", "logs"]
    args += ["--eval-freq", "-1", "--checkpoint-every", "256", "--verbose", "1"]
    run_dir = f"logs/{algo}/sb3_branching-HybridTargetPixels-v0_1"
    state = kill_after_checkpoint(train_process(tmp_path, args, "start.log"), str(tmp_path / run_dir))
    assert state["num_timesteps"] < DEMO_ENTRIES[algo]["learning_starts"] if algo == "bdq" else True
    start = (tmp_path / "start.log").read_text()
    assert "| pretrain/" in start and "LearnFromDemonstrations:" in start
    pretrained = int(read_progress_log(str(tmp_path / run_dir / PROGRESS_FILE))["pretrain/loss"].notna().sum())
    out = _resume(tmp_path, run_dir, "resume.log")
    assert "LearnFromDemonstrations:" in out  # the demonstrations are loaded again (interleaved BC, DQfD's buffer)
    assert "| pretrain/" not in out  # but not pretrained on
    config = (tmp_path / run_dir / "sb3_branching-HybridTargetPixels-v0" / "config.yml").read_text()
    assert "pretrain_steps: 5" in config  # the start's entry is the run's record
    # the progress log: the pretraining's rows first (no env steps), kept and not logged again by the resume
    progress = read_progress_log(str(tmp_path / run_dir / PROGRESS_FILE))
    assert pretrained >= 1
    assert progress["pretrain/loss"].notna().tolist() == [True] * pretrained + [False] * (len(progress) - pretrained)
    steps = progress[TIMESTEPS_KEY]
    assert steps.iloc[:pretrained].isna().all() and steps.iloc[pretrained:].is_unique and steps.iloc[-1] <= 1024
    if algo == "bppo":  # interleaved BC's phases, in both segments
        phases = steps[progress["bc/loss"].notna()]
        assert (phases <= state["num_timesteps"]).any() and (phases > state["num_timesteps"]).any()
    model = _final_model(algo, str(tmp_path / run_dir), "sb3_branching-HybridTargetPixels-v0")
    assert model.num_timesteps == 1024
    if algo == "bdq":
        assert model.learning_starts == 0 and model._n_updates == 1024 // 4


# --- errors ----------------------------------------------------------------------------------------------------------
def test_resume_without_checkpoint_is_a_clear_error(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    cli.main(["train", "--algo", "bppo", "--env", TOY, "-n", "128", "-f", "logs", "--eval-freq", "-1",
              "-params", "n_steps:64", "--verbose", "0"])  # fmt: skip
    run_dir = "logs/bppo/sb3_branching-HybridTarget-v0_1"
    err = exit_message(capsys, ["train", "--resume", run_dir])
    assert f"--resume {run_dir}: no checkpoint (checkpoint.json) in the run folder" in err
    assert "finished (final model sb3_branching-HybridTarget-v0.zip" in err
    os.unlink(os.path.join(run_dir, "sb3_branching-HybridTarget-v0.zip"))  # as a run killed before its first checkpoint
    assert "started without --checkpoint-every, or stopped before its first checkpoint" in exit_message(
        capsys, ["train", "--resume", run_dir]
    )
    assert "--resume logs/nothing: no such folder" in exit_message(capsys, ["train", "--resume", "logs/nothing"])
    err = exit_message(capsys, ["train", "--resume", run_dir, "-n", "10"])
    assert "--resume RUN_DIR takes no other flags" in err and "'-n', '10'" in err
    err = exit_message(capsys, ["train", "--algo", "bppo", "--env", TOY, "--checkpoint-every", "0"])
    assert "--checkpoint-every must be >= 1 env step, got 0" in err
    err = exit_message(capsys, ["train", "--algo", "bppo", "--env", TOY, "--checkpoint-every", "64", "--uuid"])
    assert "--checkpoint-every cannot be combined with --uuid" in err
    assert sorted(os.listdir("logs/bppo")) == ["sb3_branching-HybridTarget-v0_1"]  # nothing was created


def test_resume_with_a_monitor_log_gone_names_it(tmp_path, capsys) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "checkpoint-64").mkdir()
    model_zip_stub(run_dir / "checkpoint-64" / "model.zip", 64)
    (run_dir / "env").mkdir()
    (run_dir / "env" / "args.yml").write_text(yaml.safe_dump({"algo": "bppo", "env": TOY}))  # read before any change
    state = {"zip": "checkpoint-64/model.zip", "num_timesteps": 64, "monitor_bytes": {"0.s0.monitor.csv": 10}}
    (run_dir / STATE_FILE).write_text(json.dumps({**state, "argv": ["--algo", "bppo", "--env", TOY], "every": 64}))
    err = exit_message(capsys, ["train", "--resume", str(run_dir)])
    assert f"{run_dir / '0.s0.monitor.csv'}: Monitor log of the checkpoint is missing" in err


# --- the Monitor logs: cut back, compressed, read back ---------------------------------------------------------------
def _monitor_log(path, rows: list[str], t_start: float = 1000.0) -> None:
    with open(path, "w") as fh:
        fh.write(json.dumps({"t_start": t_start, "env_id": TOY}).join(["#", "\n"]) + "r,l,t\n" + "".join(rows))


def test_cut_monitor_logs(tmp_path) -> None:
    _monitor_log(tmp_path / "0.monitor.csv", ["1.0,8,0.5\n", "2.0,8,1.0\n"])
    sizes = monitor_sizes(str(tmp_path))
    with open(tmp_path / "0.monitor.csv", "a") as fh:
        fh.write("3.0,8,1.5\n4.0,8")  # an episode after the checkpoint, and one being written when killed
    _monitor_log(tmp_path / "1.monitor.csv", ["5.0,8,0.1\n"])  # a log created after the checkpoint
    removed = cut_monitor_logs(str(tmp_path), sizes)
    assert removed == [str(tmp_path / "1.monitor.csv")]
    assert list(load_episodes(str(tmp_path))["r"]) == [1.0, 2.0]
    with pytest.raises(CheckpointError, match="shorter"):
        cut_monitor_logs(str(tmp_path), {"0.monitor.csv": sizes["0.monitor.csv"] + 1})
    with pytest.raises(CheckpointError, match="missing"):
        cut_monitor_logs(str(tmp_path), {**sizes, "2.monitor.csv": 5})
    assert list(load_episodes(str(tmp_path))["r"]) == [1.0, 2.0]  # a refused cut changes nothing


def test_report_reads_compressed_logs(tmp_path) -> None:
    """Finished runs keep *.monitor.csv.gz; the report reads them as the plain logs, and never counts one twice."""
    _monitor_log(tmp_path / "0.monitor.csv", ["1.0,8,0.5\n", "2.0,8,1.0\n"], t_start=1000.0)
    _monitor_log(tmp_path / "1.monitor.csv", ["3.0,8,0.75\n"], t_start=1000.0)
    plain = load_episodes(str(tmp_path))
    assert compress_monitor_logs(str(tmp_path)) == [str(tmp_path / f"{i}.monitor.csv.gz") for i in (0, 1)]
    assert not glob.glob(str(tmp_path / "*.monitor.csv"))
    with gzip.open(tmp_path / "0.monitor.csv.gz", "rt") as fh:
        assert fh.read().endswith("2.0,8,1.0\n")
    packed = load_episodes(str(tmp_path))
    assert list(packed["r"]) == [1.0, 3.0, 2.0] and packed.equals(plain)
    with gzip.open(tmp_path / "0.monitor.csv.gz", "rb") as src:  # an unpacked copy beside its .gz is read once
        (tmp_path / "0.monitor.csv").write_bytes(src.read())
    assert len(load_episodes(str(tmp_path))) == 3
    (tmp_path / "0.monitor.csv").unlink()
    (tmp_path / "1.monitor.csv.gz").write_bytes(gzip.compress(b'#{"t_start": 1000.0}\nr,l,t\n3.0,8,0.75\n')[:-9])
    with pytest.raises(Exception, match=r"1\.monitor\.csv\.gz: .*gzip"):
        load_episodes(str(tmp_path), on_error="raise")


def _run_with_a_checkpoint(tmp_path):
    """A run folder with an (empty) checkpoint at 64 steps and a Monitor log of two episodes; and that log's bytes."""
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "checkpoint-64").mkdir()
    model_zip_stub(run_dir / "checkpoint-64" / "model.zip", 64)
    (run_dir / "env").mkdir()
    (run_dir / "env" / "args.yml").write_text(yaml.safe_dump({"algo": "bppo", "env": TOY}))  # read before any change
    _monitor_log(run_dir / "0.monitor.csv", ["1.0,8,0.5\n", "2.0,8,1.0\n"])
    return run_dir, (run_dir / "0.monitor.csv").read_bytes()


def test_refused_resume_changes_no_log(tmp_path, capsys) -> None:
    """One log of the checkpoint is gone: the resume is refused before the others are cut back or renamed."""
    run_dir, before = _run_with_a_checkpoint(tmp_path)
    sizes = {"0.monitor.csv": len(before) - 10, "1.monitor.csv": 20}
    state = {"zip": "checkpoint-64/model.zip", "num_timesteps": 64, "monitor_bytes": sizes}
    (run_dir / STATE_FILE).write_text(json.dumps({**state, "argv": ["--algo", "bppo", "--env", TOY], "every": 64}))
    err = exit_message(capsys, ["train", "--resume", str(run_dir)])
    assert f"{run_dir / '1.monitor.csv'}: Monitor log of the checkpoint is missing" in err
    assert (run_dir / "0.monitor.csv").read_bytes() == before and not (run_dir / "0.s0.monitor.csv").exists()
    assert json.loads((run_dir / STATE_FILE).read_text())["monitor_bytes"] == sizes  # the state is unchanged too


def test_resume_with_a_broken_progress_log_names_it_and_changes_nothing(tmp_path, capsys) -> None:
    """A progress row whose fields do not match the header (not what SB3's writer leaves): refused before any log is
    cut back or renamed."""
    run_dir, before = _run_with_a_checkpoint(tmp_path)
    (run_dir / PROGRESS_FILE).write_text("time/total_timesteps,train/loss\n32,0.5\n64\n96,0.25\n")
    state = {"zip": "checkpoint-64/model.zip", "num_timesteps": 64, "monitor_bytes": {"0.monitor.csv": len(before) - 10}}
    (run_dir / STATE_FILE).write_text(json.dumps({**state, "argv": ["--algo", "bppo", "--env", TOY], "every": 64}))
    err = exit_message(capsys, ["train", "--resume", str(run_dir)])
    assert f"--resume {run_dir}: {run_dir / PROGRESS_FILE}: line 3 has 1 fields, the header 2; remove the file" in err
    assert (run_dir / "0.monitor.csv").read_bytes() == before and not (run_dir / "0.s0.monitor.csv").exists()
    assert (run_dir / PROGRESS_FILE).read_text().endswith("96,0.25\n")
