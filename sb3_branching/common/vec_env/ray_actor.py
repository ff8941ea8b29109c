"""
The actor side of :class:`~sb3_branching.common.vec_env.ray_vec_env.RayVecEnv`: :class:`EnvHost` holds the envs of one Ray
actor and steps them together, their observations stacked into arrays, and serves the learner's commands over a
channel (:mod:`sb3_branching.common.vec_env.ray_channels`). Also the helpers both sides use on observations.
"""

from __future__ import annotations

import os
import socket
import traceback
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.monitor import Monitor

from sb3_branching.common.vec_env.ray_channels import ENV_ERROR, HANDSHAKE_TIMEOUT, OK, authenticated, describe

__all__ = ["COMMANDS", "EnvHost", "NotSentError", "ObservationShapeError", "combine", "shape_mismatch", "take"]

#: the commands a host serves
COMMANDS = frozenset(
    {"describe", "reset", "step", "env_method", "get_attr", "has_attr", "set_attr", "env_is_wrapped", "get_images"}
)


def combine(items: Sequence[Any], space: spaces.Space, join: Callable[[list[Any]], np.ndarray]) -> Any:
    """Join per-env (``np.stack``) or per-actor (``np.concatenate``) observations key by key."""
    if isinstance(space, spaces.Dict):
        return {key: join([item[key] for item in items]) for key in space.spaces}
    if isinstance(space, spaces.Tuple):
        return tuple(join([item[i] for item in items]) for i in range(len(space.spaces)))
    return join(list(items))


class ObservationShapeError(ValueError):
    """An env's observation (or an actor's batch of them) does not have the shape of the observation space."""


class NotSentError(RuntimeError):
    """
    A command's result (an observation or ``info`` of an env) could not be pickled to the learner: an env error.

    :param message: what could not be sent, naming the env
    :param env: the VecEnv index of the env whose value does not pickle (``-1``: not found)
    """

    def __init__(self, message: str, env: int = -1):
        super().__init__(message)
        self.env = env


def shape_mismatch(obs: Any, space: spaces.Space, batch: int | None = None) -> str | None:
    """
    ``"shape (6,), expected (5,)"`` where ``obs`` (a batch of ``batch`` observations when given) does not have the
    shape of ``space`` (per key of a ``Dict``, per part of a ``Tuple``), else ``None``. Shapes only: O(1) per key.
    """
    if isinstance(space, spaces.Dict):
        for key, sub in space.spaces.items():
            found = shape_mismatch(obs[key], sub, batch)
            if found is not None:
                return f"{key!r}: {found}"
        return None
    if isinstance(space, spaces.Tuple):
        for i, sub in enumerate(space.spaces):
            found = shape_mismatch(obs[i], sub, batch)
            if found is not None:
                return f"part {i}: {found}"
        return None
    if space.shape is None:
        return None
    expected = space.shape if batch is None else (batch, *space.shape)
    shape = np.shape(obs)
    return None if shape == expected else f"shape {shape}, expected {expected}"


def _find_monitor(env: gym.Env) -> Monitor | None:
    while True:
        if isinstance(env, Monitor):
            return env
        if not isinstance(env, gym.Wrapper):
            return None
        env = env.env


def _complete_lines(path: str) -> str | None:
    """The log's text up to its last complete line (a process killed mid-write leaves a partial one)."""
    try:
        with open(path, newline="\n") as fh:
            text = fh.read()
    except (OSError, UnicodeDecodeError):
        return None
    return text[: text.rfind("\n") + 1]


def _restore(path: str, text: str) -> None:
    """Write ``text`` back to the log at ``path`` unless the file still starts with it."""
    current = _complete_lines(path)
    if current is None or not current.startswith(text):
        with open(path, "w", newline="\n") as fh:
            fh.write(text)


def take(obs: Any, index: int, space: spaces.Space) -> Any:
    """A copy of env ``index``'s observation in a batch."""
    if isinstance(space, spaces.Dict):
        return {key: np.array(obs[key][index]) for key in space.spaces}
    if isinstance(space, spaces.Tuple):
        return tuple(np.array(part[index]) for part in obs)
    return np.array(obs[index])


class EnvHost:
    """
    The envs of one actor: built from their factories in the actor's process, stepped together, observations stacked
    into arrays. A replacement host gets the ``Monitor`` logs of the host it replaces, so that each env's
    ``monitor.csv`` keeps the episodes already written (SB3's ``Monitor`` truncates its file when it is created)
    and its times keep counting from the first host's start.

    :param env_fns: the env factories
    :param monitor_logs: per env, ``(path, t_start)`` of the ``Monitor`` file of the host replaced, or ``None``
    :param first_index: the VecEnv index of its first env (for the messages)
    """

    def __init__(
        self, env_fns: Sequence[Callable[[], gym.Env]], monitor_logs: Sequence[Any] | None = None, first_index: int = 0
    ):
        from stable_baselines3.common.vec_env.patch_gym import _patch_env

        logs = list(monitor_logs or [None] * len(env_fns))
        self.first_index = first_index
        self.envs: list[gym.Env] = []
        for env_fn, log in zip(env_fns, logs, strict=True):
            kept = _complete_lines(log[0]) if log is not None else None
            try:
                env = _patch_env(env_fn())
            except BaseException:
                if kept:  # the factory may have opened (so truncated) the Monitor file before it failed
                    _restore(log[0], kept)
                raise
            monitor = _find_monitor(env)
            if kept and monitor is not None and monitor.results_writer is not None:
                handle = monitor.results_writer.file_handler
                if os.path.realpath(handle.name) == log[0]:
                    handle.seek(0)
                    handle.truncate()
                    handle.write(kept)
                    handle.flush()
                    monitor.t_start = log[1]
            self.envs.append(env)
        self.observation_space = self.envs[0].observation_space

    def _checked(self, observations: list[Any], what: str) -> Any:
        """The observations stacked, or :class:`ObservationShapeError` naming the first env whose shape is wrong."""
        for i, obs in enumerate(observations):
            found = shape_mismatch(obs, self.observation_space)
            if found is not None:
                raise ObservationShapeError(
                    f"env {self.first_index + i}: {what} returned an observation of {found} by its observation_space "
                    f"{self.observation_space}"
                )
        return combine(observations, self.observation_space, np.stack)

    def describe(self) -> dict[str, Any]:
        """The process, node, spaces and ``Monitor`` logs of this host."""
        import ray

        logs: list[tuple[str, float] | None] = []
        for env in self.envs:
            monitor = _find_monitor(env)
            if monitor is None or monitor.results_writer is None:
                logs.append(None)
            else:
                logs.append((os.path.realpath(monitor.results_writer.file_handler.name), monitor.t_start))
        return {
            "pid": os.getpid(),
            "node_ip": ray.util.get_node_ip_address(),
            "spaces": (self.envs[0].observation_space, self.envs[0].action_space),
            "monitor_logs": logs,
        }

    def reset(self, seeds: Sequence[int | None], options: Sequence[dict[str, Any]]) -> tuple[Any, list[dict]]:
        observations, infos = [], []
        for env, seed, env_options in zip(self.envs, seeds, options, strict=True):
            maybe_options = {"options": env_options} if env_options else {}
            obs, info = env.reset(seed=seed, **maybe_options)
            observations.append(obs)
            infos.append(info)
        return self._checked(observations, "reset()"), infos

    def step(self, actions: Sequence[Any]) -> tuple[Any, np.ndarray, np.ndarray, list[dict], dict[int, dict]]:
        observations, rewards, dones, infos, reset_infos = [], [], [], [], {}
        for i, (env, action) in enumerate(zip(self.envs, actions, strict=True)):
            obs, reward, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            info["TimeLimit.truncated"] = truncated and not terminated
            if done:
                info["terminal_observation"] = obs
                obs, reset_infos[i] = env.reset()
            observations.append(obs)
            rewards.append(reward)
            dones.append(done)
            infos.append(info)
        obs_batch = self._checked(observations, "step()")
        return obs_batch, np.array(rewards), np.array(dones, dtype=bool), infos, reset_infos

    def env_method(self, targets: Sequence[int], name: str, args: tuple, kwargs: dict[str, Any]) -> list[Any]:
        return [self.envs[i].get_wrapper_attr(name)(*args, **kwargs) for i in targets]

    def get_attr(self, targets: Sequence[int], name: str) -> list[Any]:
        return [self.envs[i].get_wrapper_attr(name) for i in targets]

    def has_attr(self, targets: Sequence[int], name: str) -> list[bool]:
        """Whether each env has the attribute, through its wrappers (nothing is sent back but the answer)."""
        return [self.envs[i].has_wrapper_attr(name) for i in targets]

    def set_attr(self, targets: Sequence[int], name: str, value: Any) -> list[None]:
        for i in targets:
            setattr(self.envs[i], name, value)
        return [None for _ in targets]

    def env_is_wrapped(self, targets: Sequence[int], wrapper_class: type[gym.Wrapper]) -> list[bool]:
        from stable_baselines3.common.env_util import is_wrapped

        return [is_wrapped(self.envs[i], wrapper_class) for i in targets]

    def get_images(self, targets: Sequence[int]) -> list[Any]:
        return [self.envs[i].render() for i in targets]

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def _not_sent(self, command: str, args: tuple, result: Any, exc: BaseException) -> NotSentError:
        """The error for a ``command(*args)`` result that does not pickle, naming the first env whose part does not."""
        import pickle

        parts: list[Any] = []
        targets: Sequence[int] = range(len(self.envs))
        if command in ("reset", "step"):  # (observations, ...) and per-env infos
            infos = result[1] if command == "reset" else result[3]
            parts = [(take(result[0], i, self.observation_space), info) for i, info in enumerate(infos)]
        elif isinstance(result, list) and args:  # one result per target env
            parts, targets = list(result), args[0]
        env = -1
        for local, part in zip(targets, parts):
            try:
                pickle.dumps(part)
            except Exception:
                env = self.first_index + local
                break
        whose = f"env {env}'s" if env >= 0 else "the"
        what = "observation or info" if command in ("reset", "step") else "result"
        return NotSentError(
            f"{whose} {command}() {what} could not be sent to the learner (it does not pickle): {describe(exc)}", env
        )

    def serve(self, address: tuple[str, int], authkey: bytes, token: str) -> None:
        """
        Connect to the learner and run its commands until ``close`` (the :class:`SocketChannel` side): an env that
        raises sends the exception back (the actor stays up); a connection the learner dropped ends the loop.
        """
        conn = authenticated(socket.create_connection(address, timeout=HANDSHAKE_TIMEOUT), authkey, server=False)
        try:
            conn.send(token)
            while True:
                try:
                    command, args = conn.recv()
                except (EOFError, OSError):
                    return
                if command == "close":
                    self.close()
                    conn.send((OK, None))
                    return
                try:
                    if command not in COMMANDS:
                        raise ValueError(f"EnvHost: unknown command {command!r}")
                    reply: tuple[str, Any] = (OK, getattr(self, command)(*args))
                except Exception as exc:
                    if hasattr(exc, "add_note"):  # Python >= 3.11: keep the actor's traceback
                        exc.add_note("in the RayVecEnv actor:\n" + "".join(traceback.format_exception(exc)))
                    reply = (ENV_ERROR, exc)
                try:
                    conn.send(reply)  # pickled whole before anything is written: a failure leaves the stream intact
                except Exception as exc:  # a result or an exception that does not pickle
                    if reply[0] == OK:
                        conn.send((ENV_ERROR, self._not_sent(command, args, reply[1], exc)))
                    else:
                        conn.send((ENV_ERROR, RuntimeError("".join(traceback.format_exception(reply[1])))))
        finally:
            conn.close()
