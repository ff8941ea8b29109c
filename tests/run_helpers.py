"""Real ``python -m sb3_branching train`` processes for the tests of checkpoints and resumes: started, watched until
they wrote a checkpoint, killed with ``SIGKILL`` (no mocks)."""

from __future__ import annotations

import glob
import json
import os
import signal
import subprocess
import sys
import time
import zipfile

import pandas as pd
import pytest

from sb3_branching.common.checkpoints import read_checkpoint
from sb3_branching.common.progress_log import PROGRESS_FILE, TIMESTEPS_KEY
from sb3_branching.report import ProgressLogError, read_progress_log
from sb3_branching.zoo import cli

TOY = "sb3_branching/HybridTarget-v0"
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def train_process(cwd, args: list[str], log: str, env: dict[str, str] | None = None) -> subprocess.Popen:
    """``python -m sb3_branching train ARGS`` in ``cwd``, its output in ``cwd/log``."""
    cmd = [sys.executable, "-m", "sb3_branching", "train", *args]
    out = open(os.path.join(cwd, log), "w")
    return subprocess.Popen(cmd, cwd=cwd, stdout=out, stderr=subprocess.STDOUT, env=env or ENV)


def progress_past(run_dir: str, num_timesteps: int) -> bool:
    """Whether the run's progress log has a row past ``num_timesteps`` env steps."""
    try:
        progress = read_progress_log(os.path.join(run_dir, PROGRESS_FILE))
    except ProgressLogError:  # (not there yet, or being rewritten with a new column at this instant)
        return False
    steps = pd.to_numeric(progress.get(TIMESTEPS_KEY, pd.Series(dtype=float)), errors="coerce")
    return bool((steps > num_timesteps).any())


def wait_for_checkpoint(
    proc: subprocess.Popen, run_dir: str, after: int = 0, timeout: float = 120.0, progress: bool = False
) -> dict:
    """Wait until ``proc`` wrote a checkpoint past ``after`` env steps and an episode finished after it (with
    ``progress``: and a progress row was logged after it); return that state."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"training ended (rc {proc.returncode}) before its checkpoint"
        state = read_checkpoint(run_dir)  # (replaced atomically: never half-written)
        try:
            logged = sum(os.path.getsize(p) for p in glob.glob(f"{run_dir}/*.monitor.csv"))
        except FileNotFoundError:  # a log renamed by a resume meanwhile
            continue
        if state is None or state["num_timesteps"] <= after or logged <= sum(state["monitor_bytes"].values()):
            time.sleep(0.02)
            continue
        if not progress or progress_past(run_dir, state["num_timesteps"]):
            return state
        time.sleep(0.02)
    proc.kill()
    raise AssertionError(f"no checkpoint in {run_dir} after {timeout} s")


def kill_after_checkpoint(
    proc: subprocess.Popen, run_dir: str, after: int = 0, timeout: float = 120.0, progress: bool = False
) -> dict:
    """SIGKILL ``proc`` once :func:`wait_for_checkpoint` returns; return the last state."""
    wait_for_checkpoint(proc, run_dir, after, timeout, progress)
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(30) == -signal.SIGKILL
    state = read_checkpoint(run_dir)
    assert state is not None
    return state


def exit_message(capsys, argv: list[str]) -> str:
    """``cli.main(argv)`` in this process must exit with status 2: its stderr."""
    with pytest.raises(SystemExit) as info:
        cli.main(argv)
    assert info.value.code == 2
    return capsys.readouterr().err


def model_zip_stub(path, num_timesteps: int) -> None:
    """A zip with only SB3's ``data`` member (JSON, with ``num_timesteps``): what a resume reads of a checkpoint's
    model before it loads it (for tests refused before the model is loaded)."""
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", json.dumps({"num_timesteps": num_timesteps}))
