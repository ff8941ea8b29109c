"""
Vectorised environments that survive their workers' deaths: :class:`SubprocVecEnv`, SB3's
``SubprocVecEnv`` whose ``close()`` releases every worker even when some have died or hang, and whose pipes name
the dead worker instead of raising a bare ``EOFError``.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import time
from collections.abc import Callable, Iterable
from multiprocessing.connection import Connection, wait
from typing import Any, cast

import gymnasium as gym
from stable_baselines3.common.vec_env import SubprocVecEnv as _SB3SubprocVecEnv

__all__ = ["SubprocVecEnv", "WorkerDiedError"]

#: Seconds a worker gets to exit after SIGTERM before it is SIGKILLed.
_TERMINATE_GRACE = 1.0


class WorkerDiedError(EOFError):
    """A :class:`SubprocVecEnv` worker process is gone (its env raised, or the process was killed)."""


def _exit_description(process: mp.process.BaseProcess) -> str:
    code = process.exitcode
    if code is None:
        return "closed its pipe"
    if code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with code {code}"


class _WorkerPipe:
    """
    The parent's end of one worker's pipe: a ``Connection`` whose failures raise :class:`WorkerDiedError`, and that
    counts the replies the worker still owes (every command but ``close`` is answered once).
    """

    def __init__(self, connection: Connection, index: int, process: mp.process.BaseProcess):
        self.connection = connection
        self.index = index
        self.process = process
        self.owed = 0

    def _died(self) -> WorkerDiedError:
        self.process.join(1.0)  # the pipe closes a moment before the exit status is known
        return WorkerDiedError(
            f"SubprocVecEnv worker {self.index} (pid {self.process.pid}) {_exit_description(self.process)}: its env "
            "raised (traceback on stderr) or the process was killed. close() still releases the other workers; "
            "wrap the env in sb3_branching.RestartOnCrash to survive env crashes."
        )

    def send(self, obj: Any) -> None:
        try:
            self.connection.send(obj)
        except (OSError, EOFError) as exc:
            raise self._died() from exc
        self.owed += obj[0] != "close"

    def recv(self) -> Any:
        try:
            reply = self.connection.recv()
        except (OSError, EOFError) as exc:
            self.owed = 0
            raise self._died() from exc
        self.owed -= 1
        return reply

    def poll(self, timeout: float | None = 0.0) -> bool:
        return self.connection.poll(timeout)

    def fileno(self) -> int:
        return self.connection.fileno()

    def close(self) -> None:
        self.connection.close()


def _remaining(deadline: float) -> float:
    return max(0.0, deadline - time.monotonic())


def _send_close(remote: Any) -> None:
    try:
        remote.send(("close", None))
    except (OSError, EOFError):  # a dead worker (WorkerDiedError is an EOFError)
        pass


def _drain_and_close(remotes: Iterable[_WorkerPipe], deadline: float) -> None:
    """Drop the replies each worker still owes and ask it to close, all workers at once, until ``deadline``."""
    pending = {remote.fileno(): remote for remote in remotes}
    while True:
        for fd, remote in list(pending.items()):
            if remote.owed == 0:
                _send_close(remote)
                del pending[fd]
        if not pending or _remaining(deadline) == 0:
            return
        for ready in wait(list(pending), _remaining(deadline)):
            try:
                pending[cast(int, ready)].recv()  # wait() returns the file descriptors it was given
            except EOFError:  # a dead worker (WorkerDiedError): it owes nothing more
                pass


def _join_all(processes: list[mp.process.BaseProcess], deadline: float) -> list[mp.process.BaseProcess]:
    """Wait for all processes at once until ``deadline``; return those still running."""
    running = [p for p in processes if p.exitcode is None]
    while running and _remaining(deadline) > 0:
        wait([p.sentinel for p in running], _remaining(deadline))
        running = [p for p in running if p.exitcode is None]
    return running


class SubprocVecEnv(_SB3SubprocVecEnv):
    """
    SB3's ``SubprocVecEnv`` (same arguments and behaviour) made safe for envs that can die: a worker process whose
    env raised or that was killed makes the next call raise :class:`WorkerDiedError` naming the worker and how it
    ended (SB3: a bare ``EOFError`` or ``BrokenPipeError``), and ``close()`` never raises and never hangs:

    * every live worker is asked to close its env, as soon as it has sent the reply it still owes (``close`` after
      a failed ``step_wait``), all workers at once; workers that have not exited ``close_timeout`` seconds after
      ``close`` was called (hung, stopped) get SIGTERM, then SIGKILL a second later;
    * all pipes are closed, so no worker process outlives ``close``.

    A worker that is killed cannot close its env; the env must release its own resources when its process dies
    (the ViZDoom tasks do, through a watchdog). A failing ``__init__`` (an env constructor raised) releases the
    workers already started.

    :param env_fns: environment factories, one per worker
    :param start_method: multiprocessing start method (SB3's default: ``"forkserver"`` where available)
    :param close_timeout: seconds ``close`` waits for the workers to close their envs before terminating them
    """

    def __init__(
        self,
        env_fns: list[Callable[[], gym.Env]],
        start_method: str | None = None,
        close_timeout: float = 10.0,
    ):
        if close_timeout < 0:
            raise ValueError(f"close_timeout must be >= 0 seconds, got {close_timeout}")
        self.close_timeout = float(close_timeout)
        try:
            super().__init__(env_fns, start_method)
        except BaseException as exc:
            for remote in getattr(self, "remotes", ()):
                _send_close(remote)
            self._release(time.monotonic() + self.close_timeout)
            if isinstance(exc, (EOFError, OSError)) and getattr(self, "processes", None):  # worker 0 died
                raise _WorkerPipe(self.remotes[0], 0, self.processes[0])._died() from exc
            raise
        self.remotes = tuple(
            _WorkerPipe(remote, index, process)
            for index, (remote, process) in enumerate(zip(self.remotes, self.processes, strict=True))
        )

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        deadline = time.monotonic() + self.close_timeout
        _drain_and_close(self.remotes, deadline)
        self.waiting = False
        self._release(deadline)

    def _release(self, deadline: float) -> None:
        """Wait for the workers until ``deadline``, terminate those still running, close the pipes."""
        remotes = getattr(self, "remotes", ())
        stragglers = _join_all(list(getattr(self, "processes", [])), deadline)
        for process in stragglers:
            process.terminate()
        for process in _join_all(stragglers, time.monotonic() + _TERMINATE_GRACE):
            process.kill()
            process.join()
        for remote in remotes:
            remote.close()
