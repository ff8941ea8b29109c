"""Callbacks for on-policy training with demonstrations (thesis 4.2.3, figure 4.5)."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy

from sb3_branching.bppo.bc import BC_LOSSES, BCTrainer, bc_rng, branch_names_of, record_stats
from sb3_branching.common.demonstrations import Demonstrations

__all__ = ["InterleavedBC"]


class InterleavedBC(BaseCallback):
    """
    Interleaves behaviour-cloning phases with reinforcement learning (thesis 4.2.3, parameters ``c`` and ``m``):
    once ``every_episodes`` episodes have finished since the last BC phase, ``gradient_steps`` BC updates on the
    demonstrations are run on the actor (the loss of :meth:`sb3_branching.BPPO.pretrain`), between rollouts: at
    the start of the next rollout, i.e. after the update on the rollout in which the count was reached, never in
    the middle of collecting one (which would change the policy the rollout's log-probabilities belong to).

    Works with :class:`~sb3_branching.BPPO` and with stock ``PPO`` / ``A2C`` with
    :class:`~sb3_branching.BranchingPolicy`. The BC optimizer is separate from the policy's (the critic and the
    policy optimizer's state are untouched) and is kept across phases. The demonstrations live in the callback,
    never on the model, so ``model.save`` does not write them. With a ``VecNormalize`` env, each phase normalises the
    demonstrations' observations with its statistics of that moment, as RL's are.

    Logs ``bc/loss`` (mean over the last phase), ``bc/phases``, ``bc/accuracy/<branch>`` and ``bc/mse/<branch>``.

    :param demonstrations: transitions with actions in the model's flat encoding
    :param every_episodes: ``c``, finished episodes (over all envs) between BC phases (thesis: 2)
    :param gradient_steps: ``m``, BC updates per phase (thesis: 500)
    :param batch_size: BC mini-batch size (thesis: 32)
    :param learning_rate: BC learning rate; ``None``: the model's current learning rate at each phase
    :param bc_loss: ``"thesis"`` or ``"nll"``
    :param seed: seed of the mini-batch sampling; ``None``: derived from the model's ``seed``
        (:func:`~sb3_branching.bppo.bc.bc_rng`), so that a seeded run reproduces its BC phases
    :param verbose: verbosity
    """

    def __init__(
        self,
        demonstrations: Demonstrations,
        every_episodes: int = 2,
        gradient_steps: int = 500,
        batch_size: int = 32,
        learning_rate: float | None = None,
        bc_loss: str = "thesis",
        seed: int | None = None,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        if every_episodes < 1 or gradient_steps < 0:
            raise ValueError(f"every_episodes must be >= 1 and gradient_steps >= 0, got {every_episodes}, {gradient_steps}")
        if bc_loss not in BC_LOSSES:
            raise ValueError(f"bc_loss must be one of {BC_LOSSES}, got {bc_loss!r}")
        self.demonstrations = demonstrations
        self.every_episodes = int(every_episodes)
        self.gradient_steps = int(gradient_steps)
        self.batch_size = int(batch_size)
        self.learning_rate = learning_rate
        self.bc_loss = bc_loss
        self.seed = seed
        self.trainer: BCTrainer | None = None
        self.episodes_since_phase = 0
        self.phases = 0
        self.last_stats: dict[str, Any] = {}
        self._branch_names: list[str] = []

    def _init_callback(self) -> None:
        lr = self._current_lr()
        max_grad_norm = getattr(self.model, "max_grad_norm", None)
        policy = self.model.policy
        if not isinstance(policy, ActorCriticPolicy):
            raise TypeError(
                f"InterleavedBC trains an actor-critic policy (BPPO, or PPO/A2C with BranchingPolicy), not a "
                f"{type(policy).__name__} of {type(self.model).__name__}"
            )
        rng = bc_rng(self.seed, self.model, "interleaved")
        vec_normalize = self.model.get_vec_normalize_env()
        self.trainer = BCTrainer(
            policy, self.demonstrations, self.batch_size, lr, self.bc_loss, max_grad_norm, rng, vec_normalize
        )
        self._branch_names = branch_names_of(self.model, self.trainer.demonstrations.action_dim)

    def _current_lr(self) -> float:
        if self.learning_rate is not None:
            return float(self.learning_rate)
        return float(self.model.lr_schedule(self.model._current_progress_remaining))

    def _on_step(self) -> bool:
        dones = self.locals.get("dones")
        if dones is not None:
            self.episodes_since_phase += int(np.sum(dones))
        return True

    def _on_rollout_start(self) -> None:
        if self.episodes_since_phase < self.every_episodes or self.gradient_steps == 0:
            return
        self.run_phase()

    def run_phase(self) -> dict[str, Any]:
        """Run one BC phase now (``gradient_steps`` updates) and log it; returns the averaged statistics."""
        assert self.trainer is not None, "the callback has not been initialised by learn()"
        self.trainer.set_learning_rate(self._current_lr())
        self.trainer.vec_normalize = self.model.get_vec_normalize_env()  # the env's, should set_env have changed it
        self.last_stats = self.trainer.train(self.gradient_steps)
        self.episodes_since_phase = 0
        self.phases += 1
        n_discrete = len(getattr(self.model.policy, "nvec", []))
        record_stats(self.logger, "bc", self.last_stats, self._branch_names, n_discrete)
        self.logger.record("bc/phases", self.phases)
        if self.verbose >= 1:
            print(f"BC phase {self.phases}: loss {self.last_stats['loss']:.4f} at {self.num_timesteps} steps")
        return self.last_stats
