"""
Deep Q-learning from Demonstrations for the branching Q-network (thesis 3.3, 4.3.2; Hester et al. 2018).

The loss terms of :class:`~sb3_branching.BDQ` with demonstrations, per action branch ``d``:

* :func:`large_margin_loss` (eq. 3.3.1): ``J_E,d = max_a [Q_d(s, a) + l(a_E,d, a)] - Q_d(s, a_E,d)`` with
  ``l(a_E, a) = margin`` for ``a != a_E`` and 0 for ``a = a_E``;
* :func:`branch_td_loss`: the squared (or Huber) error between ``Q_d(s, a_d)`` and per-branch targets, used for the
  1-step double-Q loss ``J_DQ`` and for the n-step loss ``J_n`` (targets from
  :func:`~sb3_branching.bdq.bdq.branch_td_targets` with the n-step returns and ``gamma^m``).
"""

from __future__ import annotations

import torch as th
from torch.nn import functional as F

__all__ = ["branch_td_loss", "large_margin_loss"]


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
