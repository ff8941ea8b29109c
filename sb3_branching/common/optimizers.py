"""
Optimizer construction shared by the algorithms: Adam's fused kernel where the user asked for no variant.
"""

from __future__ import annotations

from typing import Any

import torch as th

__all__ = ["fused_optimizer_kwargs"]


def fused_optimizer_kwargs(optimizer_class: type[th.optim.Optimizer], kwargs: dict[str, Any]) -> dict[str, Any]:
    """
    ``kwargs`` with ``fused=True`` added for Adam / AdamW when neither ``fused`` nor ``foreach`` is set: the fused
    kernel updates every parameter in one op (the same algorithm), which on CPU saves most of the optimizer's per-tensor
    overhead (measured in benchmarks/bdq.py; a behaviour-cloning step of the thesis network: 0.073 s -> 0.049 s). Pass
    ``optimizer_kwargs=dict(fused=False)`` for the per-tensor loop.

    :param optimizer_class: the optimizer class
    :param kwargs: the user's optimizer keyword arguments
    :return: the keyword arguments to build the optimizer with
    """
    if optimizer_class in (th.optim.Adam, th.optim.AdamW) and not {"fused", "foreach"} & set(kwargs):
        return {**kwargs, "fused": True}
    return dict(kwargs)
