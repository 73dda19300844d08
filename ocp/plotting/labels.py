"""How pictures and the command line name keyframes, their units and solvers.

Keyframes are numbered from 1 in the order they were given, as the scenario
files' errors do ("[[keyframes]] #2"): keyframe #k is ``problem.keyframes[k-1]``
and ``sol.keyframe_errors[k-1]``. Every picture and table uses :func:`keyframe_label`.
"""

from __future__ import annotations

__all__ = ["keyframe_label", "keyframe_number", "keyframe_unit", "keyframes_by_step", "solver_title"]


def keyframe_number(k: int) -> str:
    """"#k+1": the name of ``problem.keyframes[k]`` (0-based k) everywhere."""
    return f"#{k + 1}"


def keyframes_by_step(keyframes) -> list[tuple[int, list[int]]]:
    """[(step n, [indices k of the keyframes at n])] in order of step (keyframes sharing a step
    share one label, e.g. "#2, #3")."""
    steps: dict[int, list[int]] = {}
    for k, kf in enumerate(keyframes):
        steps.setdefault(int(kf.step), []).append(k)
    return sorted(steps.items())


def keyframe_unit(kf) -> str:
    """The unit of a keyframe's RMS error, as its kind gives it (:attr:`ocp.Keyframe.error_unit`): "m"
    (positions), "m/s" (velocities) or "m, m/s" (both summed)."""
    return kf.error_unit


def keyframe_label(k: int, kf, dt: float | None = None) -> str:
    """"#k+1 (step n, t s)" for ``problem.keyframes[k]``; without dt "#k+1 (step n)"."""
    when = f"step {kf.step}" + (f", {kf.step * dt:.3g} s" if dt is not None else "")
    return f"{keyframe_number(k)} ({when})"


#: What each solver and L-BFGS method is called in pictures.
_SOLVERS = {"lbfgs": "L-BFGS", "ipopt": "IPOPT", "ipopt-ms": "IPOPT"}
_METHODS = {"two-loop": "L-BFGS (two-loop, strong Wolfe)", "lean": "L-BFGS (two-loop, strong Wolfe)",
            "scipy": "L-BFGS-B (scipy)"}


def solver_title(solver: str, stats: dict | None = None) -> str:
    """The solver's real name: "L-BFGS (two-loop, strong Wolfe)", "L-BFGS-B (scipy)", "IPOPT (multiple shooting)" …

    solver : the registry name ("lbfgs", "ipopt", …); stats : its ``Solution.stats``.
    """
    stats = stats or {}
    if solver == "lbfgs" and stats.get("method") in _METHODS:
        return _METHODS[stats["method"]]
    name = _SOLVERS.get(solver, solver or "simulation")
    transcription = stats.get("transcription")
    return f"{name} ({str(transcription).replace('_', ' ')})" if transcription else name
