"""The one check of the (S, P, 3) positions that every writer of :mod:`ocp.export` takes."""

from __future__ import annotations

import numpy as np

__all__ = ["checked_positions"]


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
