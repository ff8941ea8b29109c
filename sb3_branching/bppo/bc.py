"""
Behaviour cloning on demonstrations for branching policies (thesis 4.2.3, eq. 4.2.6 - 4.2.8).

Shared by :meth:`sb3_branching.BPPO.pretrain` and :class:`sb3_branching.InterleavedBC` (and usable with stock
``PPO(BranchingPolicy)``): :func:`branch_bc_loss` is the loss, :class:`BCTrainer` runs gradient steps on the actor.
:class:`ValueTrainer` fits the critic on the demonstrations' discounted returns during pretraining (not in the
thesis: the BC -> RL handover, so that RL starts with a critic that knows the demonstrated states' values).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.utils import explained_variance
from stable_baselines3.common.vec_env import VecNormalize
from torch import nn
from torch.nn import functional as F

from sb3_branching.common.demonstrations import Demonstrations, check_actions_fit, complete_episodes, discounted_returns
from sb3_branching.common.distributions import HybridDistribution
from sb3_branching.common.optimizers import fused_optimizer_kwargs
from sb3_branching.common.spaces import hybrid_layout

__all__ = [
    "BC_LOSSES",
    "BCTrainer",
    "NoCompleteEpisodeError",
    "ValueTrainer",
    "actor_parameters",
    "bc_rng",
    "branch_bc_loss",
    "check_bc_actions",
    "critic_parameters",
]

BC_LOSSES = ("thesis", "nll")

#: the behaviour-cloning sampling streams a model's seed is split into (:func:`bc_rng`)
BC_STREAMS = {"pretrain": 0, "interleaved": 1, "value": 2}

_ENCODING_HINT = (
    "behaviour cloning needs actions in this policy's flat encoding, as load_demonstrations(..., env=env) gives for "
    "the env the model acts in (demonstrations loaded through DiscretizeActions hold bin indices, which are for BDQ; "
    "with HybridActionWrapper(normalize=True) continuous actions are in [-1, 1], not in the env's units)"
)


def branch_bc_loss(
    distribution: HybridDistribution, actions: th.Tensor, bc_loss: str = "thesis"
) -> tuple[th.Tensor, th.Tensor]:
    """
    The behaviour-cloning loss of one mini-batch, per branch and averaged over branches (eq. 4.2.8).

    * ``"thesis"``: cross-entropy ``-log P(a_E)`` for discrete branches (eq. 4.2.6) and the squared error
      ``(a_E - mu)^2`` of the Gaussian mean for continuous branches (eq. 4.2.7), each averaged over the batch.
    * ``"nll"``: the negative log-likelihood ``-log pi_d(a_E)`` of every branch (continuous ones included, so a
      learned std is trained too).

    A bound branch (a parameter of one choice of a parameterised action) adds 0 where the demonstration did not
    take its choice; every per-branch loss is still averaged over the whole batch.

    :param distribution: the policy's distribution on the demonstration observations
    :param actions: the demonstrated flat hybrid actions ``(batch, n_branches)``
    :param bc_loss: ``"thesis"`` or ``"nll"``
    :return: the loss (a scalar) and the per-branch losses ``(n_branches,)``
    """
    if bc_loss not in BC_LOSSES:
        raise ValueError(f"bc_loss must be one of {BC_LOSSES}, got {bc_loss!r}")
    if not isinstance(distribution, HybridDistribution):
        raise TypeError(f"Behaviour cloning needs a HybridDistribution (BranchingPolicy), got {type(distribution).__name__}")
    actions = actions.reshape(-1, distribution.n_branches)
    if bc_loss == "nll":
        per_branch = -distribution.branch_log_prob(actions).mean(dim=0)
    else:
        parts = []
        nd = distribution.n_discrete
        if nd:
            parts.append(-distribution.branch_log_prob(actions)[:, :nd].mean(dim=0))
        if distribution.n_continuous:
            squared_error = (actions[:, nd:] - distribution.mean) ** 2
            if distribution.bindings:  # a bound parameter's error counts where the demonstration chose its option
                active = distribution.branch_activity(actions)[:, nd:]
                squared_error = th.where(active, squared_error, squared_error.new_zeros(()))
            parts.append(squared_error.mean(dim=0))
        per_branch = parts[0] if len(parts) == 1 else th.cat(parts)
    return per_branch.mean(), per_branch


def check_bc_actions(demonstrations: Demonstrations, action_space: spaces.Space) -> None:
    """
    Check that demonstration actions are elements of a branching policy's action space in the encoding its branches
    use (discrete branches: indices ``0 .. n - 1``; continuous branches: within the space's bounds), with the check
    BDQ uses (:func:`~sb3_branching.common.demonstrations.check_actions_fit`), after refusing demonstrations that
    record another encoding (:meth:`~sb3_branching.Demonstrations.check_encoding`: normalised coordinates for a raw
    model fit every bound, and would teach it actions ten times too small).

    :param demonstrations: the demonstrations
    :param action_space: the policy's action space (a ``HybridBox``, ``Box``, ``Discrete``, ``MultiDiscrete`` or
        ``MultiBinary``)
    :raises ValueError: for another recorded encoding (naming the file and both encodings), the wrong number of
        branches, or a value that is NaN, infinite, out of bounds or (in a discrete branch) not an integer, naming
        the transition and the branch
    """
    demonstrations.check_encoding(action_space)
    nvec, _ = hybrid_layout(action_space)
    if isinstance(action_space, spaces.Box):  # HybridBox: its discrete bounds are [0, n - 1]
        low, high = action_space.low.reshape(-1), action_space.high.reshape(-1)
    else:
        low, high = np.zeros(len(nvec)), nvec - 1
    check_actions_fit(demonstrations, action_space, low, high, len(nvec), _ENCODING_HINT)


def bc_rng(seed: int | None, model: Any, stream: str) -> np.random.Generator:
    """
    The generator of behaviour cloning's mini-batch sampling: ``seed`` when given, else derived from the model's seed
    (``model.seed``, what ``--seed`` sets through rl-zoo3), so that a seeded run reproduces its BC phases too. The
    derived generator is a ``SeedSequence`` of ``(model.seed, stream, model.num_timesteps)``: pretraining and the
    interleaved phases draw independent streams, and an ``InterleavedBC`` started later in training (a second
    ``learn`` call) draws another one. A model without a seed gives an unseeded generator (SB3's convention).

    :param seed: an explicit seed (``None``: derive it)
    :param model: the SB3 model trained (any object with ``seed`` and ``num_timesteps``)
    :param stream: ``"pretrain"``, ``"interleaved"`` or ``"value"`` (pretraining's critic fit) (:data:`BC_STREAMS`)
    :return: the generator
    :raises ValueError: for an unknown stream
    """
    if stream not in BC_STREAMS:
        raise ValueError(f"stream must be one of {sorted(BC_STREAMS)}, got {stream!r}")
    if seed is not None:
        return np.random.default_rng(seed)
    model_seed = getattr(model, "seed", None)
    if model_seed is None:
        return np.random.default_rng()
    entropy = [int(model_seed) % 2**64, BC_STREAMS[stream], int(getattr(model, "num_timesteps", 0))]
    return np.random.default_rng(np.random.SeedSequence(entropy))


def _critic_parameter_ids(policy: ActorCriticPolicy) -> set[int]:
    critic: list[nn.Module] = [policy.value_net]
    value_mlp = getattr(policy.mlp_extractor, "value_net", None)
    if isinstance(value_mlp, nn.Module):
        critic.append(value_mlp)
    if not policy.share_features_extractor:
        critic.append(policy.vf_features_extractor)
    return {id(p) for module in critic for p in module.parameters()}


def actor_parameters(policy: ActorCriticPolicy) -> list[nn.Parameter]:
    """
    The parameters behaviour cloning trains: everything but the critic (``value_net``, the critic's MLP layers and,
    when the trunk is not shared, the critic's features extractor). A shared trunk belongs to the actor.

    :param policy: an actor-critic policy
    """
    excluded = _critic_parameter_ids(policy)
    return [p for p in policy.parameters() if id(p) not in excluded and p.requires_grad]


def critic_parameters(policy: ActorCriticPolicy) -> list[nn.Parameter]:
    """
    The parameters the critic fit of pretraining trains (:class:`ValueTrainer`): ``value_net``, the critic's MLP
    layers and, when the trunk is not shared, the critic's features extractor; the complement of
    :func:`actor_parameters`. A shared trunk is not among them.

    :param policy: an actor-critic policy
    """
    included = _critic_parameter_ids(policy)
    return [p for p in policy.parameters() if id(p) in included and p.requires_grad]


@contextmanager
def _frozen(parameters: list[nn.Parameter]) -> Iterator[None]:
    """``requires_grad = False`` on ``parameters`` inside the block (restored after it, also on an exception)."""
    was = [p.requires_grad for p in parameters]
    try:
        for p in parameters:
            p.requires_grad_(False)
        yield
    finally:
        for p, flag in zip(parameters, was):
            p.requires_grad_(flag)


class BCTrainer:
    """
    Gradient steps of behaviour cloning on the actor of a branching policy, with its own optimizer (the policy's
    optimizer class and keywords, Adam with its fused kernel: :func:`~sb3_branching.common.optimizers.fused_optimizer_kwargs`;
    the policy's optimizer and the critic are untouched). With ``vec_normalize`` (the model's ``VecNormalize``, which RL's
    observations come through) the demonstrations' observations are normalised by it, with its current statistics,
    exactly as the replay buffer normalises DQfD's demonstrations (SB3's ``BaseBuffer._normalize_obs``): BC and RL
    see the same inputs.

    :param policy: the policy (``BranchingPolicy`` or one with a ``HybridDistribution``)
    :param demonstrations: the transitions to clone (actions in the policy's flat encoding: checked by
        :func:`check_bc_actions`, so that bin indices or raw units are refused before any gradient step)
    :param batch_size: mini-batch size (thesis: 32)
    :param learning_rate: learning rate of the BC optimizer
    :param bc_loss: ``"thesis"`` or ``"nll"`` (see :func:`branch_bc_loss`)
    :param max_grad_norm: gradient clipping (``None``: none)
    :param seed: seed of the mini-batch sampling, or the generator itself (:func:`bc_rng` derives one from a
        model's seed)
    :param vec_normalize: the ``VecNormalize`` of the env RL trains on (``model.get_vec_normalize_env()``), or
        ``None`` (observations as stored)
    :raises ValueError: for an unknown ``bc_loss``, empty demonstrations, or actions that do not fit the policy
    """

    def __init__(
        self,
        policy: ActorCriticPolicy,
        demonstrations: Demonstrations,
        batch_size: int = 32,
        learning_rate: float = 2.5e-4,
        bc_loss: str = "thesis",
        max_grad_norm: float | None = None,
        seed: int | np.random.Generator | None = None,
        vec_normalize: VecNormalize | None = None,
    ):
        if bc_loss not in BC_LOSSES:
            raise ValueError(f"bc_loss must be one of {BC_LOSSES}, got {bc_loss!r}")
        if len(demonstrations) == 0:
            raise ValueError("Behaviour cloning needs at least one demonstration transition")
        check_bc_actions(demonstrations, policy.action_space)
        self.policy = policy
        self.demonstrations = demonstrations
        self.batch_size = int(batch_size)
        self.bc_loss = bc_loss
        self.max_grad_norm = max_grad_norm
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.vec_normalize = vec_normalize
        self.parameters = actor_parameters(policy)
        kwargs = fused_optimizer_kwargs(policy.optimizer_class, policy.optimizer_kwargs)
        self.optimizer = policy.optimizer_class(self.parameters, lr=learning_rate, **kwargs)  # type: ignore[call-arg]

    def set_learning_rate(self, learning_rate: float) -> None:
        """:param learning_rate: the new learning rate of the BC optimizer"""
        for group in self.optimizer.param_groups:
            group["lr"] = learning_rate

    def loss(self, batch: Demonstrations) -> tuple[th.Tensor, th.Tensor, HybridDistribution, th.Tensor]:
        """
        :param batch: demonstration transitions (observations as the env gives them: normalised here by
            ``vec_normalize``)
        :return: the loss, the per-branch losses, the distribution and the action tensor
        """
        observations = BaseBuffer._normalize_obs(batch.observations, self.vec_normalize)
        obs, _ = self.policy.obs_to_tensor(observations)
        actions = th.as_tensor(batch.actions, device=self.policy.device)
        distribution = self.policy.get_distribution(obs)
        loss, per_branch = branch_bc_loss(distribution, actions, self.bc_loss)  # type: ignore[arg-type]
        return loss, per_branch, distribution, actions  # type: ignore[return-value]

    def steps(self, gradient_steps: int) -> Iterator[dict[str, Any]]:
        """
        Run ``gradient_steps`` updates, yielding after each one its statistics: ``loss``, ``branch_loss``
        (per-branch losses), ``accuracy`` (per discrete branch: the mode equals the demonstrated choice) and ``mse``
        (per continuous branch: squared error of the Gaussian mean).

        :param gradient_steps: number of updates
        """
        was_training = self.policy.training
        self.policy.set_training_mode(True)
        try:
            for _ in range(int(gradient_steps)):
                batch = self.demonstrations.sample(self.batch_size, self.rng)
                loss, per_branch, dist, actions = self.loss(batch)
                self.optimizer.zero_grad()
                loss.backward()
                if self.max_grad_norm is not None:
                    th.nn.utils.clip_grad_norm_(self.parameters, self.max_grad_norm)
                self.optimizer.step()
                with th.no_grad():
                    nd = dist.n_discrete
                    accuracy = (
                        (dist.log_probs_table.argmax(dim=-1) == th.round(actions[:, :nd]).long()).float().mean(dim=0)
                        if nd
                        else actions.new_zeros(0)
                    )
                    mse = ((actions[:, nd:] - dist.mean) ** 2).mean(dim=0) if dist.n_continuous else actions.new_zeros(0)
                yield {
                    "loss": loss.item(),
                    "branch_loss": per_branch.detach().cpu().numpy(),
                    "accuracy": accuracy.cpu().numpy(),
                    "mse": mse.cpu().numpy(),
                }
        finally:
            self.policy.set_training_mode(was_training)

    def train(self, gradient_steps: int) -> dict[str, Any]:
        """
        Run ``gradient_steps`` updates.

        :param gradient_steps: number of updates
        :return: the statistics of :meth:`steps` averaged over the updates
        """
        return average_stats(list(self.steps(gradient_steps)))


class NoCompleteEpisodeError(ValueError):
    """Demonstrations without one episode that ends with a done: no exact return for :class:`ValueTrainer` to fit."""


class ValueTrainer:
    """
    Gradient steps of the critic on the demonstrations' discounted Monte-Carlo returns (MSE), with its own
    optimizer: the BC -> RL handover of :meth:`sb3_branching.BPPO.pretrain` (``fit_value=True``; not in the thesis).
    Behaviour cloning trains the actor only, so without it RL's first updates meet a cold critic: on the
    BC-pretrained Doom navigation policy's first rollout the value gradient was 50 times the policy gradient, and
    its advantages (returns minus a value of about 0) told the actor little about its actions.

    Only :func:`critic_parameters` are trained: with a shared trunk its parameters are frozen during the critic's
    forward and backward passes (the critic learns on the trunk's features as they are, detached, so the fit never
    moves the actor), without one the critic's own features extractor is trained too.

    The targets are :func:`~sb3_branching.common.demonstrations.discounted_returns` with the model's ``gamma``, on
    the transitions of complete episodes only (:func:`~sb3_branching.common.demonstrations.complete_episodes`: an
    episode cut without a done is left out rather than bootstrapped with 0). A done is taken as a terminal state
    (the dataset format does not distinguish time-limit truncations). With ``vec_normalize``, the observations are
    normalised as :class:`BCTrainer` normalises them, and the rewards by ``vec_normalize.normalize_reward`` (when its
    ``norm_reward`` is on: the scale RL's value targets are in; statistics of the moment, which RL goes on updating).

    :param policy: an actor-critic policy
    :param demonstrations: the transitions, in their order of time (rewards, dones and episode starts are used)
    :param gamma: the discount factor (the model's ``gamma``)
    :param batch_size: mini-batch size
    :param learning_rate: learning rate of the critic's optimizer
    :param max_grad_norm: gradient clipping (``None``: none)
    :param seed: seed of the mini-batch sampling, or the generator itself
    :param vec_normalize: the ``VecNormalize`` of the env RL trains on, or ``None``
    :raises NoCompleteEpisodeError: when no episode of the demonstrations ends with a done (no exact return to fit)
    """

    def __init__(
        self,
        policy: ActorCriticPolicy,
        demonstrations: Demonstrations,
        gamma: float,
        batch_size: int = 32,
        learning_rate: float = 2.5e-4,
        max_grad_norm: float | None = None,
        seed: int | np.random.Generator | None = None,
        vec_normalize: VecNormalize | None = None,
    ):
        complete = complete_episodes(demonstrations.dones, demonstrations.episode_starts)
        if not complete.any():
            raise NoCompleteEpisodeError(
                "no episode of the demonstrations ends with a done: fitting the value needs at least one complete "
                "episode (pass fit_value=False to pretrain on them)"
            )
        self.policy = policy
        self.demonstrations = demonstrations
        self.gamma = float(gamma)
        self.batch_size = int(batch_size)
        self.max_grad_norm = max_grad_norm
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.vec_normalize = vec_normalize
        self.indices = np.flatnonzero(complete)
        self.returns = self.targets(vec_normalize)
        self.parameters = critic_parameters(policy)
        critic = {id(p) for p in self.parameters}
        self._others = [p for p in policy.parameters() if id(p) not in critic and p.requires_grad]
        kwargs = fused_optimizer_kwargs(policy.optimizer_class, policy.optimizer_kwargs)
        self.optimizer = policy.optimizer_class(self.parameters, lr=learning_rate, **kwargs)  # type: ignore[call-arg]

    def targets(self, vec_normalize: VecNormalize | None = None) -> np.ndarray:
        """
        :param vec_normalize: scales the rewards by ``normalize_reward`` (``None``: rewards as stored)
        :return: the discounted return of every demonstration transition ``(n,)``
        """
        rewards = self.demonstrations.rewards
        if vec_normalize is not None:
            rewards = vec_normalize.normalize_reward(rewards)
        return discounted_returns(rewards, self.demonstrations.dones, self.gamma, self.demonstrations.episode_starts)

    def values(self, batch: Demonstrations) -> th.Tensor:
        """
        :param batch: demonstration transitions (observations normalised here by ``vec_normalize``)
        :return: the critic's values of their observations ``(batch,)``, differentiable in the critic's parameters
            only
        """
        observations = BaseBuffer._normalize_obs(batch.observations, self.vec_normalize)
        obs, _ = self.policy.obs_to_tensor(observations)
        with _frozen(self._others):
            return self.policy.predict_values(obs).flatten()

    def steps(self, gradient_steps: int) -> Iterator[dict[str, Any]]:
        """
        Run ``gradient_steps`` updates, yielding after each one its statistics: ``value_loss`` (the mini-batch's MSE
        before the update), ``values`` and ``returns`` (the mini-batch's predictions before the update and targets,
        for an explained variance over several steps).

        :param gradient_steps: number of updates
        """
        was_training = self.policy.training
        self.policy.set_training_mode(True)
        try:
            for _ in range(int(gradient_steps)):
                index = self.indices[self.rng.integers(0, len(self.indices), size=self.batch_size)]
                returns = th.as_tensor(self.returns[index], device=self.policy.device)
                values = self.values(self.demonstrations[index])  # a graph without the actor's parameters
                loss = F.mse_loss(values, returns)
                self.optimizer.zero_grad()
                loss.backward()
                if self.max_grad_norm is not None:
                    th.nn.utils.clip_grad_norm_(self.parameters, self.max_grad_norm)
                self.optimizer.step()
                yield {
                    "value_loss": loss.item(),
                    "values": values.detach().cpu().numpy(),
                    "returns": self.returns[index],
                }
        finally:
            self.policy.set_training_mode(was_training)

    def train(self, gradient_steps: int) -> dict[str, float]:
        """
        Run ``gradient_steps`` updates.

        :param gradient_steps: number of updates
        :return: :func:`value_stats` of the updates
        """
        return value_stats(list(self.steps(gradient_steps)))


def value_stats(stats: list[dict[str, Any]]) -> dict[str, float]:
    """
    :param stats: per-step statistics of :meth:`ValueTrainer.steps`
    :return: ``value_loss`` (mean) and ``explained_variance`` (of the pre-update predictions over all the steps'
        mini-batches); empty: ``{}``
    """
    if not stats:
        return {}
    values = np.concatenate([s["values"] for s in stats])
    returns = np.concatenate([s["returns"] for s in stats])
    return {
        "value_loss": float(np.mean([s["value_loss"] for s in stats])),
        "explained_variance": float(explained_variance(values, returns)),
    }


def average_stats(stats: list[dict[str, Any]]) -> dict[str, Any]:
    """:param stats: per-step statistics of :meth:`BCTrainer.steps`; returns their means (empty: ``{}``)"""
    if not stats:
        return {}
    return {k: np.mean([s[k] for s in stats], axis=0) for k in stats[0]}


def record_stats(logger: Any, prefix: str, stats: dict[str, Any], branch_names: list[str], n_discrete: int) -> None:
    """
    Record BC statistics with an SB3 logger: ``<prefix>/loss``, ``<prefix>/accuracy/<branch>`` (discrete branches)
    and ``<prefix>/mse/<branch>`` (continuous branches).

    :param logger: the SB3 logger
    :param prefix: ``"pretrain"`` or ``"bc"``
    :param stats: averaged statistics (:func:`average_stats`)
    :param branch_names: one name per branch
    :param n_discrete: number of discrete branches
    """
    if not stats:
        return
    logger.record(f"{prefix}/loss", float(stats["loss"]))
    for name, value in zip(branch_names[:n_discrete], np.atleast_1d(stats["accuracy"])):
        logger.record(f"{prefix}/accuracy/{name}", float(value))
    for name, value in zip(branch_names[n_discrete:], np.atleast_1d(stats["mse"])):
        logger.record(f"{prefix}/mse/{name}", float(value))


def branch_names_of(model: Any, n_branches: int) -> list[str]:
    """Branch names from the model (``BPPO.branch_names``) or its env's ``HybridActionWrapper``; else ``branch_<i>``."""
    names = getattr(model, "branch_names", None) if hasattr(type(model), "branch_names") else None
    if names is None and getattr(model, "env", None) is not None:
        try:
            names = model.env.get_attr("branch_names", indices=[0])[0]
        except (AttributeError, Exception):
            names = None
    if names is None or len(names) != n_branches:
        names = [f"branch_{i}" for i in range(n_branches)]
    return list(names)
