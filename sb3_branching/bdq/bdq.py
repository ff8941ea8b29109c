"""Branching Dueling Q-Network (thesis 3.2, 4.3.1; Tavakoli et al. 2018, "Action Branching Architectures for Deep RL")."""

from __future__ import annotations

import warnings
from typing import Any, ClassVar, NamedTuple, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import LinearSchedule, get_parameters_by_name, polyak_update
from torch.nn import functional as F

from sb3_branching.bdq.policies import (
    BranchingQNetwork,
    BranchingQPolicy,
    CnnPolicy,
    MlpPolicy,
    MultiInputPolicy,
    branch_layout,
)
from sb3_branching.common.buffers import PrioritizedReplayBuffer

__all__ = ["BDQ", "TD_TARGETS", "BDQLoss", "branch_td_targets"]

SelfBDQ = TypeVar("SelfBDQ", bound="BDQ")

TD_TARGETS = ("mean", "max", "independent")
LOSSES = ("mse", "huber")


def branch_td_targets(
    rewards: th.Tensor,
    dones: th.Tensor,
    next_q: th.Tensor,
    discounts: th.Tensor | float,
    td_target: str = "mean",
) -> th.Tensor:
    """
    Per-branch TD targets from ``next_q[:, d] = Q^-_d(s', a*_d)`` (``a*_d`` the online argmax for double Q).

    * ``"independent"`` (eq. 3.2.2): ``y_d = r + gamma Q^-_d(s', a*_d)``
    * ``"max"`` (eq. 3.2.3): ``y = r + gamma max_d Q^-_d(s', a*_d)`` for every branch
    * ``"mean"`` (eq. 3.2.4): ``y = r + gamma 1/N sum_d Q^-_d(s', a*_d)`` for every branch

    :param rewards: ``(batch, 1)``
    :param dones: ``(batch, 1)``, 1 for true terminations (no bootstrap); timeouts are 0
    :param next_q: ``(batch, n_branches)``
    :param discounts: ``gamma`` or per-sample discounts ``(batch, 1)`` (n-step returns)
    :param td_target: ``"mean"``, ``"max"`` or ``"independent"``
    :return: targets ``(batch, n_branches)``
    """
    if td_target == "independent":
        bootstrap = next_q
    elif td_target == "mean":
        bootstrap = next_q.mean(dim=1, keepdim=True)
    elif td_target == "max":
        bootstrap = next_q.amax(dim=1, keepdim=True)
    else:
        raise ValueError(f"td_target must be one of {TD_TARGETS}, got {td_target!r}")
    return th.addcmul(rewards, (1.0 - dones) * discounts, bootstrap).expand(-1, next_q.shape[1])


class BDQLoss(NamedTuple):
    """
    One gradient step's loss and what it was made of.

    :param loss: scalar to minimise
    :param td_errors: ``(batch, n_branches)`` TD errors ``y_d - Q_d(s, a_d)`` (detached), for the priorities
    :param q_taken: ``(batch, n_branches)`` ``Q_d(s, a_d)`` (detached), for logging
    :param q_values: ``(batch, n_branches, max_actions)`` online Q-values of the observations (with gradient), for
        extra losses (e.g. DQfD's large-margin loss)
    """

    loss: th.Tensor
    td_errors: th.Tensor
    q_taken: th.Tensor
    q_values: th.Tensor


class BDQ(OffPolicyAlgorithm):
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
    :param learning_starts: steps of uniformly random actions collected before learning starts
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
        replay_buffer_kwargs = dict(replay_buffer_kwargs or {})
        if replay_buffer_class is None:
            replay_buffer_class = PrioritizedReplayBuffer
        if issubclass(replay_buffer_class, PrioritizedReplayBuffer):
            given = replay_buffer_kwargs.setdefault("prioritized", prioritized_replay)
            if bool(given) != bool(prioritized_replay):
                raise ValueError(
                    f"replay_buffer_kwargs['prioritized']={given!r} contradicts prioritized_replay={prioritized_replay!r}"
                )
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
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        nvec, start = branch_layout(self.action_space)
        super()._setup_model()
        self._create_aliases()
        self.batch_norm_stats = get_parameters_by_name(self.q_net, ["running_"])
        self.batch_norm_stats_target = get_parameters_by_name(self.q_net_target, ["running_"])
        self.exploration_schedule = LinearSchedule(
            self.exploration_initial_eps, self.exploration_final_eps, self.exploration_fraction
        )
        self._nvec = nvec
        self._action_start = start
        self._action_start_t = th.as_tensor(start, dtype=th.long, device=self.device)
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
        BDQ loss of a batch (eq. 3.2.2-3.2.5), importance-weighted when the batch has ``weights``.

        Subclasses add terms here (e.g. DQfD's n-step and large-margin losses on ``q_values``).

        :param replay_data: a batch from the replay buffer
        :return: the loss and the per-branch TD errors
        """
        obs, next_obs = replay_data.observations, replay_data.next_observations
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        with th.no_grad():
            next_q_target = self.q_net_target.q_values(next_obs)
            # Double Q: the online network picks a*_d, the target network evaluates it. (A batched online forward of
            # obs and next_obs was measured no faster on CPU, and slower for larger networks: its backward covers
            # both halves.)
            next_q_online = self.q_net.q_values(next_obs) if self.double_q else next_q_target
        q_values = self.q_net.q_values(obs)
        with th.no_grad():
            next_q = next_q_target.gather(-1, next_q_online.argmax(dim=-1, keepdim=True)).squeeze(-1)
            targets = branch_td_targets(replay_data.rewards, replay_data.dones, next_q, discounts, self.td_target)
        q_taken = q_values.gather(-1, self._branch_actions(replay_data.actions).unsqueeze(-1)).squeeze(-1)
        weights = getattr(replay_data, "weights", None)
        # mean over batch and branches of w_i * l(delta_id) = E_i[w_i * 1/N sum_d l(delta_id)]  (eq. 3.2.5)
        if self.loss == "mse":
            per_branch = (q_taken - targets).pow(2)
        else:
            per_branch = F.smooth_l1_loss(q_taken, targets, reduction="none")
        loss = (per_branch * weights).mean() if weights is not None else per_branch.mean()
        q_detached = q_taken.detach()
        return BDQLoss(loss=loss, td_errors=targets - q_detached, q_taken=q_detached, q_values=q_values)

    def train(self, gradient_steps: int, batch_size: int = 32) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        buffer = self.replay_buffer
        prioritized = isinstance(buffer, PrioritizedReplayBuffer) and buffer.prioritized
        if prioritized:
            buffer.anneal_beta(1.0 - self._current_progress_remaining)  # type: ignore[union-attr]
        loss_sum = th.zeros((), device=self.device)
        out = None
        for _ in range(gradient_steps):
            replay_data = buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            out = self.compute_loss(replay_data)
            self._gradient_step(out.loss)
            if prioritized:
                # update_priorities sums |delta_d| over the branches (eq. 3.2.6)
                buffer.update_priorities(replay_data.indices, out.td_errors.cpu().numpy())  # type: ignore[union-attr]
            loss_sum += out.loss.detach()
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if out is not None:
            self.logger.record("train/loss", loss_sum.item() / gradient_steps)
            # TD errors and Q-values of the last batch
            self.logger.record("train/td_error", out.td_errors.abs().mean().item())
            q_mean = out.q_taken.mean(dim=0).cpu().numpy()
            self.logger.record("train/mean_q", float(q_mean.mean()))
            for d, q in enumerate(q_mean):
                self.logger.record(f"train/q_branch_{d}", float(q))
            if prioritized:
                self.logger.record("train/beta", buffer.beta)  # type: ignore[union-attr]

    def _gradient_step(self, loss: th.Tensor) -> None:
        """Backward, BDQ's shared-trunk gradient rescaling, gradient clipping and the optimizer step."""
        self.policy.optimizer.zero_grad()
        loss.backward()
        self.q_net.scale_shared_gradients()
        th.nn.utils.clip_grad_norm_(self._q_params, self.max_grad_norm)
        self.policy.optimizer.step()

    # --- acting ----------------------------------------------------------------------------------------------------
    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        Greedy per-branch actions; unless ``deterministic``, each branch of each env independently takes a uniformly
        random action with probability ``exploration_rate``.

        :param observation: observation (or a batch of them)
        :param state: unused (no recurrent state)
        :param episode_start: unused
        :param deterministic: greedy actions only
        :return: actions and ``state``
        """
        action, state = self.policy.predict(observation, state, episode_start, deterministic=True)
        if not deterministic and self.exploration_rate > 0:
            action = self._explore(np.asarray(action))
        return action, state

    def _explore(self, action: np.ndarray) -> np.ndarray:
        n = len(self._nvec)
        flat = action.reshape(-1, n)
        explore = np.random.random(flat.shape) < self.exploration_rate
        if not explore.any():
            return action
        random_actions = np.random.randint(0, self._nvec, size=flat.shape) + self._action_start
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
            "_action_start",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []
