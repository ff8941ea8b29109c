"""ViZDoom engines never outlive their owner, and a SubprocVecEnv with a dead worker still closes cleanly.

Real processes and signals: owners are Python subprocesses that get SIGKILL/SIGTERM, engines are killed for real.
"""

from __future__ import annotations

import importlib.util
import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import sb3_branching  # noqa: F401  (registers the ids)
from sb3_branching import HybridActionWrapper
from sb3_branching.common.vec_env import SubprocVecEnv, WorkerDiedError
from sb3_branching.envs.vizdoom import DoomNavigateEnv, noop_action

pytestmark = pytest.mark.skipif(importlib.util.find_spec("vizdoom") is None, reason="vizdoom is not installed")

ENV_ID = "sb3_branching/DoomNavigateDense-v0"


def _gone(pid: int) -> bool:
    """Whether ``pid`` has exited (not listed, or a zombie)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except OSError:
        return True


def _wait_until(condition: Callable[[], bool], timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def _children(pid: int) -> set[int]:
    """Live children of process ``pid`` (all its threads)."""
    kids: set[int] = set()
    for tid in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{tid}/children") as f:
            kids |= {int(kid) for kid in f.read().split()}
    return {kid for kid in kids if not _gone(kid)}


def _engine_files(engine_pid: int) -> list[str]:
    """The temporary folder and the three /dev/shm segments of a running engine, read from its arguments."""
    with open(f"/proc/{engine_pid}/cmdline", "rb") as f:
        args = f.read().decode().split("\0")
    tmpdir = os.path.dirname(args[args.index("-config") + 1])
    instance = args[args.index("+viz_instance_id") + 1]
    shm = [f"/dev/shm/{prefix}{instance}" for prefix in ("ViZDoomSM", "ViZDoomMQCtr", "ViZDoomMQDoom")]
    assert os.path.basename(tmpdir).startswith("sb3_branching_doom_")
    return [tmpdir, *shm]


def _released(pids: list[int], files: list[str]) -> Callable[[], bool]:
    return lambda: all(_gone(pid) for pid in pids) and not any(os.path.exists(path) for path in files)


# --- an owner that dies -----------------------------------------------------------------------------------------
_OWNER = textwrap.dedent(
    f"""
    import json, os, sys, time
    import gymnasium as gym
    import sb3_branching
    env = gym.make({ENV_ID!r})
    env.reset(seed=0)
    env.step(env.action_space.sample())
    print(json.dumps({{"engine": env.unwrapped.engine_pid, "children": sorted(
        int(c) for t in os.listdir("/proc/self/task") for c in open(f"/proc/self/task/{{t}}/children").read().split())}}),
        flush=True)
    if sys.argv[1] == "exit":
        os._exit(0)  # no close, no destructors
    time.sleep(120)
    """
)


@pytest.mark.parametrize("death", ["SIGKILL", "SIGTERM", "exit"])
def test_engine_dies_with_its_owner(death: str) -> None:
    owner = subprocess.Popen([sys.executable, "-c", _OWNER, death], stdout=subprocess.PIPE, text=True)
    try:
        assert owner.stdout is not None
        report = json.loads(owner.stdout.readline())
        engine = report["engine"]
        assert engine in report["children"] and len(report["children"]) == 2  # the engine and its watchdog
        files = _engine_files(engine)
        assert all(os.path.exists(path) for path in files)
        if death != "exit":
            owner.send_signal(getattr(signal, death))
        owner.wait(10)
        assert _wait_until(_released(report["children"], files), timeout=5.0), (
            f"after {death} of its owner: engine alive={not _gone(engine)}, left={[p for p in files if os.path.exists(p)]}"
        )
    finally:
        owner.kill()
        owner.wait()


# --- an engine that dies under a live owner ---------------------------------------------------------------------
def _new_children(before: set[int]) -> set[int]:
    """This process' children that did not exist at ``before`` (other tests in the same worker may hold some)."""
    return _children(os.getpid()) - before


def test_close_after_the_engine_died_releases_everything_and_the_env_restarts() -> None:
    before = _children(os.getpid())
    env = gym.make(ENV_ID)
    try:
        env.reset(seed=0)
        engine = env.unwrapped.engine_pid
        files = _engine_files(engine)
        os.kill(engine, signal.SIGKILL)
        assert _wait_until(lambda: _gone(engine))
        with pytest.raises(Exception, match="ViZDoom"):
            env.step(noop_action())
        env.close()  # does not raise
        assert env.unwrapped.engine_pid is None
        assert _wait_until(_released([engine], files), timeout=1.0)
        assert _new_children(before) == set()  # the watchdog is gone too
        env.reset(seed=1)  # a new game
        assert env.unwrapped.engine_pid not in (None, engine)
        env.step(noop_action())
    finally:
        env.close()


class _FailingInit(DoomNavigateEnv):
    """A task whose game set-up raises after the temporary folder and the watchdog exist."""

    def _configure(self, game: Any, vzd: Any) -> None:
        self.tmpdir_seen = self._tmpdir
        raise RuntimeError("task set-up failed")


def test_failed_game_set_up_leaves_no_folder_or_watchdog() -> None:
    before = _children(os.getpid())
    env = _FailingInit()
    with pytest.raises(RuntimeError, match="task set-up failed"):
        env.reset(seed=0)
    assert env.tmpdir_seen is not None and not os.path.exists(env.tmpdir_seen)
    assert _new_children(before) == set()
    env.close()


def test_make_reset_close_cycles_leave_no_process_segment_or_folder() -> None:
    left: list[str] = []
    before = _children(os.getpid())
    for cycle in range(20):
        env = gym.make(ENV_ID)
        env.reset(seed=cycle)
        files = _engine_files(env.unwrapped.engine_pid)
        assert len(_new_children(before)) == 2  # the engine and its watchdog
        env.close()
        assert _new_children(before) == set(), f"cycle {cycle}: processes left"
        left += [path for path in files if os.path.exists(path)]
    assert left == []


# --- SubprocVecEnv with a dead worker ---------------------------------------------------------------------------
def _doom_vec_env(n_envs: int, **kwargs: Any) -> SubprocVecEnv:
    return SubprocVecEnv([lambda: HybridActionWrapper(gym.make(ENV_ID)) for _ in range(n_envs)], **kwargs)


def _step(vec_env: SubprocVecEnv) -> None:
    vec_env.step(np.stack([vec_env.action_space.sample() for _ in range(vec_env.num_envs)]))


@pytest.mark.parametrize("fault", ["engine killed", "worker killed", "worker stopped"])
def test_subproc_close_releases_every_worker_when_one_is_dead_or_hung(fault: str) -> None:
    vec_env = _doom_vec_env(3, close_timeout=2.0)
    try:
        vec_env.reset()
        _step(vec_env)
        engines = vec_env.get_attr("engine_pid")
        workers = [process.pid for process in vec_env.processes]
        assert len(set(engines)) == 3 and all(engine in _children(w) for engine, w in zip(engines, workers, strict=True))
        watchdogs = [pid for w in workers for pid in _children(w) if pid not in engines]
        files = [path for engine in engines for path in _engine_files(engine)]
        if fault == "engine killed":
            os.kill(engines[1], signal.SIGKILL)
            with pytest.raises(WorkerDiedError, match=r"worker 1 \(pid \d+\) exited with code 1"):
                _step(vec_env)
        elif fault == "worker killed":
            os.kill(workers[1], signal.SIGKILL)
            with pytest.raises(WorkerDiedError, match=r"worker 1 \(pid \d+\) was killed by SIGKILL"):
                _step(vec_env)
        else:
            os.kill(workers[1], signal.SIGSTOP)
            vec_env.step_async(np.stack([vec_env.action_space.sample() for _ in range(3)]))  # never answered
        start = time.monotonic()
        vec_env.close()  # does not raise
        assert time.monotonic() - start < 2.0 + 1.0 + 2.0  # close_timeout, the SIGTERM grace, slack
        # the healthy workers closed their envs themselves; the faulty one died or was killed
        exit_codes = [process.exitcode for process in vec_env.processes]
        assert exit_codes == [0, {"engine killed": 1}.get(fault, -signal.SIGKILL), 0]
        assert _wait_until(_released(engines + watchdogs + workers, files), timeout=5.0)
        vec_env.close()  # closing twice is fine
    finally:
        for pid in [process.pid for process in vec_env.processes]:
            if pid is not None and not _gone(pid):
                os.kill(pid, signal.SIGKILL)


def test_subproc_vec_env_is_sb3s_when_nothing_fails() -> None:
    vec_env = _doom_vec_env(2)
    try:
        vec_env.seed(0)
        obs = vec_env.reset()
        assert obs["pov"].shape == (2, 64, 64, 3)
        _step(vec_env)
        assert vec_env.env_method("variable", "HEALTH") == [100.0, 100.0]
    finally:
        vec_env.close()
    assert all(process.exitcode == 0 for process in vec_env.processes)  # closed, not terminated


def _broken_env() -> gym.Env:
    raise RuntimeError("env constructor failed")


def test_subproc_vec_env_whose_first_env_fails_releases_the_other_workers() -> None:
    assert mp.active_children() == []
    fns = [_broken_env, *[lambda: HybridActionWrapper(gym.make(ENV_ID))] * 2]
    with pytest.raises(WorkerDiedError, match=r"worker 0 \(pid \d+\) exited with code 1"):
        SubprocVecEnv(fns)
    assert mp.active_children() == []  # the two healthy workers were closed and joined


def test_subproc_vec_env_rejects_a_negative_close_timeout() -> None:
    with pytest.raises(ValueError, match="close_timeout must be >= 0 seconds, got -1"):
        _doom_vec_env(1, close_timeout=-1)
