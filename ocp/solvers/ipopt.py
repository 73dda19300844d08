"""IPOPT through ``casadi.nlpsol``, with a choice of transcription.

The problem, its transcription into an NLP and the NLP solver are independent
choices. Two transcriptions are available:

* ``"single_shooting"`` (default): the states are eliminated by the rollout and
  the decision variables are the controls u alone,

      minimise_u φ(u; p)   subject to   u_lo <= u <= u_hi  [, ‖(C_n u)_i / F_max‖² <= 1]

  IPOPT gets φ and its gradient dφ/du (the adjoint sweep, :func:`ocp.adjoint.reverse_sweep`,
  which CasADi's reverse mode of the rollout calls); the Hessian is approximated by
  limited-memory BFGS by default, because the exact Hessian of a long rollout is
  dense in u and expensive.
* ``"multiple_shooting"`` (:mod:`ocp.transcription.multiple_shooting`): the states
  q_1 … q_N are decision variables too and the dynamics q_{n+1} = f(q_n, C_n u) become
  equality constraints; the Hessian of the Lagrangian is CasADi's exact one
  (sparse: each step couples only q_n, q_{n+1} and the controls acting at n).

Both return the same :class:`ocp.Solution`: its ``history`` holds φ(u_k) of the
rollout for every iterate u_k, so the transcriptions compare like for like.

The force limit ``problem.force_limit`` = F_max becomes one smooth constraint
‖f / F_max‖² <= 1 per distinct force vector f (``ControlMap.force_vectors``).

Why the limit is dimensionless: IPOPT's tolerances, its bound push and its filter are
absolute, so a constraint written ‖f‖² <= F_max² weighs the limit by the units of force.
On a spline force held at F_max along an arc (it touches the limit at a few steps and stays
within 1e-4 of it at the others) the limited-memory Hessian then stalled with dual
infeasibility near 1e-6 and ended, depending on rounding (that is, on the processor),
"acceptable" or in a failed restoration phase; written ‖f / F_max‖² <= 1 it converges
from every start (tests/test_bounds.py). ``hessian="exact"`` converges there in under 20
iterations, since its Lagrangian Hessian ∇²φ + Σ_j (2 λ_j / F_max²) C_jᵀ C_j carries the
constraints' curvature, which limited-memory BFGS learns only from steps taken under
other multipliers; it is dense in u, so it is the user's choice, not the default.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from threadpoolctl import threadpool_limits

from .. import _checks
from .._signals import on_sigint
from ..solution import Solution, Status
from ..transcription import NLP, TRANSCRIPTIONS, transcribe
from .base import AbstractSolver, renamed_field, stopping_status
from .ipopt_options import check_options
from .ipopt_setup import build_interruptibly, check_build_cost, iteration_count
from .tracking import Tracker

__all__ = ["Ipopt"]

# An iterate meets the force limit if max ‖f / F_max‖² <= 1 + FORCE_LIMIT_RTOL: IPOPT's
# iterates may exceed its constraints by its own tolerances.
FORCE_LIMIT_RTOL = 1e-6

# The tracker's time limit: time_limit × TIME_LIMIT_FACTOR + TIME_LIMIT_SLACK [s]. It is only a
# backstop: IPOPT's own max_wall_time (set to time_limit) must act first, so that IPOPT ends
# its iteration and returns its point and status (TIME_LIMIT) and its statistics. The
# tracker's clock starts before the NLP is built and IPOPT checks its limit once per
# iteration, so the backstop leaves 5 % and half a second for the set-up and one iteration.
TIME_LIMIT_FACTOR = 1.05
TIME_LIMIT_SLACK = 0.5

_STATUS = {
    "Solve_Succeeded": Status.CONVERGED,
    "Solved_To_Acceptable_Level": Status.CONVERGED,
    "Maximum_Iterations_Exceeded": Status.MAX_ITERATIONS,
    "Maximum_WallTime_Exceeded": Status.TIME_LIMIT,
    "Maximum_CpuTime_Exceeded": Status.TIME_LIMIT,
    "User_Requested_Stop": Status.INTERRUPTED,
    "Invalid_Number_Detected": Status.NONFINITE,
    "Restoration_Failed": Status.FAILED,
    "Error_In_Step_Computation": Status.FAILED,
    "Infeasible_Problem_Detected": Status.FAILED,
    "Search_Direction_Becomes_Too_Small": Status.LINE_SEARCH_FAILED,
}


# ---------------------------------------------------------------------------- iteration callback
class _IterationCallback(ca.Callback):
    """IPOPT iteration callback: records φ(u_k) and forwards to the tracker.

    For single shooting the NLP's f is φ(u). For multiple shooting f(w) is not
    φ(u) away from feasibility, so φ(u_k) is re-evaluated by the rollout. The
    best iterate is kept only among those meeting the force limit.
    """

    def __init__(self, tracker: Tracker, nlp: NLP, n_p: int, rollout_objective: bool,
                 force_limit: float | None):
        ca.Callback.__init__(self)
        self.tracker, self.nlp, self.n_p = tracker, nlp, n_p
        self.rollout_objective = rollout_objective
        self.limited = force_limit is not None   # the force rows of g are ‖f / F_max‖² <= 1
        self.stop = None
        self.construct("ipopt_progress", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        n = ca.nlpsol_out(i)
        if n in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nlp.n_w)
        if n in ("g", "lam_g"):
            return ca.Sparsity.dense(self.nlp.n_g)
        if n == "lam_p":
            return ca.Sparsity.dense(self.n_p)
        if n == "f":
            return ca.Sparsity.dense(1)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        w = np.asarray(arg[0]).ravel()
        u = w[:self.nlp.n_u].copy()
        t = self.tracker
        f = t.objective(u) if self.rollout_objective else float(arg[1])
        feasible = True
        if self.limited:
            g = np.asarray(arg[2]).ravel()[self.nlp.force_rows]
            feasible = g.size == 0 or float(np.max(g)) <= 1 + FORCE_LIMIT_RTOL
        if feasible and np.isfinite(f) and f < t.best_objective:
            t.best_objective, t.best_u = f, u
        with stopping_status() as stop:
            t.record(f, None, u)
        if stop.status is not None:
            self.stop = stop.status
        return [1] if self.stop is not None else [0]


# ---------------------------------------------------------------------------- the solver
@renamed_field("history", "history_length")
@dataclass(frozen=True)
class Ipopt(AbstractSolver):
    """Settings of the IPOPT solver.

    Attributes
    ----------
    max_iter : iteration limit.
    tol : IPOPT's convergence tolerance.
    transcription : "single_shooting" (default; decision variables u) or
        "multiple_shooting" (u and the states q_1 … q_N, dynamics as equality
        constraints; :mod:`ocp.transcription.multiple_shooting`).
    hessian : None (default: "limited-memory" for single shooting, "exact" for
        multiple shooting), "limited-memory" or "exact".
    history_length : pairs kept by the limited-memory Hessian (IPOPT's
        ``limited_memory_max_history``). ``history=`` is its deprecated name.
    time_limit : seconds, or None (IPOPT's ``max_wall_time``).
    verbose : print one line per iteration (:class:`ocp.solvers.progress.ProgressPrinter`).
    print_level : IPOPT's own output level (0 = silent).
    callback : called with an :class:`ocp.Iterate` after each iteration.
    options : further IPOPT options, e.g. {"mu_strategy": "adaptive"}, from the allow-list
        :data:`ocp.solvers.ipopt_options.ALLOWED_OPTIONS` (``hsllib``, ``output_file``, …
        and CasADi's own nlpsol options are refused: they load code or write files).
    blas_threads : BLAS threads during the solve.
    codegen : evaluate through generated C, compiled once and cached (default;
        see :class:`ocp.LBFGS`). False: CasADi's VM. Single shooting uses the
        compiled φ and dφ/du (with the limited-memory Hessian). Multiple
        shooting builds its own NLP from the step Function and always runs in
        the VM; its compiled rollout is used only to report φ(u_k).

    ``Solution.stats`` adds IPOPT's own keys (the table in :class:`ocp.Solution`).

    Constraints: box bounds ``problem.u_bounds`` become IPOPT's variable bounds;
    ``problem.force_limit`` F_max becomes ‖f / F_max‖² <= 1 for every distinct
    force vector f (per particle and step).
    """

    max_iter: int = 1000
    tol: float = 1e-8
    transcription: str = "single_shooting"
    hessian: str | None = None
    history_length: int = 10
    time_limit: float | None = None
    verbose: bool = False
    print_level: int = 0
    callback: Callable | None = None
    options: dict = field(default_factory=dict)
    blas_threads: int | None = 1
    codegen: bool = True

    def __post_init__(self):
        _checks.integer("Ipopt.max_iter", self.max_iter, minimum=0)
        _checks.boolean("Ipopt.codegen", self.codegen)
        _checks.boolean("Ipopt.verbose", self.verbose)
        _checks.real("Ipopt.tol", self.tol, positive=True)
        _checks.integer("Ipopt.history_length", self.history_length, minimum=1)
        _checks.integer("Ipopt.print_level", self.print_level, minimum=0, maximum=12)
        if self.transcription not in TRANSCRIPTIONS:
            raise ValueError(f"Ipopt.transcription must be one of {TRANSCRIPTIONS}, got "
                             f"{self.transcription!r}{_checks.suggest(str(self.transcription), TRANSCRIPTIONS)}")
        if self.hessian not in (None, "limited-memory", "exact"):
            raise ValueError(f"Ipopt.hessian must be 'limited-memory' or 'exact' (or None for the "
                             f"transcription's default), got {self.hessian!r}")
        if self.time_limit is not None:
            _checks.real("Ipopt.time_limit", self.time_limit, positive=True)
        # the allow-list (ocp.solvers.ipopt_options): no option may load code or touch files
        check_options(self.options)

    @property
    def name(self) -> str:
        return "ipopt" if self.transcription == "single_shooting" else "ipopt-ms"

    @property
    def hessian_approximation(self) -> str:
        """The Hessian actually used: ``hessian``, or the transcription's default."""
        if self.hessian is not None:
            return self.hessian
        return "limited-memory" if self.transcription == "single_shooting" else "exact"

    def nlp_options(self) -> dict:
        """The options given to ``casadi.nlpsol``."""
        opts = {
            "ipopt.max_iter": self.max_iter,
            "ipopt.tol": self.tol,
            "ipopt.hessian_approximation": self.hessian_approximation,
            "ipopt.limited_memory_max_history": self.history_length,
            "ipopt.print_level": self.print_level,
            "ipopt.sb": "yes",
            # IPOPT relaxes bounds by 1e-8 relative while it iterates; project the
            # final point back so that u_bounds hold exactly, as with L-BFGS-B
            "ipopt.honor_original_bounds": "yes",
            "print_time": False,
            # NaN trial points are handled by IPOPT's line search and reported in the
            # status; CasADi's per-evaluation warning would flood the terminal
            "show_eval_warnings": False,
        }
        if self.time_limit is not None:
            opts["ipopt.max_wall_time"] = float(self.time_limit)
        opts.update(check_options(self.options))
        return opts

    def transcribe(self, problem, u0: np.ndarray) -> NLP:
        """The NLP of ``problem`` under this solver's transcription."""
        return transcribe(problem, self.transcription, u0,
                          exact_hessian=self.hessian_approximation == "exact")

    def run(self, problem, u0: np.ndarray) -> Solution:
        tracker = Tracker(problem, None, self.callback, self.verbose, self.name)
        t_setup = time.perf_counter()
        nlp = self.transcribe(problem, u0)
        on_iteration = _IterationCallback(tracker, nlp, problem.layout.size,
                                          rollout_objective=nlp.name != "single_shooting",
                                          force_limit=problem.force_limit)
        opts = self.nlp_options()
        opts["iteration_callback"] = on_iteration
        if self.time_limit is not None:
            tracker.time_limit = self.time_limit * TIME_LIMIT_FACTOR + TIME_LIMIT_SLACK
        if self.hessian_approximation == "exact":
            check_build_cost(problem)
        solver, stop = build_interruptibly(lambda: ca.nlpsol(f"keyframe_ipopt_{nlp.name}", "ipopt", nlp.nlp, opts),
                              self.time_limit)
        t_setup = time.perf_counter() - t_setup
        if stop is not None:
            hint = ("; the exact Hessian of multiple shooting is costly for this problem: try "
                    "hessian='limited-memory' or transcription='single_shooting'"
                    if self.hessian_approximation == "exact" else "")
            message = f"stopped after {t_setup:.1f} s while IPOPT built the NLP, before any iteration{hint}"
            return tracker.solution(stop, 0, u0, {"message": message, "time_setup": t_setup,
                                                  "transcription": nlp.name, "iter_count": 0})
        args = {"x0": nlp.x0, "p": problem.parameters, "lbx": nlp.lbx, "ubx": nlp.ubx}
        if nlp.n_g:
            args["lbg"], args["ubg"] = nlp.lbg, nlp.ubg
        res, error = self._solve_with_interrupts(solver, args, on_iteration)
        u_final = None if res is None else np.asarray(res["x"]).ravel()[:nlp.n_u]
        ipopt_stats = solver.stats()
        ret = ipopt_stats.get("return_status", "")
        fallback = Status.CONVERGED if ipopt_stats.get("success") else Status.FAILED
        status = on_iteration.stop or _STATUS.get(ret, fallback)
        _keep_final_point(tracker, problem, u_final, status)
        stats = self._collect_stats(ipopt_stats, nlp, res, error, t_setup)
        stats["iter_count"] = iterations = iteration_count(ipopt_stats, len(tracker.history))
        return tracker.solution(status, iterations, u_final, stats)

    def _solve_with_interrupts(self, solver, args: dict, on_iteration: _IterationCallback):
        """Run IPOPT; returns (its result or None, the text of an evaluation error that stopped it or None).

        CasADi swallows a KeyboardInterrupt raised inside IPOPT's evaluations, so
        Ctrl-C only sets ``on_iteration.stop`` here and the iteration callback asks
        IPOPT to stop. A stop that escapes IPOPT anyway sets ``on_iteration.stop`` too.
        """
        def interrupt(signum, frame):
            on_iteration.stop = Status.INTERRUPTED
        res = error = None
        # chain: the command line's handler, if any, says that it stops and counts presses
        with on_sigint(interrupt, chain=True), threadpool_limits(limits=self.blas_threads):
            try:
                with stopping_status() as stop:
                    res = solver(**args)
                if stop.status is not None:
                    on_iteration.stop = stop.status
            except RuntimeError as exc:  # evaluation errors inside IPOPT
                on_iteration.stop = on_iteration.stop or Status.FAILED
                error = str(exc).strip()
        return res, error

    def _collect_stats(self, ipopt_stats: dict, nlp: NLP, res, error: str | None, t_setup: float) -> dict:
        """``Solution.stats`` from IPOPT's statistics and the final point ``res`` (None if it stopped)."""
        ret = ipopt_stats.get("return_status", "")
        t_eval = sum(v for k, v in ipopt_stats.items() if k.startswith("t_wall_nlp_") and isinstance(v, float))
        n_eval = sum(v for k, v in ipopt_stats.items() if k.startswith("n_call_nlp_") and isinstance(v, int))
        message = ret if error is None else (f"{ret}: {error}" if ret else error)
        stats = {"return_status": ret, "message": message, "iter_count": ipopt_stats.get("iter_count", 0),
                 "time_evaluation": t_eval, "n_evaluations": n_eval,
                 "t_wall_total": ipopt_stats.get("t_wall_total"), "transcription": nlp.name,
                 "hessian": self.hessian_approximation, "n_variables": nlp.n_w, "n_constraints": nlp.n_g,
                 "time_setup": t_setup}
        if res is not None and nlp.n_g:
            g = np.asarray(res["g"]).ravel()
            violation = np.maximum(np.maximum(nlp.lbg - g, g - nlp.ubg), 0.0)
            stats["constraint_violation"] = float(violation.max()) if violation.size else 0.0
        stats.update({k: v for k, v in ipopt_stats.items() if k.startswith(("t_wall_nlp_", "n_call_nlp_"))})
        return stats


def _keep_final_point(tracker: Tracker, problem, u_final: np.ndarray | None, status: Status) -> None:
    """Make IPOPT's final point the tracker's best iterate when it should be, and clip to the bounds."""
    if u_final is not None:
        f = tracker.objective(u_final)
        if status is Status.CONVERGED or (np.isfinite(f) and f <= tracker.best_objective):
            # converged: the final point, projected onto the bounds and meeting the
            # constraints, wins over an earlier iterate that was (slightly) outside them
            tracker.best_objective, tracker.best_u = f, u_final
    if tracker.best_u is not None and problem.u_bounds is not None:
        tracker.best_u = np.clip(tracker.best_u, *problem.u_bounds)  # IPOPT's relaxed bounds
