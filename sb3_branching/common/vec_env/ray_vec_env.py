"""
:class:`RayVecEnv`: an SB3 ``VecEnv`` whose envs live in Ray actors, on this machine or spread over a Ray cluster,
while the learner (the policy and its updates) stays in the calling process.

Each actor hosts ``envs_per_actor`` envs (:class:`~sb3_branching.common.vec_env.ray_actor.EnvHost`) and steps them together:
one message per actor per step, over a direct connection the actor opens back to the learner (or as a Ray call),
the observations of its envs stacked into numpy arrays. Semantics are those of SB3's ``SubprocVecEnv``
(auto-reset with ``terminal_observation``, ``reset_infos``, seeds and options used once, ``env_method`` /
``get_attr`` / ``set_attr`` / ``env_is_wrapped`` / ``render``). Faults follow the contract of
:class:`~sb3_branching.common.vec_env.restart.RestartOnCrash`: an actor that dies or does not answer within
``step_timeout`` is replaced, each of its envs ends its episode as truncated with ``info["env_restarted"] = True``,
and :class:`ActorRestartError` is raised after ``max_restarts`` failures of the same actor in a row.

``ray`` is imported only when a :class:`RayVecEnv` is created (``import sb3_branching`` does not load it).
"""

from __future__ import annotations

import copy
import logging
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from sb3_branching.common.vec_env.ray_actor import EnvHost, NotSentError, ObservationShapeError, combine, shape_mismatch, take
from sb3_branching.common.vec_env.ray_channels import ENV_ERROR, FAILED, OK, LostChannel, RayChannel, Rendezvous, describe
from sb3_branching.common.vec_env.ray_runtime import TRANSPORTS, RayRuntime, check_arguments, require_ray
from sb3_branching.common.vec_env.restart import EnvRestartError

__all__ = ["TRANSPORTS", "ActorInfo", "ActorRestartError", "RayVecEnv", "check_arguments"]

_logger = logging.getLogger(__name__)


class ActorRestartError(EnvRestartError):
    """A :class:`RayVecEnv` actor failed more than ``max_restarts`` times in a row (an :class:`EnvRestartError`)."""


class ActorInfo(NamedTuple):
    """Where the envs of one :class:`RayVecEnv` actor run."""

    number: int  #: the actor's number (0, 1, ...)
    envs: range  #: the VecEnv indices of its envs
    pid: int  #: its process id on ``node_ip``
    node_ip: str  #: the address of the Ray node it runs on
    restarts: int  #: how many times it was replaced


def _writable(value: Any) -> Any:
    """``value`` with read-only numpy arrays (Ray's zero-copy results) copied, as ``SubprocVecEnv`` gives them."""
    if isinstance(value, np.ndarray):
        return value if value.flags.writeable else value.copy()
    if isinstance(value, dict):
        return {key: _writable(item) for key, item in value.items()}
    if isinstance(value, tuple):
        return tuple(_writable(item) for item in value)
    return value


# --- the learner side -----------------------------------------------------------------------------------------------
@dataclass
class _Actor:
    """The learner's record of one actor."""

    index: int
    envs: range
    handle: Any = None
    channel: Any = None  #: a SocketChannel or RayChannel once it is up
    token: str = ""
    serve_ref: Any = None
    pid: int = -1
    node_ip: str = ""
    failures: int = 0  #: failures since its last successful step
    restarts: int = 0
    monitor_logs: list[Any] = field(default_factory=list)

    def name(self) -> str:
        where = f", pid {self.pid} on {self.node_ip}" if self.pid >= 0 else ""
        return f"RayVecEnv actor {self.index} (envs {self.envs.start}-{self.envs.stop - 1}{where})"


class RayVecEnv(VecEnv):
    """
    An SB3 ``VecEnv`` whose envs run in Ray actors (on this machine or on a Ray cluster); the learner stays where it
    is. Use it like ``SubprocVecEnv``: ``RayVecEnv([make_env] * 8, envs_per_actor=4)`` or
    ``make_vec_env(env_id, 8, vec_env_cls=RayVecEnv, vec_env_kwargs=dict(envs_per_actor=4))``.

    Each actor hosts ``envs_per_actor`` consecutive envs (the last one fewer when ``envs_per_actor`` does not divide
    the number of envs) and steps them together: one message per actor per step, observations returned as arrays.
    The env factories are pickled to the actors (cloudpickle), so they and the modules they import must be available
    on every node. Semantics are those of ``SubprocVecEnv``; the returned arrays are writable copies.

    Faults (the contract of :class:`~sb3_branching.common.vec_env.restart.RestartOnCrash`; details in the guide,
    ``docs/guide/vec_envs.md``): an actor whose process dies or that does not answer within ``step_timeout`` /
    ``reset_timeout`` / ``start_timeout`` is killed and replaced by a fresh one, with new envs from the same
    factories, reset with seeds that follow from the last :meth:`seed` (``seed + i + 1000 * k`` for env ``i`` after
    its actor's ``k``-th restart). Each of its envs ends its episode at that step as truncated: ``done=True``, reward
    0, ``info["env_restarted"] = True`` (with ``info["env_error"]``, ``info["restart_count"]`` and the last
    observation returned for it as ``terminal_observation``); no transition crosses the restart. A failed ``reset()``
    is retried on the new actor with the same seeds and options, a failed first start like a restart. After
    ``max_restarts`` failures of one actor in a row :class:`ActorRestartError` names it and the last cause. An actor
    that does not answer ``env_method`` and the other attribute calls within ``call_timeout`` is killed (replaced at
    the next step or reset) and the call raises. An env's own exception propagates (wrap the env in
    ``RestartOnCrash`` inside the factory to restart on it), and so do an observation whose shape is not the
    observation space's and a result that does not pickle, naming the env. ``Monitor`` files of replaced envs keep
    their rows where the replacement sees the same file (the same node, or a shared filesystem).

    :param env_fns: env factories, one per env
    :param envs_per_actor: envs hosted (and stepped in sequence) by each actor
    :param actor_options: Ray actor options (``num_cpus``, ``num_gpus``, ``memory``, ``resources``, ``runtime_env``,
        ``scheduling_strategy``, ...), e.g. ``{"num_cpus": 1, "memory": 4 * 2**30, "resources": {"minerl": 1}}``
        to place one MineRL JVM per node started with ``ray start --resources='{"minerl": 1}'``. Ray's default
        (no option) lets any number of actors share a node's CPUs. Checked with Ray's own rules at once.
    :param address: the Ray cluster to join when Ray is not initialised in this process yet: ``None`` joins
        ``RAY_ADDRESS`` or the cluster last started with ``ray start`` on this machine, else starts a local one;
        ``"auto"`` requires a running cluster; ``"host:port"`` a given one. A connection this class opened is
        shut down when the last ``RayVecEnv`` using it closes.
    :param max_restarts: failures in a row of one actor that are survived (0: the first one raises)
    :param step_timeout: seconds a ``step`` may take before the actor counts as hung (``None``: no limit)
    :param reset_timeout: the same for ``reset``
    :param close_timeout: seconds ``close()`` waits for the actors to close their envs before killing them
    :param transport: ``"socket"``: each actor opens a TCP connection back to the learner (on this node's Ray IP, an
        ephemeral port, authenticated with a random key) and commands go over it, about as fast as a
        ``SubprocVecEnv`` pipe; ``"ray"``: every command is a Ray actor call (about a millisecond more per actor and
        step), for setups where the actors cannot reach the learner (Ray Client, firewalls)
    :param start_timeout: seconds an actor's start may take (Ray's worker start-up, then its envs' construction)
        before it counts as failed (``None``: no limit)
    :param call_timeout: seconds ``env_method``, ``get_attr``, ``set_attr``, ``env_is_wrapped``, ``has_attr`` and
        ``get_images`` wait for an actor (``None``: no limit)
    :param connect_timeout: seconds a Ray cluster at ``address`` gets to answer before ``ConnectionError`` names the
        address (``None``: ``ray.init``'s own retries, many minutes)
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        envs_per_actor: int = 1,
        actor_options: dict[str, Any] | None = None,
        address: str | None = None,
        max_restarts: int = 3,
        step_timeout: float | None = None,
        reset_timeout: float | None = None,
        close_timeout: float = 10.0,
        transport: str = "socket",
        start_timeout: float | None = 300.0,
        call_timeout: float | None = 60.0,
        connect_timeout: float | None = 60.0,
    ):
        if len(env_fns) == 0:
            raise ValueError("RayVecEnv needs at least one env factory")
        require_ray()
        import ray

        check_arguments(
            envs_per_actor,
            actor_options,
            max_restarts,
            step_timeout,
            reset_timeout,
            close_timeout,
            transport,
            start_timeout,
            call_timeout,
            connect_timeout,
        )
        self.envs_per_actor = int(envs_per_actor)
        self.actor_options = dict(actor_options or {})
        self.max_restarts = int(max_restarts)
        self.step_timeout = step_timeout
        self.reset_timeout = reset_timeout
        self.start_timeout = start_timeout
        self.call_timeout = call_timeout
        self.close_timeout = float(close_timeout)
        self.transport = transport
        self.closed = False
        self.waiting = False
        self._env_fns = list(env_fns)
        n_envs = len(self._env_fns)
        self._actors = [
            _Actor(k, range(start, min(start + self.envs_per_actor, n_envs)))
            for k, start in enumerate(range(0, n_envs, self.envs_per_actor))
        ]
        self._actor_class = ray.remote(EnvHost).options(max_restarts=0, max_task_retries=0, **self.actor_options)
        self._deadline: float | None = None
        self._last_obs: Any = None
        self._base_seed: int | None = None
        self._owns_runtime = RayRuntime.acquire(address, connect_timeout)
        self._rendezvous = Rendezvous(ray.util.get_node_ip_address()) if transport == "socket" else None
        try:
            descriptions = self._start_all()
        except BaseException:
            self._kill_all()
            self._release()
            raise
        # a copy: spaces unpickled from Ray hold read-only arrays (e.g. MultiDiscrete.start, Box bounds)
        observation_space, action_space = copy.deepcopy(descriptions[0]["spaces"])
        super().__init__(n_envs, observation_space, action_space)

    # --- actors -------------------------------------------------------------------------------------------------
    @property
    def actors(self) -> list[ActorInfo]:
        """Where each actor runs (process id, node) and how often it was replaced."""
        return [ActorInfo(a.index, a.envs, a.pid, a.node_ip, a.restarts) for a in self._actors]

    def _spawn(self, actor: _Actor) -> None:
        """Create the actor (its envs are built in its process) and, for sockets, let it connect back."""
        fns = self._env_fns[actor.envs.start : actor.envs.stop]
        actor.handle = self._actor_class.remote(fns, actor.monitor_logs or None, actor.envs.start)
        actor.channel = None
        if self._rendezvous is not None:
            actor.token = self._rendezvous.token()
            actor.serve_ref = actor.handle.serve.remote(self._rendezvous.address, self._rendezvous.authkey, actor.token)

    def _connect(self, actor: _Actor, deadline: float | None) -> tuple[str, Any]:
        """Wait (until ``deadline``) for a spawned actor and ask for its description."""
        if self._rendezvous is None:
            actor.channel = RayChannel(actor.handle)
        else:
            kind, value = self._rendezvous.connection(actor.token, actor.serve_ref, deadline, self.start_timeout)
            if kind != OK:
                return kind, value
            actor.channel = value
        actor.channel.call("describe")
        kind, value = actor.channel.result(deadline, self.start_timeout)
        if kind == OK:
            actor.pid, actor.node_ip, actor.monitor_logs = value["pid"], value["node_ip"], value["monitor_logs"]
        return kind, value

    def _start_all(self) -> list[dict[str, Any]]:
        for actor in self._actors:
            self._spawn(actor)
        deadline = self._deadline_in(self.start_timeout)  # the actors start together
        descriptions = []
        for actor in self._actors:
            kind, value = self._connect(actor, deadline)
            descriptions.append(value if kind == OK else self._replace(actor, value, "start"))
        return descriptions

    def _kill(self, actor: _Actor) -> None:
        import ray

        if actor.channel is not None:
            actor.channel.shutdown()
            actor.channel = None
        if actor.handle is not None and ray.is_initialized():
            try:
                ray.kill(actor.handle, no_restart=True)
            except Exception as exc:  # already gone
                _logger.debug("ray.kill(%s): %r", actor.name(), exc)
        actor.handle = None

    def _kill_all(self) -> None:
        for actor in self._actors:
            self._kill(actor)

    def _release(self) -> None:
        if self._rendezvous is not None:
            self._rendezvous.close()
        if self._owns_runtime:
            self._owns_runtime = False
            RayRuntime.release()

    @staticmethod
    def _deadline_in(timeout: float | None) -> float | None:
        return None if timeout is None else time.monotonic() + timeout

    def _broadcast(self, command: str, args: Callable[[_Actor], tuple], timeout: float | None) -> list[tuple[str, Any]]:
        """Send ``command`` to every actor at once, then collect the outcomes until ``timeout`` seconds from now."""
        for actor in self._actors:
            actor.channel.call(command, *args(actor))
        deadline = self._deadline_in(timeout)
        return [actor.channel.result(deadline, timeout) for actor in self._actors]

    def _count_failure(self, actor: _Actor, cause: BaseException, where: str) -> None:
        """Kill a failed actor and count the failure, or raise :class:`ActorRestartError` past ``max_restarts``."""
        self._kill(actor)  # dead, hung or its replacement failed: its process goes
        actor.failures += 1
        if actor.failures > self.max_restarts:
            tries = f"{actor.failures} times in a row (max_restarts={self.max_restarts})"
            if actor.pid < 0:  # never up
                message = f"{actor.name()} could not be started ({tries}): {describe(cause)}"
            else:
                message = f"{actor.name()} failed {tries}; last cause, in {where}: {describe(cause)}"
            raise ActorRestartError(message) from cause
        actor.restarts += 1
        _logger.warning(
            "%s failed in %s (%s); replacing it (%d/%d in a row)",
            actor.name(),
            where,
            describe(cause).splitlines()[0],
            actor.failures,
            self.max_restarts,
        )

    def _replace(self, actor: _Actor, cause: BaseException, where: str) -> dict[str, Any]:
        """Replace a failed actor until a replacement is up (or raise :class:`ActorRestartError`); its description."""
        while True:
            self._count_failure(actor, cause, where)
            self._spawn(actor)
            kind, value = self._connect(actor, self._deadline_in(self.start_timeout))
            if kind == OK:
                return value
            cause, where = value, "the replacement's start"

    def _restart(
        self, actor: _Actor, cause: BaseException, where: str, seeds: Callable[[_Actor], list], options: list
    ) -> tuple[Any, list]:
        """Replace a failed actor and reset its new envs (``seeds(actor)`` once it is up), or raise
        :class:`ActorRestartError`."""
        while True:
            self._replace(actor, cause, where)
            actor.channel.call("reset", seeds(actor), options)
            kind, value = actor.channel.result(self._deadline_in(self.reset_timeout), self.reset_timeout)
            if kind == OK:
                return value
            cause, where = value, "the replacement's reset"

    def _restart_seeds(self, actor: _Actor) -> list[int | None]:
        """The seeds of a replaced actor's envs: ``seed + i + 1000 * restarts`` (``None`` where never seeded)."""
        if self._base_seed is None:
            return [None] * len(actor.envs)
        return [self._base_seed + i + 1000 * actor.restarts for i in actor.envs]

    def _env_error(self, actor: _Actor, exc: BaseException) -> BaseException:
        """An env's error, with the actor named where it is one of this module's (shape, a result not sent)."""
        if isinstance(exc, (NotSentError, ObservationShapeError)):
            exc.args = (f"{actor.name()}: {exc}",)
        return exc

    def _joined(self, parts: list[tuple[_Actor, Any]]) -> Any:
        """The actors' observation batches concatenated, each checked against the observation space (shapes)."""
        for actor, obs in parts:
            found = shape_mismatch(obs, self.observation_space, len(actor.envs))
            if found is not None:
                raise ObservationShapeError(
                    f"{actor.name()} returned observations of {found} by the observation_space "
                    f"{self.observation_space} (the first actor's)"
                )
        return combine([obs for _, obs in parts], self.observation_space, np.concatenate)

    # --- VecEnv API -----------------------------------------------------------------------------------------------
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        seeds = super().seed(seed)
        self._base_seed = seeds[0]
        return seeds

    def reset(self) -> VecEnvObs:
        seeds, options = list(self._seeds), list(self._options)

        def mine(actor: _Actor) -> tuple[list, list]:
            return seeds[actor.envs.start : actor.envs.stop], options[actor.envs.start : actor.envs.stop]

        outcomes = self._broadcast("reset", mine, self.reset_timeout)
        parts, error = [], None
        for actor, (kind, value) in zip(self._actors, outcomes, strict=True):
            restarted = kind == FAILED
            if restarted:
                value = self._restart(actor, value, "reset", lambda a: mine(a)[0], mine(actor)[1])
            elif kind == ENV_ERROR:
                error = error or self._env_error(actor, value)
                continue
            obs, infos = value
            for i, info in zip(actor.envs, infos, strict=True):
                self.reset_infos[i] = {**info, "env_restarted": True} if restarted else info
            parts.append((actor, obs))
        if error is not None:
            raise error
        self._reset_seeds()
        self._reset_options()
        self._last_obs = self._joined(parts)
        return self._last_obs

    def step_async(self, actions: np.ndarray) -> None:
        for actor in self._actors:
            actor.channel.call("step", actions[actor.envs.start : actor.envs.stop])
        self._deadline = self._deadline_in(self.step_timeout)
        self.waiting = True

    def step_wait(self) -> VecEnvStepReturn:
        outcomes = [actor.channel.result(self._deadline, self.step_timeout) for actor in self._actors]
        self.waiting = False
        obs_parts, rewards, dones, error = [], [], [], None
        infos: list[dict[str, Any]] = []
        for actor, (kind, value) in zip(self._actors, outcomes, strict=True):
            if kind == ENV_ERROR:
                error = error or self._env_error(actor, value)
                continue
            if kind == FAILED:
                value = self._restarted_step(actor, value)
            else:
                actor.failures = 0
            obs, actor_rewards, actor_dones, actor_infos, reset_infos = value
            for local, info in reset_infos.items():
                self.reset_infos[actor.envs.start + local] = info
            obs_parts.append((actor, obs))
            rewards.append(actor_rewards)
            dones.append(actor_dones)
            infos.extend(_writable(info) for info in actor_infos)
        if error is not None:
            raise error
        self._last_obs = self._joined(obs_parts)
        return self._last_obs, np.concatenate(rewards), np.concatenate(dones), infos

    def _restarted_step(self, actor: _Actor, cause: BaseException) -> tuple[Any, np.ndarray, np.ndarray, list, dict]:
        """The step result of a replaced actor's envs: each ends its episode as truncated, a new one starts."""
        n = len(actor.envs)
        obs, reset_infos = self._restart(actor, cause, "step", self._restart_seeds, [{}] * n)
        infos = [
            {
                "env_restarted": True,
                "env_error": describe(cause),
                "restart_count": actor.restarts,
                "TimeLimit.truncated": True,
                "terminal_observation": take(self._last_obs, i, self.observation_space),
            }
            for i in actor.envs
        ]
        new_episodes = {local: {**info, "env_restarted": True} for local, info in enumerate(reset_infos)}
        return obs, np.zeros(n), np.ones(n, dtype=bool), infos, new_episodes

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        import ray

        if ray.is_initialized():
            live = [a for a in self._actors if a.channel is not None]
            for actor in live:  # every env closes at once (a pending step is answered first)
                actor.channel.call("close")
            deadline = self._deadline_in(self.close_timeout)
            for actor in live:
                actor.channel.result(deadline)
        self._kill_all()
        self.waiting = False
        self._release()

    def _call(self, method: str, indices: VecEnvIndices, *args: Any) -> list[Any]:
        """``EnvHost.<method>(targets, *args)`` on the actors of ``indices``, results in the order of ``indices``,
        waiting at most ``call_timeout`` seconds."""
        targets = [int(i) for i in self._get_indices(indices)]
        for i in targets:
            if not -self.num_envs <= i < self.num_envs:
                raise IndexError(f"env index {i} out of range for {self.num_envs} envs")
        per_actor: dict[int, list[tuple[int, int]]] = {}
        for position, i in enumerate(targets):
            i %= self.num_envs
            per_actor.setdefault(i // self.envs_per_actor, []).append((position, i % self.envs_per_actor))
        for k, pairs in per_actor.items():
            self._actors[k].channel.call(method, [local for _, local in pairs], *args)
        deadline = self._deadline_in(self.call_timeout)
        # every reply is read (no stale one): an actor that does not answer in time is killed
        outcomes = {k: self._actors[k].channel.result(deadline, self.call_timeout) for k in per_actor}
        out: list[Any] = [None] * len(targets)
        error: BaseException | None = None
        for k, pairs in per_actor.items():
            actor, (kind, value) = self._actors[k], outcomes[k]
            if kind == FAILED:
                self._kill(actor)
                actor.channel = LostChannel(value)
                error = error or RuntimeError(
                    f"{actor.name()} did not answer {method} ({describe(value)}); it is replaced at the next step or reset"
                )
            elif kind == ENV_ERROR:
                error = error or self._env_error(actor, value)
            else:
                for (position, _), result in zip(pairs, value, strict=True):
                    out[position] = _writable(result)
        if error is not None:
            raise error
        return out

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        return self._call("env_method", indices, method_name, method_args, method_kwargs)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return self._call("get_attr", indices, attr_name)

    def has_attr(self, attr_name: str) -> bool:
        """Whether every env has ``attr_name`` (through its wrappers), asked on the actors: unlike SB3's default, the
        attribute itself (a bound method of an env, say ``action_masks``) is never pickled back."""
        return all(self._call("has_attr", None, attr_name))

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._call("set_attr", indices, attr_name, value)

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return self._call("env_is_wrapped", indices, wrapper_class)

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            warnings.warn(
                f"The render mode is {self.render_mode}, but this method assumes it is `rgb_array` to obtain images."
            )
            return [None for _ in range(self.num_envs)]
        return self._call("get_images", None)
