"""
:class:`RestartOnCrash`: re-creates an env that crashes or hangs, ending the episode as truncated.

The contract every fault-tolerant env layer here follows: the episode in progress ends with ``truncated=True`` and
``info["env_restarted"] = True``, no transition crosses the restart, and after ``max_restarts`` failures in a row
:class:`EnvRestartError` is raised, chained to the last error.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from typing import Any, SupportsFloat

import gymnasium as gym

__all__ = ["EnvRestartError", "EnvTimeoutError", "RestartOnCrash"]

_restart_logger = logging.getLogger(__name__)


class EnvRestartError(RuntimeError):
    """:class:`RestartOnCrash` gave up: the env crashed more than ``max_restarts`` times in a row."""


class EnvTimeoutError(TimeoutError):
    """An env call took longer than the timeout given to :class:`RestartOnCrash`."""


class _CallWorker:
    """One daemon thread that runs an env's calls, so that a call which hangs can be waited for with a timeout and
    then abandoned (Python threads cannot be killed: the abandoned thread ends when the hung call returns)."""

    def __init__(self, name: str):
        self._requests: queue.SimpleQueue = queue.SimpleQueue()
        self.thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        while True:
            item = self._requests.get()
            if item is None:
                return
            fn, args, kwargs, box, done = item
            try:
                box.append((True, fn(*args, **kwargs)))
            except BaseException as exc:
                box.append((False, exc))
            finally:
                done.set()

    def call(self, timeout: float | None, what: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        box: list[tuple[bool, Any]] = []
        done = threading.Event()
        self._requests.put((fn, args, kwargs, box, done))
        if not done.wait(timeout):
            raise EnvTimeoutError(f"env.{what}() did not return within {timeout} s")
        ok, value = box[0]
        if ok:
            return value
        raise value

    def stop(self) -> None:
        self._requests.put(None)


class RestartOnCrash(gym.Wrapper):
    """
    Re-creates an environment that crashes or hangs (Minecraft instances do both), so that training goes on.

    An exception raised by ``step`` (or a step slower than ``step_timeout`` seconds) closes the env, builds a new
    one with ``env_fn`` and ends the current episode: the step returns the last observation, reward 0,
    ``terminated=False``, ``truncated=True`` and ``info["env_restarted"] = True`` (with ``info["env_error"]``), and a
    warning is logged. The next ``reset()`` then runs on the new env. An exception (or timeout) in ``reset`` restarts
    the env and retries the reset; its ``info`` then has ``env_restarted=True``. The model and everything else outside
    the env are untouched: a learning algorithm just sees a truncated episode.

    More than ``max_restarts`` failures in a row (without a successful step between them; failing to build the new
    env counts too) raise :class:`EnvRestartError`, chained to the last error.

    Timeouts: with ``step_timeout`` or ``reset_timeout`` set, every call into the env (its creation, ``reset``,
    ``step``) runs on one helper daemon thread per env instance and the wrapper waits for it with the timeout. A call
    that times out is abandoned (a thread cannot be killed): the env is closed from yet another daemon thread (for
    MineRL this kills the Minecraft process, which unblocks the hung call), dropped, and a new env gets a new helper
    thread. This is safe for envs that keep their state in the instance (MineRL, ViZDoom): nothing is shared between
    the abandoned call and the new env.

    Put it directly around the env (inside ``Monitor`` and ``HybridActionWrapper``); the spaces of the re-created
    env must equal the first one's.

    :param env_fn: builds a fresh env (called once now and once per restart)
    :param max_restarts: how many restarts in a row are allowed before giving up
    :param step_timeout: seconds after which a hung ``step`` counts as a crash (``None``: wait forever)
    :param reset_timeout: the same for ``reset`` (MineRL resets can take minutes: be generous)
    :param close_timeout: seconds to wait for ``close()`` of a crashed env when timeouts are enabled
    :param catch: the exception types that count as a crash (others propagate unchanged)
    """

    def __init__(
        self,
        env_fn: Callable[[], gym.Env],
        max_restarts: int = 3,
        step_timeout: float | None = None,
        reset_timeout: float | None = None,
        close_timeout: float = 30.0,
        catch: tuple[type[BaseException], ...] = (Exception,),
    ):
        if max_restarts < 0:
            raise ValueError(f"max_restarts must be >= 0, got {max_restarts}")
        for name, value in (("step_timeout", step_timeout), ("reset_timeout", reset_timeout)):
            if value is not None and not value > 0:
                raise ValueError(f"{name} must be positive or None, got {value}")
        self.env_fn = env_fn
        self.max_restarts = int(max_restarts)
        self.step_timeout = step_timeout
        self.reset_timeout = reset_timeout
        self.close_timeout = close_timeout
        self.catch = tuple(catch)
        self._use_worker = step_timeout is not None or reset_timeout is not None
        self._worker: _CallWorker | None = None
        self._n_workers = 0
        #: restarts so far (all of them) and failures since the last successful step
        self.restart_count = 0
        self.consecutive_failures = 0
        env = self._create()
        super().__init__(env)
        self.observation_space = env.observation_space
        self.action_space = env.action_space
        self._last_obs: Any = None

    # --- helpers ----------------------------------------------------------------------------------------------
    def _call(self, timeout: float | None, what: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        if self._worker is None:
            return fn(*args, **kwargs)
        return self._worker.call(timeout, what, fn, *args, **kwargs)

    def _create(self) -> gym.Env:
        if self._use_worker:
            self._n_workers += 1
            self._worker = _CallWorker(f"RestartOnCrash-{id(self):x}-{self._n_workers}")
        env = self._call(self.reset_timeout, "env_fn", self.env_fn)
        if not isinstance(env, gym.Env):
            raise TypeError(f"RestartOnCrash: env_fn must return a gymnasium Env, got {type(env).__name__}")
        if hasattr(self, "env"):
            if env.observation_space != self.observation_space or env.action_space != self.action_space:
                raise EnvRestartError(
                    "RestartOnCrash: the re-created env has different spaces "
                    f"({env.observation_space}, {env.action_space}) from the first one "
                    f"({self.observation_space}, {self.action_space})"
                )
        return env

    def _close_crashed(self, env: gym.Env, hung: bool) -> None:
        worker, self._worker = self._worker, None
        if worker is not None:
            worker.stop()

        def close() -> None:
            try:
                env.close()
            except Exception as exc:
                _restart_logger.warning("RestartOnCrash: closing the crashed env failed: %r", exc)

        if not self._use_worker:
            close()
            return
        closer = threading.Thread(target=close, name="RestartOnCrash-close", daemon=True)
        closer.start()
        closer.join(self.close_timeout)
        if closer.is_alive():
            _restart_logger.warning(
                "RestartOnCrash: close() of the crashed env did not return within %s s; abandoning it%s",
                self.close_timeout,
                " (its hung call too)" if hung else "",
            )

    def _restart(self, where: str, error: BaseException) -> None:
        """Close the crashed env and build a new one (retrying failed builds), or raise :class:`EnvRestartError`."""
        crashed: gym.Env | None = self.env
        while True:
            self.consecutive_failures += 1
            if self.consecutive_failures > self.max_restarts:
                raise EnvRestartError(
                    f"RestartOnCrash: the env failed {self.consecutive_failures} times in a row "
                    f"(max_restarts={self.max_restarts}); last error in {where}: {error!r}"
                ) from error
            self.restart_count += 1
            _restart_logger.warning(
                "RestartOnCrash: env failed in %s (%r); restarting it (%d/%d in a row, %d in all)",
                where,
                error,
                self.consecutive_failures,
                self.max_restarts,
                self.restart_count,
            )
            if crashed is not None:
                self._close_crashed(crashed, hung=isinstance(error, EnvTimeoutError))
                crashed = None
            try:
                self.env = self._create()
                return
            except EnvRestartError:
                raise
            except self.catch as exc:
                error, where = exc, "env_fn"
                if self._worker is not None:  # abandon the helper thread of the failed build
                    self._worker.stop()
                    self._worker = None

    # --- gymnasium API ------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        restarted = False
        while True:
            try:
                obs, info = self._call(self.reset_timeout, "reset", self.env.reset, seed=seed, options=options)
                break
            except self.catch as exc:
                self._restart("reset", exc)
                restarted = True
        if restarted:
            info = {**info, "env_restarted": True, "restart_count": self.restart_count}
        self._last_obs = obs
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        try:
            obs, reward, terminated, truncated, info = self._call(self.step_timeout, "step", self.env.step, action)
        except self.catch as exc:
            self._restart("step", exc)
            last = self._last_obs if self._last_obs is not None else self.observation_space.sample()
            self._last_obs = None
            info = {"env_restarted": True, "env_error": repr(exc), "restart_count": self.restart_count}
            return last, 0.0, False, True, info
        self.consecutive_failures = 0
        self._last_obs = obs
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        worker, self._worker = self._worker, None
        if worker is None:
            self.env.close()
            return
        try:
            worker.call(self.close_timeout, "close", self.env.close)
        except EnvTimeoutError:
            _restart_logger.warning("RestartOnCrash: close() did not return within %s s; abandoning it", self.close_timeout)
        finally:
            worker.stop()
