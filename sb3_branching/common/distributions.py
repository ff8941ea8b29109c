"""The hybrid action distribution: independent Categorical and Gaussian branches."""

from __future__ import annotations

import math
from typing import Sequence, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.distributions import Distribution
from torch import nn

from sb3_branching.common.torch_layers import BranchHeads

__all__ = ["HybridDistribution"]

SelfHybridDistribution = TypeVar("SelfHybridDistribution", bound="HybridDistribution")

_PAD_LOGIT = -1e9
_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


class HybridDistribution(Distribution):
    """
    A product of independent branches: one Categorical per discrete coordinate and one Gaussian per continuous
    coordinate of a :class:`~sb3_branching.HybridBox` (layout ``[discrete..., continuous...]``).

    Parameters (what the action network outputs) are the concatenation of every discrete branch's logits followed
    by the Gaussian means. ``log_prob`` and ``entropy`` are summed over branches (the joint distribution);
    :meth:`branch_log_prob` and :meth:`branch_entropy` give one column per branch for per-branch losses.

    :param nvec: choices of each discrete branch
    :param n_continuous: number of Gaussian branches
    :param fixed_std: if given, every Gaussian has this standard deviation (the thesis uses 1.0); if ``None`` the
        policy learns a state-independent ``log_std`` per continuous branch
    :param integer_actions: return sampled actions as int64 (for plain Discrete/MultiDiscrete/MultiBinary spaces)
    """

    def __init__(
        self,
        nvec: Sequence[int] | np.ndarray,
        n_continuous: int,
        fixed_std: float | None = None,
        integer_actions: bool = False,
    ):
        super().__init__()
        self.nvec = np.asarray(nvec, dtype=np.int64).reshape(-1)
        self.n_discrete = len(self.nvec)
        self.n_continuous = int(n_continuous)
        if self.n_discrete + self.n_continuous == 0:
            raise ValueError("HybridDistribution needs at least one branch")
        if fixed_std is not None and not fixed_std > 0:
            raise ValueError(f"fixed_std must be positive, got {fixed_std}")
        if integer_actions and self.n_continuous:
            raise ValueError("integer_actions is only possible without continuous branches")
        self.fixed_std = fixed_std
        self.integer_actions = integer_actions
        self.n_max = int(self.nvec.max()) if self.n_discrete else 0
        pos = [d * self.n_max + j for d, n in enumerate(self.nvec) for j in range(n)]
        self._pad_pos = th.as_tensor(pos, dtype=th.long)
        self._nvec_t = th.as_tensor(self.nvec, dtype=th.long)
        self.log_probs_table: th.Tensor | None = None  # (batch, n_discrete, n_max), log-softmax of the logits
        self.mean: th.Tensor | None = None  # (batch, n_continuous)
        self.std: th.Tensor | None = None  # (n_continuous,) or (batch, n_continuous)

    @property
    def n_branches(self) -> int:
        return self.n_discrete + self.n_continuous

    @property
    def param_dim(self) -> int:
        """Size of the flat parameter vector: all logits then all means."""
        return int(self.nvec.sum()) + self.n_continuous

    def proba_distribution_net(
        self,
        latent_dim: int,
        log_std_init: float = 0.0,
        hidden: Sequence[int] = (128,),
        activation_fn: type[nn.Module] = nn.ReLU,
    ) -> tuple[BranchHeads, nn.Parameter | None]:
        """
        The action network: one head per branch (:class:`BranchHeads`, thesis ``latent -> 128 -> |A_d| or 1``),
        and the learned ``log_std`` (``None`` when the std is fixed or there is no continuous branch).

        :param latent_dim: size of the policy latent
        :param log_std_init: initial log std of learned Gaussian branches
        :param hidden: hidden layer sizes of every branch
        :param activation_fn: activation of the branch layers
        """
        heads = BranchHeads(latent_dim, [*self.nvec.tolist(), *([1] * self.n_continuous)], hidden, activation_fn)
        log_std = None
        if self.n_continuous and self.fixed_std is None:
            log_std = nn.Parameter(th.full((self.n_continuous,), float(log_std_init)), requires_grad=True)
        return heads, log_std

    def proba_distribution(
        self: SelfHybridDistribution, action_params: th.Tensor, log_std: th.Tensor | None = None
    ) -> SelfHybridDistribution:
        """
        :param action_params: ``(batch, param_dim)``: logits of every discrete branch, then the Gaussian means
        :param log_std: learned log std (ignored when ``fixed_std`` is set)
        """
        n_logits = int(self.nvec.sum())
        batch = action_params.shape[0]
        if self.n_discrete:
            logits = action_params[:, :n_logits]
            padded = logits.new_full((batch, self.n_discrete * self.n_max), _PAD_LOGIT)
            padded = padded.index_copy(1, self._pad_pos.to(logits.device), logits)
            self.log_probs_table = th.log_softmax(padded.view(batch, self.n_discrete, self.n_max), dim=-1)
        if self.n_continuous:
            self.mean = action_params[:, n_logits:]
            if self.fixed_std is not None:
                self.std = th.full_like(self.mean[0], self.fixed_std)
            else:
                if log_std is None:
                    raise ValueError("HybridDistribution with learned std needs log_std")
                self.std = log_std.exp()
        self._batch = batch
        return self

    # --- per-branch quantities ------------------------------------------------------------------------------
    def _split(self, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        actions = actions.reshape(self._batch, self.n_branches)
        d = actions[:, : self.n_discrete]
        if not d.dtype.is_floating_point:
            d = d.long()
        else:
            d = d.round().long()
        nvec = self._nvec_t.to(d.device)
        d = th.minimum(d.clamp_min(0), nvec - 1)
        return d, actions[:, self.n_discrete :].float()

    def branch_log_prob(self, actions: th.Tensor) -> th.Tensor:
        """Log-probability of each branch's coordinate, shape ``(batch, n_branches)``."""
        d, c = self._split(actions)
        cols = []
        if self.n_discrete:
            cols.append(self.log_probs_table.gather(2, d.unsqueeze(-1)).squeeze(-1))
        if self.n_continuous:
            cols.append(-((c - self.mean) ** 2) / (2 * self.std**2) - self.std.log() - _LOG_SQRT_2PI)
        return th.cat(cols, dim=1)

    def branch_entropy(self) -> th.Tensor:
        """Entropy of each branch, shape ``(batch, n_branches)``."""
        cols = []
        if self.n_discrete:
            p_log_p = self.log_probs_table.exp() * self.log_probs_table
            cols.append(-p_log_p.sum(-1))
        if self.n_continuous:
            ent = 0.5 + _LOG_SQRT_2PI + self.std.log()
            cols.append(ent.expand(self._batch, self.n_continuous))
        return th.cat(cols, dim=1)

    # --- SB3 Distribution API --------------------------------------------------------------------------------
    def log_prob(self, actions: th.Tensor) -> th.Tensor:
        return self.branch_log_prob(actions).sum(dim=1)

    def entropy(self) -> th.Tensor:
        return self.branch_entropy().sum(dim=1)

    def _assemble(self, d: th.Tensor | None, c: th.Tensor | None) -> th.Tensor:
        if self.integer_actions:
            return d  # type: ignore[return-value]
        parts = ([d.float()] if d is not None else []) + ([c] if c is not None else [])
        return th.cat(parts, dim=1)

    def sample(self) -> th.Tensor:
        d = c = None
        if self.n_discrete:
            u = th.rand_like(self.log_probs_table).clamp_(1e-20, 1.0)
            d = (self.log_probs_table - th.log(-th.log(u))).argmax(dim=-1)  # Gumbel-max
        if self.n_continuous:
            c = self.mean + self.std * th.randn_like(self.mean)
        return self._assemble(d, c)

    def mode(self) -> th.Tensor:
        d = self.log_probs_table.argmax(dim=-1) if self.n_discrete else None
        c = self.mean if self.n_continuous else None
        return self._assemble(d, c)

    def actions_from_params(
        self, action_params: th.Tensor, log_std: th.Tensor | None = None, deterministic: bool = False
    ) -> th.Tensor:
        self.proba_distribution(action_params, log_std)
        return self.get_actions(deterministic=deterministic)

    def log_prob_from_params(self, action_params: th.Tensor, log_std: th.Tensor | None = None) -> tuple[th.Tensor, th.Tensor]:
        actions = self.actions_from_params(action_params, log_std)
        return actions, self.log_prob(actions)
