"""Input checks shared by the model constructors (errors name field and fix)."""

from __future__ import annotations

import numpy as np


def positive_int(name: str, value, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def finite_float(name: str, value, *, positive: bool = False, nonnegative: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    if positive and value <= 0:
        raise ValueError(f"{name} must be > 0, got {value}")
    if nonnegative and value < 0:
        raise ValueError(f"{name} must be >= 0, got {value}")
    return value


def float_array(name: str, value, shape: tuple, *, positive: bool = False) -> np.ndarray:
    """Broadcast ``value`` to ``shape`` as float64, rejecting NaN/inf (and <= 0 if positive)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be numeric, got {value!r}") from exc
    try:
        arr = np.broadcast_to(arr, shape).copy()
    except ValueError:
        raise ValueError(f"{name} must have shape {shape} (or broadcast to it), got {arr.shape}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf; give finite values")
    if positive and np.any(arr <= 0):
        raise ValueError(f"{name} must be > 0 everywhere, got min {arr.min()}")
    return arr


def vector(name: str, value, dim: int) -> np.ndarray:
    return float_array(name, value, (dim,))


def indices(name: str, value, n: int) -> np.ndarray:
    arr = np.asarray(value if value is not None else [], dtype=float).ravel()
    if arr.size and (not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr))):
        raise TypeError(f"{name} must hold integer particle indices, got {value!r}")
    arr = arr.astype(int)
    if arr.size and (arr.min() < 0 or arr.max() >= n):
        raise ValueError(f"{name} holds index {arr.max() if arr.max() >= n else arr.min()}, "
                         f"outside 0..{n - 1}")
    if len(np.unique(arr)) != arr.size:
        raise ValueError(f"{name} holds repeated indices")
    return arr
