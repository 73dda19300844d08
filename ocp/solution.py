"""The result of :func:`ocp.solve`: an immutable :class:`Solution` with a :class:`Status`,
the :class:`Iterate` a progress callback receives once per iteration, and :class:`SolvedMotion`,
what a Solution and an :class:`ocp.Result` share beyond their motion."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from .trajectory import Motion

__all__ = ["Iterate", "Solution", "SolvedMotion", "Status"]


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


@dataclass(frozen=True)
class Iterate:
    """What a progress callback receives once per iteration (and once for the start, iteration 0).

    iteration : iterations so far.
    objective : φ(u) of this iterate.
    grad_norm : ‖dφ/du‖∞ (NaN where the solver does not report the gradient, as IPOPT).
    time : wall time [s] since the solve started.
    time_per_evaluation : mean wall time [s] of one evaluation of φ and dφ/du so far.
    u : (n_controls,) flat controls of this iterate (a copy), or None.
    time_evaluation : wall time [s] spent in evaluations of φ and dφ/du so far.
    n_evaluations : evaluations of φ and dφ/du so far.

    The evaluation figures count the evaluations the solver asks for through
    its tracker (L-BFGS: all of them). IPOPT evaluates inside its own loop, so
    for it both are 0 here; its split is in ``Solution.stats`` at the end.
    """

    iteration: int
    objective: float
    grad_norm: float
    time: float
    time_per_evaluation: float
    u: np.ndarray | None
    time_evaluation: float = 0.0
    n_evaluations: int = 0

    @property
    def time_optimizer(self) -> float:
        """Wall time [s] so far not spent in evaluations: the optimiser's own work."""
        return self.time - self.time_evaluation


class SolvedMotion(Motion):
    """A :class:`ocp.Motion` with the controls that made it and how they were found:
    the base of :class:`Solution` and :class:`ocp.Result` (the convergence and effort plots read it).

    u : the controls, shaped ``problem.u_shape`` [N].
    history, history_time : (n_history,) objective φ at the start and after each iteration,
        and the wall time [s] of each (empty for a simulation).
    solver : the solver's name ("" for a simulation).
    stats : the solver's statistics (``stats["method"]`` names the L-BFGS method).
    """

    u: np.ndarray
    history: np.ndarray
    history_time: np.ndarray
    solver: str
    stats: dict


@dataclass(frozen=True, eq=False)
class Solution(SolvedMotion):
    """Optimal (or best found) controls and their trajectory (a :class:`ocp.Motion`).

    Attributes
    ----------
    u : control array, shape ``problem.u_shape`` ((n_steps, n_particles, dim) for
        per-particle forces) [N].
    x, v : (n_steps+1, n_particles, dim) positions [m] and velocities [m/s] under u.
    objective : φ(u).
    keyframe_errors : (K,) RMS error of each keyframe [m or m/s].
    iterations : optimiser iterations.
    n_evaluations : objective(+gradient) evaluations.
    wall_time : seconds.
    status : a :class:`Status`.
    history : (iterations+1,) objective at the start and after each iteration.
    history_time : (iterations+1,) wall time [s] of each history entry.
    solver : the solver's name ("lbfgs", "ipopt", "ipopt-ms").
    stats : solver details, by key (the table below).
    dt : the problem's step size [s], set by :func:`ocp.solve` (a solver may leave it None).

    ``stats`` keys. Every solver sets the first block; the others only the
    solver named.

    =========================  ==========  ===================================================
    key                        unit        meaning
    =========================  ==========  ===================================================
    message                    text        why the solver stopped, in its own words
    time_evaluation            s           wall time inside evaluations of φ and dφ/du
    time_optimizer             s           wall time not spent in them: the optimiser's own
                                           work (wall_time − time_evaluation, at least 0)
    optimizer_share            1           time_optimizer / wall_time
    n_nonfinite                count       evaluations that returned NaN or inf
    first_nonfinite_step       step n      (only after a non-finite evaluation) the first
                                           step at which the last trial rollout diverged
    **L-BFGS**
    method                     text        the method that ran: "scipy" (L-BFGS-B) or
                                           "two-loop" (the lean method, ``method="lean"``)
    n_skipped_updates          count       (lean) pairs dropped by the curvature test
    n_restarts                 count       (lean) times the pair memory was dropped
    **IPOPT**
    return_status              text        IPOPT's return status, e.g. "Solve_Succeeded"
    iter_count                 count       IPOPT's iteration count
    n_evaluations              count       calls of every NLP function (also in
                                           ``Solution.n_evaluations``)
    t_wall_total               s           CasADi's total wall time (None when not reported)
    transcription              text        "single_shooting" or "multiple_shooting"
    hessian                    text        "limited-memory" or "exact"
    n_variables                count       NLP decision variables (u, and q_1 … q_N for
                                           multiple shooting)
    n_constraints              count       NLP constraints (defects, force limits)
    time_setup                 s           building the NLP and IPOPT (inside wall_time)
    constraint_violation       same as g   largest violation of the constraints at the end
                                           (only when there are constraints)
    n_call_nlp_<fn>            count       calls of the NLP function <fn> (f, grad_f, g, …)
    t_wall_nlp_<fn>            s           wall time in the NLP function <fn>
    =========================  ==========  ===================================================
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
    dt: float | None = None

    @property
    def success(self) -> bool:
        return self.status.success

    def summary(self) -> str:
        """One line: solver, status, iterations, evaluations, wall time, φ and the keyframe errors."""
        return summary_line(self.solver, self.status.name, self.iterations, self.n_evaluations, self.wall_time,
                            self.objective, self.keyframe_errors)


def outcome(objective: float, keyframe_errors) -> str:
    """"objective φ; keyframe errors [e_1, …]": the end of every summary line."""
    errors = ", ".join(f"{e:.3g}" for e in keyframe_errors)
    return f"objective {objective:.6g}; keyframe errors [{errors}]"


def summary_line(solver: str, status: str, iterations: int, n_evaluations: int, wall_time: float,
                 objective: float, keyframe_errors) -> str:
    """The one status-line format of a solve (:meth:`Solution.summary`, the command line)."""
    return (f"{solver}: {status} after {iterations} iterations ({n_evaluations} evaluations, "
            f"{wall_time:.2f} s); {outcome(objective, keyframe_errors)}")
