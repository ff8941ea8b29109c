"""BPPO's per-branch old log-probabilities, recorded as the rollout draws the actions."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

import torch as th

from sb3_branching.bppo.buffers import _BranchBufferMixin
from sb3_branching.common.policies import BranchingPolicy

__all__ = ["record_branch_log_prob"]


@contextmanager
def record_branch_log_prob(policy: BranchingPolicy, buffer: _BranchBufferMixin) -> Iterator[None]:
    """
    For the duration of one rollout (SB3's ``collect_rollouts``), every forward pass of ``policy`` hands the
    per-branch log-probabilities of the actions it draws to ``buffer``, which stores them with the step that
    :meth:`~sb3_branching.bppo.buffers.BranchRolloutBuffer.add` adds next, when that step's joint log-probability is
    the one this forward pass returned. The update's per-branch ratios (thesis eq. 4.2.5) then need no second
    forward pass over the rollout (:meth:`~sb3_branching.bppo.buffers.BranchRolloutBuffer.ensure_old_branch_log_prob`
    makes one only for steps not recorded, e.g. when a subclass collects the rollout otherwise).

    :param policy: the policy that acts
    :param buffer: the rollout buffer
    """

    def sink(branch_log_prob: th.Tensor, log_prob: th.Tensor) -> None:
        buffer.pending_branch_log_prob = (branch_log_prob, log_prob)

    previous = policy.branch_log_prob_sink
    policy.branch_log_prob_sink = sink
    try:
        yield
    finally:
        policy.branch_log_prob_sink = previous
        buffer.pending_branch_log_prob = None
