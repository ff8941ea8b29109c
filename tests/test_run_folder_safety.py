"""
A run folder handed to ``train --resume``, ``enjoy`` or ``record-video`` is read and owned safely: its YAML runs no
code, its checkpoint's paths stay inside it and its counters must agree, one process trains in it at a time, a bad
state or a read-only folder is refused before anything changes, a kill while a run finishes leaves a finished run.
Real processes of ``python -m sb3_branching`` killed with ``SIGKILL``, real files and mounts (no mocks).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from run_helpers import ENV, TOY, exit_message, kill_after_checkpoint, train_process, wait_for_checkpoint

import sb3_branching
from sb3_branching.common.checkpoints import STATE_FILE, remove_checkpoints
from sb3_branching.common.run_folder import LOCK_FILE
from sb3_branching.zoo import cli

RUN = "logs/bppo/sb3_branching-HybridTarget-v0_1"
ENV_NAME = "sb3_branching-HybridTarget-v0"
BUDGET, EVERY = 1024, 256
START = ["--algo", "bppo", "--env", TOY, "-n", str(BUDGET), "--seed", "1", "-f", "logs", "--eval-freq", "-1",
         "-params", "n_steps:128", "n_epochs:1", "--checkpoint-every", str(EVERY), "--verbose", "0"]  # fmt: skip


@pytest.fixture(scope="module")
def killed_run(tmp_path_factory) -> Path:
    """A BPPO run on the toy task, SIGKILLed after its first checkpoint (the folder holding ``logs/``)."""
    root = tmp_path_factory.mktemp("killed_run")
    kill_after_checkpoint(train_process(root, START, "start.log"), str(root / RUN))
    return root


@pytest.fixture
def run_copy(killed_run, tmp_path) -> Path:
    """A copy of :func:`killed_run`'s folder for one test (its run folder is ``<copy>/RUN``)."""
    shutil.copytree(killed_run / "logs", tmp_path / "logs", symlinks=True)
    return tmp_path


def _files(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` and its bytes (but the lock file a killed holder left: any resume removes it)."""
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file() and p.name != LOCK_FILE
    }


def _state(run_dir: Path) -> dict:
    return json.loads((run_dir / STATE_FILE).read_text())


def _write_state(run_dir: Path, state: dict) -> None:
    (run_dir / STATE_FILE).write_text(json.dumps(state))


def _resume_refused(capsys, monkeypatch, root: Path) -> str:
    """``train --resume RUN`` in ``root`` exits 2 and changes no file of the run: its one-line message."""
    monkeypatch.chdir(root)
    before = _files(root / RUN)
    err = exit_message(capsys, ["train", "--resume", RUN])
    assert _files(root / RUN) == before
    assert len(err.strip().splitlines()) == 1, err
    return err


# --- 1. the YAML files run no code ----------------------------------------------------------------------------------
def _as_finished(run_dir: Path) -> None:
    """The checkpoint's model as the run's final model (what rl-zoo3 saves at the end), for enjoy's default load."""
    shutil.copy(run_dir / _state(run_dir)["zip"], run_dir / f"{ENV_NAME}.zip")


def _add_evil_entry(path: Path, marker: Path) -> None:
    text = path.read_text()
    assert text.startswith("!!python/object/apply:collections.OrderedDict\n")  # rl-zoo3's format
    path.write_text(text + f"  - - evil\n    - !!python/object/apply:os.system ['touch {marker}']\n")


def test_resume_refuses_args_yml_with_a_code_tag_without_running_it(run_copy, capsys, monkeypatch) -> None:
    marker = run_copy / "ran"
    args_yml = run_copy / RUN / ENV_NAME / "args.yml"
    _add_evil_entry(args_yml, marker)
    err = _resume_refused(capsys, monkeypatch, run_copy)
    assert f"{RUN}/{ENV_NAME}/args.yml" in err and "!!python/object/apply:os.system is not one rl-zoo3 writes" in err
    assert not marker.exists()


@pytest.mark.parametrize("crafted", ["args.yml", "config.yml"])
def test_enjoy_refuses_a_yaml_with_a_code_tag_without_running_it(crafted, run_copy, capsys, monkeypatch) -> None:
    """enjoy reads args.yml itself and config.yml through rl-zoo3's get_saved_hyperparams (yaml.UnsafeLoader):
    both are checked with the safe loader first."""
    marker = run_copy / "ran"
    _add_evil_entry(run_copy / RUN / ENV_NAME / crafted, marker)
    _as_finished(run_copy / RUN)
    monkeypatch.chdir(run_copy)
    err = exit_message(capsys, ["enjoy", "--algo", "bppo", "--env", TOY, "-f", "logs", "--episodes", "1"])
    assert f"{ENV_NAME}/{crafted}" in err and "!!python/object/apply:os.system" in err
    assert not marker.exists() and not (run_copy / RUN / "tests").exists()


def test_enjoy_refuses_a_normalize_string_that_is_code(run_copy, capsys, monkeypatch) -> None:
    """rl-zoo3 evaluates a string ``normalize`` of config.yml: only a literal is let through."""
    marker = run_copy / "ran"
    config = run_copy / RUN / ENV_NAME / "config.yml"
    config.write_text(config.read_text() + f"  - - normalize\n    - __import__('os').system('touch {marker}')\n")
    _as_finished(run_copy / RUN)
    monkeypatch.chdir(run_copy)
    err = exit_message(capsys, ["enjoy", "--algo", "bppo", "--env", TOY, "-f", "logs", "--episodes", "1"])
    assert "config.yml: normalize" in err and "is not a literal" in err
    assert not marker.exists()


# --- 2. checkpoint.json's paths and counters ----------------------------------------------------------------------
def test_resume_refuses_a_model_path_outside_the_run_folder(run_copy, tmp_path_factory, capsys, monkeypatch) -> None:
    run_dir = run_copy / RUN
    state = _state(run_dir)
    other = tmp_path_factory.mktemp("other_run") / "model.zip"
    shutil.copy(run_dir / state["zip"], other)  # another run's zip (here: of the same steps)
    for path in (str(other), f"../{RUN.split('/')[-1]}/{state['zip']}"):
        _write_state(run_dir, {**state, "zip": path})
        err = _resume_refused(capsys, monkeypatch, run_copy)
        assert f"{STATE_FILE}: key 'zip': {path!r} leads out of the run folder" in err
    checkpoint = run_dir / state["zip"].split("/")[0]
    shutil.move(checkpoint, other.parent / checkpoint.name)
    checkpoint.symlink_to(other.parent / checkpoint.name)  # inside by name, outside through the link
    _write_state(run_dir, state)
    err = _resume_refused(capsys, monkeypatch, run_copy)
    assert "leads out of the run folder through a symbolic link" in err
    checkpoint.unlink()
    shutil.move(other.parent / checkpoint.name, checkpoint)
    outside = other.parent / "precious.csv"  # a Monitor log that links to a file elsewhere: it would be cut back
    outside.write_bytes((run_dir / "0.monitor.csv").read_bytes())
    (run_dir / "0.monitor.csv").unlink()
    (run_dir / "0.monitor.csv").symlink_to(outside)
    before = outside.read_bytes()
    err = _resume_refused(capsys, monkeypatch, run_copy)
    assert "key 'monitor_bytes': '0.monitor.csv' leads out of the run folder through a symbolic link" in err
    assert outside.read_bytes() == before


def test_resume_refuses_a_model_of_other_steps_than_the_state(run_copy, capsys, monkeypatch) -> None:
    """The state says 1024 env steps, its zip was saved at 512 (as a zip copied from another run)."""
    run_dir = run_copy / RUN
    state = _state(run_dir)
    _write_state(run_dir, {**state, "num_timesteps": state["num_timesteps"] + EVERY})
    err = _resume_refused(capsys, monkeypatch, run_copy)
    assert f"the model was saved at {state['num_timesteps']} env steps" in err
    assert f"{STATE_FILE} says {state['num_timesteps'] + EVERY}" in err


# --- 4. malformed state fields ----------------------------------------------------------------------------------------
BAD_FIELDS = {
    "num_timesteps": "512",
    "every": "x",
    "segment": -1,
    "argv": "--algo bppo",
    "wall_s": "soon",
    "monitor_bytes": [10],
    "zip": 3,
}


@pytest.mark.parametrize("key", sorted(BAD_FIELDS) + ["zip-missing", "every-missing", "monitor_bytes-negative"])
def test_resume_refuses_a_malformed_state_field_before_changing_anything(key, run_copy, capsys, monkeypatch) -> None:
    run_dir = run_copy / RUN
    state = _state(run_dir)
    if key.endswith("-missing"):
        key = key[: -len("-missing")]
        del state[key]
    elif key == "monitor_bytes-negative":
        key = "monitor_bytes"
        state[key] = {name: -5 for name in state[key]}
    else:
        state[key] = BAD_FIELDS[key]
    _write_state(run_dir, state)
    err = _resume_refused(capsys, monkeypatch, run_copy)
    assert f"{run_dir.relative_to(run_copy) / STATE_FILE}: key {key!r}: " in err and "expected" in err


# --- 3. one process trains in a run folder ----------------------------------------------------------------------------
def _wait_for_holder(run_dir: Path, pid: int, timeout: float = 60.0) -> None:
    """Wait until the run folder's lock file names ``pid`` (a killed holder's file may name another first)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if (run_dir / LOCK_FILE).read_text().strip() == str(pid):
                return
        except FileNotFoundError:
            pass
        time.sleep(0.05)
    raise AssertionError(f"{run_dir / LOCK_FILE} does not name process {pid} after {timeout} s")


def _run_cli(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "sb3_branching", *args]
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env=ENV, timeout=300)


@pytest.mark.slow
def test_second_resume_is_refused_and_a_killed_holder_blocks_none(run_copy) -> None:
    """Two resumes at once: the second exits 2 naming the first's pid; the first SIGKILLed, a third resumes."""
    run_dir = run_copy / RUN
    first = train_process(run_copy, ["--resume", RUN], "first.log")
    try:
        _wait_for_holder(run_dir, first.pid)
        second = _run_cli(run_copy, "train", "--resume", RUN)
        assert second.returncode == 2, second.stderr[-2000:]
        assert f"--resume {RUN}: the run folder is being trained by process {first.pid}" in second.stderr
        assert "Resuming" not in second.stdout and first.poll() is None
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait(30)
    assert (run_dir / LOCK_FILE).exists()  # left by the killed holder, unlocked
    third = _run_cli(run_copy, "train", "--resume", RUN)
    assert third.returncode == 0, third.stdout[-2000:] + third.stderr[-2000:]
    assert (run_dir / f"{ENV_NAME}.zip").exists() and not (run_dir / LOCK_FILE).exists()


@pytest.mark.slow
def test_resume_of_a_run_that_a_fresh_train_is_training_is_refused(tmp_path) -> None:
    """A fresh checkpointed train holds its folder from its learn() on: a resume of it (the run looks killed, it has
    a checkpoint) exits 2 naming the trainer's pid, and the training goes on."""
    start = train_process(tmp_path, [*START[:4], "-n", "100000", *START[6:]], "start.log")
    try:
        wait_for_checkpoint(start, str(tmp_path / RUN))
        refused = _run_cli(tmp_path, "train", "--resume", RUN)
        assert refused.returncode == 2, refused.stderr[-2000:]
        assert f"the run folder is being trained by process {start.pid}" in refused.stderr
        assert start.poll() is None
    finally:
        start.send_signal(signal.SIGKILL)
        start.wait(30)


# --- 5. a read-only run folder ----------------------------------------------------------------------------------------
@pytest.fixture
def read_only_copy(killed_run, tmp_path):
    """A copy of the killed run on a tmpfs mounted read-only (root: chmod does not stop root), or a chmod'd copy."""
    mount = tmp_path / "ro"
    mount.mkdir()
    if os.geteuid() == 0:
        if subprocess.run(["mount", "-t", "tmpfs", "tmpfs", str(mount)], capture_output=True).returncode != 0:
            pytest.skip("running as root without the right to mount a tmpfs: no way to make a folder read-only")
        try:
            shutil.copytree(killed_run / "logs", mount / "logs", symlinks=True)
            subprocess.run(["mount", "-o", "remount,ro", str(mount)], check=True)
            yield mount
        finally:
            subprocess.run(["umount", str(mount)], check=True)
    else:
        shutil.copytree(killed_run / "logs", mount / "logs", symlinks=True)
        os.chmod(mount / RUN, 0o555)
        try:
            yield mount
        finally:
            os.chmod(mount / RUN, 0o755)


def test_resume_in_a_read_only_folder_is_refused_and_changes_nothing(read_only_copy, capsys, monkeypatch) -> None:
    with pytest.raises(OSError):  # the folder really refuses writes
        (read_only_copy / RUN / "probe").write_text("x")
    err = _resume_refused(capsys, monkeypatch, read_only_copy)
    assert f"--resume {RUN}: the run folder cannot be written" in err


# --- 6. a kill while a run finishes ---------------------------------------------------------------------------------
_KILL_AT = """
import os, signal, sys
from sb3_branching.common.checkpoints import remove_checkpoints
removed = []
def on_removed(path):
    removed.append(path)
    if len(removed) == int(sys.argv[2]):
        os.kill(os.getpid(), signal.SIGKILL)
remove_checkpoints(sys.argv[1], state=True, on_removed=on_removed)
"""


def test_a_kill_at_each_step_of_finishing_leaves_a_finished_run(run_copy, capsys, monkeypatch) -> None:
    """finish_run's removal (remove_checkpoints(state=True)), SIGKILLed after each of its steps in a real process:
    every kill point leaves a run that --resume reports as finished (rl-zoo3 saved the final model before)."""
    run_dir = run_copy / RUN
    _as_finished(run_dir)  # rl-zoo3 saved the final model before finish_run
    pristine = run_copy / "pristine"
    shutil.copytree(run_dir, pristine, symlinks=True)
    steps = len(list(run_dir.glob("checkpoint-*"))) + 1
    monkeypatch.chdir(run_copy)
    for kill_at in range(1, steps + 1):
        shutil.rmtree(run_dir)
        shutil.copytree(pristine, run_dir, symlinks=True)
        proc = subprocess.run([sys.executable, "-c", _KILL_AT, str(run_dir), str(kill_at)], env=ENV, timeout=120)
        assert proc.returncode == -signal.SIGKILL
        err = exit_message(capsys, ["train", "--resume", RUN])
        assert f"no checkpoint ({STATE_FILE}) in the run folder: it finished (final model {ENV_NAME}.zip" in err, err
    remove_checkpoints(str(run_dir), state=True)  # the whole of it, unkilled
    assert not list(run_dir.glob("checkpoint*"))


# --- 7. enjoy --load-last-checkpoint during a checkpointed run ------------------------------------------------------
def test_enjoy_load_last_checkpoint_finds_the_packages_checkpoint(run_copy, capsys, monkeypatch) -> None:
    run_dir = run_copy / RUN
    state = _state(run_dir)
    monkeypatch.chdir(run_copy)
    log_dir = cli.main(["enjoy", "--algo", "bppo", "--env", TOY, "-f", "logs", "--load-last-checkpoint",
                        "--episodes", "2", "--test-name", "last"])  # fmt: skip
    out = capsys.readouterr().out
    assert f"Loaded {RUN}/{state['zip']}" in out
    assert log_dir == f"{RUN}/tests/last" and "2 episodes" in out


def test_record_video_name_of_the_packages_checkpoint(run_copy, monkeypatch) -> None:
    """record-video names a package checkpoint's video as rl-zoo3 names its checkpoints' (checkpoint-N-...)."""
    from sb3_branching.zoo.runs import find_run, run_parser

    monkeypatch.chdir(run_copy)
    args = run_parser("p", "d").parse_args(["--algo", "bppo", "--env", TOY, "-f", "logs", "--load-last-checkpoint"])
    run = find_run(args)
    steps = _state(run_copy / RUN)["num_timesteps"]
    assert run.name_prefix == f"checkpoint-{steps}-bppo-{ENV_NAME}"
    assert run.model_path == os.path.join(RUN, _state(run_copy / RUN)["zip"])


# --- 8, 9. stale temporaries, the package version -------------------------------------------------------------------
def test_resume_removes_stale_temporaries_and_warns_of_another_version(run_copy) -> None:
    """A kill mid-write left .checkpoint.json.<hex>.tmp and .progress.csv.<hex>.tmp: the next resume removes those
    (nothing else); a checkpoint written by another version resumes with a one-line warning naming both."""
    run_dir = run_copy / RUN
    state = _state(run_dir)
    assert state["sb3_branching_version"] == sb3_branching.__version__  # written by this version
    _write_state(run_dir, {**state, "sb3_branching_version": "0.0.1"})
    stale = [run_dir / ".checkpoint.json.0a1b2c3d.tmp", run_dir / ".progress.csv.deadbeef.tmp"]
    kept = [run_dir / ".other.json.0a1b2c3d.tmp", run_dir / "checkpoint.json.0a1b2c3d.tmp",
            run_dir / ENV_NAME / ".checkpoint.json.0a1b2c3d.tmp"]  # fmt: skip
    for path in stale + kept:
        path.write_text('{"zip": ')
    result = _run_cli(run_copy, "train", "--resume", RUN)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert not any(path.exists() for path in stale) and all(path.exists() for path in kept)
    warning = [line for line in result.stderr.splitlines() if "0.0.1" in line]
    assert warning == [
        f"warning: --resume {RUN}: its checkpoint was written by sb3_branching 0.0.1, this is sb3_branching "
        f"{sb3_branching.__version__}"
    ]


def test_resume_of_a_checkpoint_without_a_version(run_copy, capsys) -> None:
    """A checkpoint.json of before the version key is resumable, without a warning."""
    from sb3_branching.zoo.resume import resume_state

    run_dir = run_copy / RUN
    state = _state(run_dir)
    del state["sb3_branching_version"]
    _write_state(run_dir, state)
    assert resume_state(str(run_dir)) == state
    assert capsys.readouterr().err == ""
