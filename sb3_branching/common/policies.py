"""Branching actor-critic policy (thesis 4.2.1, 4.3): a shared trunk, one value head, one head per action branch."""

from __future__ import annotations

from functools import partial
from typing import Any, Callable, Sequence

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy, BaseModel
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_branching.common.distributions import HybridDistribution, NonFiniteError, bounded_log_std
from sb3_branching.common.masks import MaskedPredictMixin, MaybeMasks
from sb3_branching.common.optimizers import fused_optimizer_kwargs
from sb3_branching.common.precision import autocast, check_precision
from sb3_branching.common.presets import (
    PresetLoadMixin,
    actor_critic_architecture,
    check_preset,
    given_arguments,
    resolve_architecture,
)
from sb3_branching.common.spaces import branch_bindings, hybrid_layout
from sb3_branching.common.torch_layers import BranchHeads

__all__ = ["BranchingPolicy"]


class BranchingPolicy(MaskedPredictMixin, PresetLoadMixin, ActorCriticPolicy):
    """
    Actor-critic policy with action branching, usable by stock ``stable_baselines3.PPO`` / ``A2C`` and by BPPO.

    * Network: ``preset="sb3"`` (default) costs what SB3's default policy for the observation space costs
      (``MultiInputPolicy``: ``CombinedExtractor``, shared, ``pi=vf=[64, 64]``, Tanh; ``CnnPolicy``: ``NatureCNN``;
      ``MlpPolicy``), with linear branch outputs (``branch_net_arch=[]``), so stock PPO + BranchingPolicy runs as
      fast as stock PPO. ``preset="thesis"`` is the thesis network (4.3): CNN (32,7,3)(64,4,2)(64,3,1) -> 3136 and
      FC 2 -> 64 for ``{"pov": 64x64x3, "vector": (2,)}``, concatenated (3200), value 3200 -> 128 -> 1, one branch
      3200 -> 128 -> out per action coordinate, ReLU. The table of both is :mod:`sb3_branching.common.presets`;
      ``features_extractor_class``, ``features_extractor_kwargs``, ``net_arch``, ``activation_fn`` and
      ``branch_net_arch`` override either.
    * Value head: ``net_arch["vf"]`` then 1 output. One branch per action coordinate: ``net_arch["pi"]`` (shared by
      the branches), then ``branch_net_arch`` per branch and the branch output: logits (Categorical) for a discrete
      coordinate, the Gaussian mean for a continuous one (see :class:`~sb3_branching.HybridDistribution`).
    * ``precision="bf16"``: the networks run under ``torch.autocast`` to bfloat16 (CPU or CUDA: the policy's
      device), in rollouts and updates alike; weights, gradients, optimizer state, the output layers, distributions,
      log-probabilities and losses stay float32 (:mod:`sb3_branching.common.precision`).

    The action space is a :class:`~sb3_branching.HybridBox`; plain ``Discrete``/``MultiDiscrete``/``MultiBinary``
    are all-discrete and plain ``Box`` all-continuous hybrids. A ``HybridBox`` with bound branches (parameterised
    actions) gives them to the distribution. ``forward``, ``evaluate_actions``, ``get_distribution`` and
    ``predict`` take sb3-contrib's ``action_masks`` (BPPO passes the env's; stock ``MaskablePPO`` needs
    :class:`~sb3_branching.MaskableBranchingPolicy`).

    **NaN and inf never pass silently** (stock PPO/A2C included): every float observation the policy is given is
    checked (the error says the env returned it), and so is every parameter of the action distribution; when those
    are non-finite although the observations are finite, the error names the policy's non-finite weights, which an
    earlier update with a non-finite loss made (typically a NaN reward: stock PPO/A2C do not check rewards, BPPO
    does). Each check is one ``isfinite().all()`` per batch. See :class:`~sb3_branching.common.distributions.NonFiniteError`.

    :param observation_space: observation space
    :param action_space: action space
    :param lr_schedule: learning rate schedule
    :param net_arch: ``dict(pi=[...], vf=[...])`` layers after the trunk (``None``: the preset's)
    :param activation_fn: activation function (``None``: the preset's)
    :param ortho_init: orthogonal initialisation (branch outputs with gain 0.01, as SB3 does for its action net)
    :param use_sde: not supported (raises)
    :param log_std_init: initial log std of learned Gaussian branches
    :param full_std: unused (gSDE only)
    :param use_expln: unused (gSDE only)
    :param squash_output: not supported (raises)
    :param features_extractor_class: trunk class; ``None``: the preset's for the observation space
    :param features_extractor_kwargs: keyword arguments of the trunk
    :param share_features_extractor: share the trunk between actor and critic
    :param normalize_images: divide images by 255
    :param optimizer_class: optimizer
    :param optimizer_kwargs: optimizer keyword arguments; Adam and AdamW get ``fused=True`` unless ``fused`` or
        ``foreach`` is given (:func:`~sb3_branching.common.optimizers.fused_optimizer_kwargs`: the same algorithm in
        one op; one campaign BPPO update of the thesis network 11.8 s -> 9.3 s on an idle core,
        ``benchmarks/optimizer_speed.py``)
    :param fixed_std: a fixed Gaussian std for every continuous branch (thesis 4.2.1: 1 degree, which is 0.1 in the
        normalised units of a camera turn of at most 10 degrees); ``None`` learns ``log_std``
    :param log_std_bounds: ``(low, high)`` bounds of a learned log std (smooth, see
        :func:`~sb3_branching.common.distributions.bounded_log_std`; the ``log_std`` parameter is then the unbounded
        pre-image, :meth:`branch_std` the std); ``None``: unbounded
    :param branch_net_arch: hidden layers of every branch head (``None``: the preset's)
    :param preset: ``"sb3"`` (SB3's cost) or ``"thesis"`` (thesis 4.3), see above
    :param precision: ``"fp32"`` or ``"bf16"`` (mixed precision, see above)
    :raises PresetMismatchError: from ``load_state_dict`` (``Model.load``) when the saved weights are the thesis
        network's and the policy was built with another preset (models saved before presets existed); the message
        says which ``custom_objects`` load it
    """

    action_dist: HybridDistribution
    action_net: BranchHeads
    #: set while BPPO collects a rollout from an env with masks: what ``forward`` calls for them when given none
    rollout_masks: Callable[[], th.Tensor] | None = None
    #: set while BPPO collects a rollout: ``forward`` hands it the per-branch log-probabilities ``(batch, n_branches)``
    #: of the actions it draws and their sum, the joint log-probability tensor it returns
    branch_log_prob_sink: Callable[[th.Tensor, th.Tensor], None] | None = None

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] | None = None,
        ortho_init: bool = True,
        use_sde: bool = False,
        log_std_init: float = 0.0,
        full_std: bool = True,
        use_expln: bool = False,
        squash_output: bool = False,
        features_extractor_class: type[BaseFeaturesExtractor] | None = None,
        features_extractor_kwargs: dict[str, Any] | None = None,
        share_features_extractor: bool = True,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        fixed_std: float | None = None,
        branch_net_arch: Sequence[int] | None = None,
        preset: str = "sb3",
        precision: str = "fp32",
        log_std_bounds: tuple[float, float] | None = None,
    ):
        given = given_arguments(BranchingPolicy.__init__, locals())
        if use_sde:
            raise ValueError("BranchingPolicy does not support use_sde=True: its Gaussian branches use a plain std")
        if squash_output:
            raise ValueError(
                "BranchingPolicy does not support squash_output=True: continuous branches are clipped to the "
                "HybridBox bounds instead"
            )
        nvec, n_continuous = hybrid_layout(action_space)
        self.preset = check_preset(preset, "BranchingPolicy")
        self.precision = check_precision(precision, "BranchingPolicy")
        self._given_kwargs = given
        layout = resolve_architecture(
            actor_critic_architecture(preset, observation_space, normalize_images),
            dict(
                features_extractor_class=features_extractor_class,
                features_extractor_kwargs=features_extractor_kwargs,
                net_arch=net_arch,
                activation_fn=activation_fn,
                branch_net_arch=branch_net_arch,
            ),
        )
        self.nvec = nvec
        self.n_continuous = n_continuous
        self.fixed_std = fixed_std
        self.log_std_bounds = None if log_std_bounds is None else (float(log_std_bounds[0]), float(log_std_bounds[1]))
        self.branch_net_arch = [int(h) for h in layout["branch_net_arch"]]
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=layout["net_arch"],
            activation_fn=layout["activation_fn"],
            ortho_init=ortho_init,
            use_sde=False,
            log_std_init=log_std_init,
            full_std=full_std,
            use_expln=use_expln,
            squash_output=False,
            features_extractor_class=layout["features_extractor_class"],
            features_extractor_kwargs=layout["features_extractor_kwargs"],
            share_features_extractor=share_features_extractor,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            fixed_std=self.fixed_std,
            branch_net_arch=self.branch_net_arch,
            preset=self.preset,
            precision=self.precision,
            log_std_bounds=self.log_std_bounds,
        )
        return data

    @property
    def n_branches(self) -> int:
        return len(self.nvec) + self.n_continuous

    def branch_std(self) -> th.Tensor:
        """The Gaussian std of each continuous branch, ``(n_continuous,)`` (fixed, or learned and bounded)."""
        log_std = getattr(self, "log_std", None)
        if log_std is None:
            return th.full((self.n_continuous,), float(self.fixed_std or 1.0))
        with th.no_grad():
            bounds = self.log_std_bounds
            return (log_std if bounds is None else bounded_log_std(log_std, *bounds)).exp().detach().cpu()

    def _build(self, lr_schedule: Schedule) -> None:
        self._build_mlp_extractor()
        self.action_dist = HybridDistribution(
            self.nvec,
            self.n_continuous,
            fixed_std=self.fixed_std,
            integer_actions=not isinstance(self.action_space, spaces.Box),
            log_std_bounds=self.log_std_bounds,
            bindings=branch_bindings(self.action_space),
        )
        self.action_net, log_std = self.action_dist.proba_distribution_net(
            latent_dim=self.mlp_extractor.latent_dim_pi,
            log_std_init=self.log_std_init,
            hidden=self.branch_net_arch,
            activation_fn=self.activation_fn,
        )
        if log_std is not None:
            self.log_std = log_std
        self.value_net = nn.Linear(self.mlp_extractor.latent_dim_vf, 1)
        if self.ortho_init:
            extractors = (
                [self.features_extractor]
                if self.share_features_extractor
                else [self.pi_features_extractor, self.vf_features_extractor]
            )
            for module, gain in [*[(m, 2**0.5) for m in extractors], (self.mlp_extractor, 2**0.5), (self.value_net, 1.0)]:
                module.apply(partial(self.init_weights, gain=gain))
            self.action_net.reset_parameters(hidden_gain=2**0.5, output_gain=0.01)
        kwargs = fused_optimizer_kwargs(self.optimizer_class, self.optimizer_kwargs)
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **kwargs)  # type: ignore[call-arg]

    def _outputs(self, obs: PyTorchObs, actor: bool = True, critic: bool = True) -> tuple[th.Tensor | None, th.Tensor | None]:
        """
        The padded branch outputs ``(batch, n_branches, max_out)`` and the values ``(batch, 1)``, float32 (``None``
        for the part not asked for). Trunk, MLP and hidden branch layers run under :attr:`precision`, the output
        layers in float32.
        """
        _check_observation(obs)
        hidden = latent_vf = None
        pi_features: th.Tensor | None
        vf_features: th.Tensor | None
        with autocast(self.precision, self.device):
            if self.share_features_extractor:
                pi_features = vf_features = BaseModel.extract_features(self, obs, self.features_extractor)
            else:  # only the extractor(s) asked for
                pi_features = BaseModel.extract_features(self, obs, self.pi_features_extractor) if actor else None
                vf_features = BaseModel.extract_features(self, obs, self.vf_features_extractor) if critic else None
            if pi_features is not None and actor:
                hidden = self.action_net.forward_hidden(self.mlp_extractor.forward_actor(pi_features))
            if vf_features is not None and critic:
                latent_vf = self.mlp_extractor.forward_critic(vf_features)
        params = None if hidden is None else self.action_net.forward_output(_fp32(hidden))
        values = None if latent_vf is None else self.value_net(_fp32(latent_vf))
        return params, values

    def _distribution(self, params: th.Tensor | None, action_masks: MaybeMasks = None) -> HybridDistribution:
        """The action distribution of the padded branch outputs (float32), with ``action_masks`` applied."""
        assert params is not None
        try:
            distribution = self.action_dist.proba_distribution(params, getattr(self, "log_std", None))
        except NonFiniteError as exc:
            raise NonFiniteError(f"{exc}. {self._diagnose_non_finite()}") from None
        if action_masks is not None:
            distribution.apply_masking(action_masks)
        return distribution

    def _get_action_dist_from_latent(self, latent_pi: th.Tensor) -> HybridDistribution:
        with autocast(self.precision, self.device):
            hidden = self.action_net.forward_hidden(latent_pi)
        return self._distribution(self.action_net.forward_output(_fp32(hidden)))

    def _diagnose_non_finite(self) -> str:
        """Why the action distribution's parameters are non-finite although the observations were finite."""
        bad = [name for name, p in self.named_parameters() if not th.isfinite(p).all()]
        if not bad:
            return (
                "The observations and the policy's weights are finite, so the network's output overflowed: "
                "observations of huge magnitude? Scale them (e.g. with VecNormalize)"
            )
        shown = ", ".join(bad[:3]) + (f" and {len(bad) - 3} more" if len(bad) > 3 else "")
        return (
            f"The observations are finite, but the policy has non-finite weights ({shown}): an earlier update had a "
            "non-finite loss, typically because the env returned a non-finite reward (stock PPO/A2C do not check "
            "rewards; BPPO does, and SB3's VecCheckNan finds the step), or a too large learning rate"
        )

    def extract_features(  # type: ignore[override]  # the signature of SB3's ActorCriticPolicy, which ignores it too
        self, obs: PyTorchObs, features_extractor: BaseFeaturesExtractor | None = None
    ) -> th.Tensor | tuple[th.Tensor, th.Tensor]:
        """
        SB3's feature extraction, after checking the observations.

        :raises NonFiniteError: when a float observation holds NaN or inf, naming the key
        """
        _check_observation(obs)
        return super().extract_features(obs, features_extractor)

    def forward(
        self, obs: th.Tensor, deterministic: bool = False, action_masks: MaybeMasks = None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        Actions, values and joint log-probabilities (sampling noise reused for the log-probability).

        :param obs: observations
        :param deterministic: the modes instead of samples
        :param action_masks: booleans ``(batch, sum(nvec))``, one per choice of every discrete branch (``True`` =
            valid), or ``None``: every choice valid
        """
        if action_masks is None and self.rollout_masks is not None:
            action_masks = self.rollout_masks()
        params, values = self._outputs(obs)
        distribution = self._distribution(params, action_masks)
        if self.branch_log_prob_sink is None:
            actions, log_prob = distribution.sample_and_log_prob(deterministic)
        else:
            actions, branch_log_prob = distribution.sample_and_branch_log_prob(deterministic)
            log_prob = branch_log_prob.sum(dim=1)
            self.branch_log_prob_sink(branch_log_prob, log_prob)
        return actions.reshape((-1, *self.action_space.shape)), values, log_prob  # type: ignore[misc,return-value]

    def evaluate_actions(
        self, obs: PyTorchObs, actions: th.Tensor, action_masks: MaybeMasks = None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        """
        SB3's ``evaluate_actions`` (stock PPO / A2C updates; sb3-contrib's ``MaskablePPO`` passes masks): values,
        joint log-probabilities and entropies.

        :param obs: observations
        :param actions: flat hybrid actions
        :param action_masks: as in :meth:`forward`
        :return: values ``(batch, 1)``, log-probabilities ``(batch,)``, entropies ``(batch,)``
        """
        params, values = self._outputs(obs)
        distribution = self._distribution(params, action_masks)
        return values, distribution.log_prob(actions), distribution.entropy()  # type: ignore[return-value]

    def evaluate_branches(
        self, obs: PyTorchObs, actions: th.Tensor, action_masks: MaybeMasks = None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        Values and per-branch log-probabilities and entropies of ``actions``.

        :param obs: observations
        :param actions: flat hybrid actions
        :param action_masks: as in :meth:`forward`
        :return: values ``(batch, 1)``, log-probabilities ``(batch, n_branches)``, entropies ``(batch, n_branches)``
        """
        params, values = self._outputs(obs)
        distribution = self._distribution(params, action_masks)
        return values, distribution.branch_log_prob(actions), distribution.branch_entropy()  # type: ignore[return-value]

    def get_distribution(self, obs: PyTorchObs, action_masks: MaybeMasks = None) -> HybridDistribution:
        """The action distribution of ``obs`` (the critic is not evaluated), with ``action_masks`` applied."""
        return self._distribution(self._outputs(obs, critic=False)[0], action_masks)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False, action_masks: MaybeMasks = None) -> th.Tensor:
        masks = action_masks if action_masks is not None else self._predict_masks
        return self.get_distribution(observation, masks).get_actions(deterministic=deterministic)

    def predict_values(self, obs: PyTorchObs) -> th.Tensor:
        """The values ``(batch, 1)`` of ``obs`` (the actor is not evaluated)."""
        values = self._outputs(obs, actor=False)[1]
        assert values is not None
        return values


def _fp32(x: th.Tensor) -> th.Tensor:
    """``x`` in float32 (a bfloat16 activation of mixed precision cast back; float32 as it is, without a call)."""
    return x if x.dtype == th.float32 else x.float()


def _check_observation(obs: PyTorchObs) -> None:
    """Raise :class:`NonFiniteError` for NaN/inf in a float observation (one reduction and one sync per batch)."""
    items = obs.items() if isinstance(obs, dict) else [("", obs)]
    floats = [(key, value) for key, value in items if value.dtype.is_floating_point]
    if not floats:
        return
    finite = th.isfinite(floats[0][1]).all()
    for _, value in floats[1:]:
        finite = finite & th.isfinite(value).all()
    if bool(finite):
        return
    for key, value in floats:
        n_bad = int((~th.isfinite(value)).sum())
        if n_bad:
            where = f"[{key!r}]" if key else ""
            raise NonFiniteError(
                f"BranchingPolicy: non-finite observation{where} ({n_bad} of {value.numel()} values): the env returned "
                "it (or the demonstrations hold it), and no policy can act on NaN or inf. Fix the env's observation "
                "(SB3's VecCheckNan finds the step; VecNormalize does not remove NaN)"
            )
