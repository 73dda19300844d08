"""Boundary validation for :mod:`ocp` (errors name the field and the fix).

The one implementation is :mod:`models._checks`; ``ocp`` may import from ``models``, never the reverse.
"""

from models._checks import (
    SizeWarning,
    array,
    available_memory,
    boolean,
    check_memory,
    float_array,
    format_bytes,
    indices,
    integer,
    is_int,
    numeric,
    real,
    suggest,
    vector,
)

__all__ = ["SizeWarning", "array", "available_memory", "boolean", "check_memory", "float_array", "format_bytes",
           "indices", "integer", "is_int", "numeric", "real", "suggest", "vector"]
