"""
The losses of the branching Q-network: TD targets (thesis 3.2) and the DQfD terms (thesis 3.3, 4.3.2; Hester et al.).

* :func:`branch_td_targets` (eqs. 3.2.2-3.2.4): per-branch double-Q targets, ``"independent"``, ``"max"`` or ``"mean"``.

The loss terms of :class:`~sb3_branching.BDQ` with demonstrations, per action branch ``d``:

* :func:`large_margin_loss` (eq. 3.3.1): ``J_E,d = max_a [Q_d(s, a) + l(a_E,d, a)] - Q_d(s, a_E,d)`` with
  ``l(a_E, a) = margin`` for ``a != a_E`` and 0 for ``a = a_E``;
* :func:`branch_td_loss`: the squared (or Huber) error between ``Q_d(s, a_d)`` and per-branch targets, used for the
  1-step double-Q loss ``J_DQ`` and for the n-step loss ``J_n`` (targets from
  :func:`branch_td_targets` with the n-step returns and ``gamma^m``).
"""

from __future__ import annotations

from typing import NamedTuple

import torch as th
from torch.nn import functional as F

__all__ = ["TD_TARGETS", "BDQLoss", "branch_td_loss", "branch_td_targets", "large_margin_loss"]

TD_TARGETS = ("mean", "max", "independent")


class BDQLoss(NamedTuple):
    """
    One gradient step's loss and what it was made of.

    :param loss: scalar to minimise
    :param td_errors: ``(batch, n_branches)`` TD errors ``y_d - Q_d(s, a_d)`` (detached), for the priorities
    :param q_taken: ``(batch, n_branches)`` ``Q_d(s, a_d)`` (detached), for logging
    :param q_values: ``(batch, n_branches, max_actions)`` online Q-values of the observations (with gradient), for
        extra losses (e.g. DQfD's large-margin loss)
    :param terms: the DQfD loss terms (detached batch means: ``td_loss``, ``n_step_loss``, ``margin_loss`` over the
        demonstration samples, ``demo_fraction``), ``None`` for the plain BDQ loss
    """

    loss: th.Tensor
    td_errors: th.Tensor
    q_taken: th.Tensor
    q_values: th.Tensor
    terms: dict[str, th.Tensor] | None = None


def large_margin_loss(q_values: th.Tensor, expert_actions: th.Tensor, margin: float) -> th.Tensor:
    """
    Per-branch large-margin classification loss (eq. 3.3.1), ``>= 0`` and 0 exactly when the demonstrated action's
    value exceeds every other action's by at least ``margin``.

    :param q_values: ``(batch, n_branches, max_actions)`` Q-values (``-inf`` at padding entries, which never win)
    :param expert_actions: ``(batch, n_branches)`` demonstrated action indices (0-based per branch)
    :param margin: the margin ``l(a_E, a)`` of every action ``a != a_E``
    :return: ``(batch, n_branches)`` losses
    """
    index = expert_actions.long().unsqueeze(-1)
    q_expert = q_values.gather(-1, index).squeeze(-1)
    margins = th.full_like(q_values, float(margin)).scatter_(-1, index, 0.0)
    return (q_values + margins).amax(dim=-1) - q_expert


def branch_td_loss(q_taken: th.Tensor, targets: th.Tensor, loss: str = "mse") -> th.Tensor:
    """
    Per-branch regression loss of ``Q_d(s, a_d)`` towards its target.

    :param q_taken: ``(batch, n_branches)`` Q-values of the taken actions
    :param targets: ``(batch, n_branches)`` targets (no gradient)
    :param loss: ``"mse"`` (squared error, eq. 3.2.5) or ``"huber"``
    :return: ``(batch, n_branches)`` losses
    """
    if loss == "mse":
        return (q_taken - targets).pow(2)
    if loss == "huber":
        return F.smooth_l1_loss(q_taken, targets, reduction="none")
    raise ValueError(f"loss must be 'mse' or 'huber', got {loss!r}")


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
    if isinstance(discounts, th.Tensor):
        return th.addcmul(rewards, (1.0 - dones) * discounts, bootstrap).expand(-1, next_q.shape[1])
    return th.addcmul(rewards, 1.0 - dones, bootstrap, value=float(discounts)).expand(-1, next_q.shape[1])
