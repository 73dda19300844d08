"""Boundary validation for :mod:`ocp` (errors name the field and the fix).

The one implementation is :mod:`models._checks`; ``ocp`` may import from ``models``, never the reverse.
"""

from models._checks import array, float_array, indices, integer, is_int, real, suggest, vector

__all__ = ["array", "float_array", "indices", "integer", "is_int", "real", "suggest", "vector"]
