"""Branching dueling Q-network (thesis 3.2, 4.3; Tavakoli et al. 2018): a shared trunk, V, one advantage stream per branch."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_branching.common.masks import MaskedPredictMixin, MaybeMasks, pad_masks
from sb3_branching.common.optimizers import fused_optimizer_kwargs
from sb3_branching.common.precision import autocast, check_precision
from sb3_branching.common.presets import (
    PresetLoadMixin,
    check_preset,
    given_arguments,
    q_network_architecture,
    resolve_architecture,
)
from sb3_branching.common.spaces import HybridBox
from sb3_branching.common.torch_layers import BranchHeads

__all__ = [
    "DUELING_MODES",
    "BranchingQNetwork",
    "BranchingQPolicy",
    "CnnPolicy",
    "MlpPolicy",
    "MultiInputPolicy",
    "aggregate_q",
    "aggregation_matrix",
    "branch_layout",
]

DUELING_MODES = ("mean", "max", "naive")


def branch_layout(action_space: spaces.Space) -> tuple[np.ndarray, np.ndarray]:
    """
    Action branches of a value-based branching agent: one per coordinate of a ``MultiDiscrete`` (1-D),
    ``MultiBinary`` (1-D) or ``Discrete`` (one branch) action space.

    :param action_space: the action space
    :return: number of actions of each branch, and the value of each branch's first action (``start``)
    :raises TypeError: for continuous (``Box`` / ``HybridBox``) and other action spaces
    """
    if isinstance(action_space, spaces.Discrete):
        return np.array([action_space.n], dtype=np.int64), np.array([action_space.start], dtype=np.int64)
    if isinstance(action_space, spaces.MultiDiscrete):
        if action_space.nvec.ndim != 1:
            raise TypeError(f"Only 1-D MultiDiscrete action spaces are supported, got nvec of shape {action_space.nvec.shape}")
        return action_space.nvec.astype(np.int64), np.asarray(action_space.start, dtype=np.int64).reshape(-1)
    if isinstance(action_space, spaces.MultiBinary):
        if len(action_space.shape) != 1:
            raise TypeError(f"Only 1-D MultiBinary action spaces are supported, got shape {action_space.shape}")
        n = int(action_space.shape[0])
        return np.full(n, 2, dtype=np.int64), np.zeros(n, dtype=np.int64)
    if isinstance(action_space, spaces.Box):
        kind = "HybridBox" if isinstance(action_space, HybridBox) else "continuous Box"
        raise TypeError(
            f"BDQ needs discrete action branches (Discrete, MultiDiscrete or MultiBinary), got a {kind} {action_space!r}. "
            "Wrap the environment with sb3_branching.DiscretizeActions(env, bins=...) to discretise its continuous "
            "coordinates (discrete coordinates are kept)."
        )
    raise TypeError(
        f"BDQ does not support the action space {action_space!r}: expected Discrete, MultiDiscrete or MultiBinary "
        "(wrap Dict/Tuple action spaces with HybridActionWrapper, then DiscretizeActions)."
    )


def aggregate_q(
    value: th.Tensor | None,
    advantages: th.Tensor,
    dueling: str | None = "mean",
    mask: th.Tensor | None = None,
) -> th.Tensor:
    """
    Per-branch Q-values from the state value and the advantages (eq. 3.2.1).

    * ``"mean"``: ``Q_d = V + A_d - mean_a A_d(a)``
    * ``"max"``: ``Q_d = V + A_d - max_a A_d(a)``
    * ``"naive"``: ``Q_d = V + A_d``
    * ``None``: ``Q_d = A_d`` (plain per-branch Q heads, ``value`` unused)

    :param value: state values ``(batch, 1)`` (or ``(batch, 1, 1)``)
    :param advantages: ``(batch, n_branches, max_actions)``; entries beyond a branch's size are padding
    :param dueling: aggregation
    :param mask: ``(n_branches, max_actions)`` bool, True for real actions; ``None`` when every branch is full
    :return: ``(batch, n_branches, max_actions)`` Q-values, ``-inf`` at padding entries
    """
    if dueling is None:
        q = advantages
    else:
        if value is None:
            raise ValueError(f"aggregate_q: dueling={dueling!r} needs a state value")
        v = value.unsqueeze(-1) if value.dim() == 2 else value  # (batch, 1, 1)
        if dueling == "naive":
            q = advantages + v
        elif dueling == "mean":
            if mask is None:
                q = advantages + (v - advantages.mean(dim=-1, keepdim=True))
            else:
                mean = (advantages * mask).sum(dim=-1, keepdim=True) / mask.sum(dim=-1, keepdim=True)
                q = advantages + (v - mean)
        elif dueling == "max":
            a = advantages if mask is None else advantages.masked_fill(~mask, float("-inf"))
            q = advantages + (v - a.amax(dim=-1, keepdim=True))
        else:
            raise ValueError(f"aggregate_q: dueling must be one of {DUELING_MODES} or None, got {dueling!r}")
    if mask is not None:
        q = q.masked_fill(~mask, float("-inf"))
    return q


_MAX_AGGREGATION_MATRIX = 1 << 16


def aggregation_matrix(nvec: Sequence[int] | np.ndarray, max_out: int, dueling: str) -> th.Tensor:
    """
    The constant matrix ``G`` with ``Q = out.reshape(batch, -1) @ G`` for a linear aggregation, where ``out`` is
    ``(batch, 1 + n_branches, max_out)`` (value in row 0, column 0; advantages of branch ``d`` in row ``1 + d``) and
    ``Q`` is ``(batch, n_branches * max(nvec))`` (padding columns are 0, the caller adds ``-inf`` there).

    :param nvec: actions per branch
    :param max_out: padded width of ``out``
    :param dueling: ``"mean"`` or ``"naive"``
    :return: ``((1 + n_branches) * max_out, n_branches * max(nvec))`` float tensor
    """
    if dueling not in ("mean", "naive"):
        raise ValueError(f"aggregation_matrix: only linear aggregations ('mean', 'naive'), got {dueling!r}")
    nvec = [int(n) for n in nvec]
    width = max(nvec)
    g = th.zeros((1 + len(nvec)) * max_out, len(nvec) * width)
    for d, n in enumerate(nvec):
        for a in range(n):
            col = d * width + a
            g[0, col] = 1.0  # + V
            g[(1 + d) * max_out + a, col] += 1.0  # + A_d(a)
            if dueling == "mean":
                g[(1 + d) * max_out : (1 + d) * max_out + n, col] -= 1.0 / n  # - mean_a' A_d(a')
    return g


def _normalize_dueling(dueling: str | bool | None) -> str | None:
    if dueling is True:
        return "mean"
    if dueling is False or dueling is None:
        return None
    if dueling not in DUELING_MODES:
        raise ValueError(f"dueling must be one of {DUELING_MODES}, False or None, got {dueling!r}")
    return dueling


class BranchingQNetwork(BasePolicy):
    """
    Per-branch Q-values: trunk -> state value ``V`` (``net_arch`` hidden layers -> 1) and, for each branch ``d``,
    advantages ``A_d`` (``net_arch`` hidden layers -> ``|A_d|``), combined by :func:`aggregate_q`. The value stream
    and the advantage streams are one fused :class:`~sb3_branching.common.torch_layers.BranchHeads` module (the value
    is its branch 0). With ``rescale_shared_gradients`` the gradient entering the trunk is multiplied by
    ``1 / (number of streams)`` (``1/(N+1)`` with a value stream, ``1/N`` without) by
    :meth:`scale_shared_gradients`, which the training loop calls after ``backward()``.

    :param observation_space: observation space
    :param action_space: Discrete / MultiDiscrete / MultiBinary action space
    :param features_extractor: the trunk
    :param features_dim: trunk output size
    :param net_arch: hidden layers of every stream (thesis: ``[128]``)
    :param activation_fn: activation function
    :param dueling: ``"mean"``, ``"max"``, ``"naive"`` or ``None``
    :param rescale_shared_gradients: rescale the trunk gradient
    :param normalize_images: divide images by 255
    :param precision: ``"fp32"`` or ``"bf16"``: trunk and hidden stream layers under ``torch.autocast`` to bfloat16;
        the stream output layers, the aggregation and so the Q-values and TD errors in float32
    """

    # registered buffers
    action_start: th.Tensor
    _aggregation: th.Tensor
    _padding: th.Tensor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        net_arch: Sequence[int] = (128,),
        activation_fn: type[nn.Module] = nn.ReLU,
        dueling: str | None = "mean",
        rescale_shared_gradients: bool = True,
        normalize_images: bool = True,
        precision: str = "fp32",
    ):
        super().__init__(
            observation_space, action_space, features_extractor=features_extractor, normalize_images=normalize_images
        )
        self.precision = check_precision(precision, "BranchingQNetwork")
        nvec, start = branch_layout(action_space)
        self.nvec = nvec
        self.net_arch = [int(h) for h in net_arch]
        self.activation_fn = activation_fn
        self.features_dim = features_dim
        self.dueling = _normalize_dueling(dueling)
        self.rescale_shared_gradients = bool(rescale_shared_gradients)
        self.n_branches = len(nvec)
        out_dims = ([1] if self.dueling is not None else []) + [int(n) for n in nvec]
        self.heads = BranchHeads(features_dim, out_dims, hidden=self.net_arch, activation_fn=activation_fn)
        self.max_actions = int(nvec.max())
        self.gradient_scale = 1.0 / len(out_dims)
        self._trunk_parameters = list(self.features_extractor.parameters())
        # Padding handling is skipped entirely when every branch has the same number of actions.
        if np.all(nvec == self.max_actions):
            self.action_mask: th.Tensor | None = None
        else:
            mask = th.arange(self.max_actions)[None, :] < th.as_tensor(nvec)[:, None]
            self.register_buffer("action_mask", mask, persistent=False)
        self.register_buffer("action_start", th.as_tensor(start, dtype=th.long), persistent=False)
        self.has_start = bool(np.any(start != 0))
        # Linear aggregations ("mean", "naive") of a small head are one matrix product with a constant matrix
        # (fewer, cheaper ops forward and backward than slicing and broadcasting); see aggregation_matrix().
        self._matrix_aggregation = False
        n_in, n_out = len(out_dims) * self.heads.max_out, self.n_branches * self.max_actions
        if self.dueling in ("mean", "naive") and n_in * n_out <= _MAX_AGGREGATION_MATRIX:
            self.register_buffer("_aggregation", aggregation_matrix(nvec, self.heads.max_out, self.dueling), persistent=False)
            padding = th.zeros(self.n_branches, self.max_actions)
            if self.action_mask is not None:
                padding = padding.masked_fill(~self.action_mask, float("-inf"))
            self.register_buffer("_padding", padding.reshape(-1), persistent=False)
            self._matrix_aggregation = True

    def q_values(self, obs: PyTorchObs, preprocessed: bool = False) -> th.Tensor:
        """
        :param obs: observations (tensors)
        :param preprocessed: ``obs`` already went through SB3's ``preprocess_obs`` (images scaled, one-hot encoding):
            the double-Q target preprocesses the next observations once for the online and the target network
        :return: ``(batch, n_branches, max_actions)`` Q-values, ``-inf`` at padding entries
        """
        if not preprocessed:
            obs = preprocess_obs(obs, self.observation_space, normalize_images=self.normalize_images)
        with autocast(self.precision, self.device):
            hidden = self.heads.forward_hidden(self.features_extractor(obs))
        out = self.heads.forward_output(hidden.float())
        if self._matrix_aggregation:
            q = th.addmm(self._padding, out.reshape(out.shape[0], -1), self._aggregation)
            return q.view(out.shape[0], self.n_branches, self.max_actions)
        if self.dueling is None:
            return aggregate_q(None, out, None, self.action_mask)
        return aggregate_q(out[:, :1, :1], out[:, 1:], self.dueling, self.action_mask)

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        return self.q_values(obs)

    def scale_shared_gradients(self) -> None:
        """
        Multiply the trunk's parameter gradients by ``gradient_scale`` (a no-op without ``rescale_shared_gradients``).

        Call it after ``backward()`` and before clipping / the optimizer step (BDQ does). The trunk's parameter
        gradients are linear in the gradient that enters the trunk, so this is exactly BDQ's rescaling of the
        combined gradient before the shared network; it costs one op instead of an autograd node in every forward.
        Loss terms that act on the trunk parameters directly (e.g. an explicit L2 penalty) should be added after it
        or handled by the optimizer's ``weight_decay``.
        """
        if not self.rescale_shared_gradients:
            return
        grads = [p.grad for p in self._trunk_parameters if p.grad is not None]
        if grads:
            th._foreach_mul_(grads, self.gradient_scale)

    def _predict(self, observation: PyTorchObs, deterministic: bool = True, action_masks: MaybeMasks = None) -> th.Tensor:
        q_values = self.q_values(observation)
        if action_masks is not None:
            padded = pad_masks(th.as_tensor(action_masks, device=q_values.device), self.nvec, q_values.shape[0], "BDQ")
            q_values = q_values.masked_fill(~padded, float("-inf"))
        actions = q_values.argmax(dim=-1)
        if self.has_start:
            actions = actions + self.action_start
        if isinstance(self.action_space, spaces.Discrete):
            return actions.reshape(-1)
        return actions

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            features_dim=self.features_dim,
            activation_fn=self.activation_fn,
            features_extractor=self.features_extractor,
            dueling=self.dueling,
            rescale_shared_gradients=self.rescale_shared_gradients,
            precision=self.precision,
        )
        return data


class BranchingQPolicy(MaskedPredictMixin, PresetLoadMixin, BasePolicy):
    """
    BDQ policy: an online and a target :class:`BranchingQNetwork` (thesis 3.2, 4.3.1).

    * Network: ``preset="sb3"`` (default) costs what SB3's ``DQN`` default policy costs for the observation space
      (Dict: ``CombinedExtractor`` -> MLP (64, 64); image Box: ``NatureCNN``; vectors: MLP (64, 64); then linear
      streams, ``net_arch=[]``). ``preset="thesis"`` (4.3.1): the thesis trunk of
      :class:`~sb3_branching.BranchingPolicy` (3136 + 64 for ``{"pov": 64x64x3, "vector": (2,)}``; 4 stacked frames
      give a 12-channel CNN input) and streams of ``[128]``. The table is :mod:`sb3_branching.common.presets`;
      ``features_extractor_class``, ``features_extractor_kwargs``, ``net_arch`` and ``activation_fn`` override it.
    * State value ``V`` and one advantage stream per branch, each ``net_arch`` -> output.
    * ``precision="bf16"``: trunk and hidden stream layers under ``torch.autocast`` to bfloat16 (CPU or CUDA);
      weights, optimizer state, Q-values, TD targets and errors, losses in float32.
    * ``dueling``: ``"mean"`` (default), ``"max"``, ``"naive"``, or ``False``/``None`` for plain per-branch heads.
    * ``rescale_shared_gradients``: trunk gradient scaled by ``1/(N+1)`` (N branches), applied after ``backward()``
      by :meth:`BranchingQNetwork.scale_shared_gradients` (BDQ's gradient step calls it).

    Greedy actions are the per-branch argmax.

    :param observation_space: observation space
    :param action_space: Discrete / MultiDiscrete / MultiBinary action space
    :param lr_schedule: learning rate schedule
    :param net_arch: hidden layers of the value stream and of every advantage stream (``None``: the preset's)
    :param activation_fn: activation function (``None``: the preset's)
    :param dueling: aggregation of V and A_d
    :param rescale_shared_gradients: rescale the gradient entering the shared trunk
    :param features_extractor_class: trunk class; ``None``: the preset's for the observation space
    :param features_extractor_kwargs: keyword arguments of the trunk
    :param normalize_images: divide images by 255
    :param optimizer_class: optimizer
    :param optimizer_kwargs: optimizer keyword arguments (without the learning rate); Adam and AdamW get ``fused=True``
        unless ``fused`` or ``foreach`` is given (see :func:`~sb3_branching.common.optimizers.fused_optimizer_kwargs`)
    :param preset: ``"sb3"`` (SB3 DQN's cost) or ``"thesis"`` (thesis 4.3.1)
    :param precision: ``"fp32"`` or ``"bf16"`` (mixed precision, see above)
    :raises PresetMismatchError: from ``load_state_dict`` (``BDQ.load``) when the saved weights are the thesis
        network's and the policy was built with another preset (models saved before presets existed)
    """

    q_net: BranchingQNetwork
    q_net_target: BranchingQNetwork

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: Sequence[int] | None = None,
        activation_fn: type[nn.Module] | None = None,
        dueling: str | bool | None = "mean",
        rescale_shared_gradients: bool = True,
        features_extractor_class: type[BaseFeaturesExtractor] | None = None,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        preset: str = "sb3",
        precision: str = "fp32",
    ):
        given = given_arguments(BranchingQPolicy.__init__, locals())
        branch_layout(action_space)  # clear error for unsupported spaces before anything is built
        dueling = _normalize_dueling(dueling)
        if net_arch is not None and (isinstance(net_arch, dict) or any(int(h) < 1 for h in net_arch)):
            raise ValueError(
                f"net_arch must be a list of positive layer sizes (hidden layers of every stream), got {net_arch!r}"
            )
        self.preset = check_preset(preset, "BranchingQPolicy")
        self.precision = check_precision(precision, "BranchingQPolicy")
        self._given_kwargs = given
        layout = resolve_architecture(
            q_network_architecture(preset, observation_space, normalize_images),
            dict(
                features_extractor_class=features_extractor_class,
                features_extractor_kwargs=features_extractor_kwargs,
                net_arch=net_arch,
                activation_fn=activation_fn,
            ),
        )
        features_extractor_class = layout["features_extractor_class"]
        features_extractor_kwargs = layout["features_extractor_kwargs"]
        net_arch = layout["net_arch"]
        activation_fn = layout["activation_fn"]
        assert net_arch is not None and activation_fn is not None
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
        )
        self.net_arch = [int(h) for h in net_arch]
        self.activation_fn = activation_fn
        self.dueling = dueling
        self.rescale_shared_gradients = bool(rescale_shared_gradients)
        self.net_args = {
            "observation_space": self.observation_space,
            "action_space": self.action_space,
            "net_arch": self.net_arch,
            "activation_fn": self.activation_fn,
            "dueling": self.dueling,
            "rescale_shared_gradients": self.rescale_shared_gradients,
            "normalize_images": normalize_images,
            "precision": self.precision,
        }
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        self.q_net = self.make_q_net()
        self.q_net_target = self.make_q_net()
        self.q_net_target.load_state_dict(self.q_net.state_dict())
        self.q_net_target.set_training_mode(False)
        kwargs = fused_optimizer_kwargs(self.optimizer_class, self.optimizer_kwargs)
        self.optimizer = self.optimizer_class(self.q_net.parameters(), lr=lr_schedule(1), **kwargs)  # type: ignore[call-arg]

    def make_q_net(self) -> BranchingQNetwork:
        """A fresh Q-network (with its own trunk)."""
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        return BranchingQNetwork(**net_args).to(self.device)

    @property
    def n_branches(self) -> int:
        return self.q_net.n_branches

    def q_values(self, obs: PyTorchObs) -> th.Tensor:
        """Online Q-values ``(batch, n_branches, max_actions)`` (``-inf`` at padding entries)."""
        return self.q_net.q_values(obs)

    def forward(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, obs: PyTorchObs, deterministic: bool = True, action_masks: MaybeMasks = None) -> th.Tensor:
        masks = action_masks if action_masks is not None else self._predict_masks
        return self.q_net._predict(obs, deterministic=deterministic, action_masks=masks)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            dueling=self.dueling,
            rescale_shared_gradients=self.rescale_shared_gradients,
            lr_schedule=self._dummy_schedule,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
            features_extractor_class=self.features_extractor_class,
            features_extractor_kwargs=self.features_extractor_kwargs,
            preset=self.preset,
            precision=self.precision,
        )
        return data

    def set_training_mode(self, mode: bool) -> None:
        self.q_net.set_training_mode(mode)
        self.training = mode


MlpPolicy = BranchingQPolicy
CnnPolicy = BranchingQPolicy
MultiInputPolicy = BranchingQPolicy
