"""The result of :func:`ocp.solve`: an immutable :class:`Solution` with a :class:`Status`."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Solution", "Status"]


class Status(enum.Enum):
    """Why a solve stopped. ``status.message`` says it in words."""

    CONVERGED = "converged: the optimality tolerance was met"
    MAX_ITERATIONS = "stopped at the iteration limit (max_iter); the best iterate is returned"
    TIME_LIMIT = "stopped at the time limit; the best iterate is returned"
    INTERRUPTED = "interrupted by the user; the best iterate is returned"
    NONFINITE = "the objective or gradient became NaN or inf; the best finite iterate is returned"
    LINE_SEARCH_FAILED = "the line search could not make progress (often converged to round-off)"
    FAILED = "the solver failed; see stats['message'] (the best iterate is returned)"

    @property
    def message(self) -> str:
        return self.value

    @property
    def success(self) -> bool:
        return self is Status.CONVERGED


@dataclass(frozen=True, eq=False)
class Solution:
    """Optimal (or best found) controls and their trajectory.

    Attributes
    ----------
    u : control array, shape ``problem.u_shape`` ((n_steps, n_particles, dim) for
        per-particle forces) [N].
    x, v : (n_steps+1, n_particles, dim) positions and velocities under u.
    objective : φ(u).
    keyframe_errors : (K,) RMS error of each keyframe [m or m/s].
    iterations : optimiser iterations.
    n_evaluations : objective(+gradient) evaluations.
    wall_time : seconds.
    status : a :class:`Status`.
    history : (iterations+1,) objective at the start and after each iteration.
    history_time : (iterations+1,) wall time [s] of each history entry.
    stats : solver details; ``stats["time_evaluation"]`` and
        ``stats["time_optimizer"]`` split the wall time between function and
        gradient evaluations and the optimiser's own work.
    """

    u: np.ndarray
    x: np.ndarray
    v: np.ndarray
    objective: float
    keyframe_errors: np.ndarray
    iterations: int
    n_evaluations: int
    wall_time: float
    status: Status
    history: np.ndarray
    history_time: np.ndarray
    solver: str
    stats: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.status.success

    def summary(self) -> str:
        errs = ", ".join(f"{e:.3g}" for e in self.keyframe_errors)
        return (f"{self.solver}: {self.status.name} after {self.iterations} iterations "
                f"({self.n_evaluations} evaluations, {self.wall_time:.2f} s); "
                f"objective {self.objective:.6g}; keyframe errors [{errs}]")
