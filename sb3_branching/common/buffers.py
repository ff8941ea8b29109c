"""
Replay storage for the value-based branching algorithms (thesis 3.1, 3.2, 4.3.1).

* :class:`~sb3_branching.common.sum_tree.SumTree` (its own module): batched priority updates and stratified
  sampling, compiled with numba (numpy fallback).
* :class:`PrioritizedReplayBuffer`: a Stable-Baselines3 ``ReplayBuffer`` with proportional prioritisation
  (Schaul et al. 2016) and an optional lazy frame-stack storage for pixel observations that stores every frame
  once and rebuilds the stacks at sample time.

Leaf layout (shared by the tree, ``samples.indices`` and :meth:`PrioritizedReplayBuffer.update_priorities`): the
transition stored at row ``r`` for environment ``e`` is leaf ``r * n_envs + e``. Everything that maps leaves to
storage goes through :meth:`PrioritizedReplayBuffer._leaves_to_storage`, and the priority bonus of a leaf through
:meth:`PrioritizedReplayBuffer._priority_bonus`, so that permanent demonstration entries (DQfD: their own segment of
leaves that is never overwritten, with their own ``eps_demo`` bonus) can be added as a further leaf segment.

**Demonstrations** (DQfD, thesis 3.3): :meth:`PrioritizedReplayBuffer.set_demonstrations` stores demonstration
transitions in a separate, permanent storage whose leaves follow the agent's leaves in the same sum tree (leaf
``n_agent_leaves + i`` is demonstration ``i``), so agent data ring-buffers around them and never overwrites them, and
prioritized sampling draws mixed batches. **n-step returns** (``n_step > 1``): every batch also carries the n-step
return of each transition within its episode (:class:`NStepSamples`).
"""

from __future__ import annotations

import warnings
from typing import Any, Hashable, NamedTuple, Sequence

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer, ReplayBuffer
from stable_baselines3.common.preprocessing import get_obs_shape, is_image_space, is_image_space_channels_first
from stable_baselines3.common.vec_env import VecNormalize

from sb3_branching.common.sum_tree import SumTree

__all__ = ["NStepSamples", "PrioritizedReplayBuffer", "PrioritizedReplayBufferSamples", "SumTree", "n_step_windows"]


class NStepSamples(NamedTuple):
    """
    The n-step part of a batch: ``R = sum_{k<m} gamma^k r_{t+k}`` over the ``m <= n`` transitions of the window that
    belong to the episode (the window stops after a done, at an episode break, and at the newest transition).

    :param rewards: n-step returns ``R`` ``(batch, 1)``
    :param next_observations: the next observation of the window's last transition (``s_{t+m}``)
    :param dones: ``1`` when the window ends with a true termination (no bootstrap), ``(batch, 1)``
    :param discounts: ``gamma^m`` ``(batch, 1)``
    """

    rewards: th.Tensor
    next_observations: th.Tensor | dict[str, th.Tensor]
    dones: th.Tensor
    discounts: th.Tensor


def n_step_windows(
    rewards: np.ndarray, ends: np.ndarray, valid: np.ndarray, gamma: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    n-step returns of windows of transitions, vectorised over the batch: column ``k`` of each array describes the
    ``k``-th transition of the window (``k = 0`` is the sampled one). A window holds its transitions up to and
    including the first one that ends the episode, and only valid ones (``valid`` must be a prefix per row).

    :param rewards: ``(batch, n)`` rewards
    :param ends: ``(batch, n)`` ``True`` where a transition ends its episode (done, or an episode break)
    :param valid: ``(batch, n)`` ``True`` where the transition exists (``valid[:, 0]`` must be ``True``)
    :param gamma: discount
    :return: the returns ``sum_{k<m} gamma^k r_{t+k}``, the window lengths ``m`` and ``gamma^m``
    """
    ends = np.asarray(ends, dtype=bool)
    before = np.zeros_like(ends)
    before[:, 1:] = np.cumsum(ends[:, :-1], axis=1) > 0  # an earlier transition of the window ended the episode
    active = np.asarray(valid, dtype=bool) & ~before
    powers = np.power(float(gamma), np.arange(rewards.shape[1], dtype=np.float64))
    returns = (np.where(active, rewards, 0.0) * powers).sum(axis=1)
    length = active.sum(axis=1)
    return returns, length, np.power(float(gamma), length.astype(np.float64))


class PrioritizedReplayBufferSamples(NamedTuple):
    """
    A sampled batch. The first six fields are those of SB3's ``ReplayBufferSamples`` (same order), so stock
    algorithms read it unchanged.

    :param observations: observations (a dict of tensors for Dict observation spaces)
    :param actions: actions as stored
    :param next_observations: next observations
    :param dones: ``1`` for true terminations (timeouts bootstrap and give ``0``), shape ``(batch, 1)``
    :param rewards: rewards, shape ``(batch, 1)``
    :param discounts: per-sample discount (n-step returns), ``None`` for 1-step transitions
    :param weights: importance-sampling weights ``(batch, 1)`` (max-normalised), ``None`` for uniform replay
    :param indices: leaf ids of the sampled transitions, to pass to ``update_priorities``
    :param is_demo: ``1`` for demonstration transitions ``(batch, 1)``; ``None`` when the buffer has none
    :param n_step: the n-step returns (:class:`NStepSamples`) when the buffer has ``n_step > 1``
    """

    observations: th.Tensor | dict[str, th.Tensor]
    actions: th.Tensor
    next_observations: th.Tensor | dict[str, th.Tensor]
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None = None
    weights: th.Tensor | None = None
    indices: np.ndarray | None = None
    is_demo: th.Tensor | None = None
    n_step: NStepSamples | None = None


def _stack_axis(space: spaces.Box) -> int:
    """Axis VecFrameStack stacks on, as seen after SB3's VecTransposeImage: channels of images, else the last."""
    if is_image_space(space, check_channels=False) and is_image_space_channels_first(space):
        return 0
    return len(space.shape) - 1


class PrioritizedReplayBuffer(ReplayBuffer):
    """
    Proportional prioritized replay (Schaul et al. 2016; thesis 3.1) as a Stable-Baselines3 ``ReplayBuffer``.

    * ``P(i) = p_i^alpha / sum_k p_k^alpha``; new transitions get the largest priority seen so far; after a
      gradient step ``update_priorities(indices, td_errors)`` sets ``p_i = sum_d |delta_d| + priority_eps``
      (eq. 3.2.6; a 1-D ``td_errors`` is one error per transition).
    * Importance weights ``w_i = (N P(i))^-beta / max_j (N P(j))^-beta`` (normalised by the buffer-wide maximum);
      :meth:`anneal_beta` moves ``beta`` from its initial value to ``final_beta`` (BDQ calls it with the training
      progress). Stock SB3 algorithms (``DQN(..., replay_buffer_class=PrioritizedReplayBuffer)``) read the batch
      unchanged; without calls to ``update_priorities`` every transition keeps the same priority.
    * ``prioritized=False``: uniform replay over the valid transitions (``weights`` is ``None``), same storage.
    * Box, Discrete, MultiDiscrete, MultiBinary and Dict observations; any ``n_envs``; ``optimize_memory_usage``
      (next observations read from the following row, as in SB3, so it needs ``handle_timeout_termination=False``
      unless every key uses the lazy frame storage, which keeps true final observations).

    **Stacked pixel frames** (``frame_stack=k``, thesis: 4 x 64x64x3 frames, buffer 1e6). Stacking in the env with
    ``VecFrameStack(venv, k)`` and storing obs and next_obs keeps every frame ``2k`` times (~98 GB for 1e6
    transitions). With ``frame_stack=k`` the buffer keeps the newest frame of each observation once in a frame ring
    and rebuilds both stacks at sample time, exactly as VecFrameStack produced them (zeros before the first frame of
    an episode, true final frames at terminations and timeouts): 1e6 transitions of 4 x 64x64x3 take about
    ``1.05e6 * 12288`` bytes (~12.9 GB). Enable it with::

        env = VecFrameStack(make_vec_env(...), n_stack=4)
        model = BDQ("CnnPolicy", env, replay_buffer_kwargs=dict(frame_stack=4))

    The stacking axis is the channel axis of image keys (after SB3's automatic ``VecTransposeImage``) and the last
    axis otherwise (``frame_stack_axis`` overrides). The frame ring holds ``frame_capacity`` frames per env (default
    ``1.05 * rows + 2k``); an episode of length ``L`` uses ``L + 1`` frames, so with episodes shorter than ~20 steps
    the oldest transitions expire (priority 0) before their row is overwritten. Observations are checked on the way
    in: an observation that does not continue the previous transition starts a new episode and must carry
    VecFrameStack's zero padding.

    :param buffer_size: total number of transitions (split over ``n_envs`` as in SB3)
    :param observation_space: observation space
    :param action_space: action space
    :param device: torch device of the sampled tensors
    :param n_envs: number of parallel environments
    :param optimize_memory_usage: store each (non-lazy) observation once (next observation = following row)
    :param handle_timeout_termination: timeouts (``TimeLimit.truncated``) bootstrap
    :param alpha: prioritisation exponent (0 = uniform probabilities)
    :param beta: initial importance-sampling exponent
    :param final_beta: importance-sampling exponent at the end of :meth:`anneal_beta`
    :param priority_eps: priority bonus added to ``sum_d |delta_d|`` (thesis: 1e-4)
    :param prioritized: ``False`` for uniform replay with the same storage
    :param frame_stack: number of stacked frames ``k`` in the observations; ``k > 1`` enables the lazy storage
    :param frame_stack_keys: Dict observations: the keys stacked by VecFrameStack (default: every key)
    :param frame_stack_axis: stacking axis of the observation (an int, or a ``{key: axis}`` mapping)
    :param frame_capacity: frames kept per env by the lazy storage (default ``rows + rows // 20 + 2k``, at least
        ``2k + 2``)
    :param tree_fanout: children per sum-tree node (default: :class:`~sb3_branching.common.sum_tree.SumTree`'s)
    :param tree_backend: ``"numba"`` (compiled kernels), ``"numpy"`` or ``None`` (numba when it works)
    :param demo_priority_eps: priority bonus of demonstration transitions (DQfD ``eps_d``, thesis: 0.01); the agent's
        is ``priority_eps`` (``eps_a``)
    :param n_step: ``n > 1``: batches also carry n-step returns (``samples.n_step``), computed at sample time
        within episodes for agent data and once for demonstrations
    :param gamma: discount of the n-step returns

    **Demonstrations** (DQfD): :meth:`set_demonstrations` stores transitions permanently, outside the agent's ring:
    they are sampled with the agent's data (their own leaves of the sum tree, bonus ``demo_priority_eps``) and never
    overwritten. Observations are given as the env produces them (one frame, channel-last images); they are brought
    to this buffer's observation space at sample time: transposed to channel-first when the space is
    (``VecTransposeImage``) and stacked ``k`` deep within their episode (zeros before its first frame, as
    ``VecFrameStack``) when the space holds ``k`` frames, each frame stored once. Demonstration ``dones`` are treated as
    terminations. :meth:`sample_demonstrations` samples them alone (DQfD pretraining).
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        alpha: float = 0.6,
        beta: float = 0.4,
        final_beta: float = 1.0,
        priority_eps: float = 1e-4,
        prioritized: bool = True,
        frame_stack: int = 1,
        frame_stack_keys: Sequence[str] | None = None,
        frame_stack_axis: int | dict[str, int] | None = None,
        frame_capacity: int | None = None,
        tree_fanout: int | None = None,
        tree_backend: str | None = None,
        demo_priority_eps: float = 0.01,
        n_step: int = 1,
        gamma: float = 0.99,
    ):
        self._check_arguments(buffer_size, n_envs, alpha, beta, final_beta, priority_eps, frame_stack)
        if not (np.isfinite(demo_priority_eps) and demo_priority_eps > 0):
            raise ValueError(f"PrioritizedReplayBuffer: demo_priority_eps must be > 0, got {demo_priority_eps}")
        if isinstance(n_step, bool) or int(n_step) != n_step or n_step < 1:
            raise ValueError(f"PrioritizedReplayBuffer: n_step must be an int >= 1, got {n_step!r}")
        if not 0.0 <= float(gamma) <= 1.0:
            raise ValueError(f"PrioritizedReplayBuffer: gamma must be in [0, 1], got {gamma}")
        self.demo_priority_eps = float(demo_priority_eps)
        self.n_step = int(n_step)
        self.gamma = float(gamma)
        BaseBuffer.__init__(self, buffer_size, observation_space, action_space, device, n_envs=n_envs)
        self.buffer_size = max(int(buffer_size) // int(n_envs), 1)
        self.optimize_memory_usage = bool(optimize_memory_usage)
        self.handle_timeout_termination = bool(handle_timeout_termination)
        self.alpha = float(alpha)
        self.initial_beta = float(beta)
        self.beta = float(beta)
        self.final_beta = float(final_beta)
        self.priority_eps = float(priority_eps)
        self.prioritized = bool(prioritized)
        self.frame_stack = int(frame_stack)
        self.max_priority = 1.0

        self._dict_obs = isinstance(observation_space, spaces.Dict)
        subspaces: dict[Hashable, spaces.Space] = (
            dict(observation_space.spaces) if self._dict_obs else {None: observation_space}
        )  # type: ignore[attr-defined]
        self._shapes: dict[Hashable, tuple[int, ...]] = {key: tuple(get_obs_shape(sub)) for key, sub in subspaces.items()}  # type: ignore[arg-type]
        self._lazy_keys: list[Hashable] = []
        if self.frame_stack > 1:
            self._lazy_keys = self._select_lazy_keys(subspaces, frame_stack_keys)
        elif frame_stack_keys is not None:
            raise ValueError("PrioritizedReplayBuffer: frame_stack_keys needs frame_stack > 1")
        self._full_keys = [key for key in subspaces if key not in self._lazy_keys]
        if self.optimize_memory_usage and self._full_keys and max(int(buffer_size) // int(n_envs), 1) < 2:
            raise ValueError(
                "PrioritizedReplayBuffer: optimize_memory_usage needs at least 2 rows (buffer_size >= 2 * n_envs)"
            )
        if self.optimize_memory_usage and self.handle_timeout_termination and self._full_keys:
            raise ValueError(
                "PrioritizedReplayBuffer does not support optimize_memory_usage = True "
                "and handle_timeout_termination = True simultaneously (the final observation of a timeout would be "
                "overwritten); pass handle_timeout_termination=False, or use the lazy frame storage (frame_stack)."
            )
        rows, n = self.buffer_size, self.n_envs
        dtypes = {key: sub.dtype for key, sub in subspaces.items()}
        self._obs = {key: np.zeros((rows, n, *self._shapes[key]), dtype=dtypes[key]) for key in self._full_keys}
        self._next_obs = (
            {}
            if self.optimize_memory_usage
            else {key: np.zeros((rows, n, *self._shapes[key]), dtype=dtypes[key]) for key in self._full_keys}
        )
        self.actions = np.zeros((rows, n, self.action_dim), dtype=self._maybe_cast_dtype(action_space.dtype))
        self.rewards = np.zeros((rows, n), dtype=np.float32)
        self.dones = np.zeros((rows, n), dtype=np.float32)
        self.timeouts = np.zeros((rows, n), dtype=np.float32)
        # episode breaks without a done (the env was reset between two learn() calls): n-step windows stop there
        self._breaks = np.zeros((rows, n), dtype=bool)
        self._n_adds = 0

        self._init_frames(subspaces, frame_stack_axis, frame_capacity)
        index_rows = rows if self._lazy_keys else 0
        self._newest = np.zeros((index_rows, n), dtype=np.int64)  # absolute id of the newest frame of each obs stack
        self._nvalid = np.zeros((index_rows, n), dtype=np.int16)  # frames of the obs stack that belong to its episode
        self._frame_total = np.zeros(n, dtype=np.int64)
        self._next_nvalid = np.zeros(n, dtype=np.int16)
        self._episode_start = np.ones(n, dtype=bool)
        self._dead_upto = np.zeros(n, dtype=np.int64)  # per env: rows added before this count have expired

        self.n_agent_leaves = rows * n
        self.tree = SumTree(rows * n, fanout=tree_fanout, backend=tree_backend) if self.prioritized else None
        self._demo: _DemoStorage | None = None
        self._warn_if_too_large()

    # --- construction helpers ------------------------------------------------------------------------------------
    @staticmethod
    def _check_arguments(
        buffer_size: int, n_envs: int, alpha: float, beta: float, final_beta: float, priority_eps: float, frame_stack: int
    ) -> None:
        if int(buffer_size) < 1:
            raise ValueError(f"PrioritizedReplayBuffer: buffer_size must be >= 1, got {buffer_size}")
        if int(n_envs) < 1:
            raise ValueError(f"PrioritizedReplayBuffer: n_envs must be >= 1, got {n_envs}")
        if not (np.isfinite(alpha) and alpha >= 0):
            raise ValueError(f"PrioritizedReplayBuffer: alpha must be a finite number >= 0, got {alpha}")
        for name, value in (("beta", beta), ("final_beta", final_beta)):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"PrioritizedReplayBuffer: {name} must be a finite number >= 0, got {value}")
        if not (np.isfinite(priority_eps) and priority_eps > 0):
            raise ValueError(f"PrioritizedReplayBuffer: priority_eps must be > 0, got {priority_eps}")
        if isinstance(frame_stack, bool) or int(frame_stack) != frame_stack or frame_stack < 1:
            raise ValueError(f"PrioritizedReplayBuffer: frame_stack must be an int >= 1, got {frame_stack!r}")

    def _init_frames(
        self,
        subspaces: dict[Hashable, spaces.Space],
        frame_stack_axis: int | dict[str, int] | None,
        frame_capacity: int | None,
    ) -> None:
        """Lazy frame storage: one frame ring per stacked key (the bookkeeping is shared by the keys)."""
        rows, n = self.buffer_size, self.n_envs
        self._frames: dict[Hashable, np.ndarray] = {}
        self._frame_axis: dict[Hashable, int] = {}
        self._frame_channels: dict[Hashable, int] = {}
        if self._lazy_keys:
            k = self.frame_stack
            default = max(rows + rows // 20 + 2 * k, 2 * k + 2)  # a 1-row buffer (loading a model to play it) works too
            self.frame_capacity = int(frame_capacity) if frame_capacity is not None else default
            if self.frame_capacity < 2 * k + 2:
                raise ValueError(
                    f"PrioritizedReplayBuffer: frame_capacity must be >= 2 * frame_stack + 2, got {frame_capacity}"
                )
            for key in self._lazy_keys:
                shape = self._shapes[key]
                axis = self._axis_for(key, subspaces[key], frame_stack_axis)
                if shape[axis] % k != 0:
                    raise ValueError(
                        f"PrioritizedReplayBuffer: observation{'' if key is None else f' key {key!r}'} of shape {shape} "
                        f"cannot hold frame_stack={k} frames on axis {axis} ({shape[axis]} is not a multiple of {k})"
                    )
                channels = shape[axis] // k
                frame_shape = (*shape[:axis], channels, *shape[axis + 1 :])
                self._frame_axis[key] = axis
                self._frame_channels[key] = channels
                self._frames[key] = np.zeros((self.frame_capacity, n, *frame_shape), dtype=subspaces[key].dtype)
            self._last_next = {key: np.zeros((n, *self._shapes[key]), dtype=subspaces[key].dtype) for key in self._lazy_keys}
        else:
            self.frame_capacity = 0
            self._last_next = {}

    def _select_lazy_keys(self, subspaces: dict[Hashable, spaces.Space], keys: Sequence[str] | None) -> list[Hashable]:
        if not self._dict_obs:
            if keys is not None:
                raise ValueError("PrioritizedReplayBuffer: frame_stack_keys only applies to Dict observation spaces")
            selected: list[Hashable] = [None]
        else:
            selected = list(subspaces) if keys is None else list(keys)
            unknown = [key for key in selected if key not in subspaces]
            if unknown:
                raise ValueError(
                    f"PrioritizedReplayBuffer: frame_stack_keys {unknown} are not observation keys {list(subspaces)}"
                )
        for key in selected:
            if not isinstance(subspaces[key], spaces.Box):
                raise ValueError(
                    f"PrioritizedReplayBuffer: frame_stack needs Box observations (as VecFrameStack), "
                    f"got {subspaces[key]}{'' if key is None else f' for key {key!r}'}"
                )
        return selected

    @staticmethod
    def _axis_for(key: Hashable, space: spaces.Box, frame_stack_axis: int | dict[str, int] | None) -> int:
        ndim = len(space.shape)
        axis: int | None
        if isinstance(frame_stack_axis, dict):
            axis = frame_stack_axis.get(key)  # type: ignore[arg-type]
        else:
            axis = frame_stack_axis
        if axis is None:
            return _stack_axis(space)
        if not -ndim <= int(axis) < ndim:
            raise ValueError(f"PrioritizedReplayBuffer: frame_stack_axis {axis} is out of range for shape {space.shape}")
        return int(axis) % ndim

    def _warn_if_too_large(self) -> None:
        arrays = [*self._obs.values(), *self._next_obs.values(), *self._frames.values(), self.actions]
        total = sum(a.nbytes for a in arrays) + 4 * self.rewards.nbytes
        available = None
        try:
            import psutil

            available = psutil.virtual_memory().available
        except ImportError:
            try:
                with open("/proc/meminfo") as fh:
                    for line in fh:
                        if line.startswith("MemAvailable:"):
                            available = int(line.split()[1]) * 1024
            except OSError:
                pass
        if available is not None and total > available:
            warnings.warn(
                "This system does not have apparently enough memory to store the complete "
                f"replay buffer {total / 1e9:.2f}GB > {available / 1e9:.2f}GB"
            )

    @property
    def lazy_frames(self) -> bool:
        """Whether the lazy frame-stack storage is used."""
        return bool(self._lazy_keys)

    def nbytes(self) -> int:
        """Bytes allocated for the stored data (observations, frames, actions, rewards, flags, index and tree)."""
        arrays = [*self._obs.values(), *self._next_obs.values(), *self._frames.values(), self.actions, self.rewards]
        arrays += [self.dones, self.timeouts, self._newest, self._nvalid]
        total = sum(a.nbytes for a in arrays)
        if self.tree is not None:
            total += self.tree.nbytes
        if self._demo is not None:
            total += self._demo.nbytes()
        return int(total)

    # --- adding ----------------------------------------------------------------------------------------------------
    def _as_batch(self, obs: Any, key: Hashable) -> np.ndarray:
        value = obs[key] if self._dict_obs else obs
        return np.asarray(value).reshape((self.n_envs, *self._shapes[key]))

    def add(
        self,
        obs: np.ndarray | dict[str, np.ndarray],
        next_obs: np.ndarray | dict[str, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        pos = self.pos
        for key in self._full_keys:
            self._obs[key][pos] = self._as_batch(obs, key)
            if self.optimize_memory_usage:
                self._obs[key][(pos + 1) % self.buffer_size] = self._as_batch(next_obs, key)
            else:
                self._next_obs[key][pos] = self._as_batch(next_obs, key)
        if self._lazy_keys:
            self._add_frames(pos, obs, next_obs, done)
        self.actions[pos] = np.asarray(action).reshape((self.n_envs, self.action_dim))
        self.rewards[pos] = np.asarray(reward)
        self._breaks[pos] = False
        self.dones[pos] = np.asarray(done)
        if self.handle_timeout_termination:
            self.timeouts[pos] = np.array([info.get("TimeLimit.truncated", False) for info in infos])
        self._n_adds += 1
        self.pos += 1
        if self.pos == self.buffer_size:
            self.full = True
            self.pos = 0
        expired = self._expire_rows() if self._lazy_keys else None
        if self.tree is not None:
            envs = np.arange(self.n_envs)
            leaves = [pos * self.n_envs + envs]
            values = [np.full(self.n_envs, self.max_priority**self.alpha)]
            if self.optimize_memory_usage and self._full_keys and self.full:
                # The oldest row's observation has just been overwritten by this next observation.
                leaves.append(self.pos * self.n_envs + envs)
                values.append(np.zeros(self.n_envs))
            if expired is not None and expired.size:
                leaves.append(expired)
                values.append(np.zeros(expired.size))
            self.tree.update(np.concatenate(leaves), np.concatenate(values))

    def _newest_slice(self, key: Hashable) -> tuple[slice, ...]:
        axis, c = self._frame_axis[key], self._frame_channels[key]
        return (slice(None),) * (1 + axis) + (slice(self._shapes[key][axis] - c, None),)

    def _older_slice(self, key: Hashable) -> tuple[slice, ...]:
        axis, c = self._frame_axis[key], self._frame_channels[key]
        return (slice(None),) * (1 + axis) + (slice(0, self._shapes[key][axis] - c),)

    def _add_frames(self, pos: int, obs: Any, next_obs: Any, done: np.ndarray) -> None:
        n, k, cap = self.n_envs, self.frame_stack, self.frame_capacity
        envs = np.arange(n)
        start = self._episode_start.copy()
        batches = {key: self._as_batch(obs, key) for key in self._lazy_keys}
        cont = np.flatnonzero(~start)
        if cont.size:
            # An observation that does not continue the previous transition begins a new episode (e.g. after an env
            # reset between two learn() calls).
            for key, o in batches.items():
                same = (o[cont] == self._last_next[key][cont]).reshape(cont.size, -1).all(axis=1)
                start[cont[~same]] = True
        begin = np.flatnonzero(start)
        if begin.size:
            for key, o in batches.items():
                older = o[begin][self._older_slice(key)]
                if np.any(older):
                    raise ValueError(
                        f"PrioritizedReplayBuffer(frame_stack={k}): the first observation of an episode"
                        f"{'' if key is None else f' (key {key!r})'} has non-zero frames before its newest one. The lazy "
                        "frame storage rebuilds stacks the way VecFrameStack makes them (zeros before the first frame "
                        "of an episode); stack frames with VecFrameStack, or use frame_stack=1."
                    )
                slot = self._frame_total[begin] % cap
                self._frames[key][slot, begin] = o[begin][self._newest_slice(key)]
            self._frame_total[begin] += 1
        nvalid = np.where(start, 1, self._next_nvalid).astype(np.int16)
        self._newest[pos] = self._frame_total - 1
        self._nvalid[pos] = nvalid
        slot = self._frame_total % cap
        for key in self._lazy_keys:
            nxt = self._as_batch(next_obs, key)
            self._frames[key][slot, envs] = nxt[self._newest_slice(key)]
            self._last_next[key][:] = nxt
        self._frame_total += 1
        self._next_nvalid = np.minimum(nvalid + 1, k).astype(np.int16)
        self._episode_start = np.asarray(done, dtype=bool).reshape(n).copy()

    def _expire_rows(self) -> np.ndarray:
        """Rows whose oldest frame has left the frame ring (a prefix in age order per env): mark and return leaves."""
        limit = self._frame_total - self.frame_capacity
        if np.all(limit <= 0):
            return np.zeros(0, dtype=np.int64)
        envs = np.arange(self.n_envs)
        start = np.maximum(self._dead_upto, self._n_adds - self.buffer_size)
        expired = []
        while True:
            rows = start % self.buffer_size
            oldest = self._newest[rows, envs] - self._nvalid[rows, envs] + 1
            dead = (start < self._n_adds) & (oldest < limit)
            if not dead.any():
                break
            e = np.flatnonzero(dead)
            expired.append(rows[e] * self.n_envs + e)
            start[e] += 1
        self._dead_upto = start
        return np.concatenate(expired) if expired else np.zeros(0, dtype=np.int64)

    # --- sampling --------------------------------------------------------------------------------------------------
    def _alive_start(self) -> np.ndarray:
        """Per env, the add count of the oldest transition that can be sampled."""
        first = self._n_adds - self.buffer_size
        if self.optimize_memory_usage and self._full_keys and self.full:
            first += 1
        return np.maximum(self._dead_upto, max(first, 0))

    def _leaves_to_storage(self, leaves: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Agent leaves -> (rows, envs) of the ring storage."""
        return leaves // self.n_envs, leaves % self.n_envs

    def _priority_bonus(self, leaves: np.ndarray) -> np.ndarray | float:
        """The ``eps`` added to the priority of each leaf: ``demo_priority_eps`` for demonstration leaves."""
        if self._demo is None:
            return self.priority_eps
        return np.where(leaves >= self.n_agent_leaves, self.demo_priority_eps, self.priority_eps)

    def _sample_uniform(self, batch_size: int) -> np.ndarray:
        start = self._alive_start()
        counts = self._n_adds - start
        total = int(counts.sum())
        n_demo = 0 if self._demo is None else len(self._demo)
        if total + n_demo <= 0:
            raise ValueError("PrioritizedReplayBuffer.sample: the buffer holds no transition that can be sampled yet")
        if n_demo:
            flat = np.random.randint(0, total + n_demo, size=batch_size)
            leaves = np.empty(batch_size, dtype=np.int64)
            demo = flat >= total
            leaves[demo] = self.n_agent_leaves + flat[demo] - total
            agent = np.flatnonzero(~demo)
            if agent.size:
                leaves[agent] = self._uniform_agent_leaves(flat[agent], start, counts, total)
            return leaves
        return self._uniform_agent_leaves(np.random.randint(0, total, size=batch_size), start, counts, total)

    def _uniform_agent_leaves(self, flat: np.ndarray, start: np.ndarray, counts: np.ndarray, total: int) -> np.ndarray:
        if self.n_envs == 1:
            ages = start[0] + flat
            envs = np.zeros(len(flat), dtype=np.int64)
        else:
            ends = np.cumsum(counts)
            envs = np.searchsorted(ends, flat, side="right")
            ages = start[envs] + flat - (ends[envs] - counts[envs])
        return (ages % self.buffer_size) * self.n_envs + envs

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> PrioritizedReplayBufferSamples:  # type: ignore[override]
        """
        Sample a batch: proportionally to priority (stratified) or uniformly when ``prioritized=False``; agent and
        demonstration transitions alike.

        :param batch_size: number of transitions
        :param env: VecNormalize wrapper to normalise observations and rewards, as in SB3
        :return: the batch with ``weights`` and ``indices`` (leaf ids for :meth:`update_priorities`)
        """
        if int(batch_size) < 1:
            raise ValueError(f"PrioritizedReplayBuffer.sample: batch_size must be >= 1, got {batch_size}")
        weights = None
        if self.tree is not None:
            if self._n_adds == 0 and self._demo is None:
                raise ValueError("PrioritizedReplayBuffer.sample: the buffer is empty")
            leaves, p = self.tree.sample(int(batch_size))
            # w_i = (N P(i))^-beta / max_j (N P(j))^-beta = (p_i / p_min)^-beta
            weights = np.power(p * (1.0 / self.tree.min()), -self.beta)
        else:
            leaves = self._sample_uniform(int(batch_size))
        return self._samples_of_leaves(leaves, env, weights)

    def sample_demonstrations(self, batch_size: int, env: VecNormalize | None = None) -> PrioritizedReplayBufferSamples:
        """
        Sample demonstration transitions only (DQfD pretraining): proportionally to their priorities (importance
        weights normalised over the demonstrations) or uniformly when ``prioritized=False``.

        :param batch_size: number of transitions
        :param env: VecNormalize wrapper, as in :meth:`sample`
        :return: the batch (``indices`` are leaf ids for :meth:`update_priorities`)
        """
        if self._demo is None:
            raise ValueError("PrioritizedReplayBuffer.sample_demonstrations: the buffer holds no demonstrations")
        batch_size = int(batch_size)
        n_demo = len(self._demo)
        weights = None
        if self.tree is not None:
            values = self.tree.leaves[self.n_agent_leaves :]
            cumulative = np.cumsum(values)
            total = float(cumulative[-1])
            u = (np.arange(batch_size) + np.random.random(batch_size)) * (total / batch_size)
            index = np.minimum(np.searchsorted(cumulative, u, side="right"), n_demo - 1)
            p = values[index]
            weights = np.power(p * (1.0 / float(values.min())), -self.beta)
        else:
            index = np.random.randint(0, n_demo, size=batch_size)
        return self._samples_of_leaves(self.n_agent_leaves + index, env, weights)

    def _samples_of_leaves(
        self, leaves: np.ndarray, env: VecNormalize | None, weights: np.ndarray | None
    ) -> PrioritizedReplayBufferSamples:
        if self._demo is None:
            rows, envs = self._leaves_to_storage(leaves)
            return self._get_samples_at(rows, envs, env, weights=weights, leaves=leaves)
        demo = leaves >= self.n_agent_leaves
        agent_pos, demo_pos = np.flatnonzero(~demo), np.flatnonzero(demo)
        parts = []
        if agent_pos.size:
            rows, envs = self._leaves_to_storage(leaves[agent_pos])
            parts.append(self._gather(rows, envs))
        if demo_pos.size:
            parts.append(self._demo.gather(leaves[demo_pos] - self.n_agent_leaves, self.n_step, self.gamma))
        data = parts[0] if len(parts) == 1 else _merge(parts, np.argsort(np.concatenate([agent_pos, demo_pos])))
        return self._to_samples(data, env, weights, leaves, is_demo=demo)

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> PrioritizedReplayBufferSamples:  # type: ignore[override]
        """SB3 semantics: rows ``batch_inds``, each with a random env (no importance weights)."""
        envs = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        rows = np.asarray(batch_inds, dtype=np.int64)
        return self._get_samples_at(rows, envs, env, weights=None, leaves=rows * self.n_envs + envs)

    def _stacks(self, key: Hashable, rows: np.ndarray, envs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rebuild the obs and next_obs stacks of ``(rows, envs)`` from the frame ring."""
        k = self.frame_stack
        offsets = np.arange(-k + 1, 2)  # k frames of obs, then the newest frame of next_obs
        ids = self._newest[rows, envs][:, None] + offsets
        window = self._frames[key][ids % self.frame_capacity, envs[:, None]]  # (batch, k + 1, *frame_shape)
        # Frames before the episode's first frame are zeros (VecFrameStack padding); the same positions of the window
        # are padding for next_obs, whose stack holds one more episode frame.
        pad = np.arange(k + 1)[None, :] < (k - self._nvalid[rows, envs])[:, None]
        if pad.any():
            window[pad] = 0
        axis, shape = self._frame_axis[key], self._shapes[key]

        def stack(frames: np.ndarray) -> np.ndarray:
            if axis != 0:
                frames = np.moveaxis(frames, 1, 1 + axis)
            return frames.reshape((len(rows), *shape))

        return stack(window[:, :k]), stack(window[:, 1:])

    def _next_observations(self, rows: np.ndarray, envs: np.ndarray) -> dict[Hashable, np.ndarray]:
        e: np.ndarray | int = envs if self.n_envs > 1 else 0
        next_obs: dict[Hashable, np.ndarray] = {}
        for key in self._full_keys:
            if self.optimize_memory_usage:
                next_obs[key] = self._obs[key][(rows + 1) % self.buffer_size, e]
            else:
                next_obs[key] = self._next_obs[key][rows, e]
        for key in self._lazy_keys:
            next_obs[key] = self._stacks(key, rows, envs)[1]
        return next_obs

    def _gather(self, rows: np.ndarray, envs: np.ndarray) -> dict[str, Any]:
        """The stored arrays of agent transitions ``(rows, envs)`` (numpy, not normalised)."""
        obs: dict[Hashable, np.ndarray] = {}
        next_obs: dict[Hashable, np.ndarray] = {}
        # A scalar env index is a cheaper gather than an index array.
        e: np.ndarray | int = envs if self.n_envs > 1 else 0
        for key in self._full_keys:
            obs[key] = self._obs[key][rows, e]
            if self.optimize_memory_usage:
                next_obs[key] = self._obs[key][(rows + 1) % self.buffer_size, e]
            else:
                next_obs[key] = self._next_obs[key][rows, e]
        for key in self._lazy_keys:
            obs[key], next_obs[key] = self._stacks(key, rows, envs)
        dones = self.dones[rows, e]
        if self.handle_timeout_termination:
            dones = dones * (1.0 - self.timeouts[rows, e])
        data: dict[str, Any] = {
            "obs": obs,
            "next_obs": next_obs,
            "actions": self.actions[rows, e],
            "rewards": self.rewards[rows, e],
            "dones": dones,
        }
        if self.n_step > 1:
            data.update(self._agent_n_step(rows, envs))
        return data

    def _agent_n_step(self, rows: np.ndarray, envs: np.ndarray) -> dict[str, Any]:
        """n-step windows of agent transitions: within the episode, never past the newest transition."""
        size, k = self.buffer_size, np.arange(self.n_step)
        ahead = (self.pos - 1 - rows) % size  # transitions of the same env added after each row
        window = (rows[:, None] + k) % size
        e = envs[:, None] if self.n_envs > 1 else 0
        ends = (self.dones[window, e] > 0) | self._breaks[window, e]
        returns, length, discount = n_step_windows(self.rewards[window, e], ends, k <= ahead[:, None], self.gamma)
        last_rows = (rows + length - 1) % size
        e1: np.ndarray | int = envs if self.n_envs > 1 else 0
        terminal = self.dones[last_rows, e1]
        if self.handle_timeout_termination:
            terminal = terminal * (1.0 - self.timeouts[last_rows, e1])
        return {
            "n_rewards": returns,
            "n_next_obs": self._next_observations(last_rows, envs),
            "n_dones": terminal,
            "n_discounts": discount,
        }

    def _get_samples_at(
        self,
        rows: np.ndarray,
        envs: np.ndarray,
        env: VecNormalize | None = None,
        weights: np.ndarray | None = None,
        leaves: np.ndarray | None = None,
    ) -> PrioritizedReplayBufferSamples:
        return self._to_samples(self._gather(rows, envs), env, weights, leaves)

    def _obs_to_torch(self, obs: dict[Hashable, np.ndarray], env: VecNormalize | None) -> Any:
        # Every array is a fresh copy (fancy indexing), so the tensors can share its memory.
        if self._dict_obs:
            normalized = self._normalize_obs(obs, env)  # type: ignore[arg-type]
            return {key: self.to_torch(value, copy=False) for key, value in normalized.items()}  # type: ignore[union-attr]
        return self.to_torch(self._normalize_obs(obs[None], env), copy=False)  # type: ignore[arg-type]

    def _to_samples(
        self,
        data: dict[str, Any],
        env: VecNormalize | None,
        weights: np.ndarray | None,
        leaves: np.ndarray | None,
        is_demo: np.ndarray | None = None,
    ) -> PrioritizedReplayBufferSamples:
        def column(x: np.ndarray) -> th.Tensor:
            return self.to_torch(np.asarray(x, dtype=np.float32).reshape(-1, 1), copy=False)

        n_step = None
        if "n_rewards" in data:
            n_step = NStepSamples(
                rewards=column(self._normalize_reward(data["n_rewards"].reshape(-1, 1), env)),
                next_observations=self._obs_to_torch(data["n_next_obs"], env),
                dones=column(data["n_dones"]),
                discounts=column(data["n_discounts"]),
            )
        rewards = self._normalize_reward(data["rewards"].reshape(-1, 1), env)
        return PrioritizedReplayBufferSamples(
            observations=self._obs_to_torch(data["obs"], env),
            actions=self.to_torch(data["actions"], copy=False),
            next_observations=self._obs_to_torch(data["next_obs"], env),
            dones=self.to_torch(data["dones"].reshape(-1, 1), copy=False),
            rewards=self.to_torch(rewards, copy=False),
            discounts=None,
            weights=None if weights is None else self.to_torch(weights.astype(np.float32).reshape(-1, 1), copy=False),
            indices=leaves,
            is_demo=None if is_demo is None else column(is_demo),
            n_step=n_step,
        )

    # --- demonstrations --------------------------------------------------------------------------------------------
    @property
    def n_demonstrations(self) -> int:
        """Number of stored demonstration transitions."""
        return 0 if self._demo is None else len(self._demo)

    def set_demonstrations(self, demonstrations: Any) -> None:
        """
        Store demonstration transitions permanently (replacing any stored before), each with the largest priority
        seen so far. Agent data is kept.

        :param demonstrations: a :class:`~sb3_branching.Demonstrations` (actions in this buffer's action encoding,
            observations as the env produces them: see the class docstring)
        :raises ValueError: for empty demonstrations and observations or actions that do not fit this buffer
        """
        self._demo = _DemoStorage(demonstrations, self)
        if self.tree is not None:
            self._resize_tree()

    def clear_demonstrations(self) -> None:
        """Remove the stored demonstrations."""
        self._demo = None
        if self.tree is not None:
            self._resize_tree()

    def mark_episode_end(self) -> None:
        """The next transition of every env starts a new episode (n-step windows stop at the newest transition)."""
        if self._n_adds:
            self._breaks[(self.pos - 1) % self.buffer_size] = True

    def _resize_tree(self, keep_agent: bool = True) -> None:
        """A sum tree over the agent leaves plus the demonstration leaves (agent priorities kept)."""
        assert self.tree is not None
        n_demo = self.n_demonstrations
        tree = SumTree(
            self.n_agent_leaves + n_demo, fanout=self.tree.fanout, top_size=self.tree.top_size, backend=self.tree.backend
        )
        if keep_agent:
            agent = self.tree.leaves[: self.n_agent_leaves]
            alive = np.flatnonzero(agent > 0)
            tree.update(alive, agent[alive])
        if n_demo:
            tree.update(self.n_agent_leaves + np.arange(n_demo), np.full(n_demo, self.max_priority**self.alpha))
        self.tree = tree

    # --- priorities ------------------------------------------------------------------------------------------------
    def update_priorities(self, indices: np.ndarray | th.Tensor, td_errors: np.ndarray | th.Tensor) -> None:
        """
        Set the priorities of sampled transitions: ``p = sum_d |td_errors[:, d]| + priority_eps`` (eq. 3.2.6).

        Leaves that stopped being valid since they were sampled (overwritten observation, expired frames) stay at
        zero. A no-op for ``prioritized=False``.

        :param indices: leaf ids (``samples.indices``), shape ``(batch,)``
        :param td_errors: TD errors, shape ``(batch,)`` or ``(batch, n_branches)``
        """
        if self.tree is None:
            return
        if isinstance(indices, th.Tensor):
            indices = indices.detach().cpu().numpy()
        if isinstance(td_errors, th.Tensor):
            td_errors = td_errors.detach().cpu().numpy()
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        err = np.abs(np.asarray(td_errors, dtype=np.float64))
        if err.ndim == 2:
            err = err.sum(axis=1)
        elif err.ndim != 1:
            raise ValueError(f"update_priorities: td_errors must have shape (batch,) or (batch, n_branches), got {err.shape}")
        if err.shape[0] != idx.shape[0]:
            raise ValueError(f"update_priorities: {idx.shape[0]} indices but {err.shape[0]} td_errors")
        if idx.size == 0:
            return
        priorities = err + self._priority_bonus(idx)
        highest = float(priorities.max())
        if not np.isfinite(highest):  # NaN or inf anywhere shows up in the max
            raise ValueError("update_priorities: td_errors contain NaN or infinite values")
        # the tree checks the index range before it writes anything
        self.tree.update(idx, priorities**self.alpha if self.alpha != 1.0 else priorities, keep_zeros=True)
        self.max_priority = max(self.max_priority, highest)

    def priorities(self) -> np.ndarray:
        """Current priorities ``p_i`` (not raised to ``alpha``) per leaf; 0 for empty or invalid entries."""
        if self.tree is None:
            raise ValueError("priorities() needs prioritized=True")
        leaves = self.tree.leaves
        if self.alpha == 0:
            return (leaves > 0).astype(np.float64)
        return leaves ** (1.0 / self.alpha)

    def anneal_beta(self, progress: float) -> float:
        """
        Move ``beta`` linearly from its initial value (``progress=0``) to ``final_beta`` (``progress=1``).

        :param progress: fraction of training done, clipped to ``[0, 1]``
        :return: the new ``beta``
        """
        progress = min(max(float(progress), 0.0), 1.0)
        self.beta = self.initial_beta + (self.final_beta - self.initial_beta) * progress
        return self.beta

    def reset(self) -> None:
        super().reset()
        self._n_adds = 0
        self.max_priority = 1.0
        self._frame_total[:] = 0
        self._next_nvalid[:] = 0
        self._episode_start[:] = True
        self._dead_upto[:] = 0
        self._breaks[:] = False
        if self.tree is not None:
            self._resize_tree(keep_agent=False)  # demonstrations stay, with fresh priorities


def _merge(parts: list[dict[str, Any]], order: np.ndarray) -> dict[str, Any]:
    """Concatenate gathered batches (same keys) and reorder their rows by ``order``."""
    out: dict[str, Any] = {}
    for name, first in parts[0].items():
        if isinstance(first, dict):
            out[name] = {key: np.concatenate([p[name][key] for p in parts])[order] for key in first}
        else:
            out[name] = np.concatenate([p[name] for p in parts])[order]
    return out


def _demo_layout(frame: tuple[int, ...], target: tuple[int, ...]) -> tuple[int, bool] | None:
    """
    How a demonstration frame of shape ``frame`` becomes an observation of shape ``target``: ``(k, transpose)`` with
    ``k`` frames stacked on the frame's last axis (VecFrameStack) and an HWC -> CHW transpose (VecTransposeImage).
    """
    if frame == target:
        return 1, False
    if len(frame) == 3 and target == (frame[2], frame[0], frame[1]):
        return 1, True
    if len(frame) >= 1 and frame[-1] > 0 and len(target) == len(frame):
        if target[:-1] == frame[:-1] and target[-1] % frame[-1] == 0:
            return target[-1] // frame[-1], False
        if len(frame) == 3 and target[1:] == frame[:2] and target[0] % frame[2] == 0:
            return target[0] // frame[2], True
    return None


class _DemoStorage:
    """
    Demonstration transitions of a :class:`PrioritizedReplayBuffer` (observations as single frames, stacked and
    transposed on the way out, see :meth:`PrioritizedReplayBuffer.set_demonstrations`).

    :param demonstrations: the transitions
    :param buffer: the buffer they are stored in (spaces, dtypes, ``n_step`` and ``gamma``)
    """

    def __init__(self, demonstrations: Any, buffer: PrioritizedReplayBuffer):
        n = len(demonstrations)
        if n == 0:
            raise ValueError("PrioritizedReplayBuffer.set_demonstrations: the demonstrations are empty")
        actions = np.asarray(demonstrations.actions)
        if actions.reshape(n, -1).shape[1] != buffer.action_dim:
            raise ValueError(
                f"Demonstration actions have {actions.reshape(n, -1).shape[1]} dimensions, the action space "
                f"{buffer.action_space} has {buffer.action_dim}: load the demonstrations with the env the agent acts in "
                "(load_demonstrations(..., env=env), through the same wrappers, e.g. DiscretizeActions for BDQ)"
            )
        actions = actions.reshape(n, buffer.action_dim)
        if np.issubdtype(buffer.actions.dtype, np.integer):
            actions = np.rint(actions)
        self.actions = actions.astype(buffer.actions.dtype)
        self.rewards = np.asarray(demonstrations.rewards, dtype=np.float32).reshape(n)
        self.dones = np.asarray(demonstrations.dones, dtype=bool).reshape(n)
        starts = np.asarray(demonstrations.episode_starts, dtype=bool).reshape(n).copy()
        starts[0] = True
        starts[1:] |= self.dones[:-1]
        self.episode_start = np.maximum.accumulate(np.where(starts, np.arange(n), 0))
        self.ends = self.dones.copy()
        self.ends[:-1] |= starts[1:]
        self.ends[-1] = True
        self.obs: dict[Hashable, np.ndarray] = {}
        self.next_obs: dict[Hashable, np.ndarray] = {}
        self.layout: dict[Hashable, tuple[int, bool]] = {}
        self._read_observations(demonstrations, buffer)
        self.n_step = buffer.n_step
        if self.n_step > 1:
            k = np.arange(self.n_step)
            window = np.minimum(np.arange(n)[:, None] + k, n - 1)
            valid = np.arange(n)[:, None] + k < n
            returns, length, discount = n_step_windows(self.rewards[window], self.ends[window], valid, buffer.gamma)
            self.n_returns = returns.astype(np.float32)
            self.n_last = np.arange(n) + length - 1
            self.n_dones = self.dones[self.n_last].astype(np.float32)
            self.n_discounts = discount.astype(np.float32)

    def _read_observations(self, demonstrations: Any, buffer: PrioritizedReplayBuffer) -> None:
        shapes = buffer._shapes
        obs, next_obs = demonstrations.observations, demonstrations.next_observations
        if buffer._dict_obs:
            if not isinstance(obs, dict) or set(obs) != set(shapes):
                got = sorted(obs) if isinstance(obs, dict) else f"an array of shape {np.shape(obs)}"
                raise ValueError(
                    f"Demonstration observations must be a dict with the observation keys {sorted(map(str, shapes))}, "
                    f"got {got}"
                )
        elif isinstance(obs, dict):
            raise ValueError(
                f"The observation space is not a Dict, but the demonstration observations are a dict {sorted(obs)}"
            )
        subspaces = buffer.observation_space.spaces if buffer._dict_obs else {None: buffer.observation_space}  # type: ignore[attr-defined]
        for key, target in shapes.items():
            o = np.asarray(obs[key] if buffer._dict_obs else obs)
            no = np.asarray(next_obs[key] if buffer._dict_obs else next_obs)
            frame = tuple(o.shape[1:])
            layout = _demo_layout(frame, tuple(target))
            name = "" if key is None else f" (key {key!r})"
            if layout is None or no.shape != o.shape:
                raise ValueError(
                    f"Demonstration observations{name} of shape {frame} do not fit the observation space of shape "
                    f"{tuple(target)}: expected the env's own observations (the same shape, channel-last images for a "
                    "transposed space, or single frames of a VecFrameStack-ed space)"
                )
            dtype = subspaces[key].dtype
            self.obs[key] = o.astype(dtype, copy=False)
            self.next_obs[key] = no.astype(dtype, copy=False)
            self.layout[key] = layout

    def __len__(self) -> int:
        return len(self.rewards)

    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in [*self.obs.values(), *self.next_obs.values(), self.actions, self.rewards]))

    def _observations(self, index: np.ndarray, next_obs: bool) -> dict[Hashable, np.ndarray]:
        out: dict[Hashable, np.ndarray] = {}
        for key, (k, transpose) in self.layout.items():
            frames = self.obs[key]
            if k == 1:
                value = (self.next_obs[key] if next_obs else frames)[index]
            else:
                ids = index[:, None] + np.arange(-k + 1, 1)
                window = frames[np.maximum(ids, 0)]  # (batch, k, *frame)
                pad = ids < self.episode_start[index][:, None]
                if pad.any():
                    window[pad] = 0
                if next_obs:
                    window = np.concatenate([window[:, 1:], self.next_obs[key][index][:, None]], axis=1)
                window = np.moveaxis(window, 1, -2)  # (batch, ..., k, channels): VecFrameStack's order, oldest first
                value = window.reshape(*window.shape[:-2], k * window.shape[-1])
            if transpose:
                value = np.ascontiguousarray(np.moveaxis(value, -1, 1))
            out[key] = value
        return out

    def gather(self, index: np.ndarray, n_step: int, gamma: float) -> dict[str, Any]:
        """The transitions ``index`` in the layout of :meth:`PrioritizedReplayBuffer._gather`."""
        data: dict[str, Any] = {
            "obs": self._observations(index, next_obs=False),
            "next_obs": self._observations(index, next_obs=True),
            "actions": self.actions[index],
            "rewards": self.rewards[index],
            "dones": self.dones[index].astype(np.float32),
        }
        if n_step > 1:
            data.update(
                n_rewards=self.n_returns[index],
                n_next_obs=self._observations(self.n_last[index], next_obs=True),
                n_dones=self.n_dones[index],
                n_discounts=self.n_discounts[index],
            )
        return data
