"""The flat encoding of native action spaces: Dict/Tuple/... actions to and from a :class:`HybridBox` vector."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence, Union

import numpy as np
from gymnasium import spaces

from sb3_branching.common.binding import OneOfNode, bound_branch_names, branch_bindings_of, leaf_names_under, resolve_bind
from sb3_branching.common.spaces import MAX_BRANCH_SIZE, AffineMap, HybridBox, check_float32_range

__all__ = ["ActionCodec", "BindSpec", "BoundsSpec"]

BoundsSpec = Union[tuple[Any, Any], Mapping[str, tuple[Any, Any]], None]
BindSpec = Union[Mapping[str, Union[str, Sequence[Union[str, Sequence[str], None]]]], None]
_RawLeaf = tuple[str, spaces.Space, tuple[Any, ...], Union[tuple[str, int], None]]


class _Inactive:
    """The value gathered for the leaves of the options a ``OneOf`` action did not take."""


_INACTIVE = _Inactive()


@dataclass
class _Leaf:
    """One leaf of a native action space and where its coordinates live in the flat vector."""

    name: str
    space: spaces.Space
    discrete: bool
    shape: tuple[int, ...]
    nvec: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    start: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    low: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.float32))  # exact, in the leaf's dtype
    high: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.float32))
    index: slice = field(default_factory=lambda: slice(0, 0))
    path: str = "action"  # where the leaf sits in the native space, e.g. "action['move']['forward']"
    bound_to: tuple[str, int] | None = None  # (discrete leaf name, choice): a parameter of that choice

    @property
    def size(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    @property
    def scalar(self) -> bool:
        return isinstance(self.space, spaces.Discrete) or self.shape == ()

    def coordinate_names(self) -> list[str]:
        if self.scalar:
            return [self.name]
        return [f"{self.name}[{','.join(map(str, idx))}]" for idx in np.ndindex(*self.shape)]

    def coordinate_paths(self) -> list[str]:
        """Where each coordinate comes from, for error messages."""
        if self.scalar:
            return [self.path]
        return [f"coordinate {idx} of {self.path}" for idx in np.ndindex(*self.shape)]


def _refuse_bounds(name: str, space: spaces.Space, bounds: tuple[Any, Any] | None) -> None:
    if bounds is not None:
        raise ValueError(f"continuous_bounds given for '{name}', but it is a discrete leaf ({space})")


def _check_leaf_sizes(name: str, space: spaces.Space, sizes: Sequence[int], shape: tuple[int, ...]) -> None:
    """Refuse a discrete leaf with a coordinate of more than ``MAX_BRANCH_SIZE`` choices (sizes as Python ints)."""
    for flat, size in enumerate(sizes):
        if size > MAX_BRANCH_SIZE:
            where = ""
            if shape != ():
                idx = np.unravel_index(flat, shape)
                where = f" coordinate {int(idx[0]) if len(shape) == 1 else tuple(int(i) for i in idx)}"
            raise ValueError(
                f"Action leaf '{name}' ({space}){where} has {size} choices; a discrete branch has at most "
                f"{MAX_BRANCH_SIZE} (float32 indices are exact only up to 2**24, and every choice is one logit of a "
                "dense softmax: see sb3_branching.common.spaces.MAX_BRANCH_SIZE). Declare a quantity with this many "
                "values as a continuous Box leaf (float dtype) instead"
            )


def _discrete_leaf(name: str, space: spaces.Space, bounds: tuple[Any, Any] | None) -> _Leaf | None:
    """The leaf of a Discrete / MultiDiscrete / MultiBinary / integer Box space, ``None`` for other spaces."""
    if isinstance(space, spaces.Discrete):
        _refuse_bounds(name, space, bounds)
        _check_leaf_sizes(name, space, [int(space.n)], ())
        return _Leaf(name, space, True, (), nvec=np.array([space.n], np.int64), start=np.array([space.start], np.int64))
    if isinstance(space, spaces.MultiDiscrete):
        _refuse_bounds(name, space, bounds)
        nvec = np.asarray(space.nvec, dtype=np.int64)
        _check_leaf_sizes(name, space, nvec.reshape(-1).tolist(), nvec.shape)
        return _Leaf(name, space, True, nvec.shape, nvec=nvec.reshape(-1), start=np.asarray(space.start, np.int64).reshape(-1))
    if isinstance(space, spaces.MultiBinary):
        _refuse_bounds(name, space, bounds)
        size = int(np.prod(space.shape))
        return _Leaf(name, space, True, tuple(space.shape), nvec=np.full(size, 2, np.int64), start=np.zeros(size, np.int64))
    if isinstance(space, spaces.Box) and np.issubdtype(space.dtype, np.integer):
        if bounds is not None:
            raise ValueError(f"continuous_bounds given for '{name}', but it is an integer (discrete) Box {space}")
        shape = tuple(space.shape)
        # Python ints: a full-range int64 Box has 2**64 values, which int64 arithmetic would wrap to 0
        lows, highs = space.low.reshape(-1).tolist(), space.high.reshape(-1).tolist()
        _check_leaf_sizes(name, space, [int(h) - int(lo) + 1 for lo, h in zip(lows, highs)], shape)
        low = np.asarray(lows, dtype=np.int64)
        return _Leaf(name, space, True, shape, nvec=np.asarray(highs, dtype=np.int64) - low + 1, start=low)
    return None


def _fmt_bound(values: np.ndarray) -> Any:
    """One number when every coordinate has the same bound, else the list."""
    return float(values[0]) if values.size and np.all(values == values[0]) else values.tolist()


def _continuous_bounds(
    name: str, space: spaces.Box, bounds: tuple[Any, Any] | None, fill: bool
) -> tuple[np.ndarray, np.ndarray]:
    """
    The bounds of a continuous Box leaf, exact in the leaf's own dtype (float64 bounds stay float64). ``bounds`` from
    a mapping (``fill=False``) replace the leaf's own and must lie within them (narrowing only); the one
    ``(low, high)`` pair for every unbounded leaf (``fill=True``) replaces only the infinite sides. Both are cast to
    the leaf's dtype first, so that every value between them is one the leaf's space contains.
    """
    shape = tuple(space.shape)
    dtype = space.dtype if np.issubdtype(space.dtype, np.floating) else np.dtype(np.float32)
    own_low = space.low.astype(dtype).reshape(-1)
    own_high = space.high.astype(dtype).reshape(-1)
    low, high = own_low, own_high
    if bounds is not None:
        try:
            with np.errstate(over="ignore"):  # a bound beyond a float16 leaf's range: refused as unbounded below
                low = np.broadcast_to(np.asarray(bounds[0], dtype=np.float64), shape).reshape(-1).astype(dtype)
                high = np.broadcast_to(np.asarray(bounds[1], dtype=np.float64), shape).reshape(-1).astype(dtype)
        except (ValueError, TypeError, IndexError) as exc:
            raise ValueError(
                f"continuous_bounds for '{name}' must be a (low, high) pair of scalars or arrays of shape {shape}, "
                f"got {bounds!r}"
            ) from exc
        if fill:
            low = np.where(np.isfinite(own_low), own_low, low)
            high = np.where(np.isfinite(own_high), own_high, high)
        elif np.any(low < own_low) or np.any(high > own_high):  # compared in the leaf's own dtype
            raise ValueError(
                f"continuous_bounds for '{name}' ({_fmt_bound(low)}, {_fmt_bound(high)}) fall outside the leaf's own "
                f"bounds [{_fmt_bound(own_low)}, {_fmt_bound(own_high)}] ({space}): they may narrow a bounded leaf, "
                "never widen it (the env would receive actions outside its action space)"
            )
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ValueError(
            f"Action leaf '{name}' ({space}) has unbounded coordinates: a Gaussian branch needs finite bounds "
            f"(they also define its [-1, 1] encoding). Pass continuous_bounds={{'{name}': (low, high)}} (or one "
            "(low, high) pair for every unbounded leaf) to HybridActionWrapper."
        )
    fix = f"Pass continuous_bounds={{'{name}': (low, high)}} within that range to HybridActionWrapper."
    check_float32_range(low, high, f"Action leaf '{name}' ({space})", fix)
    if np.any(low > high):
        raise ValueError(f"continuous_bounds for '{name}': low {low} must be <= high {high}")
    return low, high


def _leaf_from_space(name: str, space: spaces.Space, bounds: tuple[Any, Any] | None, fill: bool = False) -> _Leaf:
    if isinstance(space, HybridBox):
        raise TypeError(f"Action leaf '{name}' is already a HybridBox: do not nest HybridActionWrapper encodings")
    leaf = _discrete_leaf(name, space, bounds)
    if leaf is not None:
        return leaf
    if isinstance(space, spaces.Box):
        low, high = _continuous_bounds(name, space, bounds, fill)
        return _Leaf(name, space, False, tuple(space.shape), low=low, high=high)
    raise TypeError(
        f"Action leaf '{name}' has unsupported space {space!r}: HybridActionWrapper handles Dict, Tuple, Discrete, "
        "MultiDiscrete, MultiBinary and Box leaves."
    )


def _path_str(path: tuple[Any, ...]) -> str:
    return "action" + "".join(f"[{k!r}]" for k in path)


def _refuse_duplicates(names: list[str], paths: list[str], what: str, consequence: str) -> None:
    """Raise when two leaves (or coordinates) get the same name, naming both paths."""
    first: dict[str, str] = {}
    for name, path in zip(names, paths):
        if name in first:
            raise ValueError(
                f"{first[name]} and {path} both {what} '{name}' ({consequence}); rename one of the Dict keys (leaf "
                "names join the path with '.', coordinates append [i])"
            )
        first[name] = path


class ActionCodec:
    """
    Encodes native (Dict / Tuple / Discrete / MultiDiscrete / MultiBinary / Box) actions into the flat vector of a
    :class:`HybridBox` and decodes them back. Used by :class:`HybridActionWrapper` and by the demonstration loaders.

    **Flattening order.** Leaves are visited depth first: ``Dict`` keys in the order of the ``Dict`` space
    (gymnasium sorts plain ``dict`` keys alphabetically, an ``OrderedDict`` keeps its order), ``Tuple`` items by
    index. Leaf names join the path with ``"."`` (``"camera"``, ``"move.forward"``, ``"0"``, ``"1.x"``). ``order``
    (a list of leaf names) overrides the visiting order. The flat vector then holds every discrete coordinate (in
    leaf order, C order inside a leaf) followed by every continuous coordinate.

    **Units of the continuous coordinates.** With ``normalize=True`` (the default) every continuous coordinate is
    presented in ``[-1, 1]``: the ``HybridBox`` has ``low = -1``, ``high = 1`` there and keeps each coordinate's
    bounds as ``native_low`` / ``native_high``; :meth:`decode` clips to ``[-1, 1]`` and maps affinely onto the
    native bounds, :meth:`encode` maps native values back (within float32 rounding). A Gaussian branch then has the
    same meaning, and the same initial std, whatever the env's units (SB3's advice for ``Box`` actions, applied for
    the user). ``normalize=False`` keeps the raw encoding: continuous coordinates in the env's own units, the
    ``HybridBox`` bounds equal to the native ones (the only encoding of earlier versions). Either way each leaf's own
    bounds are kept in its dtype (the ``HybridBox`` rounds them to float32): :meth:`decode` maps in float64 and
    clips to them, so a decoded action is always an element of the native space, float16/32/64 leaves alike.

    **Refused, never guessed.** Two leaves whose names collide (``{"a.b": ...}`` next to ``{"a": {"b": ...}}``) or
    two coordinates with the same branch name (leaf ``"a[1]"`` next to coordinate 1 of a leaf ``"a"``); a discrete
    coordinate with more than :data:`~sb3_branching.common.spaces.MAX_BRANCH_SIZE` choices (``Discrete(2**25)``,
    a full-range integer ``Box``: declare such a quantity as a float ``Box``); ``continuous_bounds`` that would
    widen a leaf's own finite bounds; finite bounds beyond float32's range (``Box(-1e300, 1e300, float64)``, which
    a ``HybridBox`` cannot hold: narrow them with ``continuous_bounds``). Each raises a ``ValueError`` naming the
    leaf.

    **Parameterised actions.** A ``OneOf`` space (gymnasium 1.x; at the root or nested in a ``Dict``/``Tuple``)
    becomes one discrete leaf for the option, named after the ``OneOf``'s path (``"action"`` at the root), followed
    by each option's own leaves, named with the option's index (``"0"``, ``"1.x"``, ``"kick.1"``). The leaves of
    option ``i`` are *bound* to choice ``i`` of the option leaf (:class:`HybridBox` ``bindings``): a branching
    policy counts them only in actions that take option ``i``. :meth:`decode` gives the env ``(index, value)`` as
    ``OneOf`` expects; :meth:`encode` takes it and fills the other options' coordinates with a neutral value (choice
    0, the middle of the bounds), which no loss counts. A *batch* of ``OneOf`` actions has the dense form
    ``(indices, (values of option 0, ..., values of option n-1))``, every option's values batched (what
    :meth:`decode` gives for a batch, and what demonstration datasets store). ``bind`` binds the leaves of other
    layouts, such as ``Tuple(Discrete(k), Tuple(Box_0, ..., Box_{k-1}))``, where the env reads every parameter and
    uses the chosen one: ``bind={"0": "1"}`` (see :func:`~sb3_branching.common.binding.resolve_bind`). Branch names show a
    binding: ``"1[0]|action=1"`` is coordinate 0 of leaf ``"1"``, counted when leaf ``"action"`` is 1.

    :param space: the native action space
    :param continuous_bounds: either one ``(low, high)`` pair, which fills the infinite bounds of every continuous
        leaf and keeps its finite ones, or a mapping from leaf name to ``(low, high)`` (scalars or arrays of the
        leaf's shape), which replaces that leaf's bounds and may only narrow its finite ones
    :param order: leaf names in the order their coordinates should appear (every leaf exactly once)
    :param normalize: present every continuous coordinate in ``[-1, 1]`` (``True``) or in the env's units
    :param bind: ``{discrete leaf: parameters}``: binds parameters to the choices of a ``Discrete`` leaf (see
        :func:`~sb3_branching.common.binding.resolve_bind`); ``OneOf`` options are bound without it
    :raises ValueError: for the inputs above, unknown names in ``continuous_bounds``, ``order`` or ``bind``, an
        unbounded continuous leaf without bounds
    :raises TypeError: for an unsupported leaf space or a ``HybridBox`` (the wrapper applied twice)
    """

    def __init__(
        self,
        space: spaces.Space,
        continuous_bounds: BoundsSpec = None,
        order: Sequence[str] | None = None,
        normalize: bool = True,
        bind: BindSpec = None,
    ):
        if isinstance(space, HybridBox):
            raise TypeError("The action space is already a HybridBox: HybridActionWrapper must be applied only once")
        self.native_space = space
        raw: list[_RawLeaf] = []
        self._subtrees: dict[str, Any] = {}
        self._structure = self._walk(space, (), raw, None)
        names = [name for name, _, _, _ in raw]
        _refuse_duplicates(
            names, [_path_str(path) for _, _, path, _ in raw], "flatten to the leaf name", "one coordinate would serve both"
        )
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
        for name, sub, path, bound_to in raw:
            b, fill = bounds_map.get(name), False
            if b is None and default_bounds is not None and self._is_unbounded_box(sub):
                b, fill = default_bounds, True
            leaves[name] = _leaf_from_space(name, sub, b, fill)
            leaves[name].path = _path_str(path)
            leaves[name].bound_to = bound_to
        resolve_bind(bind, leaves, self._subtrees)
        visited = list(leaves.values())
        _refuse_duplicates(
            [n for leaf in visited for n in leaf.coordinate_names()],
            [p for leaf in visited for p in leaf.coordinate_paths()],
            "get the branch name",
            "their logged statistics would be merged",
        )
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
        pos = 0
        for leaf in self.leaves:
            leaf.index = slice(pos, pos + leaf.size)
            pos += leaf.size
        disc = [leaf for leaf in self.leaves if leaf.discrete]
        cont = [leaf for leaf in self.leaves if not leaf.discrete]
        self.normalize = bool(normalize)
        # the leaves' exact bounds (float64 holds every float16/32/64 bound); the HybridBox rounds them to float32
        native_low = np.concatenate([leaf.low.astype(np.float64) for leaf in cont]) if cont else np.zeros(0)
        native_high = np.concatenate([leaf.high.astype(np.float64) for leaf in cont]) if cont else np.zeros(0)
        nvec = np.concatenate([leaf.nvec for leaf in disc]) if disc else np.zeros(0, np.int64)
        bindings = branch_bindings_of(self.leaves)
        if self.normalize:
            n = len(native_low)
            self.space = HybridBox(
                nvec, -1.0, 1.0, n_continuous=n, native_low=native_low, native_high=native_high, bindings=bindings
            )
        else:
            self.space = HybridBox(nvec, native_low, native_high, bindings=bindings)
        self._native_low, self._native_high = native_low, native_high
        self._affine = AffineMap(self.space.continuous_low, self.space.continuous_high, native_low, native_high)
        self.branch_names = bound_branch_names(self.leaves)
        self._d_max = (self.space.nvec - 1).astype(np.float32)
        self._d_start = np.concatenate([leaf.start for leaf in disc]) if disc else np.zeros(0, np.int64)

    @staticmethod
    def _is_unbounded_box(space: spaces.Space) -> bool:
        return (
            isinstance(space, spaces.Box)
            and not np.issubdtype(space.dtype, np.integer)
            and not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high)))
        )

    def _walk(self, space: spaces.Space, path: tuple[Any, ...], out: list[_RawLeaf], bound_to: tuple[str, int] | None) -> Any:
        """
        Visit the leaves depth first; ``path`` holds Dict keys and Tuple indices, ``out`` gets the leaves (with the
        ``OneOf`` option they belong to, ``bound_to``), :attr:`_subtrees` the Dict/Tuple nodes by name.
        """
        if isinstance(space, (spaces.Dict, spaces.Tuple)) and len(space.spaces) == 0:
            raise ValueError(f"Empty {type(space).__name__} action space at {_path_str(path)}")
        name = ".".join(map(str, path)) if path else "action"
        if isinstance(space, spaces.Dict):
            node: Any = {k: self._walk(sub, (*path, k), out, bound_to) for k, sub in space.spaces.items()}
        elif isinstance(space, spaces.Tuple):
            node = tuple(self._walk(sub, (*path, i), out, bound_to) for i, sub in enumerate(space.spaces))
        elif isinstance(space, spaces.OneOf):
            out.append((name, spaces.Discrete(len(space.spaces)), path, bound_to))
            return OneOfNode(name, tuple(self._walk(sub, (*path, i), out, (name, i)) for i, sub in enumerate(space.spaces)))
        else:
            out.append((name, space, path, bound_to))
            return name
        self._subtrees[name] = node
        return node

    # --- decoding -----------------------------------------------------------------------------------------------
    def decode(self, flat: np.ndarray) -> Any:
        """
        Flat hybrid vector(s) to the native action: discrete coordinates rounded and clipped (NaN -> 0),
        continuous ones clipped to the ``HybridBox`` bounds (NaN -> low), mapped to native units in float64 (the
        identity with ``normalize=False``) and clipped to each leaf's own bounds, in its dtype: every decoded action
        is an element of the native space, float16/32/64 leaves alike.

        :param flat: array of shape ``(n,)`` or ``(batch..., n)``
        :return: the native action (with the same leading batch dimensions on every leaf)
        """
        flat = np.asarray(flat, dtype=np.float32)
        n = self.space.shape[0]
        if flat.ndim == 0 or flat.shape[-1] != n:
            raise ValueError(f"Expected a flat hybrid action with last dimension {n}, got shape {flat.shape}")
        batch = flat.shape[:-1]
        nd = self.space.n_discrete
        # one vectorised pass over all coordinates; fmax/fmin map NaN to the bound
        d = np.fmin(np.fmax(np.rint(flat[..., :nd]), 0.0), self._d_max).astype(np.int64) + self._d_start
        c = self._affine.to_native(np.fmin(np.fmax(flat[..., nd:], self.space.continuous_low), self.space.continuous_high))
        # clipped to each leaf's own bounds in float64 (the affine map and the HybridBox's float32 bounds can round past
        # them), then cast to the leaf's dtype: rounding is monotone and the bounds are values of that dtype, so every
        # value stays within the leaf's space
        c = np.fmin(np.fmax(c, self._native_low), self._native_high)
        values = {}
        for leaf in self.leaves:
            if leaf.discrete:
                v = d[..., leaf.index]
                if isinstance(leaf.space, spaces.Discrete):
                    values[leaf.name] = v[..., 0] if batch else np.int64(v[0])
                    continue
            else:
                v = c[..., leaf.index.start - nd : leaf.index.stop - nd]
            values[leaf.name] = v.reshape(batch + leaf.shape).astype(leaf.space.dtype, copy=False)
        return self._build(self._structure, values, bool(batch))

    def _build(self, node: Any, values: dict[str, Any], batched: bool) -> Any:
        if isinstance(node, OneOfNode):
            index = values[node.option]
            if batched:  # the dense batch form: every option's values
                return index, tuple(self._build(option, values, batched) for option in node.options)
            return index, self._build(node.options[int(index)], values, batched)
        if isinstance(node, dict):
            return {k: self._build(sub, values, batched) for k, sub in node.items()}
        if isinstance(node, tuple):
            return tuple(self._build(sub, values, batched) for sub in node)
        return values[node]

    # --- encoding -----------------------------------------------------------------------------------------------
    def _gather(self, node: Any, action: Any, path: str, out: dict[str, Any]) -> None:
        if action is _INACTIVE:
            for name in leaf_names_under(node):
                out[name] = _INACTIVE
        elif isinstance(node, OneOfNode):
            self._gather_one_of(node, action, path, out)
        elif isinstance(node, dict):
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

    def _gather_one_of(self, node: OneOfNode, action: Any, path: str, out: dict[str, Any]) -> None:
        """One ``(index, value)`` action, or a batch in the dense form ``(indices, (values per option))``."""
        where, n = path or "<root>", len(node.options)
        if not isinstance(action, (tuple, list)) or len(action) != 2:
            raise ValueError(f"Expected an (option index, value) pair for the OneOf action '{where}', got {action!r}")
        index, value = action
        index_array = np.asarray(index)
        integral = index_array.dtype != np.bool_ and np.issubdtype(index_array.dtype, np.integer)
        if not integral or np.any(index_array < 0) or np.any(index_array >= n):
            raise ValueError(
                f"The option index of the OneOf action '{where}' must be an int in [0, {n - 1}] (or an int array, "
                f"for a batch), got {index!r}"
            )
        if index_array.ndim:  # the dense batch form: (indices, (option 0's values, ..., option n-1's))
            if not isinstance(value, (tuple, list)) or len(value) != n:
                raise ValueError(
                    f"A batch of OneOf actions '{where}' is (indices, values) with one batch of values per option "
                    f"({n}), got {type(value).__name__}"
                )
            out[node.option] = index_array
            for i, option in enumerate(node.options):
                self._gather(option, value[i], f"{path}.{i}" if path else str(i), out)
            return
        out[node.option] = int(index_array)
        for i, option in enumerate(node.options):
            self._gather(option, value if i == index else _INACTIVE, f"{path}.{i}" if path else str(i), out)

    def encode(self, action: Any) -> np.ndarray:
        """
        Native action to the flat hybrid vector (float32). Leaves may carry the same leading batch dimensions.
        Continuous values are mapped to the ``HybridBox``'s units (from the leaves' exact bounds, in float64, rounded
        once to float32), not clipped.

        :param action: a native action (or a batch of them, leaf-wise)
        :return: array of shape ``(n,)`` or ``(batch..., n)``
        :raises ValueError: naming the leaf, for a missing key, a wrong shape or an out-of-range discrete value
        """
        values: dict[str, Any] = {}
        self._gather(self._structure, action, "", values)
        parts: list[np.ndarray] = []
        continuous: list[np.ndarray] = []
        batch: tuple[int, ...] | None = None
        for leaf in self.leaves:
            v = self._neutral(leaf, batch) if values[leaf.name] is _INACTIVE else np.asarray(values[leaf.name])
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
                    got = np.asarray(values[leaf.name]).tolist()
                    raise ValueError(f"Action leaf '{leaf.name}' value out of range for {leaf.space}: got {got}")
                parts.append(iv.astype(np.float32))
            else:
                continuous.append(v.astype(np.float64))
        if continuous:
            parts.append(self._affine.from_native(np.concatenate(continuous, axis=-1)).astype(np.float32))
        return np.concatenate(parts, axis=-1)

    @staticmethod
    def _neutral(leaf: _Leaf, batch: tuple[int, ...] | None) -> np.ndarray:
        """The value encoded for a leaf of an option not taken: its first choice, or the middle of its bounds."""
        shape = (batch or ()) + leaf.shape
        if leaf.discrete:
            return np.broadcast_to(leaf.start.reshape(leaf.shape), shape)
        middle = (leaf.low.astype(np.float64) + leaf.high) / 2.0
        return np.broadcast_to(middle.reshape(leaf.shape), shape)
