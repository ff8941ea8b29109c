"""Action wrappers: native Dict/Tuple/... action spaces to and from the flat :class:`HybridBox` encoding."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_branching.common.spaces import HybridBox

__all__ = ["HybridActionWrapper", "ActionCodec"]

BoundsSpec = Union[tuple[Any, Any], Mapping[str, tuple[Any, Any]], None]


@dataclass
class _Leaf:
    """One leaf of a native action space and where its coordinates live in the flat vector."""

    name: str
    space: spaces.Space
    discrete: bool
    shape: tuple[int, ...]
    nvec: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    start: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    low: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.float32))
    high: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.float32))
    index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def size(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    def coordinate_names(self) -> list[str]:
        if isinstance(self.space, spaces.Discrete) or self.shape == ():
            return [self.name]
        return [f"{self.name}[{','.join(map(str, idx))}]" for idx in np.ndindex(*self.shape)]


def _leaf_from_space(name: str, space: spaces.Space, bounds: tuple[Any, Any] | None) -> _Leaf:
    if isinstance(space, spaces.Discrete):
        if bounds is not None:
            raise ValueError(f"continuous_bounds given for '{name}', but it is a discrete leaf ({space})")
        return _Leaf(name, space, True, (), nvec=np.array([space.n], np.int64), start=np.array([space.start], np.int64))
    if isinstance(space, spaces.MultiDiscrete):
        if bounds is not None:
            raise ValueError(f"continuous_bounds given for '{name}', but it is a discrete leaf ({space})")
        nvec = np.asarray(space.nvec, dtype=np.int64)
        return _Leaf(name, space, True, nvec.shape, nvec=nvec.reshape(-1), start=np.asarray(space.start, np.int64).reshape(-1))
    if isinstance(space, spaces.MultiBinary):
        if bounds is not None:
            raise ValueError(f"continuous_bounds given for '{name}', but it is a discrete leaf ({space})")
        size = int(np.prod(space.shape))
        return _Leaf(name, space, True, tuple(space.shape), nvec=np.full(size, 2, np.int64), start=np.zeros(size, np.int64))
    if isinstance(space, HybridBox):
        raise TypeError(f"Action leaf '{name}' is already a HybridBox: do not nest HybridActionWrapper encodings")
    if isinstance(space, spaces.Box):
        shape = tuple(space.shape)
        if np.issubdtype(space.dtype, np.integer):
            if bounds is not None:
                raise ValueError(f"continuous_bounds given for '{name}', but it is an integer (discrete) Box {space}")
            low, high = space.low.reshape(-1).astype(np.int64), space.high.reshape(-1).astype(np.int64)
            return _Leaf(name, space, True, shape, nvec=high - low + 1, start=low)
        low = space.low.astype(np.float64).reshape(-1)
        high = space.high.astype(np.float64).reshape(-1)
        if bounds is not None:
            try:
                low = np.broadcast_to(np.asarray(bounds[0], dtype=np.float64), shape).reshape(-1)
                high = np.broadcast_to(np.asarray(bounds[1], dtype=np.float64), shape).reshape(-1)
            except (ValueError, TypeError, IndexError) as exc:
                raise ValueError(
                    f"continuous_bounds for '{name}' must be a (low, high) pair of scalars or arrays of shape {shape}, "
                    f"got {bounds!r}"
                ) from exc
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError(
                f"Action leaf '{name}' ({space}) has unbounded coordinates: a Gaussian branch needs finite bounds. "
                f"Pass continuous_bounds={{'{name}': (low, high)}} (or one (low, high) pair for every unbounded leaf) "
                "to HybridActionWrapper."
            )
        if np.any(low > high):
            raise ValueError(f"continuous_bounds for '{name}': low {low} must be <= high {high}")
        return _Leaf(name, space, False, shape, low=low.astype(np.float32), high=high.astype(np.float32))
    raise TypeError(
        f"Action leaf '{name}' has unsupported space {space!r}: HybridActionWrapper handles Dict, Tuple, Discrete, "
        "MultiDiscrete, MultiBinary and Box leaves."
    )


class ActionCodec:
    """
    Encodes native (Dict / Tuple / Discrete / MultiDiscrete / MultiBinary / Box) actions into the flat vector of a
    :class:`HybridBox` and decodes them back. Used by :class:`HybridActionWrapper` and by the demonstration loaders.

    **Flattening order.** Leaves are visited depth first: ``Dict`` keys in the order of the ``Dict`` space
    (gymnasium sorts plain ``dict`` keys alphabetically, an ``OrderedDict`` keeps its order), ``Tuple`` items by
    index. Leaf names join the path with ``"."`` (``"camera"``, ``"move.forward"``, ``"0"``, ``"1.x"``). ``order``
    (a list of leaf names) overrides the visiting order. The flat vector then holds every discrete coordinate (in
    leaf order, C order inside a leaf) followed by every continuous coordinate.

    :param space: the native action space
    :param continuous_bounds: ``(low, high)`` applied to every unbounded continuous leaf, or a mapping from leaf
        name to ``(low, high)`` (which also narrows bounded leaves)
    :param order: leaf names in the order their coordinates should appear (every leaf exactly once)
    """

    def __init__(self, space: spaces.Space, continuous_bounds: BoundsSpec = None, order: Sequence[str] | None = None):
        if isinstance(space, HybridBox):
            raise TypeError("The action space is already a HybridBox: HybridActionWrapper must be applied only once")
        self.native_space = space
        raw: list[tuple[str, spaces.Space]] = []
        self._structure = self._walk(space, (), raw)
        names = [name for name, _ in raw]
        bounds_map: dict[str, tuple[Any, Any]] = {}
        default_bounds = None
        if isinstance(continuous_bounds, Mapping):
            unknown = sorted(set(continuous_bounds) - set(names))
            if unknown:
                raise ValueError(f"continuous_bounds names unknown action leaves {unknown}; the leaves are {names}")
            bounds_map = dict(continuous_bounds)
        elif continuous_bounds is not None:
            if len(continuous_bounds) != 2:
                raise ValueError(f"continuous_bounds must be a (low, high) pair or a mapping, got {continuous_bounds!r}")
            default_bounds = tuple(continuous_bounds)
        leaves: dict[str, _Leaf] = {}
        for name, sub in raw:
            b = bounds_map.get(name)
            if b is None and default_bounds is not None and self._is_unbounded_box(sub):
                b = default_bounds
            leaves[name] = _leaf_from_space(name, sub, b)
        if order is not None:
            order = list(order)
            missing = [n for n in names if n not in order]
            unknown = [n for n in order if n not in leaves]
            dup = sorted({n for n in order if order.count(n) > 1})
            if missing or unknown or dup:
                raise ValueError(
                    f"order must list every action leaf exactly once; missing {missing}, unknown {unknown}, "
                    f"repeated {dup} (leaves: {names})"
                )
            names = order
        ordered = [leaves[n] for n in names]
        self.leaves = [leaf for leaf in ordered if leaf.discrete] + [leaf for leaf in ordered if not leaf.discrete]
        self._by_name = {leaf.name: leaf for leaf in self.leaves}
        pos = 0
        for leaf in self.leaves:
            leaf.index = np.arange(pos, pos + leaf.size)
            pos += leaf.size
        disc = [leaf for leaf in self.leaves if leaf.discrete]
        cont = [leaf for leaf in self.leaves if not leaf.discrete]
        self.space = HybridBox(
            np.concatenate([leaf.nvec for leaf in disc]) if disc else np.zeros(0, np.int64),
            np.concatenate([leaf.low for leaf in cont]) if cont else np.zeros(0, np.float32),
            np.concatenate([leaf.high for leaf in cont]) if cont else np.zeros(0, np.float32),
        )
        self.branch_names = [n for leaf in self.leaves for n in leaf.coordinate_names()]

    @staticmethod
    def _is_unbounded_box(space: spaces.Space) -> bool:
        return (
            isinstance(space, spaces.Box)
            and not np.issubdtype(space.dtype, np.integer)
            and not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high)))
        )

    def _walk(self, space: spaces.Space, path: tuple[str, ...], out: list[tuple[str, spaces.Space]]) -> Any:
        if isinstance(space, spaces.Dict):
            if len(space.spaces) == 0:
                raise ValueError(f"Empty Dict action space at '{'.'.join(path) or '<root>'}'")
            return {k: self._walk(sub, (*path, str(k)), out) for k, sub in space.spaces.items()}
        if isinstance(space, spaces.Tuple):
            if len(space.spaces) == 0:
                raise ValueError(f"Empty Tuple action space at '{'.'.join(path) or '<root>'}'")
            return tuple(self._walk(sub, (*path, str(i)), out) for i, sub in enumerate(space.spaces))
        name = ".".join(path) if path else "action"
        out.append((name, space))
        return name

    # --- decoding -----------------------------------------------------------------------------------------------
    def _decode_leaf(self, leaf: _Leaf, flat: np.ndarray, batch: tuple[int, ...]) -> Any:
        v = flat[..., leaf.index]
        if leaf.discrete:
            d = np.clip(np.rint(np.nan_to_num(v, nan=0.0)), 0, leaf.nvec - 1).astype(np.int64) + leaf.start
            if isinstance(leaf.space, spaces.Discrete):
                out = d.reshape(batch)
                return np.int64(out) if batch == () else out
            return d.reshape(batch + leaf.shape).astype(leaf.space.dtype)
        c = np.clip(v, leaf.low, leaf.high)
        return c.reshape(batch + leaf.shape).astype(leaf.space.dtype)

    def decode(self, flat: np.ndarray) -> Any:
        """
        Flat hybrid vector(s) to the native action: discrete coordinates rounded and clipped, continuous clipped.

        :param flat: array of shape ``(n,)`` or ``(batch..., n)``
        :return: the native action (with the same leading batch dimensions on every leaf)
        """
        flat = np.asarray(flat, dtype=np.float32)
        n = self.space.shape[0]
        if flat.ndim == 0 or flat.shape[-1] != n:
            raise ValueError(f"Expected a flat hybrid action with last dimension {n}, got shape {flat.shape}")
        batch = flat.shape[:-1]
        values = {leaf.name: self._decode_leaf(leaf, flat, batch) for leaf in self.leaves}
        return self._build(self._structure, values)

    def _build(self, node: Any, values: dict[str, Any]) -> Any:
        if isinstance(node, dict):
            return {k: self._build(sub, values) for k, sub in node.items()}
        if isinstance(node, tuple):
            return tuple(self._build(sub, values) for sub in node)
        return values[node]

    # --- encoding -----------------------------------------------------------------------------------------------
    def _gather(self, node: Any, action: Any, path: str, out: dict[str, Any]) -> None:
        if isinstance(node, dict):
            if not isinstance(action, Mapping):
                raise ValueError(f"Expected a mapping for action '{path or '<root>'}', got {type(action).__name__}")
            for k, sub in node.items():
                key_path = k if not path else f"{path}.{k}"
                if k not in action:
                    raise ValueError(f"Action is missing key '{key_path}'")
                self._gather(sub, action[k], key_path, out)
        elif isinstance(node, tuple):
            if not isinstance(action, (tuple, list)) or len(action) != len(node):
                raise ValueError(f"Expected a sequence of {len(node)} items for action '{path or '<root>'}'")
            for i, sub in enumerate(node):
                self._gather(sub, action[i], str(i) if not path else f"{path}.{i}", out)
        else:
            out[node] = action

    def encode(self, action: Any) -> np.ndarray:
        """
        Native action to the flat hybrid vector (float32). Leaves may carry the same leading batch dimensions.

        :param action: a native action (or a batch of them, leaf-wise)
        :return: array of shape ``(n,)`` or ``(batch..., n)``
        :raises ValueError: naming the leaf, for a missing key, a wrong shape or an out-of-range discrete value
        """
        values: dict[str, Any] = {}
        self._gather(self._structure, action, "", values)
        parts: list[np.ndarray] = []
        batch: tuple[int, ...] | None = None
        for leaf in self.leaves:
            v = np.asarray(values[leaf.name])
            nd = v.ndim - len(leaf.shape)
            if nd < 0 or tuple(v.shape[nd:]) != leaf.shape:
                raise ValueError(f"Action leaf '{leaf.name}' has shape {v.shape}, expected {leaf.shape} (plus batch dims)")
            b = tuple(v.shape[:nd])
            if batch is None:
                batch = b
            elif b != batch:
                raise ValueError(f"Action leaf '{leaf.name}' has batch shape {b}, other leaves have {batch}")
            v = v.reshape(b + (leaf.size,))
            if leaf.discrete:
                if not np.all(np.isfinite(v.astype(np.float64))):
                    raise ValueError(f"Action leaf '{leaf.name}' has non-finite values")
                iv = np.rint(v.astype(np.float64)).astype(np.int64) - leaf.start
                if np.any(iv < 0) or np.any(iv > leaf.nvec - 1):
                    raise ValueError(
                        f"Action leaf '{leaf.name}' value out of range for {leaf.space}: got {np.asarray(values[leaf.name]).tolist()}"
                    )
                parts.append(iv.astype(np.float32))
            else:
                parts.append(v.astype(np.float32))
        return np.concatenate(parts, axis=-1)


class HybridActionWrapper(gym.ActionWrapper):
    """
    Exposes a native Dict / Tuple / Discrete / MultiDiscrete / MultiBinary / Box action space as a flat
    :class:`HybridBox` and decodes the agent's flat actions back to native actions.

    See :class:`ActionCodec` for the flattening order. It must be the **outermost action wrapper**: wrappers that
    change actions must sit inside it, so that the action space the agent sees is the ``HybridBox``.

    Off-policy SB3 algorithms (SAC, TD3, DDPG) accept a ``HybridBox`` because it is a ``Box``, but they treat the
    discrete coordinates as continuous (the decoder rounds them); use ``BranchingPolicy`` with PPO/A2C/BPPO, or BDQ.

    :param env: the environment to wrap
    :param continuous_bounds: bounds for unbounded continuous leaves, ``(low, high)`` for all of them or
        ``{"leaf name": (low, high)}``; required when a continuous leaf is unbounded
    :param order: leaf names in the order their coordinates should appear in the flat vector
    """

    def __init__(self, env: gym.Env, continuous_bounds: BoundsSpec = None, order: Sequence[str] | None = None):
        super().__init__(env)
        self.codec = ActionCodec(env.action_space, continuous_bounds=continuous_bounds, order=order)
        self.action_space = self.codec.space

    @property
    def branch_names(self) -> list[str]:
        """One name per flat coordinate, e.g. ``["forward", "jump", "camera[0]", "camera[1]"]``."""
        return self.codec.branch_names

    def decode(self, flat: np.ndarray) -> Any:
        """Flat hybrid vector to the native action (see :meth:`ActionCodec.decode`)."""
        return self.codec.decode(flat)

    def encode(self, action: Any) -> np.ndarray:
        """Native action to the flat hybrid vector (see :meth:`ActionCodec.encode`)."""
        return self.codec.encode(action)

    def action(self, action: np.ndarray) -> Any:
        return self.codec.decode(action)
