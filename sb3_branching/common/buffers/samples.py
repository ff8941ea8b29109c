"""
The batches a :class:`~sb3_branching.common.buffers.PrioritizedReplayBuffer` returns, and their assembly.

The storages gather transitions as dicts of numpy arrays (``PrioritizedReplayBuffer._gather`` for the agent's ring,
:meth:`~sb3_branching.common.buffers.DemonstrationStorage.gather` for demonstrations): ``obs`` and ``next_obs``
(``{key: array}``, key ``None`` for a non-Dict observation space), ``actions``, ``rewards``, ``dones`` and, in n-step
batches, ``n_rewards``, ``n_next_obs``, ``n_dones``, ``n_discounts``; with masks, ``next_masks`` (and
``n_next_masks``). :func:`merge_gathered` joins such parts in sampling order, :func:`to_samples` turns one into
tensors.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.buffers import BaseBuffer
from stable_baselines3.common.vec_env import VecNormalize

from sb3_branching.common.buffers.n_step import NStepSamples

__all__ = ["PrioritizedReplayBufferSamples", "merge_gathered", "to_samples"]


class PrioritizedReplayBufferSamples(NamedTuple):
    """
    A sampled batch. The first six fields are those of SB3's ``ReplayBufferSamples`` (same order), so stock
    algorithms read it unchanged.

    :param observations: observations (a dict of tensors for Dict observation spaces)
    :param actions: actions as stored
    :param next_observations: next observations
    :param dones: ``1`` for true terminations (timeouts bootstrap and give ``0``), shape ``(batch, 1)``
    :param rewards: rewards, shape ``(batch, 1)``
    :param discounts: per-sample discount (SB3's n-step field), ``None``: the algorithm's ``gamma``
    :param weights: importance-sampling weights ``(batch, 1)`` (max-normalised), ``None`` for uniform replay
    :param indices: leaf ids of the sampled transitions, to pass to ``update_priorities``
    :param is_demo: ``1`` for demonstration transitions ``(batch, 1)``; ``None`` when the buffer has none
    :param n_step: the n-step returns (:class:`~sb3_branching.common.buffers.n_step.NStepSamples`) when the buffer
        has ``n_step > 1``
    :param next_action_masks: the action masks of the next observations ``(batch, n_choices)`` booleans, when the
        buffer stores masks (``enable_action_masks``)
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
    next_action_masks: th.Tensor | None = None


def merge_gathered(parts: list[dict[str, Any]], positions: list[np.ndarray]) -> dict[str, Any]:
    """
    Join gathered batches (same keys) into one: row ``i`` of part ``j`` goes to row ``positions[j][i]`` (each array
    written once into its place, in ``np.concatenate``'s dtype).

    :param parts: the gathered batches
    :param positions: for each part, the rows of the joined batch its rows go to (together: each row once)
    """
    n = sum(len(p) for p in positions)

    def merge(arrays: list[np.ndarray]) -> np.ndarray:
        out = np.empty((n, *arrays[0].shape[1:]), dtype=np.result_type(*arrays))
        for rows, array in zip(positions, arrays):
            out[rows] = array
        return out

    out: dict[str, Any] = {}
    for name, first in parts[0].items():
        if isinstance(first, dict):
            out[name] = {key: merge([p[name][key] for p in parts]) for key in first}
        else:
            out[name] = merge([p[name] for p in parts])
    return out


def _tensor(array: np.ndarray, device: th.device) -> th.Tensor:
    """
    ``array`` as a tensor on ``device``: sharing its memory on the CPU (``th.from_numpy``, a third of the overhead of
    SB3's ``th.as_tensor(array, device=device)``, which matters for batches of 32), copied to other devices.
    """
    tensor = th.from_numpy(array)
    return tensor if device.type == "cpu" else tensor.to(device)


def _column(values: np.ndarray, device: th.device) -> th.Tensor:
    return _tensor(np.asarray(values, dtype=np.float32).reshape(-1, 1), device)


def _observations(
    obs: dict[str | None, np.ndarray], env: VecNormalize | None, device: th.device
) -> th.Tensor | dict[str, th.Tensor]:
    if None in obs:  # a non-Dict observation space
        return _tensor(BaseBuffer._normalize_obs(obs[None], env), device)  # type: ignore[arg-type]
    normalized = BaseBuffer._normalize_obs(obs, env)  # type: ignore[arg-type]
    return {key: _tensor(value, device) for key, value in normalized.items()}  # type: ignore[union-attr]


def to_samples(
    data: dict[str, Any],
    device: th.device,
    env: VecNormalize | None = None,
    weights: np.ndarray | None = None,
    leaves: np.ndarray | None = None,
    is_demo: np.ndarray | None = None,
) -> PrioritizedReplayBufferSamples:
    """
    Gathered numpy arrays -> a batch of tensors on ``device``, observations and rewards normalised by ``env`` (SB3's
    ``VecNormalize``) when given. Every gathered array is a fresh copy (fancy indexing), so the tensors share its memory.

    :param data: the gathered transitions (module docstring)
    :param device: torch device
    :param env: VecNormalize wrapper, or ``None``
    :param weights: importance weights, or ``None``
    :param leaves: leaf ids of the transitions
    :param is_demo: ``True`` for demonstration transitions, or ``None`` when the buffer holds none
    """
    n_step = None
    if "n_rewards" in data:
        n_step = NStepSamples(
            rewards=_column(BaseBuffer._normalize_reward(data["n_rewards"].reshape(-1, 1), env), device),
            next_observations=_observations(data["n_next_obs"], env, device),
            dones=_column(data["n_dones"], device),
            discounts=_column(data["n_discounts"], device),
            next_action_masks=_tensor(data["n_next_masks"], device) if "n_next_masks" in data else None,
        )
    return PrioritizedReplayBufferSamples(
        observations=_observations(data["obs"], env, device),
        actions=_tensor(data["actions"], device),
        next_observations=_observations(data["next_obs"], env, device),
        dones=_tensor(data["dones"].reshape(-1, 1), device),
        rewards=_tensor(BaseBuffer._normalize_reward(data["rewards"].reshape(-1, 1), env), device),
        discounts=None,
        weights=None if weights is None else _column(weights, device),
        indices=leaves,
        is_demo=None if is_demo is None else _column(is_demo, device),
        n_step=n_step,
        next_action_masks=_tensor(data["next_masks"], device) if "next_masks" in data else None,
    )
