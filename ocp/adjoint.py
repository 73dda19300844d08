"""The adjoint method written out: an explicit backward sweep, as a readable reference.

The solvers never use this module; they take dφ/du from CasADi's reverse-mode AD
through the mapaccum rollout, which performs the same computation. The tests
check that both agree to round-off.

With states q_0 … q_N from a forward rollout (all stored), the adjoint states are

    q̂_N = (∂φ/∂q_N)ᵀ
    q̂_i = (∂f_i/∂q_i)ᵀ q̂_{i+1} + (∂φ/∂q_i)ᵀ          i = N−1, …, 1

and the gradient is

    dφ/du = Σ_{i=0}^{N−1} (∂f_i/∂u_i)ᵀ q̂_{i+1} + ∂φ/∂u

where the products (∂f/∂q)ᵀ q̂ and (∂f/∂u)ᵀ q̂ are vector–Jacobian products of
one step, never Jacobian matrices. For a control map u ↦ C_n u the last line is
pulled back through C (a linear map, so by its transpose).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .objective import objective

__all__ = ["adjoint_gradient"]


def adjoint_gradient(problem, u) -> tuple[np.ndarray, np.ndarray]:
    """dφ/du by the explicit sweep, and the adjoint states.

    Returns
    -------
    grad : dφ/du shaped like ``problem.u_shape``.
    q_hat : (n_steps+1, n_state) adjoint states q̂_0 … q̂_N.
    """
    model, N = problem.model, problem.n_steps
    n, d = model.n_particles, model.dim
    u = problem.flat_u(u)
    p = problem.parameters
    # forward sweep, storing every state
    Q = problem.simulate(u).q.T                                       # (n_state, N+1)
    # forces u_n = C_n u and the pull-back through C
    us = ca.MX.sym("u", problem.n_controls)
    lam_f = ca.MX.sym("lam", n * d, N)
    forces = problem.controls.forces(us, N, n, d)
    F = ca.Function("forces", [us], [forces])
    pull = ca.Function("pull", [us, lam_f], [ca.jtimes(forces, us, lam_f, True)])
    U = np.asarray(F(u))                                              # (n*d, N)
    if problem.exogenous is not None:                                 # e_n, e.g. a flock's wander
        U = U + problem.exogenous
    # ∂φ/∂q_n for every n, and ∂φ/∂u of the explicit effort term
    Qs = ca.MX.sym("Q", model.n_state, N + 1)
    ps = ca.MX.sym("p", p.size)
    phi_q = objective(Qs, problem.controls.effort(us, N, n, d), ps, problem.layout, problem.keyframes, model)
    dphi = ca.Function("dphi", [Qs, us, ps], [ca.gradient(phi_q, Qs), ca.gradient(phi_q, us)])
    dphi_dQ, dphi_du = (np.asarray(a) for a in dphi(Q, u, p))
    # one step's vector–Jacobian products
    q = ca.MX.sym("q", model.n_state)
    un = ca.MX.sym("u_n", n * d)
    lam = ca.MX.sym("lam", model.n_state)
    out = problem.step(q, un)
    vjp = ca.Function("vjp", [q, un, lam], [ca.jtimes(out, q, lam, True), ca.jtimes(out, un, lam, True)])
    # backward sweep
    q_hat = np.zeros((N + 1, model.n_state))
    q_hat[N] = dphi_dQ[:, N]
    grad_forces = np.zeros((n * d, N))
    for i in range(N - 1, -1, -1):
        jq, ju = vjp(Q[:, i], U[:, i], q_hat[i + 1])
        grad_forces[:, i] = np.asarray(ju).ravel()
        q_hat[i] = np.asarray(jq).ravel() + dphi_dQ[:, i]
    grad = np.asarray(pull(u, grad_forces)).ravel() + dphi_du.ravel()
    return grad.reshape(problem.u_shape), q_hat
