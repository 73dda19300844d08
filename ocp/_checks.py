"""Boundary validation helpers for :mod:`ocp` (errors name the field and the fix)."""

from __future__ import annotations

import difflib

import numpy as np


def is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def integer(name: str, value, minimum: int | None = None, maximum: int | None = None) -> int:
    if not is_int(value):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be <= {maximum}, got {value}")
    return value


def real(name: str, value, *, positive=False, nonnegative=False) -> float:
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


def array(name: str, value, shape: tuple | None = None, *, broadcast=False) -> np.ndarray:
    """float64 array with finite entries, optionally of an exact (or broadcast) shape."""
    if value is None:
        raise ValueError(f"{name} is required")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a numeric array, got {type(value).__name__}") from None
    if shape is not None:
        if broadcast:
            try:
                arr = np.broadcast_to(arr, shape).copy()
            except ValueError:
                raise ValueError(f"{name} must have shape {shape} or broadcast to it, "
                                 f"got shape {arr.shape}") from None
        elif arr.shape != tuple(shape):
            raise ValueError(f"{name} must have shape {tuple(shape)}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name} contains NaN or inf (first at index {tuple(int(i) for i in bad)}); "
                         "give finite values")
    return arr


def suggest(name: str, valid) -> str:
    close = difflib.get_close_matches(name, list(valid), n=1)
    return f"; did you mean {close[0]!r}?" if close else f"; valid names: {', '.join(sorted(valid))}"


def options(kind: str, given: dict, valid) -> dict:
    for key in given:
        if key not in valid:
            raise ValueError(f"unknown {kind} option {key!r}{suggest(key, valid)}")
    return dict(given)
