"""The hybrid action space: discrete and continuous coordinates in one float vector."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium import spaces

__all__ = ["HybridBox", "hybrid_layout"]


class HybridBox(spaces.Box):
    """
    A ``Box`` whose first coordinates are discrete indices and whose last coordinates are continuous.

    The layout is ``[d_0, ..., d_{k-1}, c_0, ..., c_{m-1}]`` (float32). Discrete coordinate ``i`` takes the
    integer values ``0 .. nvec[i] - 1`` and its bounds are exactly ``[0, nvec[i] - 1]``; continuous coordinates
    are bounded by ``low`` / ``high``. Because it *is* a ``Box``, stock Stable-Baselines3 on-policy algorithms
    accept it; :class:`~sb3_branching.HybridDistribution` gives the discrete coordinates Categorical branches.

    Discrete coordinates are never trusted to be integral: consumers round them
    (see :meth:`discrete_part`).

    :param nvec: number of choices of each discrete coordinate (may be empty)
    :param low: lower bounds of the continuous coordinates (scalar or sequence, may be empty)
    :param high: upper bounds of the continuous coordinates
    :param n_continuous: number of continuous coordinates when ``low``/``high`` are scalars
    :param seed: seed of the space's random generator
    """

    def __init__(
        self,
        nvec: Sequence[int] | np.ndarray,
        low: float | Sequence[float] | np.ndarray = (),
        high: float | Sequence[float] | np.ndarray = (),
        n_continuous: int | None = None,
        seed: int | np.random.Generator | None = None,
    ):
        nvec_arr = np.asarray(nvec, dtype=np.int64).reshape(-1)
        if np.any(nvec_arr < 1):
            raise ValueError(f"HybridBox: every entry of nvec must be >= 1, got nvec={nvec_arr.tolist()}")
        low_arr = np.asarray(low, dtype=np.float32)
        high_arr = np.asarray(high, dtype=np.float32)
        if n_continuous is not None:
            low_arr = np.broadcast_to(low_arr, (n_continuous,)).copy()
            high_arr = np.broadcast_to(high_arr, (n_continuous,)).copy()
        low_arr, high_arr = low_arr.reshape(-1), high_arr.reshape(-1)
        if low_arr.shape != high_arr.shape:
            raise ValueError(f"HybridBox: low has shape {low_arr.shape} but high has shape {high_arr.shape}")
        if not (np.all(np.isfinite(low_arr)) and np.all(np.isfinite(high_arr))):
            raise ValueError(f"HybridBox: continuous bounds must be finite (got low={low_arr}, high={high_arr})")
        if np.any(low_arr > high_arr):
            raise ValueError(f"HybridBox: low must be <= high, got low={low_arr}, high={high_arr}")
        if len(nvec_arr) + len(low_arr) == 0:
            raise ValueError("HybridBox: needs at least one discrete or continuous coordinate")
        self.nvec = nvec_arr
        self.n_discrete = len(nvec_arr)
        self.n_continuous = len(low_arr)
        self.continuous_low = low_arr
        self.continuous_high = high_arr
        full_low = np.concatenate([np.zeros(self.n_discrete, dtype=np.float32), low_arr])
        full_high = np.concatenate([(nvec_arr - 1).astype(np.float32), high_arr])
        super().__init__(low=full_low, high=full_high, dtype=np.float32, seed=seed)

    @property
    def n_branches(self) -> int:
        """Number of action branches (one per coordinate)."""
        return self.n_discrete + self.n_continuous

    def discrete_part(self, x: np.ndarray) -> np.ndarray:
        """
        The discrete coordinates of ``x`` (shape ``(..., n)``) as int64, rounded and clipped to ``[0, nvec - 1]``.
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
        """Inside the bounds (discrete coordinates are rounded first, as consumers do)."""
        if not isinstance(x, np.ndarray):
            try:
                x = np.asarray(x, dtype=np.float32)
            except (ValueError, TypeError):
                return False
        if x.shape != self.shape or not np.can_cast(x.dtype, np.float32, casting="same_kind"):
            return False
        if not np.all(np.isfinite(x)):
            return False
        d = np.rint(x[: self.n_discrete])
        c = x[self.n_discrete :]
        return bool(
            np.all(d >= 0)
            and np.all(d <= self.nvec - 1)
            and np.all(c >= self.continuous_low)
            and np.all(c <= self.continuous_high)
        )

    def __eq__(self, other: object, /) -> bool:
        return (
            isinstance(other, HybridBox)
            and np.array_equal(self.nvec, other.nvec)
            and np.allclose(self.continuous_low, other.continuous_low)
            and np.allclose(self.continuous_high, other.continuous_high)
        )

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        cont = ""
        if self.n_continuous:
            cont = f", low={self.continuous_low.tolist()}, high={self.continuous_high.tolist()}"
        return f"HybridBox(nvec={self.nvec.tolist()}{cont})"


def hybrid_layout(space: spaces.Space) -> tuple[np.ndarray, int]:
    """
    The ``(nvec, n_continuous)`` branch layout a branching policy uses for an action space.

    ``HybridBox`` gives its own layout; plain spaces are read as all-discrete (``Discrete``, ``MultiDiscrete``,
    ``MultiBinary``) or all-continuous (``Box``) hybrids.

    :param space: the action space
    :return: number of choices of each discrete branch, number of continuous branches
    """
    if isinstance(space, HybridBox):
        return space.nvec, space.n_continuous
    if isinstance(space, spaces.Discrete):
        return np.array([space.n], dtype=np.int64), 0
    if isinstance(space, spaces.MultiDiscrete):
        return np.asarray(space.nvec, dtype=np.int64).reshape(-1), 0
    if isinstance(space, spaces.MultiBinary):
        return np.full(int(np.prod(space.shape)), 2, dtype=np.int64), 0
    if isinstance(space, spaces.Box):
        return np.zeros(0, dtype=np.int64), int(np.prod(space.shape))
    raise TypeError(
        f"Unsupported action space {space!r} for a branching policy: expected HybridBox, Box, Discrete, "
        "MultiDiscrete or MultiBinary. Wrap Dict/Tuple action spaces with sb3_branching.HybridActionWrapper."
    )
