"""State discretisation for the exploration agents of the dissertation's experiments.

The agents are tabular and ε-greedy, so continuous observations (e.g. UAV position and
velocity) are mapped to integer state indices by a uniform grid (`UniformDiscretiser`) or
to a small set of active binary features by overlapping offset grids (`TileCoder`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["TileCoder", "UniformDiscretiser"]


def _validate_grid(
    low: ArrayLike, high: ArrayLike, bins: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Convert and check grid bounds; return read-only (low, high, bins) arrays of shape (d,)."""
    lo = np.array(low, dtype=np.float64, ndmin=1)
    hi = np.array(high, dtype=np.float64, ndmin=1)
    b_raw = np.array(bins, ndmin=1)
    if lo.ndim != 1 or hi.ndim != 1 or b_raw.ndim != 1:
        raise ValueError("low, high and bins must be one-dimensional arrays")
    if not (lo.shape == hi.shape == b_raw.shape):
        raise ValueError(f"shapes disagree: low {lo.shape}, high {hi.shape}, bins {b_raw.shape}")
    if lo.size == 0:
        raise ValueError("low, high and bins must have at least one dimension")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError("low and high must be finite")
    if np.any(lo >= hi):
        bad = np.flatnonzero(lo >= hi).tolist()
        raise ValueError(f"low must be < high in every dimension (violated at {bad})")
    if not np.issubdtype(b_raw.dtype, np.integer):
        if not np.all(np.mod(b_raw.astype(np.float64), 1.0) == 0.0):
            raise ValueError("bins must be integers")
    b = b_raw.astype(np.int64)
    if np.any(b < 1):
        raise ValueError(f"bins must be >= 1 in every dimension, got {b.tolist()}")
    for arr in (lo, hi, b):
        arr.flags.writeable = False
    return lo, hi, b


@dataclass(frozen=True, eq=False)
class UniformDiscretiser:
    """Uniform axis-aligned grid over the box [low, high] ⊂ R^d.

    Attributes:
        low, high: float64 arrays of shape (d,), with low < high elementwise.
        bins: int64 array of shape (d,), bins >= 1; cell widths are (high - low) / bins.

    State indices are the C-order (row-major) ravel of the per-dimension bin coordinates,
    so they lie in [0, n_states). Values outside [low, high] are clipped into the edge bins;
    the upper bound `high` itself belongs to the last bin.
    """

    low: NDArray[np.float64]
    high: NDArray[np.float64]
    bins: NDArray[np.int64]
    _width: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        lo, hi, b = _validate_grid(self.low, self.high, self.bins)
        object.__setattr__(self, "low", lo)
        object.__setattr__(self, "high", hi)
        object.__setattr__(self, "bins", b)
        object.__setattr__(self, "_width", (hi - lo) / b)

    @property
    def dim(self) -> int:
        """Observation dimension d."""
        return int(self.low.shape[0])

    @property
    def n_states(self) -> int:
        """Number of grid cells, prod(bins)."""
        return int(np.prod(self.bins))

    def _coords(self, obs: NDArray[np.float64]) -> NDArray[np.int64]:
        # Clip in float space so that +-inf land in the edge bins before the integer cast.
        c = np.clip(np.floor((obs - self.low) / self._width), 0, self.bins - 1)
        return c.astype(np.int64)

    def index(self, obs: ArrayLike) -> int:
        """State index in [0, n_states) of one observation of shape (d,)."""
        x = np.asarray(obs, dtype=np.float64)
        if x.shape != (self.dim,):
            raise ValueError(f"observation has shape {x.shape}, expected ({self.dim},)")
        if np.any(np.isnan(x)):
            raise ValueError("observation contains NaN")
        return int(np.ravel_multi_index(tuple(self._coords(x)), tuple(self.bins)))

    def indices(self, obs_batch: ArrayLike) -> NDArray[np.int64]:
        """State indices, int64 array of shape (N,), of a batch of shape (N, d)."""
        x = np.asarray(obs_batch, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"observation batch has shape {x.shape}, expected (N, {self.dim})")
        if np.any(np.isnan(x)):
            raise ValueError("observation batch contains NaN")
        coords = self._coords(x)
        return np.ravel_multi_index(tuple(coords.T), tuple(self.bins)).astype(np.int64)


class TileCoder:
    """`n_tilings` overlapping uniform grids, each shifted by a fraction of a cell width.

    Each tiling has bins + 1 cells per dimension (so the shifted grid still covers
    [low, high]); tiling t is offset by `offsets[t] * width` with offsets drawn uniformly
    in [0, 1) from `np.random.default_rng(rng_offsets_seed)` (tiling 0 is unshifted).
    Out-of-box values are clipped into the edge cells.
    """

    def __init__(
        self,
        low: ArrayLike,
        high: ArrayLike,
        bins: ArrayLike,
        n_tilings: int,
        rng_offsets_seed: int = 0,
    ) -> None:
        self.low, self.high, self.bins = _validate_grid(low, high, bins)
        if isinstance(n_tilings, bool) or not isinstance(n_tilings, int | np.integer):
            raise ValueError(f"n_tilings must be an integer, got {type(n_tilings).__name__}")
        if n_tilings < 1:
            raise ValueError(f"n_tilings must be >= 1, got {n_tilings}")
        self.n_tilings = int(n_tilings)
        self._width = (self.high - self.low) / self.bins
        self._shape = tuple(int(b) + 1 for b in self.bins)
        self._tiling_size = int(np.prod(self._shape))
        offsets = np.random.default_rng(rng_offsets_seed).uniform(
            0.0, 1.0, size=(self.n_tilings, self.low.shape[0])
        )
        offsets[0] = 0.0
        offsets.flags.writeable = False
        self.offsets: NDArray[np.float64] = offsets

    @property
    def n_features(self) -> int:
        """Total number of binary features, n_tilings * prod(bins + 1)."""
        return self.n_tilings * self._tiling_size

    def active(self, obs: ArrayLike) -> NDArray[np.int64]:
        """Indices (int64, shape (n_tilings,)) of the active feature in each tiling.

        Entry t lies in [t * tiling_size, (t + 1) * tiling_size).
        """
        x = np.asarray(obs, dtype=np.float64)
        d = self.low.shape[0]
        if x.shape != (d,):
            raise ValueError(f"observation has shape {x.shape}, expected ({d},)")
        if np.any(np.isnan(x)):
            raise ValueError("observation contains NaN")
        scaled = np.floor((x - self.low) / self._width + self.offsets)
        coords = np.clip(scaled, 0, self.bins).astype(np.int64)  # shape (n_tilings, d)
        flat = np.ravel_multi_index(tuple(coords.T), self._shape).astype(np.int64)
        return flat + np.arange(self.n_tilings, dtype=np.int64) * self._tiling_size
