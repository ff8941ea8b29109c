"""The hybrid action space: discrete and continuous coordinates in one float vector."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
from gymnasium import spaces

from sb3_branching.common.binding import Bindings, branch_activity, check_bindings

__all__ = [
    "FLOAT32_MAX",
    "MAX_BRANCH_SIZE",
    "AffineMap",
    "BoundMultiDiscrete",
    "HybridBox",
    "branch_bindings",
    "check_branch_sizes",
    "check_float32_range",
    "check_n_continuous",
    "hybrid_layout",
]

MAX_BRANCH_SIZE = 2**16
"""
The most choices one discrete coordinate may have (65,536).

Two limits meet here. A ``HybridBox`` stores indices in float32, which holds every integer exactly only up to
``2**24``; past that, ``2**24 + 1`` reads back as ``2**24``. And a discrete coordinate is one Categorical branch: a
dense softmax whose head has ``latent_dim * n`` weights and whose logits, padded to the largest branch, cost
``batch * n_branches * n`` floats per forward pass. At ``2**24`` that is 4 GiB of weights for a 64-wide latent and
4 GiB of logits per 64-sample batch and branch; at ``2**16`` it is 16 MiB, still far above the branches of the
thesis (at most 37 choices) or of any game controller. A leaf with more values is a quantity, not a choice: declare
it as a float ``Box`` (a Gaussian branch), or discretise it with :class:`~sb3_branching.DiscretizeActions`.
"""


_INTEGRAL_TOL = 1e-6


def check_branch_sizes(nvec: Any, where: str) -> np.ndarray:
    """
    ``nvec`` as a flat int64 array, checked: integers (integral floats are accepted, bools are not), each from 1 to
    :data:`MAX_BRANCH_SIZE`.

    :param nvec: number of choices of each discrete coordinate
    :param where: who asks, for the error message (e.g. ``"HybridBox"``)
    :return: the checked ``nvec``
    :raises ValueError: naming ``where``, the entry and the limit
    """
    try:
        arr = np.asarray(nvec)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: nvec must hold integers, got {nvec!r}") from exc
    if arr.dtype == np.bool_ or (isinstance(nvec, (list, tuple)) and any(isinstance(v, (bool, np.bool_)) for v in nvec)):
        raise ValueError(f"{where}: nvec must hold integers, got bools in {list(nvec)}")
    if arr.ndim > 1:
        raise ValueError(f"{where}: nvec must be a flat sequence of integers, got shape {arr.shape}")
    arr = arr.reshape(-1)
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        if not np.issubdtype(arr.dtype, np.floating) or not np.all(np.isfinite(arr)) or np.any(arr != np.rint(arr)):
            raise ValueError(f"{where}: nvec must hold integers, got {arr.tolist()}")
    if np.any(arr < 1):
        raise ValueError(f"{where}: every entry of nvec must be >= 1, got nvec={arr.tolist()}")
    too_big = np.flatnonzero(arr > MAX_BRANCH_SIZE)
    if too_big.size:
        i = int(too_big[0])
        raise ValueError(
            f"{where}: nvec[{i}] = {int(arr[i])} exceeds the largest discrete branch, {MAX_BRANCH_SIZE} choices "
            "(see sb3_branching.common.spaces.MAX_BRANCH_SIZE); declare such a coordinate continuous"
        )
    return arr.astype(np.int64)


def check_n_continuous(n_continuous: Any, where: str) -> int:
    """
    ``n_continuous`` as an int, checked: an int (not a bool) >= 0.

    :param n_continuous: number of continuous coordinates
    :param where: who asks, for the error message
    :return: the checked count
    :raises ValueError: naming ``where``
    """
    if isinstance(n_continuous, (bool, np.bool_)) or not isinstance(n_continuous, (int, np.integer)) or n_continuous < 0:
        raise ValueError(f"{where}: n_continuous must be a non-negative int, got {n_continuous!r}")
    return int(n_continuous)


FLOAT32_MAX = float(np.finfo(np.float32).max)
"""The largest bound a ``HybridBox`` holds (about ``3.4e38``): its bounds, native ones included, are float32."""


def check_float32_range(low: np.ndarray, high: np.ndarray, where: str, fix: str) -> None:
    """
    Refuse finite bounds that float32 cannot hold (beyond :data:`FLOAT32_MAX`): cast, they would become infinite.

    :param low: lower bounds (any float dtype)
    :param high: upper bounds
    :param where: what the bounds are, the start of the message (e.g. ``"Action leaf 'x' (Box(...))"``)
    :param fix: what to do instead, the end of the message
    :raises ValueError: naming ``where``, the first such coordinate and its bounds
    """
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    beyond = np.flatnonzero((np.abs(low) > FLOAT32_MAX) | (np.abs(high) > FLOAT32_MAX))
    if beyond.size:
        i = int(beyond[0])
        raise ValueError(
            f"{where} has bounds beyond float32's range (+-{FLOAT32_MAX:.4g}) at coordinate {i}: [{float(low[i])}, "
            f"{float(high[i])}]; a HybridBox holds its bounds in float32. {fix}"
        )


def _continuous_bounds(low: Any, high: Any, n_continuous: int | None, prefix: str) -> tuple[np.ndarray, np.ndarray]:
    """``low``/``high`` as flat float32 arrays (broadcast to ``n_continuous``), checked: same shape, finite (in
    float32's range), ordered."""
    low_arr = np.asarray(low, dtype=np.float64)
    high_arr = np.asarray(high, dtype=np.float64)
    if n_continuous is not None:
        try:
            low_arr = np.broadcast_to(low_arr, (n_continuous,)).copy()
            high_arr = np.broadcast_to(high_arr, (n_continuous,)).copy()
        except ValueError as exc:
            raise ValueError(
                f"HybridBox: {prefix}low/{prefix}high of shapes {low_arr.shape}, {high_arr.shape} do not broadcast to "
                f"{n_continuous} continuous coordinates"
            ) from exc
    low_arr, high_arr = low_arr.reshape(-1), high_arr.reshape(-1)
    if low_arr.shape != high_arr.shape:
        raise ValueError(f"HybridBox: {prefix}low has shape {low_arr.shape} but {prefix}high has shape {high_arr.shape}")
    if not (np.all(np.isfinite(low_arr)) and np.all(np.isfinite(high_arr))):
        raise ValueError(
            f"HybridBox: continuous {prefix}bounds must be finite (got {prefix}low={low_arr}, {prefix}high={high_arr})"
        )
    check_float32_range(low_arr, high_arr, f"HybridBox: {prefix}low/{prefix}high", "Give bounds within that range.")
    if np.any(low_arr > high_arr):
        raise ValueError(f"HybridBox: {prefix}low must be <= {prefix}high, got {prefix}low={low_arr}, {prefix}high={high_arr}")
    return low_arr.astype(np.float32), high_arr.astype(np.float32)


class AffineMap:
    """
    The affine map, per coordinate, that takes ``[low, high]`` onto ``[native_low, native_high]``, in float64: how
    a :class:`HybridBox` (float32 bounds) and :class:`~sb3_branching.common.action_codec.ActionCodec` (the leaves'
    own bounds, in their dtype) turn values in the box's units into native ones and back. Written as the
    interpolation ``native_low * (1 - t) + native_high * t`` with ``t = (value - low) / (high - low)``, so that
    ``low`` and ``high`` map exactly onto the native bounds, however far apart they are (``-5`` stays ``-5`` next
    to ``1e30``).

    :param low: lower bounds in the box's units
    :param high: upper bounds in the box's units
    :param native_low: native lower bounds
    :param native_high: native upper bounds
    """

    def __init__(self, low: np.ndarray, high: np.ndarray, native_low: np.ndarray, native_high: np.ndarray):
        self.low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
        self.native_low = np.asarray(native_low, dtype=np.float64)
        self.native_high = np.asarray(native_high, dtype=np.float64)
        self.width = high - self.low
        self.native_width = self.native_high - self.native_low
        self._inverse_width = np.divide(1.0, self.width, out=np.zeros_like(self.width), where=self.width > 0)
        self.middle = (self.low + high) / 2.0
        self.identity = bool(np.array_equal(self.native_low, self.low) and np.array_equal(self.native_high, high))

    def to_native(self, values: np.ndarray, coordinate: int | None = None) -> np.ndarray:
        """
        :param values: values in the box's units, shape ``(..., n)``, or any shape with ``coordinate``
        :param coordinate: the one coordinate every value belongs to (``None``: the last axis runs over all)
        :return: the native values, float64 (not clipped; ``native_low`` where ``low == high``)
        """
        values = np.asarray(values, dtype=np.float64)
        if self.identity:
            return values
        i = slice(None) if coordinate is None else coordinate
        t = (values - self.low[i]) * self._inverse_width[i]  # 0 where low == high
        return self.native_low[i] * (1.0 - t) + self.native_high[i] * t

    def from_native(self, values: np.ndarray, coordinate: int | None = None) -> np.ndarray:
        """
        :param values: native values, as in :meth:`to_native`
        :param coordinate: as in :meth:`to_native`
        :return: the inverse map, float64 (the middle of ``[low, high]`` where ``native_low == native_high``)
        """
        values = np.asarray(values, dtype=np.float64)
        if self.identity:
            return values
        i = slice(None) if coordinate is None else coordinate
        native_width = self.native_width[i]
        shape = np.broadcast(values, native_width).shape
        t = np.divide(values - self.native_low[i], native_width, out=np.full(shape, np.nan), where=native_width > 0)
        return np.where(native_width > 0, self.low[i] + t * self.width[i], self.middle[i])


def branch_bindings(space: spaces.Space) -> Bindings:
    """The bindings of an action space's branches: a ``HybridBox``'s or ``BoundMultiDiscrete``'s, none for others."""
    return dict(space.bindings) if isinstance(space, (HybridBox, BoundMultiDiscrete)) else {}


class BoundMultiDiscrete(spaces.MultiDiscrete):
    """
    A flat ``MultiDiscrete`` whose coordinates may be bound to a choice of another (see :func:`check_bindings`):
    what :class:`~sb3_branching.DiscretizeActions` presents to BDQ for a ``HybridBox`` with bindings, so that BDQ
    masks a bound branch's TD loss where its choice was not taken. Equal to another space only with the same
    ``nvec``, ``start`` and bindings.

    :param nvec: number of choices of each coordinate (flat)
    :param bindings: ``{coordinate: (coordinate, choice)}``
    :param start: the smallest value of each coordinate (``None``: 0)
    :param seed: seed of the space's random generator
    """

    def __init__(
        self,
        nvec: Sequence[int] | np.ndarray,
        bindings: Mapping[int, tuple[int, int]],
        start: Sequence[int] | np.ndarray | None = None,
        seed: int | np.random.Generator | None = None,
    ):
        first = None if start is None else np.asarray(start, dtype=np.int64).reshape(-1)
        super().__init__(np.asarray(nvec, dtype=np.int64).reshape(-1), seed=seed, start=first)
        self.bindings: Bindings = check_bindings(bindings, self.nvec, len(self.nvec), "BoundMultiDiscrete")

    def __eq__(self, other: object, /) -> bool:
        return super().__eq__(other) and branch_bindings(other) == self.bindings  # type: ignore[arg-type]

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"{super().__repr__()[:-1]}, bindings={self.bindings})"


class HybridBox(spaces.Box):
    """
    A ``Box`` whose first coordinates are discrete indices and whose last coordinates are continuous.

    The layout is ``[d_0, ..., d_{k-1}, c_0, ..., c_{m-1}]`` (float32). Discrete coordinate ``i`` takes the
    integer values ``0 .. nvec[i] - 1`` and its bounds are exactly ``[0, nvec[i] - 1]``; continuous coordinates
    are bounded by ``low`` / ``high``. Because it *is* a ``Box``, stock Stable-Baselines3 on-policy algorithms
    accept it; :class:`~sb3_branching.HybridDistribution` gives the discrete coordinates Categorical branches.

    **Native bounds.** Each continuous coordinate also carries the bounds of the native action it stands for,
    ``native_low`` / ``native_high`` (default: ``low`` / ``high``, a *raw-unit* box). The two are related by the
    affine map :meth:`to_native` (and its inverse :meth:`from_native`) that takes ``[low, high]`` onto
    ``[native_low, native_high]``. :class:`~sb3_branching.HybridActionWrapper` builds *normalised* boxes by default:
    ``low = -1``, ``high = 1`` on every continuous coordinate, so that the policy's Gaussians (and SB3's clipping of
    actions to ``low`` / ``high`` before ``env.step``) work in the same units whatever the env's units are, while
    the native bounds tell users, decoders and :class:`~sb3_branching.DiscretizeActions` what those units are. A
    camera yaw in ``[-180, 180]`` degrees is ``HybridBox(nvec, -1, 1, n_continuous=1, native_low=-180,
    native_high=180)``: the policy value ``0.5`` is 90 degrees.

    **Rounding.** Consumers never trust discrete coordinates to be integral: :meth:`discrete_part` (and the
    decoders built on it) round to the nearest integer (half to even) and clip to ``[0, nvec - 1]``, so any float
    vector decodes to a valid action. :meth:`contains` is strict instead, as ``Box.contains`` is: it says whether
    ``x`` *is* an element of the space (every value within ``[low, high]`` and every discrete value an integer).

    **Bound branches** (parameterised actions). ``bindings`` maps a branch (coordinate) index to a ``(discrete
    branch, choice)`` pair: the branch is a parameter of that choice and counts only in actions that take it
    (:func:`check_bindings`; :meth:`active_branches`). :class:`~sb3_branching.HybridActionWrapper` binds the leaves
    of each ``OneOf`` option to it, and the leaves its ``bind`` argument names. The distribution of a branching
    policy masks a bound branch's log-probability, per-branch ratio and BC error where it is inactive, and weights
    its entropy by the probability that it is active (:class:`~sb3_branching.HybridDistribution`).

    Two ``HybridBox`` are equal when their ``nvec``, continuous bounds, native bounds and bindings have the same
    shapes and values (exact comparison, so a saved model never loads onto an env with another layout or another encoding of
    the same native bounds). Boxes pickled before native bounds existed unpickle as raw-unit boxes (native bounds
    = bounds).

    :param nvec: number of choices of each discrete coordinate (may be empty): integers (or integral floats) from
        1 to :data:`MAX_BRANCH_SIZE`
    :param low: lower bounds of the continuous coordinates, in the units the policy acts in (scalar or sequence,
        may be empty)
    :param high: upper bounds of the continuous coordinates
    :param n_continuous: number of continuous coordinates when ``low``/``high`` are scalars
    :param seed: seed of the space's random generator
    :param native_low: the native lower bound of each continuous coordinate (scalar or sequence; ``None``:
        ``low``); give both or neither of ``native_low`` and ``native_high``
    :param native_high: the native upper bound of each continuous coordinate (``None``: ``high``)
    :param bindings: ``{branch: (discrete branch, choice)}``: the bound branches (``None``: none)
    :raises ValueError: for a non-integral, non-positive or too large ``nvec`` entry, non-finite or crossed
        bounds (native ones included), only one of ``native_low`` / ``native_high``, mismatched shapes, or bindings
        that :func:`check_bindings` refuses
    """

    def __init__(
        self,
        nvec: Sequence[int] | np.ndarray,
        low: float | Sequence[float] | np.ndarray = (),
        high: float | Sequence[float] | np.ndarray = (),
        n_continuous: int | None = None,
        seed: int | np.random.Generator | None = None,
        native_low: float | Sequence[float] | np.ndarray | None = None,
        native_high: float | Sequence[float] | np.ndarray | None = None,
        bindings: Mapping[int, tuple[int, int]] | None = None,
    ):
        nvec_arr = check_branch_sizes(nvec, "HybridBox")
        if n_continuous is not None:
            n_continuous = check_n_continuous(n_continuous, "HybridBox")
        low_arr, high_arr = _continuous_bounds(low, high, n_continuous, "")
        if (native_low is None) != (native_high is None):
            raise ValueError("HybridBox: give both native_low and native_high, or neither")
        if native_low is None:
            native_low_arr, native_high_arr = low_arr.copy(), high_arr.copy()
        else:
            native_low_arr, native_high_arr = _continuous_bounds(native_low, native_high, len(low_arr), "native_")
        if len(nvec_arr) + len(low_arr) == 0:
            raise ValueError("HybridBox: needs at least one discrete or continuous coordinate")
        self.nvec = nvec_arr
        self.n_discrete = len(nvec_arr)
        self.n_continuous = len(low_arr)
        self.continuous_low = low_arr
        self.continuous_high = high_arr
        self.native_low = native_low_arr
        self.native_high = native_high_arr
        self.bindings: Bindings = check_bindings(bindings, nvec_arr, len(nvec_arr) + len(low_arr), "HybridBox")
        self._set_affine_map()
        full_low = np.concatenate([np.zeros(self.n_discrete, dtype=np.float32), low_arr])
        full_high = np.concatenate([(nvec_arr - 1).astype(np.float32), high_arr])
        super().__init__(low=full_low, high=full_high, dtype=np.float32, seed=seed)

    def __getstate__(self) -> dict[str, Any]:
        """Pickle without the affine map (derived from the bounds: :meth:`__setstate__` rebuilds it)."""
        state = dict(self.__dict__)
        state.pop("_affine", None)
        return state

    def __setstate__(self, state: Any) -> None:
        """Unpickle; a box pickled before native bounds existed (earlier releases' zips) is a raw-unit box."""
        super().__setstate__(state)
        if "native_low" not in self.__dict__ or "native_high" not in self.__dict__:
            self.native_low = self.continuous_low.copy()
            self.native_high = self.continuous_high.copy()
        if "bindings" not in self.__dict__:  # pickled before bound branches existed
            self.bindings = {}
        self._set_affine_map()

    def _set_affine_map(self) -> None:
        """The :class:`AffineMap` from ``[low, high]`` onto the native bounds (the identity for raw-unit boxes)."""
        self._affine = AffineMap(self.continuous_low, self.continuous_high, self.native_low, self.native_high)

    @property
    def affine(self) -> AffineMap:
        """The map between the box's units and native ones, in float64 (:meth:`to_native` rounds it to float32)."""
        return self._affine

    @property
    def normalized(self) -> bool:
        """Whether the continuous coordinates are in other units than the native ones (``low/high != native``)."""
        return not self._affine.identity

    def _check_coordinate(self, coordinate: int | None) -> None:
        if coordinate is not None and not 0 <= coordinate < self.n_continuous:
            raise IndexError(f"HybridBox has {self.n_continuous} continuous coordinates, got coordinate={coordinate}")

    def to_native(self, values: np.ndarray, coordinate: int | None = None) -> np.ndarray:
        """
        Continuous values in the box's units to native units, float32: ``[low, high]`` maps affinely onto
        ``[native_low, native_high]`` (computed in float64 and rounded once; the identity for a raw-unit box).
        Values are not clipped.

        :param values: shape ``(..., n_continuous)``, or any shape with ``coordinate``
        :param coordinate: the index of one continuous coordinate (0-based, among the continuous ones) that every
            value belongs to; ``None``: the last axis runs over all of them
        :return: the native values, same shape
        """
        self._check_coordinate(coordinate)
        return self._affine.to_native(values, coordinate).astype(np.float32)

    def from_native(self, values: np.ndarray, coordinate: int | None = None) -> np.ndarray:
        """
        Native continuous values to the box's units, float32: the inverse of :meth:`to_native` (a coordinate with
        ``native_low == native_high`` maps to the middle of ``[low, high]``). Values are not clipped.

        :param values: shape ``(..., n_continuous)``, or any shape with ``coordinate``
        :param coordinate: as in :meth:`to_native`
        :return: the values in the box's units, same shape
        """
        self._check_coordinate(coordinate)
        return self._affine.from_native(values, coordinate).astype(np.float32)

    @property
    def n_branches(self) -> int:
        """Number of action branches (one per coordinate)."""
        return self.n_discrete + self.n_continuous

    def active_branches(self, x: np.ndarray) -> np.ndarray:
        """
        Which branches count in the action(s) ``x`` (shape ``(..., n)``): ``True`` but where a bound branch's choice
        is not the one taken (:func:`branch_activity`; discrete coordinates rounded as :meth:`discrete_part` does).

        :return: boolean ``(..., n)``
        """
        return branch_activity(self.discrete_part(x), self.bindings, self.n_branches)

    def discrete_part(self, x: np.ndarray) -> np.ndarray:
        """
        The discrete coordinates of ``x`` (shape ``(..., n)``) as int64, rounded to the nearest integer (half to
        even, ``np.rint``) and clipped to ``[0, nvec - 1]``.
        """
        x = np.asarray(x)
        d = np.rint(x[..., : self.n_discrete])
        return np.clip(d, 0, self.nvec - 1).astype(np.int64)

    def continuous_part(self, x: np.ndarray) -> np.ndarray:
        """The continuous coordinates of ``x`` (shape ``(..., n)``), clipped to their bounds."""
        x = np.asarray(x, dtype=np.float32)
        return np.clip(x[..., self.n_discrete :], self.continuous_low, self.continuous_high)

    def sample(self, mask: Any = None, probability: Any = None) -> np.ndarray:
        """Uniform sample: integers in discrete coordinates, uniform reals in continuous ones."""
        if mask is not None or probability is not None:
            raise NotImplementedError("HybridBox.sample does not support masks or probabilities")
        out = np.empty(self.shape, dtype=np.float32)
        out[: self.n_discrete] = self.np_random.integers(0, self.nvec)
        out[self.n_discrete :] = self.np_random.uniform(self.continuous_low, self.continuous_high)
        return out

    def contains(self, x: Any) -> bool:
        """
        Whether ``x`` is an element of the space, as ``Box.contains`` decides: shape ``(n,)``, a numeric dtype that
        casts to float32, every value finite and within ``[low, high]`` (no rounding first), and every discrete
        value an integer (within ``1e-6``). Decoders are more lenient (see the class docstring).
        """
        if not isinstance(x, np.ndarray):
            try:
                x = np.asarray(x, dtype=np.float32)
            except (ValueError, TypeError):
                return False
        if x.shape != self.shape or not np.can_cast(x.dtype, np.float32, casting="same_kind"):
            return False
        if not np.all(np.isfinite(x)):
            return False
        d = x[: self.n_discrete]
        return bool(np.all(x >= self.low) and np.all(x <= self.high) and np.all(np.abs(d - np.rint(d)) <= _INTEGRAL_TOL))

    def __eq__(self, other: object, /) -> bool:
        return (
            isinstance(other, HybridBox)
            and np.array_equal(self.nvec, other.nvec)
            and np.array_equal(self.continuous_low, other.continuous_low)
            and np.array_equal(self.continuous_high, other.continuous_high)
            and np.array_equal(self.native_low, other.native_low)
            and np.array_equal(self.native_high, other.native_high)
            and self.bindings == other.bindings
        )

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        cont = ""
        if self.n_continuous:
            cont = f", low={self.continuous_low.tolist()}, high={self.continuous_high.tolist()}"
            if self.normalized:
                cont += f", native_low={self.native_low.tolist()}, native_high={self.native_high.tolist()}"
        if self.bindings:
            cont += f", bindings={self.bindings}"
        return f"HybridBox(nvec={self.nvec.tolist()}{cont})"


def hybrid_layout(space: spaces.Space) -> tuple[np.ndarray, int]:
    """
    The ``(nvec, n_continuous)`` branch layout a branching policy uses for an action space.

    ``HybridBox`` gives its own layout; plain spaces are read as all-discrete (``Discrete``, ``MultiDiscrete``,
    ``MultiBinary``) or all-continuous (``Box``) hybrids.

    :param space: the action space
    :return: number of choices of each discrete branch, number of continuous branches
    :raises TypeError: for an unsupported space
    :raises ValueError: for a discrete coordinate with more than :data:`MAX_BRANCH_SIZE` choices
    """
    if isinstance(space, HybridBox):
        return space.nvec, space.n_continuous
    if isinstance(space, (spaces.Discrete, spaces.MultiDiscrete)):
        nvec = np.asarray(space.n if isinstance(space, spaces.Discrete) else space.nvec, dtype=np.int64).reshape(-1)
        too_big = np.flatnonzero(nvec > MAX_BRANCH_SIZE)
        if too_big.size:
            i = int(too_big[0])
            which = "" if isinstance(space, spaces.Discrete) else f" coordinate {i}"
            raise ValueError(
                f"The action space {space}{which} has {int(nvec[i])} choices; a branching policy allows at most "
                f"{MAX_BRANCH_SIZE} per discrete branch (sb3_branching.common.spaces.MAX_BRANCH_SIZE)"
            )
        return nvec, 0
    if isinstance(space, spaces.MultiBinary):
        return np.full(int(np.prod(space.shape)), 2, dtype=np.int64), 0
    if isinstance(space, spaces.Box):
        return np.zeros(0, dtype=np.int64), int(np.prod(space.shape))
    raise TypeError(
        f"Unsupported action space {space!r} for a branching policy: expected HybridBox, Box, Discrete, "
        "MultiDiscrete or MultiBinary. Wrap Dict/Tuple action spaces with sb3_branching.HybridActionWrapper."
    )
