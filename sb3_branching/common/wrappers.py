"""Action wrappers: native Dict/Tuple/... action spaces to and from the flat :class:`HybridBox` encoding."""

from __future__ import annotations

from typing import Any, Callable, Mapping, Sequence, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_branching.common.action_codec import ActionCodec, BindSpec, BoundsSpec
from sb3_branching.common.masks import METHOD, check_masks, flat_masks
from sb3_branching.common.spaces import MAX_BRANCH_SIZE, BoundMultiDiscrete, HybridBox, branch_bindings

__all__ = [
    "ActionCodec",
    "ContinuousRelaxation",
    "DiscretizeActions",
    "HybridActionWrapper",
]


class HybridActionWrapper(gym.ActionWrapper):
    """
    Exposes a native Dict / Tuple / Discrete / MultiDiscrete / MultiBinary / Box action space as a flat
    :class:`HybridBox` and decodes the agent's flat actions back to native actions.

    See :class:`ActionCodec` for the flattening order. It must be the **outermost action wrapper**: wrappers that
    change actions must sit inside it, so that the action space the agent sees is the ``HybridBox``. The one
    exception is :class:`DiscretizeActions`, which goes outside it to turn the ``HybridBox`` into ``MultiDiscrete``
    for BDQ.

    **Continuous units.** By default (``normalize=True``) every continuous coordinate is presented to the agent in
    ``[-1, 1]`` and mapped onto its native bounds on decode (back on :meth:`encode`): the ``HybridBox`` has
    ``low = -1``, ``high = 1`` on its continuous coordinates (SB3 clips actions to these bounds before
    ``env.step``, and the policy's Gaussians live in these units) and reports the native bounds as ``native_low`` /
    ``native_high``. So learning does not depend on the env's units: a camera delta in ``[-180, 180]`` degrees and
    a steering value in ``[-0.01, 0.01]`` both start with a Gaussian of std 1 over a range of width 2. Bounds given
    by ``continuous_bounds`` (e.g. for ViZDoom-style unbounded deltas) define the mapping the same way.
    ``normalize=False`` keeps the raw encoding (continuous coordinates in the env's units).

    **Models saved before normalisation.** A zip trained on the raw encoding (any model saved before
    ``normalize`` existed) stores a raw-unit ``HybridBox``; loaded onto an env wrapped with the default
    ``normalize=True`` it has the same native bounds but other ``low`` / ``high``, so SB3's ``load`` refuses it
    with ``Action spaces do not match: HybridBox(..., low=[-180.0], high=[180.0]) != HybridBox(..., low=[-1.0],
    high=[1.0], native_low=[-180.0], native_high=[180.0])``. Wrap the env with ``normalize=False`` to load and run
    such a model (its Gaussians were learned in native units).

    Off-policy SB3 algorithms (SAC, TD3, DDPG) accept a ``HybridBox`` because it is a ``Box``, but they treat the
    discrete coordinates as continuous (the decoder rounds them); use ``BranchingPolicy`` with PPO/A2C/BPPO, or BDQ.

    :param env: the environment to wrap
    :param continuous_bounds: bounds for unbounded continuous leaves, ``(low, high)`` for all of them (fills only
        the infinite bounds) or ``{"leaf name": (low, high)}`` (may narrow a bounded leaf, never widen it);
        required when a continuous leaf is unbounded. They are native bounds (with ``normalize=True`` they map to
        ``[-1, 1]``)
    :param order: leaf names in the order their coordinates should appear in the flat vector
    :param normalize: present continuous coordinates in ``[-1, 1]`` (default) instead of the env's units
    :param bind: parameters bound to the choices of a ``Discrete`` leaf, ``{leaf: parameters}``: one ``Tuple`` or
        ``Dict`` name with one item per choice (Platform's ``Tuple(Discrete(3), Tuple(Box, Box, Box))``:
        ``bind={"0": "1"}``), or a list with one entry per choice (see
        :func:`~sb3_branching.common.binding.resolve_bind`). A bound parameter counts in the policy's losses only
        when its choice is taken. ``OneOf`` options are bound without it
    """

    def __init__(
        self,
        env: gym.Env,
        continuous_bounds: BoundsSpec = None,
        order: Sequence[str] | None = None,
        normalize: bool = True,
        bind: BindSpec = None,
    ):
        super().__init__(env)
        self.codec = ActionCodec(
            env.action_space, continuous_bounds=continuous_bounds, order=order, normalize=normalize, bind=bind
        )
        self.action_space = self.codec.space

    @property
    def branch_names(self) -> list[str]:
        """
        One name per flat coordinate, e.g. ``["forward", "jump", "camera[0]", "camera[1]"]``; a bound coordinate
        names its choice: ``"1[0]|action=1"``.
        """
        return self.codec.branch_names

    def decode(self, flat: np.ndarray) -> Any:
        """Flat hybrid vector to the native action (see :meth:`ActionCodec.decode`)."""
        return self.codec.decode(flat)

    def encode(self, action: Any) -> np.ndarray:
        """Native action to the flat hybrid vector (see :meth:`ActionCodec.encode`)."""
        return self.codec.encode(action)

    def action(self, action: np.ndarray) -> Any:
        return self.codec.decode(action)

    @property
    def action_masks(self) -> Callable[[], np.ndarray]:
        """
        The env's ``action_masks()``, as one flat boolean vector over the choices of the ``HybridBox``'s discrete
        branches (sb3-contrib's convention, which ``MaskablePPO``, :class:`~sb3_branching.BPPO` and
        :class:`~sb3_branching.BDQ` read): the env may return that vector, or a mapping ``{leaf name: masks of its
        choices}`` (leaves left out: every choice valid). Absent (``hasattr`` is false) when the env has none.

        :raises AttributeError: when the wrapped env has no ``action_masks``
        """
        inner = self.env.get_wrapper_attr(METHOD)
        leaves = [(leaf.name, int(leaf.nvec.sum())) for leaf in self.codec.leaves if leaf.discrete]

        def masks() -> np.ndarray:
            return flat_masks(inner(), leaves, f"{type(self.unwrapped).__name__}.action_masks()")

        return masks


class ContinuousRelaxation(gym.ActionWrapper):
    """
    Presents a :class:`HybridBox` as a plain ``Box`` with the same bounds: the all-continuous relaxation that stock
    SB3 policies (``PPO("MultiInputPolicy")``, SAC, ...) see as one diagonal Gaussian over every coordinate. Actions
    pass through unchanged; :class:`HybridActionWrapper` (inside) rounds and clips the discrete coordinates and maps
    the continuous ones to native units. The ``Box`` has the ``HybridBox``'s own bounds, so with the default
    normalisation its continuous coordinates are in ``[-1, 1]`` (the native bounds are on the ``HybridBox``). The
    reference model of the thesis comparisons; put it outside ``HybridActionWrapper``.

    :param env: an env whose action space is a :class:`HybridBox` (e.g. wrapped by :class:`HybridActionWrapper`)
    :raises TypeError: when the action space is not a ``HybridBox``
    """

    def __init__(self, env: gym.Env):
        if not isinstance(env.action_space, HybridBox):
            raise TypeError(
                f"ContinuousRelaxation expects a HybridBox action space (wrap the env with HybridActionWrapper first), "
                f"got {env.action_space}"
            )
        super().__init__(env)
        box = env.action_space
        self.action_space = spaces.Box(box.low.copy(), box.high.copy(), dtype=np.float32)

    def action(self, action: np.ndarray) -> np.ndarray:
        return action


# --- DiscretizeActions --------------------------------------------------------------------------------------------

BinsSpec = Union[int, Sequence[float], Sequence[Union[int, Sequence[float]]], Mapping[int, Union[int, Sequence[float]]]]


def _is_scalar(x: Any) -> bool:
    if isinstance(x, np.ndarray):
        return x.ndim == 0
    return bool(np.isscalar(x)) and not isinstance(x, (str, bytes))


def _coordinate_points(spec: Any, low: float, high: float, where: str) -> np.ndarray:
    """The points of one continuous coordinate: ``spec`` is a point count or an explicit list of values."""
    if isinstance(spec, (bool, np.bool_)):
        raise ValueError(f"bins for {where}: expected a number of points (int >= 2) or a list of values, got {spec!r}")
    if _is_scalar(spec):
        if not isinstance(spec, (int, np.integer)):
            raise ValueError(f"bins for {where}: a number of points must be an int >= 2, got {spec!r}")
        if int(spec) < 2:
            raise ValueError(f"bins for {where}: need at least 2 evenly spaced points, got {int(spec)}")
        if int(spec) > MAX_BRANCH_SIZE:
            raise ValueError(
                f"bins for {where}: {int(spec)} points exceed the largest discrete branch, {MAX_BRANCH_SIZE} "
                "(sb3_branching.common.spaces.MAX_BRANCH_SIZE)"
            )
        if not (np.isfinite(low) and np.isfinite(high)):
            raise ValueError(
                f"bins for {where}: the coordinate is unbounded ([{low}, {high}]), so evenly spaced points are undefined; "
                "give an explicit list of values"
            )
        return np.linspace(low, high, int(spec), dtype=np.float64).astype(np.float32)
    try:
        values = np.asarray(spec, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"bins for {where}: expected an int or a flat list of numbers, got {spec!r}") from exc
    if values.ndim != 1 or values.size == 0:
        raise ValueError(f"bins for {where}: a list of values must be flat and non-empty, got {spec!r}")
    if values.size > MAX_BRANCH_SIZE:
        raise ValueError(
            f"bins for {where}: {values.size} values exceed the largest discrete branch, {MAX_BRANCH_SIZE} "
            "(sb3_branching.common.spaces.MAX_BRANCH_SIZE)"
        )
    if not np.all(np.isfinite(values)):
        raise ValueError(f"bins for {where}: values must be finite, got {values.tolist()}")
    if len(np.unique(values)) != len(values):
        raise ValueError(f"bins for {where}: values must be distinct, got {values.tolist()}")
    tol = 1e-6 * max(1.0, abs(low) if np.isfinite(low) else 1.0, abs(high) if np.isfinite(high) else 1.0)
    if np.any(values < low - tol) or np.any(values > high + tol):
        raise ValueError(f"bins for {where}: values {values.tolist()} fall outside the coordinate's bounds [{low}, {high}]")
    return np.clip(values, low, high).astype(np.float32)


class DiscretizeActions(gym.ActionWrapper):
    """
    Exposes a :class:`~sb3_branching.HybridBox` (or continuous ``Box``) action space as ``MultiDiscrete`` for BDQ:
    discrete coordinates are kept as they are, each continuous coordinate becomes a branch over a set of points.

    ``bins`` is one of

    * an ``int`` ``n >= 2``: ``n`` evenly spaced points from ``low`` to ``high`` (both included, native bounds) on
      every continuous coordinate. Thesis (4.3): 36 points over ``[-180, 180]`` (``bins=36``); the thesis' listed set
      ``{-180, -170, ..., 180}`` is ``bins=list(range(-180, 181, 10))`` (37 points).
    * a flat list of numbers: those values on every continuous coordinate, in that order (e.g. the 3-point
      ``[-10, 0, 10]`` variant).
    * one entry per continuous coordinate, as a list (at least one entry must itself be a list, e.g.
      ``[[-10, 0, 10], 36]``) or a dict ``{coordinate: spec}`` keyed by the continuous coordinate's index
      (``{0: 36, 1: 3}``); each entry is an int or a list of values.

    **Units.** Points are given and stored (:attr:`bin_values`) in **native units**, the env's own: for a
    ``HybridBox`` the bounds are its ``native_low`` / ``native_high``, so ``bins=[-10, 0, 10]`` means -10, 0 and 10
    degrees whether the ``HybridBox`` is normalised (the default of :class:`HybridActionWrapper`) or not. The flat
    vector :meth:`decode` returns holds each point in the ``HybridBox``'s units (``HybridBox.from_native`` of it),
    which the ``HybridActionWrapper`` inside maps back to the native value.

    Values must be finite, distinct and inside the coordinate's bounds, and a coordinate gets at most
    :data:`~sb3_branching.common.spaces.MAX_BRANCH_SIZE` points (each is one output of BDQ's branch). For a
    ``HybridBox`` the wrapper sits outside :class:`HybridActionWrapper` (the agent sees ``MultiDiscrete``);
    :meth:`decode` maps the agent's indices back to the flat hybrid vector (or to the ``Box`` action),
    :meth:`encode` maps an action to the nearest points (e.g. to discretise demonstrations).

    :param env: environment with a ``HybridBox`` or continuous ``Box`` action space
    :param bins: points of the continuous coordinates (see above)
    """

    def __init__(self, env: gym.Env, bins: BinsSpec):
        super().__init__(env)
        space = env.action_space
        if isinstance(space, HybridBox):
            self._inner_box: spaces.Box = space
            nvec = np.asarray(space.nvec, dtype=np.int64)
            low, high = space.native_low.astype(np.float64), space.native_high.astype(np.float64)
        elif isinstance(space, spaces.Box):
            if np.issubdtype(space.dtype, np.integer):
                raise TypeError(
                    f"DiscretizeActions: {space} is an integer Box (already discrete); wrap the env with "
                    "HybridActionWrapper first, which reads integer Boxes as discrete coordinates"
                )
            self._inner_box = space
            nvec = np.zeros(0, dtype=np.int64)
            low, high = space.low.reshape(-1).astype(np.float64), space.high.reshape(-1).astype(np.float64)
        else:
            raise TypeError(
                f"DiscretizeActions needs a HybridBox or continuous Box action space, got {space!r}; wrap Dict/Tuple "
                "action spaces with HybridActionWrapper first and put DiscretizeActions outside it"
            )
        self.n_discrete = len(nvec)
        self.n_continuous = len(low)
        self.bin_values: list[np.ndarray] = self._parse_bins(bins, low, high)
        """The points of each continuous coordinate, in native units."""
        self._points = self._inner_points()
        sizes = np.array([len(v) for v in self.bin_values], dtype=np.int64)
        all_nvec = np.concatenate([nvec, sizes]).astype(np.int64)
        bindings = branch_bindings(space)  # the coordinates keep their places, so their bindings hold as they are
        self.action_space = BoundMultiDiscrete(all_nvec, bindings) if bindings else spaces.MultiDiscrete(all_nvec)
        self._offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)[: self.n_continuous]
        self._table = np.concatenate([np.zeros(0, np.float32), *self._points])
        self._nvec = self.action_space.nvec

    def _inner_points(self) -> list[np.ndarray]:
        """:attr:`bin_values` in the wrapped space's units (a normalised ``HybridBox``'s ``[-1, 1]``)."""
        box = self._inner_box
        if not isinstance(box, HybridBox) or not box.normalized:
            return list(self.bin_values)
        return [
            np.clip(box.from_native(values, i), box.continuous_low[i], box.continuous_high[i]).astype(np.float32)
            for i, values in enumerate(self.bin_values)
        ]

    def _parse_bins(self, bins: Any, low: np.ndarray, high: np.ndarray) -> list[np.ndarray]:
        n = self.n_continuous

        def where(i: int) -> str:
            return f"continuous coordinate {i} (action index {self.n_discrete + i})"

        if isinstance(bins, Mapping):
            keys = set(bins)
            bad = sorted((k for k in keys if not isinstance(k, (int, np.integer)) or not 0 <= int(k) < n), key=str)
            missing = [i for i in range(n) if i not in keys]
            if bad or missing:
                raise ValueError(
                    f"bins as a dict must map every continuous coordinate index 0..{n - 1} to a spec; "
                    f"unknown keys {bad}, missing {missing}"
                )
            return [_coordinate_points(bins[i], low[i], high[i], where(i)) for i in range(n)]
        if isinstance(bins, (bool, np.bool_)) or (_is_scalar(bins) and not isinstance(bins, (int, np.integer))):
            raise ValueError(f"bins must be an int >= 2, a list of values or one spec per coordinate, got {bins!r}")
        if _is_scalar(bins) or all(_is_scalar(b) for b in bins):
            if not _is_scalar(bins) and len(bins) == 0:
                raise ValueError("bins: an empty list of values")
            return [_coordinate_points(bins, low[i], high[i], where(i)) for i in range(n)]
        if len(bins) != n:
            raise ValueError(
                f"bins: got {len(bins)} per-coordinate specs for {n} continuous coordinates (a flat list of numbers is "
                "read as the values of every coordinate)"
            )
        return [_coordinate_points(b, low[i], high[i], where(i)) for i, b in enumerate(bins)]

    def decode(self, action: np.ndarray) -> np.ndarray:
        """
        ``MultiDiscrete`` index vector(s) ``(..., n_discrete + n_continuous)`` to the wrapped env's action: the flat
        hybrid vector (float32) or, for a ``Box``, an array of the Box's shape and dtype.
        """
        a = np.asarray(action)
        n = self.n_discrete + self.n_continuous
        if a.ndim == 0 or a.shape[-1] != n:
            raise ValueError(f"DiscretizeActions: expected actions with last dimension {n}, got shape {a.shape}")
        if not np.issubdtype(a.dtype, np.integer):
            if not np.all(np.isfinite(a)) or np.any(np.rint(a) != a):
                raise ValueError(f"DiscretizeActions: actions must be integer indices, got {a!r}")
            a = a.astype(np.int64)
        if np.any(a < 0) or np.any(a >= self._nvec):
            raise ValueError(f"DiscretizeActions: action {a.tolist()} out of range for {self.action_space}")
        out = np.empty(a.shape, dtype=np.float32)
        out[..., : self.n_discrete] = a[..., : self.n_discrete]
        out[..., self.n_discrete :] = self._table[self._offsets + a[..., self.n_discrete :]]
        if isinstance(self._inner_box, HybridBox):
            return out
        box, batch = self._inner_box, a.shape[:-1]
        # the float32 points can round past a float64 Box's own bounds: clipped to them, in its dtype
        return np.clip(out.reshape(batch + box.shape).astype(box.dtype), box.low, box.high)

    def encode(self, action: np.ndarray) -> np.ndarray:
        """
        Wrapped-env action(s) (the flat hybrid vector, in the ``HybridBox``'s units, as
        :meth:`HybridActionWrapper.encode` gives it) to the nearest ``MultiDiscrete`` indices (discrete coordinates
        rounded and clipped, continuous ones to the closest point).
        """
        a = np.asarray(action, dtype=np.float64)
        if isinstance(self._inner_box, HybridBox):
            n = self.n_discrete + self.n_continuous
            if a.ndim == 0 or a.shape[-1] != n:
                raise ValueError(
                    f"DiscretizeActions.encode: expected hybrid actions with last dimension {n}, got shape {a.shape}"
                )
            flat = a
        else:
            shape = self._inner_box.shape
            if a.shape[a.ndim - len(shape) :] != shape:
                raise ValueError(
                    f"DiscretizeActions.encode: expected actions of shape {shape} (plus batch dims), got {a.shape}"
                )
            flat = a.reshape(a.shape[: a.ndim - len(shape)] + (-1,))
        out = np.empty(flat.shape, dtype=np.int64)
        if isinstance(self._inner_box, HybridBox):  # only a HybridBox has discrete coordinates
            out[..., : self.n_discrete] = self._inner_box.discrete_part(flat)
        for i, values in enumerate(self._points):
            c = flat[..., self.n_discrete + i]
            out[..., self.n_discrete + i] = np.abs(c[..., None] - values.astype(np.float64)).argmin(axis=-1)
        return out

    def action(self, action: np.ndarray) -> np.ndarray:
        return self.decode(action)

    @property
    def action_masks(self) -> Callable[[], np.ndarray]:
        """
        The wrapped env's masks over its discrete choices, followed by ``True`` for every point of the discretised
        continuous coordinates (sb3-contrib's flat convention over this ``MultiDiscrete``). Absent (``hasattr`` is
        false) when the wrapped env has none.

        :raises AttributeError: when the wrapped env has no ``action_masks``
        """
        inner = self.env.get_wrapper_attr(METHOD)
        n_discrete_choices = int(np.sum(self._nvec[: self.n_discrete]))
        points = np.ones(int(np.sum(self._nvec[self.n_discrete :])), dtype=bool)

        def masks() -> np.ndarray:
            discrete = check_masks(inner(), n_discrete_choices, f"{type(self.unwrapped).__name__}.action_masks()")
            return np.concatenate([discrete, points])

        return masks
