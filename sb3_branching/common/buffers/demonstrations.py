"""
Permanent demonstration storage of a prioritized replay buffer (DQfD, thesis 3.3; Hester et al. 2018).

DQfD keeps its demonstration transitions in the replay buffer for the whole training: sampled together with the agent's
data, with a priority bonus of their own, never overwritten by it. :class:`DemonstrationStorage` holds them beside the
agent's ring (``PrioritizedReplayBuffer.set_demonstrations``), each observation frame once, and hands out batches in
the buffer's observation layout.

Demonstration observations are the env's own (one frame, channel-last images, as a
:class:`~sb3_branching.Demonstrations` container holds them); the buffer's observation space may have been transposed
by SB3's ``VecTransposeImage`` and stacked by ``VecFrameStack``. :func:`demonstration_layout` derives from the two
shapes how a frame becomes an observation, and the stacks are rebuilt within each demonstrated episode at sample time.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_obs_shape

from sb3_branching.common.buffers.n_step import sequence_n_step

if TYPE_CHECKING:
    from sb3_branching.common.demonstrations import Demonstrations

__all__ = ["DemonstrationStorage", "demonstration_layout"]


def demonstration_layout(frame: tuple[int, ...], target: tuple[int, ...]) -> tuple[int, bool] | None:
    """
    How a demonstration observation of shape ``frame`` becomes an observation of shape ``target``: ``(k, transpose)``,
    ``k`` frames stacked on the frame's last axis (VecFrameStack) and an HWC -> CHW transpose (VecTransposeImage).
    The rules, in order: equal shapes ``(1, False)``; ``(H, W, C) -> (C, H, W)``: ``(1, True)``;
    ``(..., C) -> (..., k*C)``: ``(k, False)``; ``(H, W, C) -> (k*C, H, W)``: ``(k, True)``.

    :param frame: shape of one demonstration observation
    :param target: shape of the buffer's observation
    :return: the layout, or ``None`` when no rule applies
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


class DemonstrationStorage:
    """
    Demonstration transitions in a replay buffer's layout: actions in its encoding and dtype, observations as single
    frames, transposed and stacked on the way out (:func:`demonstration_layout`). Demonstration ``dones`` are
    terminations; an episode also ends before each ``episode_starts`` and at the last transition. With ``n_step > 1``
    the n-step windows of every transition are computed once, here.

    :param demonstrations: the transitions
    :param observation_space: the buffer's observation space
    :param action_dim: the buffer's action dimension
    :param action_dtype: dtype of the buffer's stored actions (integer actions are rounded)
    :param n_step: ``n`` of the n-step returns (1: none)
    :param gamma: their discount
    :raises ValueError: for empty demonstrations and observations or actions that do not fit the buffer
    """

    def __init__(
        self,
        demonstrations: Demonstrations,
        observation_space: spaces.Space,
        action_dim: int,
        action_dtype: np.dtype,
        n_step: int = 1,
        gamma: float = 0.99,
    ):
        n = len(demonstrations)
        if n == 0:
            raise ValueError("PrioritizedReplayBuffer.set_demonstrations: the demonstrations are empty")
        actions = np.asarray(demonstrations.actions)
        if actions.reshape(n, -1).shape[1] != action_dim:
            raise ValueError(
                f"Demonstration actions have {actions.reshape(n, -1).shape[1]} dimensions, the action space has "
                f"{action_dim}: load the demonstrations with the env the agent acts in "
                "(load_demonstrations(..., env=env), through the same wrappers, e.g. DiscretizeActions for BDQ)"
            )
        actions = actions.reshape(n, action_dim)
        if np.issubdtype(action_dtype, np.integer):
            actions = np.rint(actions)
        self.actions = actions.astype(action_dtype)
        self.rewards = np.asarray(demonstrations.rewards, dtype=np.float32).reshape(n)
        self.dones = np.asarray(demonstrations.dones, dtype=bool).reshape(n)
        starts = np.asarray(demonstrations.episode_starts, dtype=bool).reshape(n).copy()
        starts[0] = True
        starts[1:] |= self.dones[:-1]
        self.episode_start = np.maximum.accumulate(np.where(starts, np.arange(n), 0))  # first position of the episode
        self.ends = self.dones.copy()
        self.ends[:-1] |= starts[1:]
        self.ends[-1] = True
        self.obs: dict[str | None, np.ndarray] = {}
        self.next_obs: dict[str | None, np.ndarray] = {}
        self.layout: dict[str | None, tuple[int, bool]] = {}
        self._read_observations(demonstrations, observation_space)
        self.n_step = int(n_step)
        if self.n_step > 1:
            windows = sequence_n_step(self.rewards, self.dones, self.ends, self.n_step, gamma)
            self.n_returns, self.n_last, self.n_dones, self.n_discounts = windows

    def _read_observations(self, demonstrations: Demonstrations, observation_space: spaces.Space) -> None:
        is_dict = isinstance(observation_space, spaces.Dict)
        subspaces: dict[str | None, spaces.Space] = dict(observation_space.spaces) if is_dict else {None: observation_space}  # type: ignore[attr-defined]
        obs: Any = demonstrations.observations  # an array, or a dict of arrays for Dict spaces
        next_obs: Any = demonstrations.next_observations
        if is_dict:
            if not isinstance(obs, dict) or set(obs) != set(subspaces):
                got = sorted(obs) if isinstance(obs, dict) else f"an array of shape {np.shape(obs)}"
                raise ValueError(
                    f"Demonstration observations must be a dict with the observation keys {sorted(map(str, subspaces))}, "
                    f"got {got}"
                )
        elif isinstance(obs, dict):
            raise ValueError(
                f"The observation space is not a Dict, but the demonstration observations are a dict {sorted(obs)}"
            )
        for key, space in subspaces.items():
            target: tuple[int, ...] = get_obs_shape(space)  # type: ignore[assignment]  # (a dict only for Dict spaces)
            o = np.asarray(obs[key] if isinstance(obs, dict) else obs)
            no = np.asarray(next_obs[key] if isinstance(next_obs, dict) else next_obs)
            frame = tuple(o.shape[1:])
            layout = demonstration_layout(frame, target)
            if layout is None or no.shape != o.shape:
                name = "" if key is None else f" (key {key!r})"
                raise ValueError(
                    f"Demonstration observations{name} of shape {frame} do not fit the observation space of shape "
                    f"{target}: expected the env's own observations (the same shape, channel-last images for a "
                    "transposed space, or single frames of a VecFrameStack-ed space)"
                )
            self.obs[key] = o.astype(space.dtype, copy=False)
            self.next_obs[key] = no.astype(space.dtype, copy=False)
            self.layout[key] = layout

    def __len__(self) -> int:
        return len(self.rewards)

    def nbytes(self) -> int:
        """Bytes of the stored arrays."""
        return int(sum(a.nbytes for a in [*self.obs.values(), *self.next_obs.values(), self.actions, self.rewards]))

    def observations(self, index: np.ndarray, next_obs: bool = False) -> dict[str | None, np.ndarray]:
        """
        Observations (or next observations) of the transitions ``index`` in the buffer's layout: stacked ``k`` deep
        within their episode (zeros before its first frame, as VecFrameStack) and transposed where the space is.
        """
        return self._observations(index, with_obs=not next_obs, with_next=next_obs)[int(next_obs)]

    def _observations(
        self, index: np.ndarray, with_obs: bool = True, with_next: bool = True
    ) -> tuple[dict[str | None, np.ndarray], dict[str | None, np.ndarray]]:
        """
        Observations (``with_obs``) and next observations (``with_next``) of the transitions ``index``. A stacked key
        builds the observation's stack once (one gather, one copy into the buffer's layout); the next observation's
        stack is that stack shifted by one frame, with the next frame as its newest.
        """
        obs: dict[str | None, np.ndarray] = {}
        next_obs: dict[str | None, np.ndarray] = {}
        for key, (k, transpose) in self.layout.items():
            if k == 1:
                if with_obs:
                    obs[key] = self._layout(self.obs[key][index], transpose)
                if with_next:
                    next_obs[key] = self._layout(self.next_obs[key][index], transpose)
                continue
            ids = index[:, None] + np.arange(-k + 1, 1)
            window = self.obs[key][np.maximum(ids, 0)]  # (batch, k, *frame)
            pad = ids < self.episode_start[index][:, None]
            if pad.any():
                window[pad] = 0
            stacks = self._stacked(window, transpose)
            if with_obs:
                obs[key] = stacks
            if with_next:
                newest = self._layout(self.next_obs[key][index], transpose)
                axis = 1 if transpose else stacks.ndim - 1  # the stacking axis in the buffer's layout
                c = newest.shape[axis]
                shifted = np.empty_like(stacks)
                before = (slice(None),) * axis
                shifted[(*before, slice(0, (k - 1) * c))] = stacks[(*before, slice(c, None))]
                shifted[(*before, slice((k - 1) * c, None))] = newest
                next_obs[key] = shifted
        return obs, next_obs

    @staticmethod
    def _layout(frames: np.ndarray, transpose: bool) -> np.ndarray:
        """``(batch, *frame)`` single frames, channel-first (one copy) where the space is transposed."""
        return np.ascontiguousarray(np.moveaxis(frames, -1, 1)) if transpose else frames

    @staticmethod
    def _stacked(window: np.ndarray, transpose: bool) -> np.ndarray:
        """
        ``(batch, k, *frame)`` -> the stacks, as VecFrameStack makes them (frames concatenated on the last axis, the
        oldest first), then in VecTransposeImage's channel-first layout where ``transpose``: one copy either way.
        """
        k = window.shape[1]
        if transpose:  # (batch, k, H, W, C) -> (batch, k, C, H, W) -> (batch, k * C, H, W)
            stacked = np.ascontiguousarray(np.moveaxis(window, -1, 2))
            return stacked.reshape(len(window), k * window.shape[-1], *window.shape[2:-1])
        stacked = np.moveaxis(window, 1, -2)  # (batch, ..., k, channels)
        return stacked.reshape(*stacked.shape[:-2], k * stacked.shape[-1])

    def gather(self, index: np.ndarray) -> dict[str, Any]:
        """
        The transitions ``index`` as numpy arrays, in the layout of ``PrioritizedReplayBuffer._gather``: ``obs``,
        ``next_obs``, ``actions``, ``rewards``, ``dones`` and, with ``n_step > 1``, ``n_rewards``, ``n_next_obs``,
        ``n_dones``, ``n_discounts``.
        """
        obs, next_obs = self._observations(index)
        data: dict[str, Any] = {
            "obs": obs,
            "next_obs": next_obs,
            "actions": self.actions[index],
            "rewards": self.rewards[index],
            "dones": self.dones[index].astype(np.float32),
        }
        if self.n_step > 1:
            data.update(
                n_rewards=self.n_returns[index],
                n_next_obs=self.observations(self.n_last[index], next_obs=True),
                n_dones=self.n_dones[index],
                n_discounts=self.n_discounts[index],
            )
        return data
