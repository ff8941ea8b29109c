"""
The run's SB3 logger records (``progress.csv``): written by every ``python -m sb3_branching train`` run into its run
folder (the console table unchanged), pretraining included, continued across key changes and resumes, cut back to a
checkpoint, compressed for committing. Real files written by SB3's own logger, no mocks; the kill-and-resume runs of
``tests/test_resume.py`` check the same file through the CLI.
"""

from __future__ import annotations

import csv
import gzip
import io
import os

import pandas as pd
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger

import sb3_branching  # noqa: F401  (registers the ids)
from sb3_branching.common.checkpoints import CheckpointError, compress_run_logs, cut_progress_log
from sb3_branching.common.progress_log import PROGRESS_FILE, ContinuedCSVOutputFormat, ProgressLog
from sb3_branching.report import ProgressLogError, progress_log_file, read_progress_log
from sb3_branching.zoo import cli

TOY = "sb3_branching/HybridTarget-v0"
RUN = "logs/bppo/sb3_branching-HybridTarget-v0_1"


def _segment(path: str, rows: list[dict]) -> None:
    """One process' logger writing ``rows`` (one dump each) to ``path`` through :class:`ContinuedCSVOutputFormat`."""
    logger = Logger(folder=None, output_formats=[ContinuedCSVOutputFormat(path)])
    for row in rows:
        for key, value in row.items():
            logger.record(key, value)
        logger.dump()
    logger.close()


def test_a_cli_run_writes_its_logger_records_beside_its_monitor_log(tmp_path, monkeypatch, capsys) -> None:
    """``train`` without --checkpoint-every: ``<run>/progress.csv`` has a row per dump with the train/* keys, and the
    console table is printed as before."""
    monkeypatch.chdir(tmp_path)
    cli.main(["train", "--algo", "bppo", "--env", TOY, "-n", "256", "-f", "logs", "--eval-freq", "-1",
              "-params", "n_steps:64", "n_epochs:1", "--verbose", "1"])  # fmt: skip
    out = capsys.readouterr().out
    assert "| train/ " in out and "|    clip_fraction " in out  # the console table is still printed
    assert sorted(os.listdir(RUN)) == [
        "0.monitor.csv",
        PROGRESS_FILE,
        "sb3_branching-HybridTarget-v0",
        "sb3_branching-HybridTarget-v0.zip",
    ]
    progress = read_progress_log(os.path.join(RUN, PROGRESS_FILE))
    assert progress["time/total_timesteps"].tolist() == [64, 128, 192, 256]  # a row per rollout (n_envs 1)
    keys = ["train/loss", "train/clip_fraction", "train/explained_variance", "train/value_loss", "train/approx_kl"]
    assert set(keys) <= set(progress.columns) and any(c.startswith("train/std") for c in progress.columns)
    # SB3 dumps before the update: the first row has no train/* values, every later one has those of an update
    assert progress[keys].iloc[0].isna().all() and progress[keys].iloc[1:].notna().all().all()
    assert progress["train/n_updates"].tolist()[1:] == [1, 2, 3]


def test_progress_log_joins_the_logger_before_any_callback_starts(tmp_path) -> None:
    """What a callback logs at the start of training (a demonstration callback's pretraining) is in the file, whatever
    the callbacks' order."""

    class Pretraining(BaseCallback):
        def _on_training_start(self) -> None:
            for step in (1, 2):
                self.logger.record("pretrain/loss", 1.0 / step)
                self.logger.record("pretrain/gradient_steps", step)
                self.logger.dump(step)

        def _on_step(self) -> bool:
            return True

    model = PPO("MlpPolicy", "CartPole-v1", n_steps=32, batch_size=32, n_epochs=1, verbose=0, seed=0)
    log = ProgressLog(str(tmp_path / "run"))
    model.learn(64, callback=[Pretraining(), log])
    assert log.output is None and not [f for f in model.logger.output_formats if isinstance(f, ContinuedCSVOutputFormat)]
    progress = read_progress_log(str(tmp_path / "run" / PROGRESS_FILE))
    assert progress["pretrain/loss"].tolist()[:2] == [1.0, 0.5]
    assert progress["time/total_timesteps"].isna().tolist()[:2] == [True, True]  # (no env steps yet)
    assert progress["time/total_timesteps"].tolist()[2:] == [32, 64]
    model.learn(32, callback=log, reset_num_timesteps=False)  # a second learn() continues the file
    assert read_progress_log(str(tmp_path / "run" / PROGRESS_FILE))["time/total_timesteps"].tolist()[2:] == [32, 64, 96]


def test_a_resumed_segment_keeps_the_earlier_rows_aligned_when_its_keys_differ(tmp_path) -> None:
    """Segment 0: pretraining rows, then training rows; cut at a checkpoint; segment 1 logs other keys (no pretraining,
    a BC key the first never logged): SB3's writer adds the column, the earlier rows keep their values in place."""
    path = str(tmp_path / PROGRESS_FILE)
    pretrain = [
        {"pretrain/loss": 2.5, "pretrain/gradient_steps": 100},
        {"pretrain/loss": 1.25, "pretrain/gradient_steps": 200},
    ]
    train = [{"time/total_timesteps": t, "train/loss": t / 1000, "rollout/note": 'a "quoted", text'} for t in (128, 256, 384)]
    _segment(path, pretrain + train)
    with open(path, "a") as fh:
        fh.write("1.5,300,512")  # a row being written when the process was killed
    assert cut_progress_log(path, 256) == 2  # the row at 384 and the incomplete one
    assert cut_progress_log(path, 256) == 0  # (a repeated resume changes nothing)
    resumed = [{"time/total_timesteps": t, "train/loss": t / 1000, "bc/loss": 0.5, "bc/phases": 1} for t in (384, 512)]
    _segment(path, resumed)
    _segment(path, [{"time/total_timesteps": 640, "train/loss": 0.64}])  # another segment with the same keys
    progress = read_progress_log(path)
    assert progress["time/total_timesteps"].tolist()[2:] == [128, 256, 384, 512, 640]
    assert progress["pretrain/loss"].tolist()[:2] == [2.5, 1.25] and progress["pretrain/loss"][2:].isna().all()
    assert progress["train/loss"].tolist()[2:] == pytest.approx([0.128, 0.256, 0.384, 0.512, 0.64])
    assert progress["rollout/note"].tolist()[2:4] == ['a "quoted", text'] * 2 and progress["rollout/note"][4:].isna().all()
    assert progress["bc/loss"].isna().tolist() == [True] * 4 + [False, False, True]
    with open(path, newline="") as fh:
        text = fh.read()
    rows = list(csv.reader(io.StringIO(text)))
    assert text.endswith("\n") and {len(row) for row in rows} == {len(rows[0])}  # one table, every row complete


def test_cut_progress_log_refuses_a_broken_table_and_changes_nothing(tmp_path) -> None:
    path = tmp_path / PROGRESS_FILE
    assert cut_progress_log(str(path), 10) == 0 and not path.exists()  # a run without a progress log
    path.write_text("time/total_timesteps,train/loss\n64,0.5\n128,0.25,7\n")
    with pytest.raises(CheckpointError, match=r"progress\.csv: line 3 has 3 fields, the header 2; remove the file"):
        cut_progress_log(str(path), 64)
    path.write_text("time/total_timesteps,train/loss\nabc,0.5\n")
    with pytest.raises(CheckpointError, match=r"line 2: time/total_timesteps 'abc' is not a number"):
        cut_progress_log(str(path), 64)
    assert path.read_text() == "time/total_timesteps,train/loss\nabc,0.5\n"
    path.write_text("pretrain/loss\n0.5\n0.25\n")  # pretraining only: every row is before the checkpoint
    assert cut_progress_log(str(path), 64) == 0 and path.read_text() == "pretrain/loss\n0.5\n0.25\n"


def test_finished_run_logs_are_compressed_and_read_back(tmp_path) -> None:
    """``compress_run_logs`` (benchmarks/experiments.py's run_job): Monitor logs and progress logs to .gz; the report
    reads the compressed progress log as the plain one, and names a damaged one."""
    run = tmp_path / "job" / "bppo" / "env_1"
    run.mkdir(parents=True)
    (run / "0.monitor.csv").write_text('#{"t_start": 1.0}\nr,l,t\n1.0,8,0.5\n')
    _segment(str(run / PROGRESS_FILE), [{"time/total_timesteps": 8, "train/std/steer": 0.9}])
    plain = read_progress_log(str(run / PROGRESS_FILE))
    assert compress_run_logs(str(tmp_path / "job")) == [str(run / "0.monitor.csv.gz"), str(run / "progress.csv.gz")]
    assert sorted(os.listdir(run)) == ["0.monitor.csv.gz", "progress.csv.gz"]
    assert progress_log_file(str(run)) == str(run / "progress.csv.gz")
    pd.testing.assert_frame_equal(read_progress_log(str(run / "progress.csv.gz")), plain)
    with gzip.open(run / "progress.csv.gz", "rb") as src:  # an unpacked copy beside its .gz is the one read
        (run / PROGRESS_FILE).write_bytes(src.read())
    assert progress_log_file(str(run)) == str(run / PROGRESS_FILE)
    (run / "progress.csv.gz").write_bytes((run / "progress.csv.gz").read_bytes()[:-9])
    with pytest.raises(ProgressLogError, match=r"progress\.csv\.gz: not a complete gzip file"):
        read_progress_log(str(run / "progress.csv.gz"))
    assert plain["train/std/steer"].tolist() == [0.9]
