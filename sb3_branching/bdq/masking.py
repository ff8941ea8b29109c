"""
BDQ's invalid-action masks (:class:`ActionMaskMixin`): the env's ``action_masks()`` (sb3-contrib's convention) read at
every step; the greedy action, the exploration's random actions and the target's argmax keep to the valid choices.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th

from sb3_branching.common.masks import masks_supported, n_choices, pad_masks, random_valid_choices, vec_env_masks

if TYPE_CHECKING:
    from stable_baselines3.common.buffers import ReplayBuffer
    from stable_baselines3.common.noise import ActionNoise
    from stable_baselines3.common.type_aliases import RolloutReturn, TrainFreq
    from stable_baselines3.common.vec_env import VecEnv

__all__ = ["ActionMaskMixin", "masked_q_values"]


def masked_q_values(q_values: th.Tensor, masks: th.Tensor | None, nvec: np.ndarray) -> th.Tensor:
    """
    Q-values with ``-inf`` at the masked-out choices, so that an argmax or a max never takes them.

    :param q_values: ``(batch, n_branches, max_actions)``
    :param masks: ``(batch, sum(nvec))`` booleans, or ``None`` (returns ``q_values``)
    :param nvec: the number of choices of each branch
    """
    if masks is None:
        return q_values
    padded = pad_masks(masks.to(q_values.device), nvec, q_values.shape[0], "BDQ")
    return q_values.masked_fill(~padded, float("-inf"))


class ActionMaskMixin:
    """
    The masks of :class:`~sb3_branching.BDQ`. With ``use_masking`` and an env that has ``action_masks()``, every
    rollout step reads the masks of the current observations (the greedy action and the epsilon-greedy random
    choices, and the warm-up's uniform actions, are drawn among the valid choices), and the replay buffer stores the
    masks of each next observation, which the double-Q target's argmax then keeps to. A transition that ends its
    episode stores no masks (every choice valid): the env has already reset, so its masks are the next episode's.
    """

    use_masking: bool
    _current_masks: np.ndarray | None
    _masks_env: VecEnv | None
    _env_has_masks: bool
    _nvec: np.ndarray
    _action_start: np.ndarray
    env: VecEnv | None
    num_timesteps: int
    exploration_rate: float
    _last_obs: Any

    def _mask_choices(self) -> int:
        return n_choices(self.action_space)  # type: ignore[attr-defined]

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: Any,
        train_freq: TrainFreq,
        replay_buffer: ReplayBuffer,
        action_noise: ActionNoise | None = None,
        learning_starts: int = 0,
        log_interval: int | None = None,
    ) -> RolloutReturn:
        """SB3's ``collect_rollouts``, with the env's masks when it has them (see the class docstring)."""
        if getattr(self, "_masks_env", None) is not env:  # asked once per env (a SubprocVecEnv asks its workers)
            self._masks_env, self._env_has_masks = env, masks_supported(env)
        masking = self.use_masking and self._env_has_masks
        self._current_masks = vec_env_masks(env, self._mask_choices()) if masking else None
        if masking and hasattr(replay_buffer, "enable_action_masks"):  # SB3's own buffers store no masks: no target mask
            replay_buffer.enable_action_masks(self._mask_choices())
        try:
            return super().collect_rollouts(  # type: ignore[misc]
                env, callback, train_freq, replay_buffer, action_noise, learning_starts, log_interval
            )
        finally:
            self._current_masks = None

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        masks = self._current_masks
        if masks is None:
            return super()._sample_action(learning_starts, action_noise, n_envs)  # type: ignore[misc]
        if self.num_timesteps < learning_starts:  # warm-up: uniform over the valid choices
            action = random_valid_choices(masks, self._nvec) + self._action_start
            action = action.reshape(n_envs, *self.action_space.shape)  # type: ignore[attr-defined]
        else:
            action, _ = self.predict(self._last_obs, deterministic=False, action_masks=masks)  # type: ignore[attr-defined]
        return action, action

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: Any,
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        if self._current_masks is not None and self.env is not None:
            masks = vec_env_masks(self.env, self._mask_choices())
            stored = masks.copy()
            stored[np.asarray(dones, dtype=bool)] = True  # the env has reset: these are the next episode's masks
            replay_buffer.pending_next_masks = stored  # type: ignore[attr-defined]
            self._current_masks = masks
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)  # type: ignore[misc]

    def _explore_masked(self, n_obs: int, masks: np.ndarray | None) -> np.ndarray:
        """
        The random actions of epsilon-greedy exploration, ``(n_obs, n_branches)``: uniform over the valid choices
        (all without masks).
        """
        if masks is None:
            return np.random.randint(0, self._nvec, size=(n_obs, len(self._nvec))) + self._action_start
        return random_valid_choices(np.broadcast_to(masks, (n_obs, masks.shape[-1])), self._nvec) + self._action_start
