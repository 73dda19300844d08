"""Boundary validation for :mod:`ocp`: the one implementation is :mod:`models._checks` (errors name the field and the fix)."""

from models._checks import array, float_array, indices, integer, is_int, real, suggest, vector

__all__ = ["array", "float_array", "indices", "integer", "is_int", "real", "suggest", "vector"]
