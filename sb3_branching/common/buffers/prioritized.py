"""
Proportional prioritized replay (Schaul et al. 2016; thesis 3.1, 3.2) as a Stable-Baselines3 ``ReplayBuffer``.

:class:`PrioritizedReplayBuffer` is the class users name. It samples SB3's own storage
(:class:`~sb3_branching.common.buffers.ReplayStorage`: ``observations``, ``next_observations``, ``actions``,
``rewards``, ``dones``, ``timeouts``, ``add`` as in SB3, stacked frames stored lazily, n-step windows) proportionally to
priority, through a :class:`~sb3_branching.common.buffers.SumTree`, and keeps DQfD's permanent demonstrations
(:class:`~sb3_branching.common.buffers.DemonstrationStorage`) in leaves of their own in the same tree.

Leaf layout (the tree, ``samples.indices`` and :meth:`PrioritizedReplayBuffer.update_priorities`): the transition at
row ``r`` of env ``e`` is leaf ``r * n_envs + e``; demonstration ``i`` is leaf ``n_agent_leaves + i``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecNormalize

from sb3_branching.common.buffers.demonstrations import DemonstrationStorage
from sb3_branching.common.buffers.samples import PrioritizedReplayBufferSamples, merge_gathered, to_samples
from sb3_branching.common.buffers.storage import ReplayStorage
from sb3_branching.common.buffers.sum_tree import SumTree

if TYPE_CHECKING:
    from sb3_branching.common.demonstrations import Demonstrations

__all__ = ["PrioritizedReplayBuffer", "importance_weights", "td_priorities"]


def td_priorities(td_errors: np.ndarray, eps: np.ndarray | float) -> np.ndarray:
    """
    Priorities of transitions from their TD errors (thesis eq. 3.2.6): ``p = sum_d |delta_d| + eps``.

    :param td_errors: ``(batch, n_branches)`` per-branch TD errors, or ``(batch,)`` one error per transition
    :param eps: the priority bonus (per transition, or one for all)
    :return: ``(batch,)`` float64 priorities
    """
    err = np.abs(np.asarray(td_errors, dtype=np.float64))
    if err.ndim == 2:
        err = err.sum(axis=1)
    elif err.ndim != 1:
        raise ValueError(f"update_priorities: td_errors must have shape (batch,) or (batch, n_branches), got {err.shape}")
    return err + eps


def importance_weights(scaled_priorities: np.ndarray, smallest: float, beta: float) -> np.ndarray:
    """
    Importance-sampling weights of proportional prioritized replay (Schaul et al. 2016, sec. 3.4), normalised by the
    buffer-wide maximum: ``w_i = (N P(i))^-beta / max_j (N P(j))^-beta = (p_i^alpha / min_j p_j^alpha)^-beta``.

    :param scaled_priorities: ``p_i^alpha`` of the sampled transitions
    :param smallest: ``min_j p_j^alpha`` over the buffer
    :param beta: importance-sampling exponent
    """
    return np.power(scaled_priorities * (1.0 / smallest), -beta)


class PrioritizedReplayBuffer(ReplayStorage):
    """
    Proportional prioritized replay (Schaul et al. 2016; thesis 3.1) as a Stable-Baselines3 ``ReplayBuffer``.

    * ``P(i) = p_i^alpha / sum_k p_k^alpha``; new transitions get the largest priority seen so far; after a
      gradient step ``update_priorities(indices, td_errors)`` sets ``p_i = sum_d |delta_d| + priority_eps``
      (eq. 3.2.6, :func:`td_priorities`; a 1-D ``td_errors`` is one error per transition).
    * Importance weights ``w_i = (N P(i))^-beta / max_j (N P(j))^-beta`` (:func:`importance_weights`);
      :meth:`anneal_beta` moves ``beta`` from its initial value to ``final_beta`` over the training (SB3's progress
      remaining, as BDQ passes it). Stock SB3 algorithms (``DQN(..., replay_buffer_class=PrioritizedReplayBuffer)``)
      read the batch unchanged; without calls to ``update_priorities`` every transition keeps the same priority.
    * ``prioritized=False``: uniform replay over the valid transitions (``weights`` is ``None``), same storage.
    * Storage (:class:`~sb3_branching.common.buffers.ReplayStorage`): SB3's arrays and ``add``; Box, Discrete,
      MultiDiscrete, MultiBinary and Dict observations; any ``n_envs``; ``optimize_memory_usage`` (next observations
      read from the following row, as in SB3, so it needs ``handle_timeout_termination=False`` unless every key uses
      the lazy frame storage, which keeps true final observations).

    **Stacked pixel frames** (``frame_stack=k``; thesis: 4 x 64x64x3 frames, buffer 1e6): the observations stacked by
    ``VecFrameStack(venv, k)`` are stored one frame each (:class:`~sb3_branching.common.buffers.LazyFrameStorage`: ~13
    GB instead of ~98 GB for 1e6 transitions); ``observations`` and ``next_observations`` are then read-only
    array-likes that rebuild the stacks as VecFrameStack made them. Stacking axis: the channel axis of images (after
    SB3's ``VecTransposeImage``), else the last (``frame_stack_axis``)::

        env = VecFrameStack(make_vec_env(...), n_stack=4)
        model = BDQ("CnnPolicy", env, replay_buffer_kwargs=dict(frame_stack=4))

    **Demonstrations** (DQfD): :meth:`set_demonstrations` stores transitions permanently beside the agent's ring
    (:class:`~sb3_branching.common.buffers.DemonstrationStorage`), in their own leaves of the sum tree (bonus
    ``demo_priority_eps``), sampled with the agent's data and never overwritten; :meth:`sample_demonstrations` samples
    them alone (DQfD pretraining). Their observations are the env's own (one frame, channel-last images).

    :param buffer_size: total number of transitions (split over ``n_envs`` as in SB3)
    :param observation_space: observation space
    :param action_space: action space
    :param device: torch device of the sampled tensors
    :param n_envs: number of parallel environments
    :param optimize_memory_usage: store each (non-lazy) observation once (next observation = following row)
    :param handle_timeout_termination: timeouts (``TimeLimit.truncated``) bootstrap
    :param alpha: prioritisation exponent (0 = uniform probabilities)
    :param beta: initial importance-sampling exponent
    :param final_beta: importance-sampling exponent at the end of the training (:meth:`anneal_beta`)
    :param priority_eps: priority bonus added to ``sum_d |delta_d|`` (thesis: 1e-4)
    :param prioritized: ``False`` for uniform replay with the same storage
    :param frame_stack: number of stacked frames ``k`` in the observations; ``k > 1`` enables the lazy storage
    :param frame_stack_keys: Dict observations: the keys stacked by VecFrameStack (default: every key)
    :param frame_stack_axis: stacking axis of the observation (an int, or a ``{key: axis}`` mapping)
    :param frame_capacity: frames kept per env by the lazy storage (default ``rows + rows // 20 + 2k``, at least
        ``2k + 2``)
    :param tree_fanout: children per sum-tree node (default: :class:`~sb3_branching.common.buffers.SumTree`'s)
    :param tree_backend: ``"numba"`` (compiled kernels), ``"numpy"`` or ``None`` (numba when it works)
    :param demo_priority_eps: priority bonus of demonstration transitions (DQfD ``eps_d``, thesis: 0.01); the agent's
        is ``priority_eps`` (``eps_a``)
    :param n_step: ``n > 1``: batches also carry n-step returns (``samples.n_step``), computed at sample time
        within episodes for agent data and once for demonstrations
    :param gamma: discount of the n-step returns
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
        for name, value in (("alpha", alpha), ("beta", beta), ("final_beta", final_beta)):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"PrioritizedReplayBuffer: {name} must be a finite number >= 0, got {value}")
        for name, value in (("priority_eps", priority_eps), ("demo_priority_eps", demo_priority_eps)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"PrioritizedReplayBuffer: {name} must be > 0, got {value}")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device,
            n_envs,
            optimize_memory_usage,
            handle_timeout_termination,
            frame_stack=frame_stack,
            frame_stack_keys=frame_stack_keys,
            frame_stack_axis=frame_stack_axis,
            frame_capacity=frame_capacity,
            n_step=n_step,
            gamma=gamma,
        )
        self.alpha = float(alpha)
        self.initial_beta = float(beta)
        self.beta = float(beta)
        self.final_beta = float(final_beta)
        self.priority_eps = float(priority_eps)
        self.demo_priority_eps = float(demo_priority_eps)
        self.prioritized = bool(prioritized)
        self.max_priority = 1.0
        self.n_agent_leaves = self.buffer_size * self.n_envs
        self.tree = SumTree(self.n_agent_leaves, fanout=tree_fanout, backend=tree_backend) if self.prioritized else None
        self._demo: DemonstrationStorage | None = None

    def nbytes(self) -> int:
        """Bytes allocated for the stored data (observations, frames, actions, rewards, flags, tree, demonstrations)."""
        tree = 0 if self.tree is None else self.tree.nbytes
        return super().nbytes() + tree + (0 if self._demo is None else self._demo.nbytes())

    def _on_add(self, pos: int, lost: np.ndarray) -> None:
        """New transitions get the largest priority seen so far; those that can no longer be read get 0."""
        if self.tree is None:
            return
        new = pos * self.n_envs + np.arange(self.n_envs)
        values = np.full(self.n_envs, self.max_priority**self.alpha)
        if lost.size:
            new, values = np.concatenate([new, lost]), np.concatenate([values, np.zeros(lost.size)])
        self.tree.update(new, values)

    def reset(self) -> None:
        """Forget the agent's transitions (demonstrations stay, with fresh priorities)."""
        super().reset()
        self.max_priority = 1.0
        if self.tree is not None:
            self._resize_tree(keep_agent=False)

    # --- sampling --------------------------------------------------------------------------------------------------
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
        if self.tree is None:
            return self._sample_uniform(int(batch_size), env)
        if self._n_adds == 0 and self._demo is None:
            raise ValueError("PrioritizedReplayBuffer.sample: the buffer is empty")
        leaves, p = self.tree.sample(int(batch_size))
        return self._samples_of_leaves(leaves, env, importance_weights(p, self.tree.min(), self.beta))

    def _sample_uniform(self, batch_size: int, env: VecNormalize | None) -> PrioritizedReplayBufferSamples:
        """Uniformly over the agent transitions that can be read and the demonstrations."""
        if self._demo is None:
            return super().sample(batch_size, env)
        start = self._alive_start()
        counts = self._n_adds - start
        total = int(counts.sum())
        flat = np.random.randint(0, total + len(self._demo), size=batch_size)
        leaves = np.empty(batch_size, dtype=np.int64)
        demo = flat >= total
        leaves[demo] = self.n_agent_leaves + flat[demo] - total
        if not demo.all():
            leaves[~demo] = self._uniform_leaves(flat[~demo], start, counts)
        return self._samples_of_leaves(leaves, env, None)

    def _samples_of_leaves(
        self, leaves: np.ndarray, env: VecNormalize | None, weights: np.ndarray | None
    ) -> PrioritizedReplayBufferSamples:
        """Agent and demonstration transitions of ``leaves``, in their order, flagged ``is_demo``."""
        if self._demo is None:
            return super()._samples_of_leaves(leaves, env, weights)
        demo = leaves >= self.n_agent_leaves
        agent_pos, demo_pos = np.flatnonzero(~demo), np.flatnonzero(demo)
        parts = []
        if agent_pos.size:
            parts.append(self._gather(leaves[agent_pos] // self.n_envs, leaves[agent_pos] % self.n_envs))
        if demo_pos.size:
            parts.append(self._demo.gather(leaves[demo_pos] - self.n_agent_leaves))
            if self.next_action_masks is not None:  # demonstrations carry no masks: every choice valid
                ones = np.ones((demo_pos.size, self.next_action_masks.shape[-1]), dtype=bool)
                parts[-1].update(next_masks=ones, **({"n_next_masks": ones} if "n_rewards" in parts[-1] else {}))
        positions = [rows for rows in (agent_pos, demo_pos) if rows.size]
        data = parts[0] if len(parts) == 1 else merge_gathered(parts, positions)
        return to_samples(data, self.device, env, weights, leaves, is_demo=demo)

    # --- priorities ------------------------------------------------------------------------------------------------
    def _priority_bonus(self, leaves: np.ndarray) -> np.ndarray | float:
        """The ``eps`` added to the priority of each leaf: ``demo_priority_eps`` for demonstration leaves."""
        if self._demo is None:
            return self.priority_eps
        return np.where(leaves >= self.n_agent_leaves, self.demo_priority_eps, self.priority_eps)

    def update_priorities(self, indices: np.ndarray | th.Tensor, td_errors: np.ndarray | th.Tensor) -> None:
        """
        Set the priorities of sampled transitions: ``p = sum_d |td_errors[:, d]| + eps`` (eq. 3.2.6), ``eps`` being
        ``priority_eps`` for agent and ``demo_priority_eps`` for demonstration transitions.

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
        errors = np.asarray(td_errors)
        if errors.ndim and errors.shape[0] != idx.shape[0]:
            raise ValueError(f"update_priorities: {idx.shape[0]} indices but {errors.shape[0]} td_errors")
        if idx.size == 0:
            return
        priorities = td_priorities(errors, self._priority_bonus(idx))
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

    def anneal_beta(self, progress_remaining: float) -> float:
        """
        Move ``beta`` linearly from its initial value (``progress_remaining=1``, the start of the training) to
        ``final_beta`` (``progress_remaining=0``), as SB3's schedules are called.

        :param progress_remaining: fraction of the training left (SB3's ``_current_progress_remaining``), clipped to
            ``[0, 1]``
        :return: the new ``beta``
        """
        done = 1.0 - min(max(float(progress_remaining), 0.0), 1.0)
        self.beta = self.initial_beta + (self.final_beta - self.initial_beta) * done
        return self.beta

    # --- demonstrations --------------------------------------------------------------------------------------------
    @property
    def n_demonstrations(self) -> int:
        """Number of stored demonstration transitions."""
        return 0 if self._demo is None else len(self._demo)

    def set_demonstrations(self, demonstrations: Demonstrations) -> None:
        """
        Store demonstration transitions permanently (replacing any stored before), each with the largest priority
        seen so far. Agent data is kept.

        :param demonstrations: a :class:`~sb3_branching.Demonstrations` (actions in this buffer's action encoding,
            observations as the env produces them: see the class docstring)
        :raises ValueError: for empty demonstrations and observations or actions that do not fit this buffer
        """
        self._demo = DemonstrationStorage(
            demonstrations, self.observation_space, self.action_dim, self.actions.dtype, self.n_step, self.gamma
        )
        if self.tree is not None:
            self._resize_tree()

    def clear_demonstrations(self) -> None:
        """Remove the stored demonstrations."""
        self._demo = None
        if self.tree is not None:
            self._resize_tree()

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
        if self.tree is None:
            return self._samples_of_leaves(self.n_agent_leaves + np.random.randint(0, n_demo, size=batch_size), env, None)
        values = self.tree.leaves[self.n_agent_leaves :]
        cumulative = np.cumsum(values)
        u = (np.arange(batch_size) + np.random.random(batch_size)) * (float(cumulative[-1]) / batch_size)
        index = np.minimum(np.searchsorted(cumulative, u, side="right"), n_demo - 1)
        weights = importance_weights(values[index], float(values.min()), self.beta)
        return self._samples_of_leaves(self.n_agent_leaves + index, env, weights)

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
