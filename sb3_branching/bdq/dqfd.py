"""
Deep Q-learning from Demonstrations for the branching Q-network (thesis 3.3, 4.3.2; Hester et al. 2018).

:class:`DQfDMixin` gives :class:`~sb3_branching.BDQ` its demonstration side: demonstrations stored permanently in
the prioritized replay buffer (:meth:`DQfDMixin.set_demonstrations`), the pretraining phase on demonstrations only
(:meth:`DQfDMixin.pretrain`) and the L2 coefficient ``lambda_3``. The loss terms themselves (large margin, n-step
TD) are in :mod:`sb3_branching.bdq.losses`; :meth:`BDQ.compute_loss` combines them (eq. 3.3.2).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.utils import configure_logger, polyak_update, update_learning_rate

from sb3_branching.common.buffers import PrioritizedReplayBuffer
from sb3_branching.common.demonstrations import Demonstrations, check_actions_fit

if TYPE_CHECKING:
    from gymnasium import spaces
    from stable_baselines3.common.buffers import ReplayBuffer
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.type_aliases import Schedule
    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_branching.bdq.losses import BDQLoss
    from sb3_branching.bdq.policies import BranchingQNetwork, BranchingQPolicy

__all__ = ["DQfDMixin", "check_dqfd_arguments"]

SelfDQfD = TypeVar("SelfDQfD", bound="DQfDMixin")


def check_dqfd_arguments(
    demonstrations: Any, n_step_horizon: int, lambda_n: float, lambda_margin: float, l2_coef: float | None, margin: float
) -> None:
    """
    Check the DQfD arguments of :class:`~sb3_branching.BDQ` (see its docstring for their meaning).

    :param demonstrations: ``None`` or a :class:`~sb3_branching.Demonstrations`
    :param n_step_horizon: ``n`` of the n-step loss
    :param lambda_n: weight of the n-step loss
    :param lambda_margin: weight of the large-margin loss
    :param l2_coef: L2 coefficient or ``None``
    :param margin: margin of the large-margin loss
    :raises ValueError: for a value out of range
    :raises TypeError: for demonstrations of another type
    """
    if isinstance(n_step_horizon, bool) or int(n_step_horizon) != n_step_horizon or n_step_horizon < 1:
        raise ValueError(f"n_step_horizon must be an int >= 1, got {n_step_horizon!r}")
    for name, value in (("lambda_n", lambda_n), ("lambda_margin", lambda_margin), ("margin", margin)):
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value}")
    if l2_coef is not None and not (np.isfinite(l2_coef) and l2_coef >= 0):
        raise ValueError(f"l2_coef must be a finite number >= 0 (or None), got {l2_coef}")
    if demonstrations is not None and not isinstance(demonstrations, Demonstrations):
        raise TypeError(f"demonstrations must be a Demonstrations, got {type(demonstrations).__name__}")


class DQfDMixin:
    """
    The demonstration side of :class:`~sb3_branching.BDQ` (DQfD, thesis 3.3): permanent demonstrations in the
    prioritized replay buffer, the pretraining phase and the L2 coefficient. Mixed into ``BDQ`` before
    ``OffPolicyAlgorithm``; it relies on BDQ's attributes declared below.
    """

    # provided by BDQ / OffPolicyAlgorithm
    demonstrations: Demonstrations | None
    l2_coef: float | None
    pretrain_steps: int
    learning_starts: int
    replay_buffer: ReplayBuffer | None
    action_space: spaces.Space
    policy: BranchingQPolicy
    q_net: BranchingQNetwork
    q_net_target: BranchingQNetwork
    batch_norm_stats: list[th.Tensor]
    batch_norm_stats_target: list[th.Tensor]
    batch_size: int
    tau: float
    target_update_interval: int
    verbose: int
    tensorboard_log: str | None
    lr_schedule: Schedule
    _current_progress_remaining: float
    _vec_normalize_env: VecNormalize | None
    _action_start: np.ndarray
    _nvec: np.ndarray
    _logger: Logger

    if TYPE_CHECKING:

        @property
        def logger(self) -> Logger: ...

        @property
        def n_branches(self) -> int: ...

        def _update(self, replay_data: Any, prioritized: bool) -> BDQLoss: ...

        def _branch_actions(self, actions: th.Tensor) -> th.Tensor: ...

    @property
    def effective_l2_coef(self) -> float:
        """``lambda_3`` in use: ``l2_coef``, or (``None``) 1e-5 with demonstrations and 0 without."""
        if self.l2_coef is not None:
            return self.l2_coef
        return 1e-5 if self.has_demonstrations else 0.0

    @property
    def has_demonstrations(self) -> bool:
        """Whether the replay buffer holds demonstrations."""
        return isinstance(self.replay_buffer, PrioritizedReplayBuffer) and self.replay_buffer.n_demonstrations > 0

    def _check_demonstrations(self, demonstrations: Demonstrations) -> None:
        if not isinstance(demonstrations, Demonstrations):
            raise TypeError(f"demonstrations must be a Demonstrations, got {type(demonstrations).__name__}")
        if len(demonstrations) == 0:
            raise ValueError("The demonstrations are empty (0 transitions)")
        demonstrations.check_encoding(self.action_space)  # e.g. HybridBox vectors recorded without DiscretizeActions
        low, high = self._action_start, self._action_start + self._nvec - 1
        hint = (
            "load them with the env the model acts in, through the same wrappers (load_demonstrations(..., env=env) "
            "with this env's DiscretizeActions)"
        )
        check_actions_fit(demonstrations, self.action_space, low, high, self.n_branches, hint)

    def set_demonstrations(self, demonstrations: Demonstrations) -> None:
        """
        Store demonstration transitions permanently in the replay buffer (replacing any stored before).

        :param demonstrations: transitions with actions in this model's encoding and the env's own observations
        :raises ValueError: for empty demonstrations, or actions or observations that do not fit the model
        """
        if not isinstance(self.replay_buffer, PrioritizedReplayBuffer):
            raise ValueError(
                "Demonstrations (DQfD) need a PrioritizedReplayBuffer, got "
                f"{type(self.replay_buffer).__name__ if self.replay_buffer is not None else None}"
            )
        self._check_demonstrations(demonstrations)
        self.replay_buffer.set_demonstrations(demonstrations)
        self.demonstrations = demonstrations

    def pretrain(
        self: SelfDQfD,
        demonstrations: Demonstrations | None = None,
        gradient_steps: int = 50_000,
        batch_size: int | None = None,
        learning_rate: float | None = None,
        log_interval: int = 1000,
        progress_bar: bool = False,
    ) -> SelfDQfD:
        """
        DQfD's pretraining phase (thesis 3.3, 4.3.2): gradient steps on demonstration batches only, with the full
        loss ``J`` (1-step TD, n-step, large margin, L2), updating the demonstrations' priorities and the target
        network every ``target_update_interval`` gradient steps. ``learn()`` afterwards samples mixed batches.

        Pretraining ends the warm-up: ``learning_starts`` is set to 0 (when ``gradient_steps > 0``), so that
        ``learn()`` acts with the pretrained network (epsilon-greedy with the configured schedule) and learns from its
        first env step, as DQfD's interacting phase does (Hester et al. 2018), instead of SB3's ``learning_starts``
        steps of uniformly random actions, which would throw the pretraining's policy away for those steps. A model
        that was never pretrained keeps SB3's warm-up.

        Logs ``pretrain/loss``, ``pretrain/td_loss``, ``pretrain/margin_loss``, ``pretrain/n_step_loss`` (when
        ``lambda_n > 0``), ``pretrain/td_error`` and ``pretrain/accuracy`` (fraction of branches whose greedy action
        is the demonstrated one) every ``log_interval`` steps (the step axis is the gradient step).

        :param demonstrations: demonstrations to store first (replacing those stored); ``None``: those the model
            already has (``BDQ(..., demonstrations=demos)``)
        :param gradient_steps: number of updates (thesis: 50,000)
        :param batch_size: mini-batch size; ``None``: the model's ``batch_size`` (thesis: 32)
        :param learning_rate: learning rate of the pretraining; ``None``: the model's current one
        :param log_interval: gradient steps between log dumps
        :param progress_bar: show a progress bar
        :return: self
        :raises ValueError: without demonstrations
        """
        if demonstrations is not None and (demonstrations is not self.demonstrations or not self.has_demonstrations):
            self.set_demonstrations(demonstrations)
        if not self.has_demonstrations:
            raise ValueError(
                "pretrain needs demonstrations: BDQ(..., demonstrations=demos), model.set_demonstrations(demos) or "
                "model.pretrain(demos)"
            )
        buffer = self.replay_buffer
        assert isinstance(buffer, PrioritizedReplayBuffer)
        prioritized = buffer.prioritized
        batch_size = self.batch_size if batch_size is None else int(batch_size)
        if getattr(self, "_logger", None) is None:
            self._logger = configure_logger(self.verbose, self.tensorboard_log, "BDQ_pretrain")
        lr = self.lr_schedule(self._current_progress_remaining) if learning_rate is None else float(learning_rate)
        update_learning_rate(self.policy.optimizer, lr)
        self.policy.set_training_mode(True)
        bar = None
        if progress_bar:
            from tqdm.rich import tqdm

            bar = tqdm(total=int(gradient_steps), desc="pretrain")
        sums: dict[str, float] = {}
        count = 0
        interval = max(int(log_interval), 1)
        try:
            for step in range(1, int(gradient_steps) + 1):
                replay_data = buffer.sample_demonstrations(batch_size, env=self._vec_normalize_env)
                out = self._update(replay_data, prioritized)
                self.pretrain_steps += 1
                if self.pretrain_steps % self.target_update_interval == 0:
                    polyak_update(self.q_net.parameters(), self.q_net_target.parameters(), self.tau)
                    polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
                with th.no_grad():
                    accuracy = (out.q_values.argmax(dim=-1) == self._branch_actions(replay_data.actions)).float().mean()
                stats = {"loss": out.loss.detach(), "td_error": out.td_errors.abs().mean(), "accuracy": accuracy}
                stats.update({k: v for k, v in (out.terms or {}).items() if k != "demo_fraction"})
                for name, value in stats.items():
                    sums[name] = sums.get(name, 0.0) + float(value)
                count += 1
                if bar is not None:
                    bar.update(1)
                if step % interval == 0 or step == gradient_steps:
                    for name, total in sums.items():
                        self.logger.record(f"pretrain/{name}", total / count)
                    self.logger.record("pretrain/gradient_steps", self.pretrain_steps)
                    self.logger.dump(self.pretrain_steps)
                    sums, count = {}, 0
        finally:
            if bar is not None:
                bar.close()
        if gradient_steps > 0:
            self._end_warm_up()
        return self

    def _end_warm_up(self) -> None:
        """After pretraining: no uniformly random warm-up steps in ``learn()`` (see :meth:`pretrain`)."""
        if self.learning_starts > 0:
            if self.verbose >= 1:
                print(
                    f"BDQ.pretrain: learning_starts {self.learning_starts} -> 0 (a pretrained model acts with its "
                    "network and learns from the first env step, as DQfD)"
                )
            self.learning_starts = 0
