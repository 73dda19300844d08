"""The one check of the (S, P, 3) positions that every writer of :mod:`ocp.export` takes, and the one z = 0 padding."""

from __future__ import annotations

import numpy as np

__all__ = ["checked_positions", "xyz"]


def checked_positions(positions) -> np.ndarray:
    """``positions`` as a float32 (n_frames, n_points, 3) array [m], at least one frame, all finite.

    ValueError otherwise, before anything is written.
    """
    pos = np.asarray(positions, dtype=np.float32)
    if pos.ndim != 3 or pos.shape[2] != 3 or pos.shape[0] < 1:
        raise ValueError(f"positions must be (n_frames, n_points, 3), got shape {pos.shape}")
    if not np.all(np.isfinite(pos)):
        raise ValueError("positions contain NaN or inf; nothing was written")
    return pos


def xyz(x) -> np.ndarray:
    """x (..., dim) [m], dim 1..3, as float (..., 3): z = 0 in 2-D (and y = z = 0 in 1-D)."""
    x = np.asarray(x, dtype=float)
    out = np.zeros(x.shape[:-1] + (3,))
    out[..., :x.shape[-1]] = x
    return out
