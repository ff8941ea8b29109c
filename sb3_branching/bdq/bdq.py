"""Branching Dueling Q-Network (thesis 3.2, 4.3.1; Tavakoli et al. 2018, "Action Branching Architectures for Deep RL")."""

from __future__ import annotations

import warnings
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import (
    LinearSchedule,
    get_parameters_by_name,
    polyak_update,
)

from sb3_branching.bdq.dqfd import DQfDMixin, check_dqfd_arguments
from sb3_branching.bdq.losses import TD_TARGETS, BDQLoss, branch_td_loss, branch_td_targets, large_margin_loss
from sb3_branching.bdq.masking import ActionMaskMixin, masked_q_values
from sb3_branching.bdq.policies import (
    BranchingQNetwork,
    BranchingQPolicy,
    CnnPolicy,
    MlpPolicy,
    MultiInputPolicy,
    branch_layout,
)
from sb3_branching.common.binding import branch_activity
from sb3_branching.common.buffers import PrioritizedReplayBuffer
from sb3_branching.common.demonstrations import Demonstrations
from sb3_branching.common.distributions import NonFiniteError, non_finite_names
from sb3_branching.common.save_util import OffPolicyAtomicSaveMixin
from sb3_branching.common.spaces import branch_bindings

__all__ = ["BDQ", "BDQLoss"]

SelfBDQ = TypeVar("SelfBDQ", bound="BDQ")

LOSSES = ("mse", "huber")


def _buffer_kwargs(buffer_class: type[ReplayBuffer], kwargs: dict[str, Any], wanted: dict[str, Any], dqfd: bool) -> None:
    """Put BDQ's buffer arguments into ``kwargs`` (a PrioritizedReplayBuffer), refusing contradicting ones."""
    if not issubclass(buffer_class, PrioritizedReplayBuffer):
        if dqfd:
            raise ValueError(
                "Demonstrations (DQfD) and the n-step loss need a PrioritizedReplayBuffer replay_buffer_class, "
                f"got {buffer_class.__name__}"
            )
        return
    for name, value in wanted.items():
        given = kwargs.setdefault(name, value)
        if given != value:
            raise ValueError(f"replay_buffer_kwargs[{name!r}]={given!r} contradicts the BDQ argument {value!r}")


class BDQ(OffPolicyAtomicSaveMixin, DQfDMixin, ActionMaskMixin, OffPolicyAlgorithm):
    """
    Branching Dueling Q-Network (BDQ): dueling double DQN with one action branch per action dimension, a shared
    trunk and prioritized replay (thesis 3.2, 4.3.1; Tavakoli et al. 2018).

    Action spaces: ``MultiDiscrete`` (one branch per coordinate), ``MultiBinary`` and ``Discrete`` (one branch).
    Continuous or hybrid action spaces: wrap the env with :class:`~sb3_branching.DiscretizeActions` first.

    * TD targets per branch with double Q (``a*_d`` from the online net, evaluated by the target net):
      ``td_target="mean"`` (eq. 3.2.4, default), ``"max"`` (3.2.3) or ``"independent"`` (3.2.2). Timeouts bootstrap
      (SB3's ``handle_timeout_termination``).
    * Loss: mean over branches of the squared (``loss="mse"``, eq. 3.2.5) or Huber TD error, weighted by the
      importance weights; gradient norm clipped to ``max_grad_norm``.
    * Priorities: ``sum_d |delta_d| + priority_eps`` (eq. 3.2.6); ``beta`` annealed to ``final_beta`` (1) over the
      training. ``prioritized_replay=False``: uniform replay. Buffer options (``alpha``, ``beta``, ``priority_eps``,
      ``frame_stack`` for the lazy pixel storage, ...) go in ``replay_buffer_kwargs``; see
      :class:`~sb3_branching.PrioritizedReplayBuffer`.
    * Exploration: per-branch epsilon-greedy (each branch independently takes a uniformly random action with
      probability epsilon), epsilon annealed linearly as in SB3's DQN. ``predict(deterministic=True)`` is greedy in
      every branch.

    **Demonstrations (DQfD, thesis 3.3, 4.3.2; Hester et al. 2018)**: with ``demonstrations`` (or after
    :meth:`set_demonstrations` / :meth:`pretrain` with demonstrations) the demonstration transitions live permanently
    in the prioritized replay buffer, outside the agent's ring (agent data never overwrites them, and they are not
    written into the model zip: pass them again to ``BDQ.load(..., demonstrations=demos)``, or use
    ``save_replay_buffer``, which keeps them). :meth:`pretrain` trains on demonstrations only, then ``learn()`` samples
    mixed batches and acts with the pretrained network from its first step (pretraining sets ``learning_starts`` to
    0). The loss (eq. 3.3.2) is, per sample and averaged over the batch with the importance weights,

        ``J = J_DQ + lambda_n J_n + lambda_margin J_E`` (plus ``l2_coef * 1/2 ||theta||^2``, ``lambda_3``)

    where each term is averaged over the branches like the TD loss: ``J_DQ`` the 1-step double-Q loss (eq. 3.2.5),
    ``J_n`` the same with n-step returns (``n_step_horizon``, within episodes, for demonstration and agent data
    alike; computed only when ``lambda_n > 0``), ``J_E`` the large-margin loss (eq. 3.3.1, ``margin``) on demonstration
    samples only (0 for agent samples). The L2 term's gradient ``l2_coef * theta`` is added to the gradient of
    every online parameter after the shared-trunk rescaling and before clipping (coupled weight decay). Priorities:
    ``sum_d |delta_d| + eps`` (1-step TD errors) with ``eps = demo_priority_eps`` (``eps_d``) for demonstrations and
    ``agent_priority_eps`` (``eps_a``) for agent data. Thesis values (4.3.2): ``lambda_1 = lambda_n = 0``,
    ``lambda_2 = lambda_margin = 1``, ``lambda_3 = l2_coef = 1e-5``, ``eps_d = 0.01``, ``eps_a = 1e-4``, 50,000
    pretraining steps; DQfD's ``n = 10`` and margin 0.8::

        demos = load_demonstrations("data/", "MineRLNavigateDense-v0", env=env)  # env ends with DiscretizeActions
        model = BDQ("MultiInputPolicy", env, demonstrations=demos)
        model.pretrain(gradient_steps=50_000).learn(1_000_000)

    Demonstration observations are the env's own (single frames, channel-last): the buffer transposes and stacks
    them to the model's observation space (``VecTransposeImage``, ``VecFrameStack``).

    Thesis hyperparameters (4.3.1): batch 32, gamma 0.99, lr 2.5e-4 (the default here), PER eps 1e-4 (the buffer's
    default), epsilon 1 -> 0.1 over 1e6 steps (``exploration_final_eps=0.1``,
    ``exploration_fraction=1e6 / total_timesteps``), buffer 1e6 with 4 stacked 64x64x3 frames::

        env = VecFrameStack(venv, n_stack=4)  # channel-last frames; SB3 transposes them to 12x64x64
        model = BDQ("MultiInputPolicy", env, replay_buffer_kwargs=dict(frame_stack=4))  # ~13 GB instead of ~98 GB

    :param policy: policy class or alias (``"MlpPolicy"``, ``"CnnPolicy"``, ``"MultiInputPolicy"``: all
        :class:`~sb3_branching.BranchingQPolicy`, which picks the trunk from the observation space)
    :param env: environment (or its gymnasium id)
    :param learning_rate: learning rate (or schedule of the remaining progress)
    :param buffer_size: replay buffer size
    :param learning_starts: steps of uniformly random actions collected before learning starts (SB3's warm-up);
        :meth:`pretrain` sets it to 0: a pretrained model acts with its network from the first step (DQfD)
    :param batch_size: minibatch size
    :param tau: soft update coefficient of the target network (1 = hard update)
    :param gamma: discount factor
    :param train_freq: update the model every ``train_freq`` steps (or ``(n, "episode")``)
    :param gradient_steps: gradient steps after each rollout (``-1``: as many as env steps)
    :param replay_buffer_class: replay buffer class (default :class:`~sb3_branching.PrioritizedReplayBuffer`)
    :param replay_buffer_kwargs: replay buffer keyword arguments
    :param optimize_memory_usage: memory-efficient replay (see SB3; needs ``handle_timeout_termination=False``)
    :param prioritized_replay: prioritized (True) or uniform (False) replay, when the buffer is a
        ``PrioritizedReplayBuffer``
    :param td_target: ``"mean"``, ``"max"`` or ``"independent"``
    :param loss: ``"mse"`` (thesis) or ``"huber"``
    :param double_q: double Q-learning (argmax from the online network); ``False`` uses the target network's max
    :param target_update_interval: update the target network every ``target_update_interval`` env steps
    :param exploration_fraction: fraction of the training over which epsilon is annealed
    :param exploration_initial_eps: initial epsilon
    :param exploration_final_eps: final epsilon
    :param max_grad_norm: gradient clipping norm
    :param demonstrations: demonstration transitions (DQfD), actions in this model's encoding (MultiDiscrete
        indices: ``load_demonstrations(..., env=env)`` with the env's ``DiscretizeActions``)
    :param n_step_horizon: ``n`` of the n-step return in the loss ``J_n`` (DQfD: 10). Not SB3's ``n_steps`` of
        off-policy algorithms, which would replace the 1-step target: BDQ keeps that at 1 and adds ``J_n`` beside it.
        (Models saved with its earlier name ``n_step`` load.)
    :param lambda_n: ``lambda_1``, weight of ``J_n`` (thesis: 0; ``> 0`` makes the buffer compute n-step returns)
    :param lambda_margin: ``lambda_2``, weight of the large-margin loss ``J_E`` (thesis: 1)
    :param l2_coef: ``lambda_3``, L2 regularisation (``1/2 ||theta||^2``); ``None``: 1e-5 (thesis) when the model has
        demonstrations, 0 without
    :param margin: the margin ``l(a_E, a)`` of the large-margin loss (DQfD: 0.8)
    :param demo_priority_eps: ``eps_d``, priority bonus of demonstration transitions (thesis: 0.01)
    :param agent_priority_eps: ``eps_a``, priority bonus of agent transitions; ``None``: the buffer's
        ``priority_eps`` (default 1e-4, the thesis value)
    :param use_masking: use the env's invalid-action masks when it has them (``action_masks()``, the sb3-contrib
        convention; :class:`~sb3_branching.bdq.masking.ActionMaskMixin`)
    :param stats_window_size: episodes averaged in the rollout logs
    :param tensorboard_log: tensorboard log folder
    :param policy_kwargs: keyword arguments of the policy (``net_arch``, ``dueling``, ``rescale_shared_gradients``,
        ``features_extractor_class``, ...)
    :param verbose: verbosity
    :param seed: random seed
    :param device: torch device
    :param _init_setup_model: build the networks at creation
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    exploration_schedule: Schedule
    q_net: BranchingQNetwork
    q_net_target: BranchingQNetwork
    policy: BranchingQPolicy

    def __init__(
        self,
        policy: str | type[BranchingQPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 2.5e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 32,
        tau: float = 1.0,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 4,
        gradient_steps: int = 1,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        prioritized_replay: bool = True,
        td_target: str = "mean",
        loss: str = "mse",
        double_q: bool = True,
        target_update_interval: int = 10000,
        exploration_fraction: float = 0.1,
        exploration_initial_eps: float = 1.0,
        exploration_final_eps: float = 0.05,
        max_grad_norm: float = 10,
        demonstrations: Demonstrations | None = None,
        n_step_horizon: int = 10,
        lambda_n: float = 0.0,
        lambda_margin: float = 1.0,
        l2_coef: float | None = None,
        margin: float = 0.8,
        demo_priority_eps: float = 0.01,
        agent_priority_eps: float | None = None,
        use_masking: bool = True,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if td_target not in TD_TARGETS:
            raise ValueError(f"td_target must be one of {TD_TARGETS}, got {td_target!r}")
        if loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
        for name, value in (
            ("exploration_initial_eps", exploration_initial_eps),
            ("exploration_final_eps", exploration_final_eps),
        ):
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value}")
        if not 0.0 < exploration_fraction <= 1.0:
            raise ValueError(f"exploration_fraction must be in (0, 1], got {exploration_fraction}")
        if not 0.0 <= tau <= 1.0:
            raise ValueError(f"tau must be in [0, 1], got {tau}")
        if int(target_update_interval) < 1:
            raise ValueError(f"target_update_interval must be >= 1, got {target_update_interval}")
        if not max_grad_norm > 0:
            raise ValueError(f"max_grad_norm must be > 0, got {max_grad_norm}")
        check_dqfd_arguments(demonstrations, n_step_horizon, lambda_n, lambda_margin, l2_coef, margin)
        replay_buffer_kwargs = dict(replay_buffer_kwargs or {})
        if replay_buffer_class is None:
            replay_buffer_class = PrioritizedReplayBuffer
        wanted: dict[str, Any] = {"prioritized": prioritized_replay, "demo_priority_eps": demo_priority_eps}
        if agent_priority_eps is not None:
            wanted["priority_eps"] = agent_priority_eps
        if lambda_n > 0:
            wanted.update(n_step=int(n_step_horizon), gamma=gamma)  # the buffer's n-step windows
        _buffer_kwargs(replay_buffer_class, replay_buffer_kwargs, wanted, demonstrations is not None or lambda_n > 0)
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise=None,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=1,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            supported_action_spaces=None,  # checked below, with a message that says what to do
            support_multi_env=True,
        )
        if getattr(self, "action_space", None) is not None:  # absent while BDQ.load builds the model
            branch_layout(self.action_space)
        self.prioritized_replay = prioritized_replay
        self.td_target = td_target
        self.loss = loss
        self.double_q = double_q
        self.exploration_initial_eps = exploration_initial_eps
        self.exploration_final_eps = exploration_final_eps
        self.exploration_fraction = exploration_fraction
        self.target_update_interval = int(target_update_interval)
        self._n_calls = 0
        self.max_grad_norm = max_grad_norm
        self.exploration_rate = 0.0
        self.demonstrations = demonstrations
        self.n_step_horizon = int(n_step_horizon)
        self.lambda_n = float(lambda_n)
        self.lambda_margin = float(lambda_margin)
        self.l2_coef = None if l2_coef is None else float(l2_coef)
        self.margin = float(margin)
        self.demo_priority_eps = float(demo_priority_eps)
        self.agent_priority_eps = None if agent_priority_eps is None else float(agent_priority_eps)
        self.use_masking = bool(use_masking)
        self._current_masks = None
        self.pretrain_steps = 0
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        if "n_step" in self.__dict__:  # a model saved before n_step was renamed n_step_horizon (BDQ.load)
            self.n_step_horizon = int(self.__dict__.pop("n_step"))
        nvec, start = branch_layout(self.action_space)
        super()._setup_model()
        self._create_aliases()
        self.batch_norm_stats = get_parameters_by_name(self.q_net, ["running_"])
        self.batch_norm_stats_target = get_parameters_by_name(self.q_net_target, ["running_"])
        self.exploration_schedule = LinearSchedule(
            self.exploration_initial_eps, self.exploration_final_eps, self.exploration_fraction
        )
        self._nvec = nvec
        self._bindings = branch_bindings(self.action_space)
        self._action_start = start
        self._action_start_t = th.as_tensor(start, dtype=th.long, device=self.device)
        if self.demonstrations is not None:
            self.set_demonstrations(self.demonstrations)
        if self.n_envs > 1 and self.n_envs > self.target_update_interval:
            warnings.warn(
                "The number of environments used is greater than the target network "
                f"update interval ({self.n_envs} > {self.target_update_interval}), "
                "therefore the target network will be updated after each call to env.step() "
                f"which corresponds to {self.n_envs} steps."
            )

    def _create_aliases(self) -> None:
        self.q_net = self.policy.q_net
        self.q_net_target = self.policy.q_net_target
        # Gradient clipping over the online network only (the target network has no gradients); a cached list
        # avoids walking the module tree at every step.
        self._q_params = list(self.q_net.parameters())

    @property
    def n_branches(self) -> int:
        return len(self._nvec)

    def _on_step(self) -> None:
        """Target network update and exploration schedule, after every env step (as SB3's DQN)."""
        self._n_calls += 1
        if self._n_calls % max(self.target_update_interval // self.n_envs, 1) == 0:
            polyak_update(self.q_net.parameters(), self.q_net_target.parameters(), self.tau)
            polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
        self.exploration_rate = self.exploration_schedule(self._current_progress_remaining)
        self.logger.record("rollout/exploration_rate", self.exploration_rate)

    # --- losses ----------------------------------------------------------------------------------------------------
    def _branch_actions(self, actions: th.Tensor) -> th.Tensor:
        """Stored actions -> per-branch action indices ``(batch, n_branches)``."""
        idx = actions.long().reshape(actions.shape[0], -1)
        if self.q_net.has_start:
            idx = idx - self._action_start_t
        return idx

    def compute_loss(self, replay_data: Any) -> BDQLoss:
        """
        BDQ loss of a batch (eq. 3.2.2-3.2.5), importance-weighted when the batch has ``weights``; with the DQfD
        terms (eq. 3.3.2) when the batch has demonstration samples (``is_demo``, large-margin loss) or n-step returns
        (``replay_data.n_step``, used when ``lambda_n > 0``). A bound branch (``DiscretizeActions`` of a
        parameterised ``HybridBox``: a parameter of a choice not taken) adds no loss term and no priority there; the
        averages still divide by the number of branches, and the ``"mean"`` target still averages every branch.

        :param replay_data: a batch from the replay buffer
        :return: the loss and the per-branch TD errors
        """
        obs = replay_data.observations
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        q_values = self.q_net.q_values(obs)
        targets = self._td_targets(
            replay_data.next_observations, replay_data.rewards, replay_data.dones, discounts, replay_data.next_action_masks
        )
        actions = self._branch_actions(replay_data.actions)
        q_taken = q_values.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
        weights = getattr(replay_data, "weights", None)
        per_branch = branch_td_loss(q_taken, targets, self.loss)
        q_detached = q_taken.detach()
        td_errors = targets - q_detached
        active = branch_activity(actions, self._bindings, len(self._nvec)) if self._bindings else None
        if active is not None:  # a bound branch (a parameter of a choice not taken) has no loss and no priority
            per_branch, td_errors = (th.where(active, x, x.new_zeros(())) for x in (per_branch, td_errors))
        is_demo = getattr(replay_data, "is_demo", None)
        n_step = getattr(replay_data, "n_step", None) if self.lambda_n > 0 else None
        use_margin = is_demo is not None and self.lambda_margin > 0
        if not use_margin and n_step is None:
            # mean over batch and branches of w_i * l(delta_id) = E_i[w_i * 1/N sum_d l(delta_id)]  (eq. 3.2.5)
            loss = (per_branch * weights).mean() if weights is not None else per_branch.mean()
            return BDQLoss(loss=loss, td_errors=td_errors, q_taken=q_detached, q_values=q_values)
        # DQfD (eq. 3.3.2): per-sample J_DQ + lambda_1 J_n + lambda_2 J_E, each averaged over the branches
        per_sample = per_branch.mean(dim=1)
        terms = {"td_loss": per_sample.detach().mean()}
        if n_step is not None:
            n_targets = self._td_targets(
                n_step.next_observations, n_step.rewards, n_step.dones, n_step.discounts, n_step.next_action_masks
            )
            n_branch_loss = branch_td_loss(q_taken, n_targets, self.loss)
            if active is not None:
                n_branch_loss = th.where(active, n_branch_loss, n_branch_loss.new_zeros(()))
            n_loss = n_branch_loss.mean(dim=1)
            per_sample = per_sample + self.lambda_n * n_loss
            terms["n_step_loss"] = n_loss.detach().mean()
        if is_demo is not None:
            demo = is_demo.reshape(-1)
            n_demo = demo.sum()
            terms["demo_fraction"] = n_demo / demo.numel()
            if use_margin:
                branch_margin = large_margin_loss(q_values, actions, self.margin)
                if active is not None:
                    branch_margin = th.where(active, branch_margin, branch_margin.new_zeros(()))
                margin_loss = branch_margin.mean(dim=1) * demo
                per_sample = per_sample + self.lambda_margin * margin_loss
                terms["margin_loss"] = margin_loss.detach().sum() / n_demo.clamp(min=1.0)
        loss = (per_sample * weights.reshape(-1)).mean() if weights is not None else per_sample.mean()
        return BDQLoss(loss=loss, td_errors=td_errors, q_taken=q_detached, q_values=q_values, terms=terms)

    def _td_targets(
        self,
        next_obs: Any,
        rewards: th.Tensor,
        dones: th.Tensor,
        discounts: th.Tensor | float,
        next_masks: th.Tensor | None = None,
    ) -> th.Tensor:
        """
        Per-branch double-Q targets ``(batch, n_branches)`` from ``next_obs`` (no gradient); the argmax keeps to the
        choices ``next_masks`` (the stored masks of the next observations) leaves valid.
        """
        with th.no_grad():
            # preprocessed once for both networks (images scaled once)
            next_obs = preprocess_obs(next_obs, self.q_net.observation_space, normalize_images=self.q_net.normalize_images)
            next_q_target = self.q_net_target.q_values(next_obs, preprocessed=True)
            # Double Q: the online network picks a*_d, the target network evaluates it. (A batched online forward of
            # obs and next_obs was measured no faster on CPU, and slower for larger networks: its backward covers
            # both halves.)
            next_q_online = self.q_net.q_values(next_obs, preprocessed=True) if self.double_q else next_q_target
            next_q_online = masked_q_values(next_q_online, next_masks, self._nvec)
            next_q = next_q_target.gather(-1, next_q_online.argmax(dim=-1, keepdim=True)).squeeze(-1)
            return branch_td_targets(rewards, dones, next_q, discounts, self.td_target)

    def _update(self, replay_data: Any, prioritized: bool) -> BDQLoss:
        """One gradient step on a batch, then its priorities."""
        out = self.compute_loss(replay_data)
        if not bool(th.isfinite(out.td_errors).all()):  # before the step, which would spread NaN to every weight
            inputs = {k: getattr(replay_data, k) for k in ("rewards", "observations", "next_observations")}
            bad = non_finite_names(inputs)
            raise NonFiniteError(
                f"BDQ: non-finite TD errors: the replay batch's {', '.join(bad)} contain NaN/inf, so a non-finite "
                "reward or observation came from the env (or the demonstrations); SB3's VecCheckNan finds the step"
                if bad
                else "BDQ: non-finite TD errors although the batch's rewards and observations are finite: the "
                "Q-network diverged (lower the learning rate or scale the rewards)"
            )
        self._gradient_step(out.loss)
        if prioritized:
            # update_priorities sums |delta_d| over the branches (eq. 3.2.6) and adds eps_a / eps_d
            self.replay_buffer.update_priorities(replay_data.indices, out.td_errors.cpu().numpy())  # type: ignore[union-attr]
        return out

    def train(self, gradient_steps: int, batch_size: int = 32) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        buffer = self.replay_buffer
        prioritized = isinstance(buffer, PrioritizedReplayBuffer) and buffer.prioritized
        if prioritized:
            buffer.anneal_beta(self._current_progress_remaining)  # type: ignore[union-attr]
        losses: list[th.Tensor] = []  # summed once at the end (an in-place add per step costs an op each)
        term_sums: dict[str, th.Tensor] = {}
        out = None
        for _ in range(gradient_steps):
            replay_data = buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            out = self._update(replay_data, prioritized)
            losses.append(out.loss.detach())
            if out.terms:
                for name, value in out.terms.items():
                    term_sums[name] = term_sums.get(name, 0.0) + value
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if out is not None:
            self.logger.record("train/loss", th.stack(losses).mean().item())
            for name, value in term_sums.items():
                self.logger.record(f"train/{name}", float(value) / gradient_steps)
            # TD errors and Q-values of the last batch
            self.logger.record("train/td_error", out.td_errors.abs().mean().item())
            q_mean = out.q_taken.mean(dim=0).cpu().numpy()
            self.logger.record("train/mean_q", float(q_mean.mean()))
            for d, q in enumerate(q_mean):
                self.logger.record(f"train/q_branch_{d}", float(q))
            if prioritized:
                self.logger.record("train/beta", buffer.beta)  # type: ignore[union-attr]

    def _gradient_step(self, loss: th.Tensor) -> None:
        """
        Backward, BDQ's shared-trunk gradient rescaling, the L2 term's gradient (DQfD), gradient clipping and the
        optimizer step.
        """
        self.policy.optimizer.zero_grad()
        loss.backward()
        self.q_net.scale_shared_gradients()
        l2 = self.effective_l2_coef
        if l2 > 0:
            # d/dtheta (l2 / 2 ||theta||^2), after the rescaling (which only concerns the TD-style terms)
            with_grad: list[th.Tensor] = [p for p in self._q_params if p.grad is not None]
            th._foreach_add_([p.grad for p in with_grad], with_grad, alpha=l2)  # type: ignore[misc]
        th.nn.utils.clip_grad_norm_(self._q_params, self.max_grad_norm)
        self.policy.optimizer.step()

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        env_reset = reset_num_timesteps or self._last_obs is None
        out = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if env_reset and isinstance(self.replay_buffer, PrioritizedReplayBuffer):
            self.replay_buffer.mark_episode_end()  # the env restarts: n-step windows must not run across
        return out

    # --- acting ----------------------------------------------------------------------------------------------------
    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
        action_masks: np.ndarray | None = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        Greedy per-branch actions; unless ``deterministic``, each branch of each env independently takes a uniformly
        random action with probability ``exploration_rate``. With ``action_masks`` both keep to the valid choices.

        :param observation: observation (or a batch of them)
        :param state: unused (no recurrent state)
        :param episode_start: unused
        :param deterministic: greedy actions only
        :param action_masks: sb3-contrib's masks (``env.action_masks()``: one boolean per choice of every branch;
            ``(n_envs, n)`` for a batch), or ``None``
        :return: actions and ``state``
        """
        if deterministic or not self.exploration_rate > 0:
            return self.policy.predict(observation, state, episode_start, deterministic=True, action_masks=action_masks)
        vectorized = self.policy.is_vectorized_observation(observation)
        first = next(iter(observation.values())) if isinstance(observation, dict) else observation
        n_obs = len(np.asarray(first)) if vectorized else 1
        # Drawn before the forward pass (which draws no random numbers: the same sequence as after it), so that a
        # step where every branch of every env explores skips the forward pass, whose greedy actions it would not use.
        explore = np.random.random((n_obs, len(self._nvec))) < self.exploration_rate
        masks = None if action_masks is None else np.asarray(action_masks, dtype=bool)
        if explore.all():
            shape = (n_obs, *self.action_space.shape) if vectorized else self.action_space.shape  # type: ignore[misc]
            return self._explore_masked(n_obs, masks).astype(np.int64).reshape(shape), state
        action, state = self.policy.predict(observation, state, episode_start, deterministic=True, action_masks=action_masks)
        return self._explore(np.asarray(action), explore, masks), state

    def _explore(self, action: np.ndarray, explore: np.ndarray, masks: np.ndarray | None = None) -> np.ndarray:
        """
        Epsilon-greedy: the greedy ``action`` with random choices in the branches where ``explore`` (booleans
        ``(n_obs, n_branches)``) is set.
        """
        if not explore.any():
            return action
        flat = action.reshape(explore.shape)
        random_actions = self._explore_masked(len(flat), masks)
        return np.where(explore, random_actions, flat).astype(action.dtype).reshape(action.shape)

    def learn(
        self: SelfBDQ,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "BDQ",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfBDQ:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "q_net",
            "q_net_target",
            "_q_params",
            "_action_start_t",
            "_nvec",
            "_bindings",
            "_current_masks",
            "_masks_env",
            "_env_has_masks",
            "_action_start",
            "demonstrations",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []
