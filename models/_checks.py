"""Input checks at the boundary of the library: the one validation module of ``models`` and ``ocp``.

Every check returns the cleaned value or raises an error that names the field
and says what is wrong: ``TypeError`` for a wrong type, ``ValueError`` for a
wrong value. :mod:`ocp` re-exports these (``ocp._checks``); ``models`` must not
import from ``ocp``, so they live here.
"""

from __future__ import annotations

import difflib
import os
import warnings

import numpy as np

__all__ = ["SizeWarning", "array", "available_memory", "boolean", "check_memory", "float_array", "format_bytes",
           "nonnegative_array", "set_field",
           "indices", "integer", "is_int", "numeric", "real", "suggest", "vector"]

#: A problem estimated to need more than this fraction of the available memory gets a SizeWarning.
WARN_FRACTION = 0.5


class SizeWarning(UserWarning):
    """A problem or model is estimated to need a large share of the machine's memory."""


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation: MemAvailable of /proc/meminfo, else
    ``os.sysconf`` (available physical pages × page size); None if neither is known.

    ``OCP_MEMORY_LIMIT`` (bytes) in the environment caps it (for tests and shared machines).
    """
    found = None
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    found = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        found = None
    if found is None:
        try:
            found = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (AttributeError, OSError, ValueError):
            found = None
    limit = os.environ.get("OCP_MEMORY_LIMIT")
    if limit:
        try:
            cap = int(float(limit))
        except ValueError:
            cap = None
        if cap is not None and cap > 0:
            found = cap if found is None else min(found, cap)
    return found


def format_bytes(n: float) -> str:
    """``n`` bytes as "1.2 GB" (powers of 1024)."""
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1024 or unit == "PB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} PB"  # pragma: no cover


def check_memory(what: str, needed: float, fix: str) -> None:
    """Refuse (ValueError) what is estimated to need more than the available memory; warn above half of it.

    what : what is being built (named in the message), e.g. "Flock(n_agents=20000)".
    needed : the estimate [bytes].  fix : how to make it smaller.
    """
    available = available_memory()
    if available is None:
        return
    if needed > available:
        raise ValueError(f"{what} needs about {format_bytes(needed)} of memory and this machine has "
                         f"{format_bytes(available)} available; {fix}")
    if needed > WARN_FRACTION * available:
        warnings.warn(SizeWarning(f"{what} needs about {format_bytes(needed)} of memory, more than half of the "
                                  f"{format_bytes(available)} available; {fix}"), stacklevel=3)


def numeric(name: str, value) -> np.ndarray:
    """``value`` as a float64 array, refusing complex numbers, strings and bytes (TypeError).

    ``np.array(value, dtype=float)`` would parse "1.5" and drop the imaginary part of 1+2j
    with only a ComplexWarning; both are mistakes at an API boundary.
    """
    if isinstance(value, (str, bytes)):
        raise TypeError(f"{name} must be numeric, got the {type(value).__name__} {value!r}; give numbers")
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a numeric array (nested sequences of equal length), "
                        f"got {type(value).__name__}") from None
    kind = raw.dtype.kind
    if kind == "O":
        flat = raw.ravel()
        if any(isinstance(v, (str, bytes, complex, np.complexfloating)) for v in flat):
            raise TypeError(f"{name} must hold real numbers, not strings or complex numbers")
    elif kind in "USV":
        raise TypeError(f"{name} must be numeric, got an array of strings; give numbers")
    elif kind == "c":
        raise TypeError(f"{name} must be real, got a complex array (dtype {raw.dtype}); give its real part "
                        "explicitly (numpy.real) if that is what you mean")
    try:
        return np.array(raw, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a numeric array, got {type(value).__name__}") from None


def is_int(value) -> bool:
    """True for Python and NumPy integers, False for bools."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def boolean(name: str, value) -> bool:
    """``value`` if it is a bool (numpy bools too); a string such as "no" or a number is refused."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {type(value).__name__} {value!r}")
    return bool(value)


def integer(name: str, value, minimum: int | None = None, maximum: int | None = None) -> int:
    """``value`` as an int, optionally within minimum..maximum (bools are refused)."""
    if not is_int(value):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be <= {maximum}, got {value}")
    return value


def real(name: str, value, *, positive: bool = False, nonnegative: bool = False) -> float:
    """``value`` as a finite float, optionally > 0 (``positive``) or >= 0 (``nonnegative``)."""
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


def array(name: str, value, shape: tuple | None = None) -> np.ndarray:
    """A float64 copy of ``value`` with finite entries, of exactly ``shape`` if given."""
    if value is None:
        raise ValueError(f"{name} is required")
    arr = numeric(name, value)
    if shape is not None and arr.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name} contains NaN or inf (first at index {tuple(int(i) for i in bad)}); "
                         "give finite values")
    return arr


def float_array(name: str, value, shape: tuple, *, positive: bool = False) -> np.ndarray:
    """``value`` broadcast to ``shape`` as a float64 copy, finite (and > 0 everywhere if ``positive``)."""
    arr = numeric(name, value)
    try:
        arr = np.broadcast_to(arr, shape).copy()
    except ValueError:
        raise ValueError(f"{name} must have shape {shape} (or broadcast to it), got {arr.shape}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf; give finite values")
    if positive and np.any(arr <= 0):
        raise ValueError(f"{name} must be > 0 everywhere, got min {arr.min()}")
    return arr


def nonnegative_array(name: str, value, shape: tuple) -> np.ndarray:
    """``value`` as a finite float array of ``shape`` with every entry >= 0 (a spring's stiffness or damping)."""
    arr = float_array(name, value, shape)
    if np.any(arr < 0):
        raise ValueError(f"{name} must be >= 0, got min {arr.min()}; stiffness and damping "
                         "cannot be negative")
    return arr


def set_field(obj, name: str, value) -> None:
    """Set a field of a frozen dataclass (in its ``__post_init__``, where the checked value replaces the given)."""
    object.__setattr__(obj, name, value)


def vector(name: str, value, dim: int) -> np.ndarray:
    """A finite float vector of shape (dim,) (a scalar broadcasts)."""
    return float_array(name, value, (dim,))


def indices(name: str, value, n: int | None, *, allow_negative: bool = False, allow_bool: bool = False,
            unique: bool = True, nonempty: bool = False) -> np.ndarray:
    """A flat int array of particle indices in 0..n−1 (None or empty gives an empty array).

    ``n`` None checks everything but the upper end (for a selection made before
    the model is known; check the range again when it is). ``nonempty`` refuses
    an empty selection.

    Integral floats are accepted (1.0 is index 1). ``allow_negative`` accepts
    −n..−1 too and wraps them Python-style (−1 is n−1). ``allow_bool`` accepts a
    boolean mask of length n and returns the indices of its True entries;
    without it a boolean input is refused. ``unique`` refuses repeated indices.
    """
    try:
        raw = np.asarray(value if value is not None else [])
    except ValueError:
        raise TypeError(f"{name} must hold integer particle indices, got {value!r}") from None
    if nonempty and raw.size == 0:
        raise TypeError(f"{name} must be a non-empty 1-D sequence of integer indices, got {value!r}")
    if raw.dtype == bool:
        if not allow_bool:
            raise TypeError(f"{name} must hold indices, not a boolean mask; use numpy.flatnonzero(mask)")
        if raw.shape != (n,):
            raise ValueError(f"{name} as a boolean mask must have shape ({n},), got {raw.shape}")
        return np.flatnonzero(raw)
    try:
        arr = raw.astype(float).ravel()
    except (TypeError, ValueError):
        raise TypeError(f"{name} must hold integer particle indices, got {value!r}") from None
    if arr.size and (not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr))):
        raise TypeError(f"{name} must hold integer particle indices, got {value!r}")
    arr = arr.astype(int)
    if n is None:
        if arr.size and arr.min() < 0:
            raise ValueError(f"{name} holds the negative index {int(arr.min())}; give indices in 0..n_particles−1")
        if unique and len(np.unique(arr)) != arr.size:
            raise ValueError(f"{name} holds repeated indices; give each particle once")
        return arr
    low = -n if allow_negative else 0
    if arr.size and (arr.min() < low or arr.max() >= n):
        raise ValueError(f"{name} holds index {arr.max() if arr.max() >= n else arr.min()}, "
                         f"outside {low}..{n - 1}")
    if allow_negative:
        arr = np.mod(arr, n)
    if unique and len(np.unique(arr)) != arr.size:
        raise ValueError(f"{name} holds repeated indices")
    return arr


def suggest(name: str, valid) -> str:
    """A hint to append to an error: "; did you mean 'x'?" or "; valid names: a, b, c"."""
    close = difflib.get_close_matches(name, list(valid), n=1)
    return f"; did you mean {close[0]!r}?" if close else f"; valid names: {', '.join(sorted(valid))}"
