"""The single-shooting transcription: the states are eliminated by the rollout.

    minimise_u φ(u; p)   subject to   u_lo <= u <= u_hi  [, ‖(C_n u)_i / F_max‖² <= 1]

w = u. φ is the problem's objective Function called on symbols: the compiled
one when the problem is compiled (first derivatives only, through the
generated ``adj1_objective``), the interpreted graph inlined when an exact
Hessian is wanted. It is the NLP :class:`ocp.LBFGS` solves too.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .nlp import NLP, control_bounds, force_limit_constraints

__all__ = ["transcribe"]


def transcribe(problem, u0: np.ndarray, exact_hessian: bool = False) -> NLP:
    """The single-shooting NLP of ``problem``: w = u, f = φ(u), g = the force limit (if any).

    problem : an :class:`ocp.KeyframeProblem`, compiled or not.
    u0 : (n_controls,) initial controls.
    exact_hessian : build f from the interpreted graph (second derivatives exist);
        otherwise from ``problem.functions`` (compiled C where the problem is compiled).
    """
    u = ca.MX.sym("u", problem.n_controls)
    p = ca.MX.sym("p", problem.layout.size)
    if exact_hessian or problem.compile_info is None or not problem.compile_info.compiled:
        phi = problem.graph.objective.call([u, p], True, False)[0]   # inlined: the graph itself
    else:
        phi = problem.functions.objective(u, p)                      # a call to the compiled φ
    g, lbg, ubg = force_limit_constraints(problem, u)
    lbx, ubx = control_bounds(problem)
    return NLP(nlp={"x": u, "p": p, "f": phi, "g": g}, x0=np.asarray(u0, float).copy(), lbx=lbx, ubx=ubx,
               lbg=lbg, ubg=ubg, n_u=problem.n_controls, force_rows=slice(0, lbg.size), name="single_shooting")
