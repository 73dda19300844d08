"""Transcriptions: a keyframe problem written as an NLP (rockit's "methods").

* ``"single_shooting"`` (:mod:`.single_shooting`): w = u, the states eliminated by the rollout.
* ``"multiple_shooting"`` (:mod:`.multiple_shooting`): w = [u; q_1 … q_N], the dynamics as
  equality constraints evaluated by one ``Function.map`` over the steps.

Both give an :class:`NLP`; :class:`ocp.Ipopt` chooses one by name.
"""

from __future__ import annotations

import numpy as np

from . import multiple_shooting, single_shooting
from .nlp import NLP, control_bounds, force_limit_constraints

__all__ = ["NLP", "TRANSCRIPTIONS", "control_bounds", "force_limit_constraints", "transcribe"]

TRANSCRIPTIONS = ("single_shooting", "multiple_shooting")


def transcribe(problem, name: str, u0: np.ndarray, exact_hessian: bool = False) -> NLP:
    """The NLP of ``problem`` under transcription ``name`` (one of :data:`TRANSCRIPTIONS`).

    exact_hessian : single shooting only — build φ from the interpreted graph so
        that IPOPT can take its exact Hessian (multiple shooting always can).
    """
    if name == "multiple_shooting":
        return multiple_shooting.transcribe(problem, u0)
    if name == "single_shooting":
        return single_shooting.transcribe(problem, u0, exact_hessian=exact_hessian)
    raise ValueError(f"unknown transcription {name!r}; use one of {TRANSCRIPTIONS}")
