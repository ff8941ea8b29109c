"""Rollout buffers for BPPO: segmented GAE (thesis 4.2.4) and per-branch old log-probabilities."""

from __future__ import annotations

from typing import Any, Generator, NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.buffers import DictRolloutBuffer, RolloutBuffer
from stable_baselines3.common.type_aliases import TensorDict
from stable_baselines3.common.vec_env import VecNormalize

from sb3_branching.common.distributions import NonFiniteError

__all__ = ["BranchDictRolloutBuffer", "BranchRolloutBuffer", "BranchRolloutBufferSamples", "segmented_gae"]


class BranchRolloutBufferSamples(NamedTuple):
    observations: th.Tensor | TensorDict
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    old_branch_log_prob: th.Tensor
    action_masks: th.Tensor | None = None


def segmented_gae(
    rewards: np.ndarray,
    values: np.ndarray,
    episode_starts: np.ndarray,
    last_values: np.ndarray,
    dones: np.ndarray,
    gamma: float,
    gae_lambda: float,
    segment_length: int | None = None,
) -> np.ndarray:
    """
    GAE(lambda) advantages over a rollout of shape ``(n_steps, n_envs)``, optionally cut into segments.

    With ``segment_length=T`` the rollout of each env is treated as ``n_steps / T`` separate trajectories of
    ``T`` steps (the thesis' "multi-process simulation", 4.2.4): the advantage recursion restarts at every segment
    end, where the segment is bootstrapped with the value of the next segment's first state. With ``n_envs`` envs
    that is ``N = n_envs * n_steps / T`` simulated processes; every env is cut at the same steps and each column is
    computed on its own. ``None`` gives
    exactly SB3's ``RolloutBuffer.compute_returns_and_advantage``.

    :param rewards: rewards, ``(n_steps, n_envs)``
    :param values: value estimates of the visited states
    :param episode_starts: 1 where a state starts a new episode
    :param last_values: value of the state after the last step, ``(n_envs,)``
    :param dones: whether the last step ended an episode, ``(n_envs,)``
    :param gamma: discount factor
    :param gae_lambda: GAE lambda
    :param segment_length: segment length ``T`` or ``None``
    :return: advantages, same shape as ``rewards``
    """
    n_steps = rewards.shape[0]
    if segment_length is not None and (segment_length < 1 or n_steps % segment_length):
        raise ValueError(f"segment_length={segment_length} must divide the rollout length {n_steps}")
    advantages = np.zeros_like(rewards, dtype=np.float32)
    last_gae_lam = np.zeros_like(rewards[0], dtype=np.float32)
    for step in reversed(range(n_steps)):
        if step == n_steps - 1:
            next_non_terminal = 1.0 - dones.astype(np.float32)
            next_values = last_values
        else:
            next_non_terminal = 1.0 - episode_starts[step + 1]
            next_values = values[step + 1]
        if segment_length is not None and (step + 1) % segment_length == 0:
            last_gae_lam = np.zeros_like(last_gae_lam)
        delta = rewards[step] + gamma * next_values * next_non_terminal - values[step]
        last_gae_lam = delta + gamma * gae_lambda * next_non_terminal * last_gae_lam
        advantages[step] = last_gae_lam
    return advantages


class _BranchBufferMixin(RolloutBuffer):
    """
    Adds segmented GAE, per-branch old log-probabilities, action masks (``mask_dims > 0``: one boolean per
    discrete choice and step, from :attr:`pending_masks`) and a reward check to an SB3 rollout buffer.

    A NaN or infinite reward raises :class:`~sb3_branching.common.distributions.NonFiniteError` in :meth:`add`,
    naming the step and the env, before it can reach the advantages and the weights (one ``isfinite`` over the
    ``n_envs`` rewards per step).
    """

    segment_length: int | None
    n_branches: int
    old_branch_log_prob: np.ndarray
    action_masks: np.ndarray | None
    pending_masks: np.ndarray | None = None
    """The masks of the step the next :meth:`add` stores (set while BPPO collects a rollout with masks)."""
    pending_branch_log_prob: tuple[th.Tensor, th.Tensor] | None = None
    """The per-branch and the joint log-probabilities of the actions the policy drew last (set while BPPO collects a
    rollout, :func:`~sb3_branching.bppo.branch_log_prob.record_branch_log_prob`): :meth:`add` stores the per-branch
    ones when it is given that joint tensor."""

    def __init__(self, *args: Any, segment_length: int | None = None, n_branches: int = 1, mask_dims: int = 0, **kwargs: Any):
        self.segment_length = segment_length
        self.n_branches = n_branches
        self.mask_dims = int(mask_dims)
        super().__init__(*args, **kwargs)

    def reset(self) -> None:
        super().reset()
        self.old_branch_log_prob = np.zeros((self.buffer_size, self.n_envs, self.n_branches), dtype=np.float32)
        self.action_masks = np.ones((self.buffer_size, self.n_envs, self.mask_dims), dtype=bool) if self.mask_dims else None
        self.pending_masks = None
        self.pending_branch_log_prob = None
        self.n_recorded = 0  # steps whose old_branch_log_prob add() stored from the rollout's forward pass

    def add(
        self,
        obs: Any,
        action: np.ndarray,
        reward: np.ndarray,
        episode_start: np.ndarray,
        value: th.Tensor,
        log_prob: th.Tensor,
    ) -> None:
        """
        SB3's ``add``, after checking the rewards.

        :raises NonFiniteError: when a reward is NaN or infinite
        """
        rewards = np.asarray(reward).reshape(-1)
        if not np.isfinite(rewards).all():
            env = int(np.flatnonzero(~np.isfinite(rewards))[0])
            raise NonFiniteError(
                f"BPPO: the env returned a non-finite reward ({rewards[env]}) at rollout step {self.pos} (env {env}), "
                f"counting from 0 in a rollout of {self.buffer_size} steps. The advantages and then the weights would "
                "become NaN: fix the env's reward (SB3's VecCheckNan finds the step and the action)"
            )
        if self.action_masks is not None:
            self.action_masks[self.pos] = True if self.pending_masks is None else self.pending_masks
        pending = self.pending_branch_log_prob
        if pending is not None and pending[1] is log_prob:  # the forward pass that drew this step's actions
            self.old_branch_log_prob[self.pos] = pending[0].cpu().numpy()
            self.n_recorded += 1
        self.pending_branch_log_prob = None
        super().add(obs, action, reward, episode_start, value, log_prob)

    def compute_returns_and_advantage(self, last_values: th.Tensor, dones: np.ndarray) -> None:
        self.advantages = segmented_gae(
            self.rewards,
            self.values,
            self.episode_starts,
            last_values.clone().cpu().numpy().flatten(),
            dones,
            self.gamma,
            self.gae_lambda,
            self.segment_length,
        )
        self.returns = self.advantages + self.values

    def _flat_observations(self, start: int, end: int) -> th.Tensor | TensorDict:
        obs: np.ndarray | dict[str, np.ndarray] = self.observations
        if isinstance(obs, dict):
            return {k: self.to_torch(v.reshape(-1, *v.shape[2:])[start:end]) for k, v in obs.items()}
        return self.to_torch(obs.reshape(-1, *obs.shape[2:])[start:end])

    def ensure_old_branch_log_prob(self, policy: Any) -> None:
        """
        The per-branch log-probabilities of the stored actions: as the rollout recorded them when it recorded every
        step (:func:`~sb3_branching.bppo.branch_log_prob.record_branch_log_prob`), else evaluated under ``policy``
        (:meth:`store_old_branch_log_prob`). Call once per rollout, before :meth:`get`.

        :param policy: the policy that collected the rollout, before any update
        """
        if self.n_recorded != self.buffer_size:
            self.store_old_branch_log_prob(policy)

    def store_old_branch_log_prob(self, policy: Any, chunk_size: int = 1024) -> None:
        """
        Evaluate the per-branch log-probabilities of the stored actions under ``policy`` (the policy that collected
        them, before any update): one more forward pass over the rollout. Call once per rollout, before :meth:`get`.
        """
        if self.generator_ready:
            raise RuntimeError("store_old_branch_log_prob must be called before the buffer is flattened by get()")
        total = self.buffer_size * self.n_envs
        actions = self.actions.reshape(total, -1)
        masks = None if self.action_masks is None else self.action_masks.reshape(total, -1)
        out = np.empty((total, self.n_branches), dtype=np.float32)
        with th.no_grad():
            for start in range(0, total, chunk_size):
                end = min(start + chunk_size, total)
                _, branch_lp, _ = policy.evaluate_branches(
                    self._flat_observations(start, end),
                    self.to_torch(actions[start:end]),
                    None if masks is None else th.as_tensor(masks[start:end], device=self.device),
                )
                out[start:end] = branch_lp.cpu().numpy()
        self.old_branch_log_prob = out.reshape(self.buffer_size, self.n_envs, self.n_branches)

    # SB3's samples are NamedTuples, which cannot be extended by subclassing: get and _get_samples return a wider
    # NamedTuple (every SB3 field, then old_branch_log_prob), which mypy cannot relate to SB3's
    def get(self, batch_size: int | None = None) -> Generator[BranchRolloutBufferSamples, None, None]:  # type: ignore[override]
        if not self.generator_ready:
            self.old_branch_log_prob = self.swap_and_flatten(self.old_branch_log_prob)
            if self.action_masks is not None:
                self.action_masks = self.swap_and_flatten(self.action_masks)
        yield from super().get(batch_size)  # type: ignore[misc]  # yields what _get_samples below returns

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> BranchRolloutBufferSamples:  # type: ignore[override]
        base = super()._get_samples(batch_inds, env)
        masks = None if self.action_masks is None else th.as_tensor(self.action_masks[batch_inds], device=self.device)
        return BranchRolloutBufferSamples(*base, self.to_torch(self.old_branch_log_prob[batch_inds]), masks)


class BranchRolloutBuffer(_BranchBufferMixin):
    """
    ``RolloutBuffer`` with segmented GAE, per-branch old log-probabilities and a reward check.

    :param segment_length: segment length ``T`` of the thesis' multi-process simulation, or ``None``
    :param n_branches: number of action branches
    :param mask_dims: number of discrete choices whose masks are stored (0: none)
    :param args: ``RolloutBuffer`` arguments
    :param kwargs: ``RolloutBuffer`` keyword arguments
    """


class BranchDictRolloutBuffer(_BranchBufferMixin, DictRolloutBuffer):  # type: ignore[misc]  # wider samples, as above
    """
    ``DictRolloutBuffer`` with segmented GAE, per-branch old log-probabilities and a reward check.

    :param segment_length: segment length ``T`` of the thesis' multi-process simulation, or ``None``
    :param n_branches: number of action branches
    :param mask_dims: number of discrete choices whose masks are stored (0: none)
    :param args: ``DictRolloutBuffer`` arguments
    :param kwargs: ``DictRolloutBuffer`` keyword arguments
    """
