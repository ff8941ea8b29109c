"""
Lazy frame-stack storage of replayed pixel observations (thesis 4.3.1: 4 stacked 64x64x3 frames, a buffer of 1e6).

Stored as SB3 stores them (obs and next_obs of every transition), ``VecFrameStack(venv, k)`` observations keep every
frame ``2k`` times: ~98 GB for 1e6 transitions of 4 x 64x64x3. :class:`LazyFrameStorage` keeps the newest frame of
each observation once, in a ring of frames per env, and rebuilds both stacks when they are read, exactly as
VecFrameStack produced them (zeros before the first frame of an episode, true final frames at terminations and
timeouts): 1e6 transitions of 4 x 64x64x3 take about ``1.05e6 * 12288`` bytes (~12.9 GB).

Reading looks like SB3's storage: :meth:`LazyFrameStorage.view` is an array-like (:class:`FrameStackView`) indexed
``[rows, envs, ...]`` like SB3's ``(buffer_size, n_envs, *obs_shape)`` arrays; a
:class:`~sb3_branching.common.buffers.PrioritizedReplayBuffer` with ``frame_stack=k`` uses two of them as its
``observations`` and ``next_observations``.

Bookkeeping: the ring of env ``e`` holds its frame number ``f`` (counted from the start) at slot ``f % frame_capacity``.
Row ``r`` records the number of the newest frame of its observation (``newest[r, e]``) and how many of its ``k`` frames
belong to its episode (``nvalid[r, e]``); its next observation is the same window moved on by one frame. The first
frame of an episode takes a slot of its own, so an episode of ``L`` transitions uses ``L + 1`` frames: with short
episodes the oldest rows expire (their oldest frame left the ring) before their row is overwritten.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first

__all__ = ["FrameStackView", "LazyFrameStorage", "stacked_spaces"]


def stacked_spaces(
    observation_space: spaces.Space, frame_stack: int, frame_stack_keys: Sequence[str] | None = None
) -> dict[str | None, spaces.Box]:
    """
    The observation spaces whose frames are stored lazily, by key (``None`` for a non-Dict observation space).

    :param observation_space: the buffer's observation space
    :param frame_stack: frames per observation ``k``; 1: none is stored lazily
    :param frame_stack_keys: Dict observations: the keys stacked by VecFrameStack (default: every key)
    :return: ``{key: space}``, empty for ``frame_stack=1``
    """
    is_dict = isinstance(observation_space, spaces.Dict)
    if frame_stack == 1:
        if frame_stack_keys is not None:
            raise ValueError("PrioritizedReplayBuffer: frame_stack_keys needs frame_stack > 1")
        return {}
    subspaces: dict[str | None, spaces.Space] = (
        dict(observation_space.spaces) if is_dict else {None: observation_space}  # type: ignore[attr-defined]
    )
    if not is_dict:
        if frame_stack_keys is not None:
            raise ValueError("PrioritizedReplayBuffer: frame_stack_keys only applies to Dict observation spaces")
        selected: list[str | None] = [None]
    else:
        selected = list(subspaces) if frame_stack_keys is None else list(frame_stack_keys)
        unknown = [key for key in selected if key not in subspaces]
        if unknown:
            raise ValueError(f"PrioritizedReplayBuffer: frame_stack_keys {unknown} are not observation keys {list(subspaces)}")
    for key in selected:
        if not isinstance(subspaces[key], spaces.Box):
            raise ValueError(
                f"PrioritizedReplayBuffer: frame_stack needs Box observations (as VecFrameStack), "
                f"got {subspaces[key]}{'' if key is None else f' for key {key!r}'}"
            )
    return {key: subspaces[key] for key in selected}  # type: ignore[misc]


def _stack_axis(key: str | None, space: spaces.Box, frame_stack_axis: int | dict[str, int] | None) -> int:
    """The stacking axis: given, else VecFrameStack's as seen after SB3's VecTransposeImage (channels of images)."""
    ndim = len(space.shape)
    axis = frame_stack_axis.get(key) if isinstance(frame_stack_axis, dict) else frame_stack_axis  # type: ignore[arg-type]
    if axis is None:
        return 0 if is_image_space(space, check_channels=False) and is_image_space_channels_first(space) else ndim - 1
    if not -ndim <= int(axis) < ndim:
        raise ValueError(f"PrioritizedReplayBuffer: frame_stack_axis {axis} is out of range for shape {space.shape}")
    return int(axis) % ndim


class LazyFrameStorage:
    """
    Stacked observations of a replay ring stored one frame each (see the module docstring); the bookkeeping is shared
    by the stacked keys of a Dict observation.

    :param stacked: the stacked observation spaces by key (:func:`stacked_spaces`)
    :param rows: rows per env of the replay storage (SB3's ``buffer_size // n_envs``)
    :param n_envs: number of environments
    :param frame_stack: frames per observation ``k``
    :param frame_stack_axis: stacking axis (an int, or a ``{key: axis}`` mapping); default: the channel axis of
        channel-first images (after SB3's VecTransposeImage), else the last axis
    :param frame_capacity: frames kept per env (default ``rows + rows // 20 + 2k``, at least ``2k + 2``)
    """

    def __init__(
        self,
        stacked: dict[str | None, spaces.Box],
        rows: int,
        n_envs: int,
        frame_stack: int,
        frame_stack_axis: int | dict[str, int] | None = None,
        frame_capacity: int | None = None,
    ):
        k = self.frame_stack = int(frame_stack)
        default = max(rows + rows // 20 + 2 * k, 2 * k + 2)  # a 1-row buffer (loading a model to play it) works too
        self.frame_capacity = int(frame_capacity) if frame_capacity is not None else default
        if self.frame_capacity < 2 * k + 2:
            raise ValueError(f"PrioritizedReplayBuffer: frame_capacity must be >= 2 * frame_stack + 2, got {frame_capacity}")
        self.rows, self.n_envs = int(rows), int(n_envs)
        self.shapes: dict[str | None, tuple[int, ...]] = {}
        self.axis: dict[str | None, int] = {}
        self.channels: dict[str | None, int] = {}
        self.frames: dict[str | None, np.ndarray] = {}
        self.last_next: dict[str | None, np.ndarray] = {}  # per env: the last next observation (does the next continue?)
        for key, space in stacked.items():
            shape = tuple(space.shape)
            axis = _stack_axis(key, space, frame_stack_axis)
            if shape[axis] % k != 0:
                raise ValueError(
                    f"PrioritizedReplayBuffer: observation{'' if key is None else f' key {key!r}'} of shape {shape} "
                    f"cannot hold frame_stack={k} frames on axis {axis} ({shape[axis]} is not a multiple of {k})"
                )
            self.shapes[key], self.axis[key], self.channels[key] = shape, axis, shape[axis] // k
            frame_shape = (*shape[:axis], shape[axis] // k, *shape[axis + 1 :])
            self.frames[key] = np.zeros((self.frame_capacity, n_envs, *frame_shape), dtype=space.dtype)
            self.last_next[key] = np.zeros((n_envs, *shape), dtype=space.dtype)
        self.newest = np.zeros((rows, n_envs), dtype=np.int64)  # number of the newest frame of each row's obs
        self.nvalid = np.zeros((rows, n_envs), dtype=np.int16)  # frames of each row's obs that belong to its episode
        self.frame_total = np.zeros(n_envs, dtype=np.int64)  # frames written per env
        self.next_nvalid = np.zeros(n_envs, dtype=np.int16)
        self.episode_start = np.ones(n_envs, dtype=bool)
        self.dead_upto = np.zeros(n_envs, dtype=np.int64)  # per env: transitions added before this count expired

    @classmethod
    def from_buffer_state(cls, state: dict[str, Any], keys: list[str | None]) -> LazyFrameStorage | None:
        """
        The frame storage of a ``PrioritizedReplayBuffer`` pickled by the previous release, which kept it in its own
        attributes (removed from ``state``); ``None`` when it stored no key lazily.

        :param state: the buffer's pickled state
        :param keys: its lazily stored keys
        """
        names = "_frames _frame_axis _frame_channels _last_next _newest _nvalid _frame_total _next_nvalid _episode_start"
        old = {name: state.pop(name) for name in [*names.split(), "_dead_upto", "frame_capacity"]}
        if not keys:
            return None
        storage = cls.__new__(cls)
        storage.__dict__.update(
            frame_stack=state["frame_stack"],
            frame_capacity=old["frame_capacity"],
            rows=state["buffer_size"],
            n_envs=state["n_envs"],
            shapes={key: tuple(state["_shapes"][key]) for key in keys},
            axis=old["_frame_axis"],
            channels=old["_frame_channels"],
            frames=old["_frames"],
            last_next=old["_last_next"],
            newest=old["_newest"],
            nvalid=old["_nvalid"],
            frame_total=old["_frame_total"],
            next_nvalid=old["_next_nvalid"],
            episode_start=old["_episode_start"],
            dead_upto=old["_dead_upto"],
        )
        return storage

    @property
    def nbytes(self) -> int:
        """Bytes allocated: the frame rings and the per-row index."""
        arrays = [*self.frames.values(), *self.last_next.values(), self.newest, self.nvalid]
        return int(sum(a.nbytes for a in arrays))

    def view(self, key: str | None, next_obs: bool = False) -> FrameStackView:
        """The stacks of ``key`` as an array-like of shape ``(rows, n_envs, *obs_shape)``: observations, or next ones."""
        return FrameStackView(self, key, next_obs)

    def reset(self) -> None:
        """Forget every frame (the next transition of every env starts an episode)."""
        self.frame_total[:] = 0
        self.next_nvalid[:] = 0
        self.episode_start[:] = True
        self.dead_upto[:] = 0

    # --- writing ---------------------------------------------------------------------------------------------------
    def _newest_slice(self, key: str | None, older: bool = False) -> tuple[slice, ...]:
        """Index of the newest frame of a batch of stacks (``older``: the frames before it)."""
        axis, c = self.axis[key], self.channels[key]
        edge = self.shapes[key][axis] - c
        return (slice(None),) * (1 + axis) + (slice(0, edge) if older else slice(edge, None),)

    def add(
        self, pos: int, obs: dict[str | None, np.ndarray], next_obs: dict[str | None, np.ndarray], done: np.ndarray
    ) -> None:
        """
        Store the frames of one transition per env at row ``pos``.

        :param pos: the row
        :param obs: stacked observations by key, ``(n_envs, *obs_shape)`` each
        :param next_obs: stacked next observations (true final observations at episode ends)
        :param done: dones (terminations and timeouts): the next transition starts an episode
        :raises ValueError: when the first observation of an episode holds frames before its newest one
        """
        k, cap = self.frame_stack, self.frame_capacity
        envs = np.arange(self.n_envs)
        start = self.episode_start.copy()
        cont = np.flatnonzero(~start)
        if cont.size:
            # An observation that does not continue the previous transition begins a new episode (e.g. after an env
            # reset between two learn() calls).
            every = cont.size == self.n_envs  # then compared in place, without copying the rows out
            for key, o in obs.items():
                last = self.last_next[key]
                same = (o == last) if every else (o[cont] == last[cont])
                start[cont[~same.reshape(cont.size, -1).all(axis=1)]] = True
        begin = np.flatnonzero(start)
        if begin.size:
            for key, o in obs.items():
                if np.any(o[begin][self._newest_slice(key, older=True)]):
                    raise ValueError(
                        f"PrioritizedReplayBuffer(frame_stack={k}): the first observation of an episode"
                        f"{'' if key is None else f' (key {key!r})'} has non-zero frames before its newest one. The lazy "
                        "frame storage rebuilds stacks the way VecFrameStack makes them (zeros before the first frame "
                        "of an episode); stack frames with VecFrameStack, or use frame_stack=1."
                    )
                self.frames[key][self.frame_total[begin] % cap, begin] = o[begin][self._newest_slice(key)]
            self.frame_total[begin] += 1
        nvalid = np.where(start, 1, self.next_nvalid).astype(np.int16)
        self.newest[pos] = self.frame_total - 1
        self.nvalid[pos] = nvalid
        slot = self.frame_total % cap
        for key, nxt in next_obs.items():
            self.frames[key][slot, envs] = nxt[self._newest_slice(key)]
            self.last_next[key][:] = nxt
        self.frame_total += 1
        self.next_nvalid = np.minimum(nvalid + 1, k).astype(np.int16)
        self.episode_start = np.asarray(done, dtype=bool).reshape(self.n_envs).copy()

    def expire(self, n_adds: int) -> np.ndarray:
        """
        Rows whose oldest frame has left the ring (a prefix in order of addition, per env), as leaves
        ``row * n_envs + env``; :attr:`dead_upto` moves past them.

        :param n_adds: transitions added per env so far
        """
        limit = self.frame_total - self.frame_capacity
        if np.all(limit <= 0):
            return np.zeros(0, dtype=np.int64)
        envs = np.arange(self.n_envs)
        start = np.maximum(self.dead_upto, n_adds - self.rows)
        expired = []
        while True:
            rows = start % self.rows
            oldest = self.newest[rows, envs] - self.nvalid[rows, envs] + 1
            dead = (start < n_adds) & (oldest < limit)
            if not dead.any():
                break
            e = np.flatnonzero(dead)
            expired.append(rows[e] * self.n_envs + e)
            start[e] += 1
        self.dead_upto = start
        return np.concatenate(expired) if expired else np.zeros(0, dtype=np.int64)

    # --- reading ---------------------------------------------------------------------------------------------------
    def _window(self, key: str | None, rows: np.ndarray, envs: np.ndarray, first: int, count: int) -> np.ndarray:
        """Frames ``newest + first ... newest + first + count - 1`` of each ``(row, env)``, zeros before its episode."""
        offsets = np.arange(first, first + count)
        ids = self.newest[rows, envs][:, None] + offsets
        window = self.frames[key][ids % self.frame_capacity, envs[:, None]]  # (batch, count, *frame_shape)
        # Frames before the episode's first frame are zeros (VecFrameStack padding): the obs stack of a row holds
        # nvalid frames of its episode, its next stack one more.
        pad = offsets[None, :] + self.nvalid[rows, envs][:, None] <= 0
        if pad.any():
            window[pad] = 0
        return window

    def _stack(self, key: str | None, frames: np.ndarray) -> np.ndarray:
        """``(batch, k, *frame_shape)`` -> ``(batch, *obs_shape)``, frames concatenated on the stacking axis."""
        axis = self.axis[key]
        if axis != 0:
            frames = np.moveaxis(frames, 1, 1 + axis)
        return frames.reshape((len(frames), *self.shapes[key]))

    def stacks(self, key: str | None, rows: np.ndarray, envs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Observations and next observations of ``(rows, envs)`` (``(batch,)`` each), rebuilt from one window of
        ``k + 1`` frames.
        """
        k = self.frame_stack
        window = self._window(key, rows, envs, -k + 1, k + 1)
        return self._stack(key, window[:, :k]), self._stack(key, window[:, 1:])

    def stack(self, key: str | None, rows: np.ndarray, envs: np.ndarray, next_obs: bool = False) -> np.ndarray:
        """Observations (or next observations) of ``(rows, envs)``."""
        k = self.frame_stack
        return self._stack(key, self._window(key, rows, envs, -k + 1 + int(next_obs), k))


class FrameStackView:
    """
    Read-only array-like of the stacked observations (or next observations) of one key of a
    :class:`LazyFrameStorage`: shape ``(rows, n_envs, *obs_shape)``, indexed as SB3 indexes its storage
    (``view[rows, envs]``, ``view[rows, envs, :]``, slices). Each read rebuilds the stacks it returns.

    :param storage: the frame storage
    :param key: the observation key (``None`` for a non-Dict observation space)
    :param next_obs: next observations instead of observations
    """

    def __init__(self, storage: LazyFrameStorage, key: str | None, next_obs: bool = False):
        self.storage = storage
        self.key = key
        self.next_obs = bool(next_obs)

    @property
    def shape(self) -> tuple[int, ...]:
        return (self.storage.rows, self.storage.n_envs, *self.storage.shapes[self.key])

    @property
    def dtype(self) -> np.dtype:
        return self.storage.frames[self.key].dtype

    @property
    def ndim(self) -> int:
        return len(self.shape)

    @property
    def nbytes(self) -> int:
        """Bytes of this key's frame ring (counted once: by the observations' view, 0 for the next observations')."""
        return 0 if self.next_obs else int(self.storage.frames[self.key].nbytes)

    def __len__(self) -> int:
        return self.storage.rows

    def __repr__(self) -> str:
        return f"FrameStackView(key={self.key!r}, next_obs={self.next_obs}, shape={self.shape}, dtype={self.dtype})"

    def __getitem__(self, index: Any) -> np.ndarray:
        index = index if isinstance(index, tuple) else (index,)
        if any(part is Ellipsis or part is None for part in index):
            raise IndexError("FrameStackView: index the rows and envs first (view[rows, envs, ...]), without ... or None")
        head, rest = (*index[:2], slice(None))[:2], index[2:]
        if any(isinstance(part, slice) for part in head):
            # numpy's own rules for slices and arrays, applied to the grid of (row, env) cells
            cells = np.arange(self.storage.rows * self.storage.n_envs).reshape(self.storage.rows, self.storage.n_envs)
            rows, envs = np.divmod(cells[head], self.storage.n_envs)
        else:
            rows, envs = np.broadcast_arrays(np.asarray(head[0], dtype=np.int64), np.asarray(head[1], dtype=np.int64))
        stacks = self.storage.stack(self.key, rows.reshape(-1), envs.reshape(-1), self.next_obs)
        stacks = stacks.reshape((*rows.shape, *self.storage.shapes[self.key]))
        return stacks[(slice(None),) * rows.ndim + rest] if rest else stacks

    def __setitem__(self, index: Any, value: Any) -> None:
        raise TypeError("FrameStackView is read-only: frames are stored by PrioritizedReplayBuffer.add")
