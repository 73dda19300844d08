"""Errors and warnings of :mod:`ocp` that users may want to catch by type."""

from __future__ import annotations

from models._checks import SizeWarning

__all__ = ["CodegenWarning", "CompileError", "DivergenceError", "SizeWarning", "StabilityWarning"]


class DivergenceError(ValueError):
    """A rollout produced NaN or inf. ``step`` is the first step n whose state q_n is not finite."""

    def __init__(self, message: str, step: int):
        super().__init__(message)
        self.step = step


class StabilityWarning(UserWarning):
    """The chosen dt exceeds the model's explicit-integration stability estimate."""


class CodegenWarning(UserWarning):
    """Code generation could not be used as asked (no compiler, unwritable cache)."""


class CompileError(RuntimeError):
    """The C compiler ran but failed on the generated source."""
