"""The hybrid action distribution: independent Categorical and Gaussian branches."""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.distributions import Distribution
from torch import nn

from sb3_branching.common.binding import binding_order, branch_activity, check_bindings
from sb3_branching.common.masks import InvalidMaskError, pad_masks
from sb3_branching.common.spaces import check_branch_sizes, check_n_continuous
from sb3_branching.common.torch_layers import BranchHeads

__all__ = ["HybridDistribution", "NonFiniteError", "bounded_log_std", "non_finite_names"]

SelfHybridDistribution = TypeVar("SelfHybridDistribution", bound="HybridDistribution")

_PAD_LOGIT = -1e9
_MASKED_LOGIT = -1e8  # sb3-contrib's value for a masked-out choice: probability 0 in float32
_HALF_DTYPES = (th.bfloat16, th.float16)
_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


class NonFiniteError(ValueError):
    """
    A NaN or infinite value where training needs a finite one (a reward, an observation, a distribution parameter,
    a log-probability or a loss). The message names the value and, where it can tell, where it came from. A
    ``ValueError``, as torch's own distribution validation raises for stock SB3 policies.
    """


def non_finite_names(tensors: Mapping[str, Any]) -> list[str]:
    """
    The names of the entries that hold a NaN or inf (tensors, or dicts of tensors for Dict observations); for
    error messages, after a cheap check has failed.

    :param tensors: name -> tensor (or dict of tensors)
    :return: the names of the non-finite entries, in order
    """

    def finite(x: Any) -> bool:
        if isinstance(x, dict):
            return all(finite(v) for v in x.values())
        return not x.dtype.is_floating_point or bool(th.isfinite(x).all())

    return [name for name, x in tensors.items() if not finite(x)]


def bounded_log_std(raw: th.Tensor, low: float, high: float) -> th.Tensor:
    """
    A learned log std kept inside ``(low, high)``: ``low + (high - low) * sigmoid(raw)``. Smooth, so that a std
    pushed against a bound can still come back (a clamp would stop its gradient for good).

    :param raw: the unbounded parameter
    :param low: the smallest log std
    :param high: the largest log std
    :return: the log std
    """
    return low + (high - low) * th.sigmoid(raw)


def _first_bad_column(x: th.Tensor) -> int:
    """Index of the first column (last dimension) of ``x`` holding a NaN or inf (call only when there is one)."""
    return int((~th.isfinite(x)).reshape(-1, x.shape[-1]).any(dim=0).nonzero()[0, 0])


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
    :param log_std_bounds: ``(low, high)``: the learned log std is kept inside these bounds, smoothly
        (:func:`bounded_log_std`; the parameter is then the unbounded pre-image); ``None``: unbounded. Only with a
        learned std
    :param bindings: ``{branch: (discrete branch, choice)}``, the bound branches of a parameterised action space
        (:class:`~sb3_branching.HybridBox` ``bindings``); ``None``: none

    **Bound branches** count only where their choice is taken (:meth:`branch_activity`): :meth:`branch_log_prob`
    is 0 for a bound branch in an action that does not take its choice (so the joint log-probability, BPPO's
    per-branch ratio and BC's losses ignore it there), and so is its term in the rollout's log-probability.
    :meth:`branch_entropy` weights a bound branch's entropy by the probability that it is active, ``P(a_p = i)``
    (the product along nested bindings), so that the sum over branches is the entropy of the parameterised action.
    The weight is held constant in the gradient: a Gaussian's differential entropy is negative for a std below
    0.242, and its gradient would otherwise steer the choice away from the options that have parameters.

    **Action masks** (the sb3-contrib convention, :meth:`apply_masking`): one boolean per choice of every discrete
    branch, flat; a masked-out choice gets probability 0, so it is never sampled nor the mode, and its
    log-probability and entropy terms vanish.

    **Non-finite values** raise :class:`NonFiniteError` instead of spreading: :meth:`proba_distribution` checks the
    logits, means and learned ``log_std`` it is given, :meth:`branch_log_prob` (and so :meth:`log_prob`) the
    actions and the log-probabilities it returns, naming the branch. Each check is one ``isfinite().all()`` over
    the batch. Sampling from finite parameters gives finite actions and log-probabilities, so the rollout path
    (:meth:`sample_and_log_prob`) checks nothing more.
    """

    def __init__(
        self,
        nvec: Sequence[int] | np.ndarray,
        n_continuous: int,
        fixed_std: float | None = None,
        integer_actions: bool = False,
        log_std_bounds: tuple[float, float] | None = None,
        bindings: Mapping[int, tuple[int, int]] | None = None,
    ):
        super().__init__()
        self.nvec = check_branch_sizes(nvec, "HybridDistribution")
        self.n_discrete = len(self.nvec)
        self.n_continuous = check_n_continuous(n_continuous, "HybridDistribution")
        if self.n_discrete + self.n_continuous == 0:
            raise ValueError("HybridDistribution needs at least one branch")
        if fixed_std is not None and not fixed_std > 0:
            raise ValueError(f"fixed_std must be positive, got {fixed_std}")
        if integer_actions and self.n_continuous:
            raise ValueError("integer_actions is only possible without continuous branches")
        if log_std_bounds is not None:
            if fixed_std is not None:
                raise ValueError("log_std_bounds bound a learned std: pass either fixed_std or log_std_bounds")
            low, high = (float(b) for b in log_std_bounds)
            if not (math.isfinite(low) and math.isfinite(high) and low < high):
                raise ValueError(
                    f"log_std_bounds must be two finite numbers (low, high) with low < high, got {log_std_bounds}"
                )
            log_std_bounds = (low, high)
        self.fixed_std = fixed_std
        self.log_std_bounds = log_std_bounds
        self.bindings = check_bindings(bindings, self.nvec, self.n_discrete + self.n_continuous, "HybridDistribution")
        self.integer_actions = integer_actions
        self.n_max = int(self.nvec.max()) if self.n_discrete else 0
        pos = [d * self.n_max + j for d, n in enumerate(self.nvec) for j in range(n)]
        self._pad_pos = th.as_tensor(pos, dtype=th.long)
        self._zero = th.zeros(self.n_discrete, dtype=th.long)
        self._nvec_max = th.as_tensor(self.nvec - 1, dtype=th.long)
        mask = np.arange(self.n_max)[None, :] >= self.nvec[:, None]
        self._pad_mask = th.as_tensor(mask) if mask.any() else None
        # set by proba_distribution (empty until then)
        self.log_probs_table = th.empty(0)  # (batch, n_discrete, n_max), log-softmax of the (masked) logits
        self._logits = th.empty(0)  # (batch, n_discrete, n_max), the padded logits before masking
        self.masks: th.Tensor | None = None  # (batch, n_discrete, n_max) booleans, after apply_masking
        self.mean = th.empty(0)  # (batch, n_continuous)
        self.log_std = th.empty(0)  # (n_continuous,)
        self.std = th.empty(0)  # (n_continuous,)
        self._batch = 0

    @property
    def n_branches(self) -> int:
        return self.n_discrete + self.n_continuous

    @property
    def param_dim(self) -> int:
        """Size of the flat parameter vector: all logits then all means."""
        return int(self.nvec.sum()) + self.n_continuous

    def proba_distribution_net(  # type: ignore[override]  # SB3 types the learned log_std as never None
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
        :param log_std_init: initial log std of learned Gaussian branches (with ``log_std_bounds``: strictly inside
            them; the parameter starts at its pre-image)
        :param hidden: hidden layer sizes of every branch
        :param activation_fn: activation of the branch layers
        """
        heads = BranchHeads(latent_dim, [*self.nvec.tolist(), *([1] * self.n_continuous)], hidden, activation_fn)
        log_std = None
        if self.n_continuous and self.fixed_std is None:
            init = float(log_std_init)
            if self.log_std_bounds is not None:
                low, high = self.log_std_bounds
                if not low < init < high:
                    raise ValueError(f"log_std_init={init} must lie strictly inside log_std_bounds={self.log_std_bounds}")
                init = math.log((init - low) / (high - init))  # the pre-image of bounded_log_std
            log_std = nn.Parameter(th.full((self.n_continuous,), init), requires_grad=True)
        return heads, log_std

    def proba_distribution(
        self: SelfHybridDistribution, action_params: th.Tensor, log_std: th.Tensor | None = None
    ) -> SelfHybridDistribution:
        """
        :param action_params: either ``(batch, param_dim)`` (every discrete branch's logits, then the Gaussian
            means) or the padded ``(batch, n_branches, max_out)`` output of :meth:`BranchHeads.forward_padded`
            (logits in the first ``nvec[d]`` entries of discrete rows, the mean in entry 0 of continuous rows)
        :param log_std: learned log std (ignored when ``fixed_std`` is set; with ``log_std_bounds``, its unbounded
            pre-image)
        :raises NonFiniteError: when a logit, a mean or the learned log std is NaN or infinite

        Half-precision parameters (a network run under ``torch.autocast``) are cast to float32 first: the
        probabilities, log-probabilities and entropies are always float32.
        """
        if action_params.dtype in _HALF_DTYPES:
            action_params = action_params.float()
        batch = action_params.shape[0]
        nd = self.n_discrete
        if action_params.dim() == 2:
            n_logits = int(self.nvec.sum())
            logits = action_params[:, :n_logits]
            means = action_params[:, n_logits:]
            if nd:
                padded = logits.new_full((batch, nd * self.n_max), _PAD_LOGIT)
                logits = padded.index_copy(1, self._pad_pos.to(logits.device), logits).view(batch, nd, self.n_max)
        else:
            logits = action_params[:, :nd, : self.n_max]
            means = action_params[:, nd:, 0]
            if self._pad_mask is not None:
                logits = logits.masked_fill(self._pad_mask.to(logits.device), _PAD_LOGIT)
        learned_log_std = None
        if self.n_continuous and self.fixed_std is None:
            if log_std is None:
                raise ValueError("HybridDistribution with learned std needs log_std")
            learned_log_std = log_std
        # one check, one synchronisation (padding logits are finite by construction, so NaN/inf is a real parameter)
        finite = th.isfinite(logits).all() & th.isfinite(means).all()
        if learned_log_std is not None:
            finite = finite & th.isfinite(learned_log_std).all()
        if not bool(finite):
            raise NonFiniteError(self._describe_bad_parameters(logits, means, learned_log_std))
        if nd:
            self._logits = logits
            self.log_probs_table = th.log_softmax(logits, dim=-1)
        self.masks = None
        if self.n_continuous:
            self.mean = means
            if learned_log_std is not None:
                bounds = self.log_std_bounds
                self.log_std = learned_log_std if bounds is None else bounded_log_std(learned_log_std, *bounds)
            else:
                self.log_std = th.full((self.n_continuous,), math.log(self.fixed_std or 1.0), device=means.device)
            self.std = self.log_std.exp()
        self._batch = batch
        return self

    def apply_masking(self, masks: th.Tensor | np.ndarray | None) -> None:
        """
        Mask out invalid discrete choices (sb3-contrib's ``MaskableDistribution`` API): their logits become
        ``-1e8``, so their probability is 0. ``None`` removes the masking.

        :param masks: booleans ``(batch, sum(nvec))`` (or ``(sum(nvec),)`` for every row): every choice of discrete
            branch 0, then of branch 1, ...; ``True`` = valid
        :raises InvalidMaskError: for the wrong size, or a row where a branch has no valid choice
        """
        if not self.n_discrete:
            if masks is not None and th.as_tensor(masks).numel():
                raise InvalidMaskError("HybridDistribution: action masks given, but there is no discrete branch")
            return
        if masks is None:
            self.masks = None
            self.log_probs_table = th.log_softmax(self._logits, dim=-1)
            return
        logits = self._logits
        padded = pad_masks(th.as_tensor(masks, device=logits.device), self.nvec, self._batch, "HybridDistribution")
        self.masks = padded
        self.log_probs_table = th.log_softmax(th.where(padded, logits, logits.new_full((), _MASKED_LOGIT)), dim=-1)

    @staticmethod
    def _describe_bad_parameters(logits: th.Tensor, means: th.Tensor, log_std: th.Tensor | None) -> str:
        if logits.numel() and not th.isfinite(logits).all():
            d = int((~th.isfinite(logits)).any(dim=-1).any(dim=0).nonzero()[0, 0])
            what = f"logits of discrete branch {d}"
        elif means.numel() and not th.isfinite(means).all():
            what = f"mean of continuous branch {_first_bad_column(means)}"
        else:
            assert log_std is not None
            what = f"log_std (learned, of continuous branch {_first_bad_column(log_std)}: {log_std.tolist()})"
        return f"HybridDistribution: non-finite {what} (NaN or inf in the policy's output)"

    # --- per-branch quantities ------------------------------------------------------------------------------
    def _discrete_index(self, actions: th.Tensor) -> th.Tensor:
        d = actions[:, : self.n_discrete]
        if d.dtype.is_floating_point:
            d = th.round(d)
        return th.clamp(d.long(), self._zero.to(d.device), self._nvec_max.to(d.device))

    def branch_log_prob(self, actions: th.Tensor) -> th.Tensor:
        """
        Log-probability of each branch's coordinate, shape ``(batch, n_branches)``.

        :param actions: flat hybrid actions ``(batch, n_branches)`` (discrete coordinates are rounded and clipped)
        :raises NonFiniteError: when an action or a log-probability is NaN or infinite, naming the branch
        """
        actions = actions.reshape(self._batch, self.n_branches)
        cols = []
        if self.n_discrete:
            cols.append(self.log_probs_table.gather(2, self._discrete_index(actions).unsqueeze(-1)).squeeze(-1))
        if self.n_continuous:
            z = (actions[:, self.n_discrete :] - self.mean) / self.std
            cols.append(-0.5 * z**2 - (self.log_std + _LOG_SQRT_2PI))
        out = cols[0] if len(cols) == 1 else th.cat(cols, dim=1)
        if self.bindings:
            out = th.where(self.branch_activity(actions), out, out.new_zeros(()))
        finite = th.isfinite(out).all()
        if actions.dtype.is_floating_point:
            finite = finite & th.isfinite(actions).all()
        if not bool(finite):
            raise NonFiniteError(self._describe_bad_log_prob(actions, out))
        return out

    def branch_activity(self, actions: th.Tensor) -> th.Tensor:
        """
        Which branches count in each action: ``True`` but where a bound branch's choice is not taken
        (:func:`~sb3_branching.common.binding.branch_activity`).

        :param actions: flat hybrid actions ``(batch, n_branches)``
        :return: boolean ``(batch, n_branches)``
        """
        actions = actions.reshape(-1, self.n_branches)
        if not self.bindings:
            return th.ones(actions.shape, dtype=th.bool, device=actions.device)
        return branch_activity(self._discrete_index(actions), self.bindings, self.n_branches)

    def activity_probability(self) -> th.Tensor:
        """
        The probability that each branch is active, ``(batch, n_branches)``: 1 for unbound branches, ``P(a_p = i)``
        for a branch bound to choice ``i`` of branch ``p`` (times ``p``'s own, for nested bindings). Detached.
        """
        columns = [self.log_probs_table.new_ones(self._batch) if self.n_discrete else self.mean.new_ones(self._batch)]
        columns = columns * self.n_branches
        if self.bindings:
            probs = self.log_probs_table.detach().exp()
            for b, p, c in binding_order(self.bindings):
                columns[b] = columns[p] * probs[:, p, c]
        return th.stack(columns, dim=1)

    def _branch_label(self, column: int) -> str:
        if column < self.n_discrete:
            return f"discrete branch {column}"
        return f"continuous branch {column - self.n_discrete}"

    def _describe_bad_log_prob(self, actions: th.Tensor, log_prob: th.Tensor) -> str:
        if actions.dtype.is_floating_point and not th.isfinite(actions).all():
            return f"HybridDistribution: non-finite action of {self._branch_label(_first_bad_column(actions))}"
        column = _first_bad_column(log_prob)
        why = "the action lies too far from the mean for float32"
        if column >= self.n_discrete:
            j = column - self.n_discrete
            if float(self.std[j]) == 0.0:
                why = f"its std underflowed to 0 (log_std = {float(self.log_std[j]):.4g})"
        return f"HybridDistribution: non-finite log-probability of {self._branch_label(column)} ({why})"

    def branch_entropy(self) -> th.Tensor:
        """Entropy of each branch, shape ``(batch, n_branches)``."""
        cols = []
        if self.n_discrete:
            cols.append(-(self.log_probs_table.exp() * self.log_probs_table).sum(-1))
        if self.n_continuous:
            cols.append((self.log_std + (0.5 + _LOG_SQRT_2PI)).expand(self._batch, self.n_continuous))
        entropy = cols[0] if len(cols) == 1 else th.cat(cols, dim=1)
        return entropy * self.activity_probability() if self.bindings else entropy

    # --- SB3 Distribution API --------------------------------------------------------------------------------
    def log_prob(self, actions: th.Tensor) -> th.Tensor:
        return self.branch_log_prob(actions).sum(dim=1)

    def entropy(self) -> th.Tensor:
        return self.branch_entropy().sum(dim=1)

    def sample_and_log_prob(self, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor]:
        """
        Draw actions (or take the mode) and return them with their joint log-probability, reusing the sampling
        noise instead of re-evaluating the density (the rollout hot path). A bound branch's term counts only where
        its choice was drawn.
        """
        if self.bindings:
            return self._sample_bound(deterministic)
        parts: list[th.Tensor] = []
        log_prob: th.Tensor
        if self.n_discrete:
            scores = self.log_probs_table
            if not deterministic:  # Gumbel-max: argmax(log p - log E), E ~ Exp(1)
                scores = scores - th.empty_like(scores).exponential_().log_()
            d = scores.argmax(dim=-1, keepdim=True)
            log_prob = self.log_probs_table.gather(2, d).squeeze(-1).sum(dim=1)
            parts.append(d.squeeze(-1))
        else:
            log_prob = self.mean.new_zeros(self._batch)  # no discrete branch, so there is a continuous one
        if self.n_continuous:
            if deterministic:
                parts.append(self.mean)
                log_prob = log_prob - (self.log_std.sum() + self.n_continuous * _LOG_SQRT_2PI)
            else:
                eps = th.randn_like(self.mean)
                parts.append(self.mean + self.std * eps)
                log_prob = log_prob - 0.5 * (eps**2).sum(dim=1) - (self.log_std.sum() + self.n_continuous * _LOG_SQRT_2PI)
        if self.integer_actions:
            return parts[0], log_prob
        actions = parts[0].float() if len(parts) == 1 else th.cat([parts[0].float(), parts[1]], dim=1)
        return actions, log_prob

    def _sample_bound(self, deterministic: bool) -> tuple[th.Tensor, th.Tensor]:
        """:meth:`sample_and_log_prob` with bound branches: per-branch terms, masked by the drawn choices."""
        actions, per_branch = self.sample_and_branch_log_prob(deterministic)
        return actions, per_branch.sum(dim=1)

    def sample_and_branch_log_prob(self, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor]:
        """
        :meth:`sample_and_log_prob` with the log-probability of each branch, ``(batch, n_branches)``, instead of
        their sum (BPPO's rollout records them for eq. 4.2.5's per-branch ratios). A bound branch's term is 0 where
        its choice was not drawn.
        """
        columns: list[th.Tensor] = []
        parts: list[th.Tensor] = []
        if self.n_discrete:
            scores = self.log_probs_table
            if not deterministic:
                scores = scores - th.empty_like(scores).exponential_().log_()
            d = scores.argmax(dim=-1, keepdim=True)
            columns.append(self.log_probs_table.gather(2, d).squeeze(-1))
            parts.append(d.squeeze(-1))
        if self.n_continuous:
            if deterministic:
                parts.append(self.mean)
                columns.append(-(self.log_std + _LOG_SQRT_2PI).expand(self._batch, self.n_continuous))
            else:
                eps = th.randn_like(self.mean)
                parts.append(self.mean + self.std * eps)
                columns.append(-0.5 * eps**2 - (self.log_std + _LOG_SQRT_2PI))
        per_branch = columns[0] if len(columns) == 1 else th.cat(columns, dim=1)
        if self.bindings:
            active = branch_activity(parts[0], self.bindings, self.n_branches)
            per_branch = th.where(active, per_branch, per_branch.new_zeros(()))
        if self.integer_actions:
            return parts[0], per_branch
        actions = parts[0].float() if len(parts) == 1 else th.cat([parts[0].float(), parts[1]], dim=1)
        return actions, per_branch

    def sample(self) -> th.Tensor:
        return self.sample_and_log_prob(deterministic=False)[0]

    def mode(self) -> th.Tensor:
        return self.sample_and_log_prob(deterministic=True)[0]

    def actions_from_params(
        self, action_params: th.Tensor, log_std: th.Tensor | None = None, deterministic: bool = False
    ) -> th.Tensor:
        self.proba_distribution(action_params, log_std)
        return self.get_actions(deterministic=deterministic)

    def log_prob_from_params(self, action_params: th.Tensor, log_std: th.Tensor | None = None) -> tuple[th.Tensor, th.Tensor]:
        actions = self.actions_from_params(action_params, log_std)
        return actions, self.log_prob(actions)
