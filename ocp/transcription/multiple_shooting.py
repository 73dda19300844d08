"""The multiple-shooting transcription of a keyframe problem (for :class:`ocp.Ipopt`).

Single shooting eliminates the states by the rollout. Multiple shooting keeps
them: the decision vector is

    w = [u; q_1; …; q_N]          (n_controls + N·n_state,)

and the dynamics become N equality constraints

    d_n(w) = q_{n+1} − f(q_n, C_n u) = 0        n = 0 … N−1   (q_0 is a parameter)

with φ(w) = ½ Σ_n ‖W_n (q_n − q*_n)‖² + ½ α Σ_n ‖C_n u‖² evaluated directly on
the state variables. All N steps are evaluated by one ``Function.map`` of the
model's step f (expanded to SX when it can be), so the defects, their Jacobian
and the Hessian of the Lagrangian are mapped too. The Hessian is CasADi's exact
one: block-sparse, each step coupling only q_n, q_{n+1} and the controls
acting at step n, so IPOPT's sparse factorisation sees a banded KKT system.

Select it with ``ocp.Ipopt(transcription="multiple_shooting")``. The initial
guess of the states is the rollout of u0, so the first iterate is feasible.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..objective import applied_forces, control_forces, objective_of_states
from .nlp import NLP, control_bounds, force_limit_constraints

__all__ = ["transcribe", "expanded_step"]


def expanded_step(step: ca.Function) -> ca.Function:
    """The step as one SX Function if it can be expanded, else the step itself.

    SX evaluates (and differentiates to second order) much faster in CasADi's
    virtual machine; a step with an MX-only node (e.g. the sparse linear solve of
    the implicit cloth integrator) stays MX.
    """
    if step.is_a("SXFunction"):
        return step
    try:
        return step.expand()
    except RuntimeError:
        return step


def transcribe(problem, u0: np.ndarray) -> NLP:
    """The multiple-shooting NLP of ``problem`` (see the module docstring).

    Parameters
    ----------
    problem : an :class:`ocp.KeyframeProblem` (compiled or not; the NLP is built
        from its step Function; only the initial rollout uses ``problem.functions``).
    u0 : (n_controls,) initial controls; the states start at their rollout.

    Returns
    -------
    An :class:`ocp.transcription.NLP`: w = [u; vec(Q)], Q = [q_1 … q_N]
    (n_state, N); g = [vec(defects); force limits]; lbg = ubg = 0 on the defects.
    """
    model, N = problem.model, problem.n_steps
    ns = model.n_state
    u = ca.MX.sym("u", problem.n_controls)
    Q = ca.MX.sym("Q", ns, N)
    p = ca.MX.sym("p", problem.layout.size)
    q0 = p[problem.layout.q0]
    F = control_forces(problem, u)                               # (n*d, N): column n is C_n u
    forces = applied_forces(problem, u, F)                       # ... + e_n
    Q_all = ca.horzcat(q0, Q)                                    # (n_state, N+1)
    f_all = expanded_step(problem.step_function).map(N)          # q_{n+1} = f(q_n, C_n u), all n at once
    defects = Q - f_all(Q_all[:, :N], forces)
    phi = objective_of_states(problem, Q_all, u, p, F)
    g_force, lbg_force, ubg_force = force_limit_constraints(problem, u)
    w = ca.vertcat(u, ca.vec(Q))
    g = ca.vertcat(ca.vec(defects), g_force)
    # initial guess: the states of the rollout of u0 (a feasible start)
    u0 = np.asarray(u0, dtype=float).ravel()
    Q0 = np.asarray(problem.functions.simulate(u0, problem.parameters))[:, 1:]
    x0 = np.concatenate([u0, Q0.ravel(order="F")])
    n_u, n_def = problem.n_controls, ns * N
    lbx = np.full(x0.size, -np.inf)
    ubx = np.full(x0.size, np.inf)
    lbx[:n_u], ubx[:n_u] = control_bounds(problem)
    lbg = np.concatenate([np.zeros(n_def), lbg_force])
    ubg = np.concatenate([np.zeros(n_def), ubg_force])
    return NLP(nlp={"x": w, "p": p, "f": phi, "g": g}, x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg,
                       n_u=n_u, force_rows=slice(n_def, n_def + lbg_force.size), name="multiple_shooting")
