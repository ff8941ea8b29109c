"""
Mixed precision of the branching policies (``precision="bf16"``): the networks' forward passes run under
``torch.autocast(device_type, dtype=torch.bfloat16)``, on CPU (fast with AMX-BF16, correct but slower without it)
and on CUDA alike; everything else stays float32.

What runs in bfloat16 is the matrix products and convolutions of the trunk, the MLP layers and the hidden layers of
the branch heads. Float32 throughout: the weights and their gradients (autocast casts a bfloat16 copy per forward
pass), the optimizer state, the output layers of the branches and of the value / Q streams (values, Q-values and
logits are not rounded to bfloat16's 8 significant bits), the distributions, log-probabilities, ratios, losses,
advantages, value and TD targets.
"""

from __future__ import annotations

import contextlib
import functools
import warnings
from typing import ContextManager

import torch as th

__all__ = ["PRECISIONS", "autocast", "check_precision", "native_bf16"]

#: the values ``precision`` accepts
PRECISIONS = ("fp32", "bf16")


def check_precision(precision: str, owner: str) -> str:
    """
    :param precision: ``"fp32"`` or ``"bf16"``
    :param owner: the class, for the message
    :return: ``precision``
    :raises ValueError: for another value
    """
    if precision not in PRECISIONS:
        raise ValueError(f"{owner}: precision must be one of {PRECISIONS}, got {precision!r}")
    return precision


@functools.cache
def native_bf16(device_type: str) -> bool:
    """
    Whether ``device_type`` computes bfloat16 matrix products natively: CUDA devices that support bfloat16, CPUs
    with AVX512-BF16 or AMX (oneDNN's check). Elsewhere autocast to bfloat16 is emulated: correct, but slower than
    float32 (about 7x slower for the thesis network on an AVX2-only AMD EPYC).

    :param device_type: ``"cpu"`` or ``"cuda"``
    :return: ``True`` when bfloat16 is native
    """
    if device_type == "cuda":
        return bool(th.cuda.is_available() and th.cuda.is_bf16_supported())
    if device_type == "cpu":
        try:
            return bool(th.ops.mkldnn._is_mkldnn_bf16_supported())
        except (AttributeError, RuntimeError):
            return False
    return False


def autocast(precision: str, device: th.device) -> ContextManager[object]:
    """
    The context the networks' forward passes run in: ``torch.autocast`` to bfloat16 on ``device``'s type for
    ``"bf16"``, nothing for ``"fp32"`` (no autocast machinery on the default path).

    :param precision: ``"fp32"`` or ``"bf16"``
    :param device: the device of the network's weights
    :return: a context manager
    """
    if precision == "bf16":
        device_type = th.device(device).type
        if not native_bf16(device_type):
            warnings.warn(
                f"precision='bf16' on a {device_type} without native bfloat16 (AVX512-BF16 / AMX on CPUs): autocast is "
                "emulated there and slower than precision='fp32'",
                stacklevel=2,
            )
        return th.autocast(device_type=device_type, dtype=th.bfloat16)
    return contextlib.nullcontext()
