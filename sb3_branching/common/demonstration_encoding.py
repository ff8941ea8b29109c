"""
The action encoding a :class:`~sb3_branching.Demonstrations` records: the :class:`HybridBox` its actions are elements
of (``nvec``, the continuous bounds in the policy's units, the native bounds they stand for, the bindings). A
normalised box (``normalize=True``, continuous coordinates in ``[-1, 1]``) and a raw one (``normalize=False``, native
units) of the same native action space are different encodings: demonstrations recorded in one and cloned by a
model acting in the other would teach it actions ten times too small or too large, within every bound.

:meth:`Demonstrations.save` writes the encoding as ``encoding/<field>`` arrays (:func:`encoding_arrays`),
:meth:`Demonstrations.load` reads it back (:func:`encoding_from_arrays`), and where demonstrations meet a model
(behaviour cloning, DQfD) :func:`check_encoding` refuses another encoding. Demonstrations that differ from the
model only in ``normalize`` convert exactly (up to float32 rounding) with :func:`convert_actions`
(``Demonstrations.to_encoding``).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping

import numpy as np
from gymnasium import spaces

from sb3_branching.common.spaces import HybridBox

__all__ = ["ENCODING_PREFIX", "check_encoding", "convert_actions", "encoding_arrays", "encoding_from_arrays"]

#: the prefix of the arrays :meth:`Demonstrations.save` writes the encoding in
ENCODING_PREFIX = "encoding/"
_FIELDS = ("nvec", "low", "high", "native_low", "native_high", "bindings")
#: the files whose missing encoding has been warned about (once per file and process)
_WARNED: set[str] = set()


def encoding_arrays(box: HybridBox) -> dict[str, np.ndarray]:
    """
    The arrays that record ``box`` in an ``.npz`` file (no pickle): ``encoding/nvec``, ``encoding/low``,
    ``encoding/high``, ``encoding/native_low``, ``encoding/native_high`` and ``encoding/bindings`` (rows
    ``(branch, discrete branch, choice)``).

    :param box: the encoding
    :return: the arrays by name
    """
    bindings = np.array([(b, d, c) for b, (d, c) in sorted(box.bindings.items())], dtype=np.int64).reshape(-1, 3)
    values = (box.nvec, box.continuous_low, box.continuous_high, box.native_low, box.native_high, bindings)
    return {ENCODING_PREFIX + name: np.asarray(value) for name, value in zip(_FIELDS, values)}


def encoding_from_arrays(data: Mapping[str, np.ndarray], path: str) -> HybridBox | None:
    """
    The encoding recorded by :func:`encoding_arrays`, ``None`` for a file without one (saved before encodings were
    recorded).

    :param data: the file's arrays
    :param path: the file, for the message
    :raises ValueError: naming the file, for an incomplete or invalid encoding
    """
    present = [name for name in _FIELDS if ENCODING_PREFIX + name in data]
    if not present:
        return None
    missing = [ENCODING_PREFIX + name for name in _FIELDS if name not in present]
    if missing:
        raise ValueError(f"{path} has an incomplete action encoding: no {', '.join(missing)}")
    fields = {name: np.asarray(data[ENCODING_PREFIX + name]) for name in _FIELDS}
    try:
        rows = fields["bindings"].astype(np.int64).reshape(-1, 3).tolist()
        return HybridBox(
            fields["nvec"],
            fields["low"],
            fields["high"],
            native_low=fields["native_low"],
            native_high=fields["native_high"],
            bindings={b: (d, c) for b, d, c in rows},
        )
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{path} has an invalid action encoding ({exc})") from exc


def _same_native_layout(a: HybridBox, b: HybridBox) -> bool:
    """Whether two boxes encode the same native actions (they may differ in the units of the continuous ones)."""
    return (
        np.array_equal(a.nvec, b.nvec)
        and np.array_equal(a.native_low, b.native_low)
        and np.array_equal(a.native_high, b.native_high)
        and a.bindings == b.bindings
    )


def _describe(source: str | None) -> str:
    return "The demonstrations" if source is None else f"The demonstrations from {source}"


def check_encoding(encoding: HybridBox | None, source: str | None, action_space: spaces.Space) -> None:
    """
    Refuse demonstrations recorded in another encoding than a model's action space. An unknown encoding (``None``)
    passes: from a file (saved before encodings were recorded) with one warning per file, built in memory silently.

    :param encoding: the demonstrations' encoding (``Demonstrations.encoding``)
    :param source: the file they were loaded from (``Demonstrations.source``), ``None`` for demonstrations built in
        memory
    :param action_space: the model's action space
    :raises ValueError: naming the file and both encodings, with the fix (``to_encoding`` when only ``normalize``
        differs)
    """
    if encoding is None:
        if source is not None and source not in _WARNED:
            _WARNED.add(source)
            warnings.warn(
                f"{source} records no action encoding (saved before Demonstrations recorded one): its actions are "
                f"taken to be in the model's encoding {action_space}. Set demonstrations.encoding to the action space "
                "they were recorded in and save them again to have this checked",
                stacklevel=3,
            )
        return
    if encoding == action_space:
        return
    if isinstance(action_space, HybridBox) and _same_native_layout(encoding, action_space):
        fix = (
            f"the two differ only in normalize ({encoding.normalized} in the file, {action_space.normalized} in the "
            "model): convert them with demonstrations.to_encoding(model.action_space), or wrap the env with "
            f"HybridActionWrapper(..., normalize={encoding.normalized}) as when they were recorded"
        )
    else:
        fix = "load or record them with the env the model acts in, through the same wrappers"
    raise ValueError(
        f"{_describe(source)} were recorded in the action encoding {encoding}, but the model acts in {action_space}: {fix}"
    )


def convert_actions(actions: np.ndarray, encoding: HybridBox, target: HybridBox, source: str | None) -> np.ndarray:
    """
    Flat actions in ``encoding`` to ``target``, the same native action space in other units (``normalize``): every
    continuous coordinate mapped to native units and into ``target``'s (in float64, rounded once to float32, clipped
    to ``target``'s bounds to undo that rounding); discrete coordinates unchanged.

    :param actions: ``(n, n_branches)`` flat actions in ``encoding``
    :param encoding: their encoding
    :param target: the encoding to convert to
    :param source: the file they were loaded from, for the message
    :return: the converted actions, float32
    :raises ValueError: when the two encodings are not of the same native action space
    """
    if not _same_native_layout(encoding, target):
        raise ValueError(
            f"{_describe(source)} in the action encoding {encoding} cannot be converted to {target}: only encodings of "
            "the same native action space (the same nvec, native bounds and bindings) convert"
        )
    out = np.array(actions, dtype=np.float32)
    nd = encoding.n_discrete
    native = encoding.affine.to_native(out[:, nd:])
    converted = target.affine.from_native(native).astype(np.float32)
    out[:, nd:] = np.clip(converted, target.continuous_low, target.continuous_high)
    return out
