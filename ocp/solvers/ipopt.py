"""IPOPT through ``casadi.nlpsol``, with a choice of transcription.

The problem, its transcription into an NLP and the NLP solver are independent
choices. Two transcriptions are available:

* ``"single_shooting"`` (default): the states are eliminated by the rollout and
  the decision variables are the controls u alone,

      minimise_u φ(u; p)   subject to   u_lo <= u <= u_hi  [, ‖(C_n u)_i‖² <= F_max²]

  IPOPT gets φ and its gradient (the adjoint sweep) from CasADi's AD; the
  Hessian is approximated by limited-memory BFGS by default, because the exact
  Hessian of a long rollout is dense in u and expensive.
* ``"multiple_shooting"`` (:mod:`ocp.multiple_shooting`): the states q_1 … q_N
  are decision variables too and the dynamics q_{n+1} = f(q_n, C_n u) become
  equality constraints; the Hessian of the Lagrangian is CasADi's exact one
  (sparse: each step couples only q_n, q_{n+1} and the controls acting at n).

Both return the same :class:`ocp.Solution`: its ``history`` holds φ(u_k) of the
rollout for every iterate u_k, so the transcriptions compare like for like.

The force limit ``problem.force_limit`` = F_max becomes one smooth constraint
‖f‖² <= F_max² per distinct force vector f (``ControlMap.force_vectors``).
"""

from __future__ import annotations

import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import casadi as ca
import numpy as np
from threadpoolctl import threadpool_limits

from .. import _checks
from ..solution import Solution, Status
from ..transcription import NLP, TRANSCRIPTIONS, transcribe
from .tracking import StopSolve, Tracker

__all__ = ["Ipopt"]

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


# ---------------------------------------------------------------------------- progress
class _IterationCallback(ca.Callback):
    """IPOPT iteration callback: records φ(u_k) and forwards to the tracker.

    For single shooting the NLP's f is φ(u). For multiple shooting f(w) is not
    φ(u) away from feasibility, so φ(u_k) is re-evaluated by the rollout. The
    best iterate is kept only among those meeting the force limit.
    """

    def __init__(self, tracker: Tracker, tr: NLP, n_p: int, rollout_objective: bool,
                 force_limit: float | None):
        ca.Callback.__init__(self)
        self.tracker, self.tr, self.n_p = tracker, tr, n_p
        self.rollout_objective = rollout_objective
        self.limit2 = None if force_limit is None else force_limit**2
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
            return ca.Sparsity.dense(self.tr.n_w)
        if n in ("g", "lam_g"):
            return ca.Sparsity.dense(self.tr.n_g)
        if n == "lam_p":
            return ca.Sparsity.dense(self.n_p)
        if n == "f":
            return ca.Sparsity.dense(1)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        w = np.asarray(arg[0]).ravel()
        u = w[:self.tr.n_u].copy()
        t = self.tracker
        if self.rollout_objective:
            f = float(t.f_fn(u, t.p))
        else:
            f = float(arg[1])
        feasible = True
        if self.limit2 is not None:
            g = np.asarray(arg[2]).ravel()[self.tr.force_rows]
            feasible = g.size == 0 or float(np.max(g)) <= self.limit2 * (1 + 1e-6)
        if feasible and np.isfinite(f) and f < t.best_f:
            t.best_f, t.best_u = f, u
        try:
            t.record(f, None, u)
        except StopSolve as stop:
            self.stop = stop.status
            return [1]
        except KeyboardInterrupt:
            self.stop = Status.INTERRUPTED
            return [1]
        return [1] if self.stop is not None else [0]


# ---------------------------------------------------------------------------- the solver
@dataclass(frozen=True)
class Ipopt:
    """Settings of the IPOPT solver.

    Attributes
    ----------
    max_iter : iteration limit.
    tol : IPOPT's convergence tolerance.
    transcription : "single_shooting" (default; decision variables u) or
        "multiple_shooting" (u and the states q_1 … q_N, dynamics as equality
        constraints; :mod:`ocp.multiple_shooting`).
    hessian : None (default: "limited-memory" for single shooting, "exact" for
        multiple shooting), "limited-memory" or "exact".
    history : limited-memory history length.
    time_limit : seconds, or None.
    verbose : print one line per iteration.
    print_level : IPOPT's own output level (0 = silent).
    callback : called with an :class:`ocp.Iterate` after each iteration.
    options : further IPOPT options, e.g. {"mu_strategy": "adaptive"}.
    blas_threads : BLAS threads during the solve.
    codegen : evaluate through generated C, compiled once and cached (default;
        see :class:`ocp.LBFGS`). False: CasADi's VM. Single shooting uses the
        compiled φ and dφ/du (with the limited-memory Hessian). Multiple
        shooting builds its own NLP from the step Function and always runs in
        the VM; its compiled rollout is used only to report φ(u_k).

    ``Solution.stats`` adds "transcription", "hessian", "n_variables",
    "n_constraints", "constraint_violation" (max over g, if any), "time_setup"
    (seconds to build the NLP and IPOPT, inside the wall time) and IPOPT's
    per-function counts and times ("n_call_nlp_*", "t_wall_nlp_*").

    Constraints: box bounds ``problem.u_bounds`` become IPOPT's variable bounds;
    ``problem.force_limit`` F_max becomes ‖f‖² <= F_max² for every distinct
    force vector f (per particle and step).
    """

    max_iter: int = 1000
    tol: float = 1e-8
    transcription: str = "single_shooting"
    hessian: str | None = None
    history: int = 10
    time_limit: float | None = None
    verbose: bool = False
    print_level: int = 0
    callback: Callable | None = None
    options: dict = field(default_factory=dict)
    blas_threads: int | None = 1
    codegen: bool = True

    def __post_init__(self):
        _checks.integer("Ipopt.max_iter", self.max_iter, minimum=0)
        _checks.real("Ipopt.tol", self.tol, positive=True)
        _checks.integer("Ipopt.history", self.history, minimum=1)
        _checks.integer("Ipopt.print_level", self.print_level, minimum=0, maximum=12)
        if self.transcription not in TRANSCRIPTIONS:
            raise ValueError(f"Ipopt.transcription must be one of {TRANSCRIPTIONS}, got "
                             f"{self.transcription!r}{_checks.suggest(str(self.transcription), TRANSCRIPTIONS)}")
        if self.hessian not in (None, "limited-memory", "exact"):
            raise ValueError(f"Ipopt.hessian must be 'limited-memory' or 'exact' (or None for the "
                             f"transcription's default), got {self.hessian!r}")
        if self.time_limit is not None:
            _checks.real("Ipopt.time_limit", self.time_limit, positive=True)
        if not isinstance(self.options, dict):
            raise TypeError("Ipopt.options must be a dict of IPOPT option names to values")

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
        opts = {
            "ipopt.max_iter": self.max_iter,
            "ipopt.tol": self.tol,
            "ipopt.hessian_approximation": self.hessian_approximation,
            "ipopt.limited_memory_max_history": self.history,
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
        for k, v in self.options.items():
            opts[k if "." in k else f"ipopt.{k}"] = v
        return opts

    def transcribe(self, problem, u0: np.ndarray) -> NLP:
        """The NLP of ``problem`` under this solver's transcription."""
        return transcribe(problem, self.transcription, u0,
                          exact_hessian=self.hessian_approximation == "exact")

    def run(self, problem, u0: np.ndarray) -> Solution:
        tracker = Tracker(problem, None, self.callback, self.verbose, self.name)
        t_setup = time.perf_counter()
        tr = self.transcribe(problem, u0)
        progress = _IterationCallback(tracker, tr, problem.layout.size,
                             rollout_objective=tr.name != "single_shooting",
                             force_limit=problem.force_limit)
        opts = self.nlp_options()
        opts["iteration_callback"] = progress
        if self.time_limit is not None:
            tracker.time_limit = self.time_limit * 1.05 + 0.5  # IPOPT's own limit acts first
        try:
            solver = ca.nlpsol(f"keyframe_ipopt_{tr.name}", "ipopt", tr.nlp, opts)
        except RuntimeError as exc:
            raise ValueError(f"IPOPT rejected its options: {exc}") from None
        t_setup = time.perf_counter() - t_setup
        args = {"x0": tr.x0, "p": problem.parameters, "lbx": tr.lbx, "ubx": tr.ubx}
        if tr.n_g:
            args["lbg"], args["ubg"] = tr.lbg, tr.ubg
        res = None
        error = None  # the text of an evaluation error that stopped IPOPT
        # CasADi swallows a KeyboardInterrupt raised inside IPOPT's evaluations, so
        # Ctrl-C only sets a flag here and the iteration callback asks IPOPT to stop.
        previous = None
        if threading.current_thread() is threading.main_thread():
            def on_sigint(signum, frame):
                progress.stop = Status.INTERRUPTED
            previous = signal.signal(signal.SIGINT, on_sigint)
        with threadpool_limits(limits=self.blas_threads):
            try:
                res = solver(**args)
                u_final = np.asarray(res["x"]).ravel()[:tr.n_u]
            except KeyboardInterrupt:
                progress.stop = Status.INTERRUPTED
                u_final = None
            except RuntimeError as exc:  # evaluation errors inside IPOPT
                progress.stop = progress.stop or Status.FAILED
                u_final = None
                error = str(exc).strip()
            finally:
                if previous is not None:
                    signal.signal(signal.SIGINT, previous)
        stats = solver.stats()
        ret = stats.get("return_status", "")
        status = progress.stop or _STATUS.get(ret, Status.CONVERGED if stats.get("success") else Status.FAILED)
        t_eval = sum(v for k, v in stats.items() if k.startswith("t_wall_nlp_") and isinstance(v, float))
        n_eval = sum(v for k, v in stats.items() if k.startswith("n_call_nlp_") and isinstance(v, int))
        if u_final is not None:
            f = float(problem.functions.objective(u_final, problem.parameters))
            if status is Status.CONVERGED or (np.isfinite(f) and f <= tracker.best_f):
                # converged: the final point, projected onto the bounds and meeting the
                # constraints, wins over an earlier iterate that was (slightly) outside them
                tracker.best_f, tracker.best_u = f, u_final
        if tracker.best_u is not None and problem.u_bounds is not None:
            tracker.best_u = np.clip(tracker.best_u, *problem.u_bounds)  # IPOPT's relaxed bounds
        message = ret if error is None else (f"{ret}: {error}" if ret else error)
        keep = {"return_status": ret, "message": message, "iter_count": stats.get("iter_count", 0),
                "time_evaluation": t_eval, "n_evaluations": n_eval,
                "t_wall_total": stats.get("t_wall_total"), "transcription": tr.name,
                "hessian": self.hessian_approximation, "n_variables": tr.n_w, "n_constraints": tr.n_g,
                "time_setup": t_setup}
        if res is not None and tr.n_g:
            g = np.asarray(res["g"]).ravel()
            viol = np.maximum(np.maximum(tr.lbg - g, g - tr.ubg), 0.0)
            keep["constraint_violation"] = float(viol.max()) if viol.size else 0.0
        keep.update({k: v for k, v in stats.items() if k.startswith(("t_wall_nlp_", "n_call_nlp_"))})
        return tracker.solution(status, stats.get("iter_count", len(tracker.history) - 1), u_final, keep)
