"""The adjoint method: the backward sweep that gives dφ/du.

With states q_0 … q_N from a forward rollout (all stored), the adjoint states are

    q̂_N = (∂φ/∂q_N)ᵀ
    q̂_i = (∂f_i/∂q_i)ᵀ q̂_{i+1} + (∂φ/∂q_i)ᵀ          i = N−1, …, 1

and the gradient is

    dφ/du = Σ_{i=0}^{N−1} (∂f_i/∂u_i)ᵀ q̂_{i+1} + ∂φ/∂u

where (∂f/∂q)ᵀ q̂ and (∂f/∂u)ᵀ q̂ are vector–Jacobian products of one step,
never Jacobian matrices. For a control map u ↦ C_n u the last line is pulled
back through C (a linear map, so by its transpose).

Two implementations of the same recursion:

* :func:`reverse_sweep`, the one the solvers run. It is the reverse derivative
  of the rollout (:func:`ocp.rollout.build_rollout` registers it with CasADi as
  ``adj1_rollout``), a CasADi Function evaluated at the *stored* states, in
  blocks of ``base`` steps so that its graph and its generated C stay small.
  Left to itself, CasADi's reverse mode of the nested ``mapaccum`` would re-run
  the forward sweep inside every loop level to recover the states; this sweep
  reads them from the forward pass instead.
* :func:`adjoint_gradient`, a step-by-step numpy reference, written for reading
  and for the tests, which check that both agree to round-off.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .objective import applied_forces, objective_of_states

__all__ = ["adjoint_gradient", "reverse_sweep", "segment_reverse"]


# ---------------------------------------------------------------------------- the sweep the solvers run
def _sweep_block(vjp: ca.Function, n_state: int, n_force: int, length: int, name: str) -> ca.Function:
    """Backward sweep over ``length`` steps.

    ``(q_prev (n_state,), Q (n_state, L), U (n_force, L), A (n_state, L), lam (n_state,))
    -> (lam_out (n_state,), adj_U (n_force, L))``: the states before the L steps
    are [q_prev, Q[:, :-1]], the states after them Q; A holds the objective's
    adjoint seeds (∂φ/∂q)ᵀ of those states and lam the adjoint q̂ flowing in from the end.
    """
    q_prev = ca.MX.sym("q_prev", n_state)
    Q, U, A = ca.MX.sym("Q", n_state, length), ca.MX.sym("U", n_force, length), ca.MX.sym("A", n_state, length)
    lam = ca.MX.sym("lam", n_state)
    q_after = ca.horzsplit(Q)          # zero-copy column views in the generated code
    q_before = [q_prev] + q_after[:-1]
    us, seeds = ca.horzsplit(U), ca.horzsplit(A)
    adj_u = [None] * length
    out = lam
    for k in reversed(range(length)):
        out, adj_u[k] = vjp(q_before[k], us[k], q_after[k], out + seeds[k])
    return ca.Function(name, [q_prev, Q, U, A, lam], [out, ca.horzcat(*adj_u)],
                       ["q_prev", "Q", "U", "A", "lam"], ["lam_out", "adj_U"])


def reverse_sweep(step: ca.Function, n_steps: int, base: int, names: tuple) -> ca.Function:
    """``adj1_rollout(q0, U, out_Q, adj_Q) -> (adj_q0, adj_U)``: the reverse derivative of the rollout.

    step : the one-step Function f(q, u) -> q_next (one output).
    n_steps : N.
    base : steps per block (the rollout's ``mapaccum`` base).
    names : (input names, output names) of the Function, as CasADi's reverse-mode
        naming rules want them for the rollout's inputs and output.

    Inputs: q0 (n_state,), U (n_force, N), out_Q = [q_1 … q_N] (n_state, N) the
    stored states, adj_Q (n_state, N) the seeds (∂φ/∂q_n)ᵀ. Outputs: q̂_0
    (n_state,) and (∂φ/∂u_n)ᵀ for every n (n_force, N).
    """
    n_state, n_force = step.nnz_in(0), step.nnz_in(1)
    vjp = step.reverse(1)
    q0, U = ca.MX.sym("q0", n_state), ca.MX.sym("U", n_force, n_steps)
    Q, A = ca.MX.sym("out_Q", n_state, n_steps), ca.MX.sym("adj_Q", n_state, n_steps)
    length = min(base, n_steps)
    full = _sweep_block(vjp, n_state, n_force, length, "rollout_adjoint_block")
    n_full, rest = divmod(n_steps, length)
    offsets = [k * length for k in range(n_full + 1)] + ([n_steps] if rest else [])
    Qb, Ub, Ab = (ca.horzsplit(M, offsets) for M in (Q, U, A))
    lam = ca.MX.zeros(n_state, 1)
    adj_u = [None] * len(Qb)
    for b in reversed(range(len(Qb))):
        q_prev = q0 if b == 0 else Qb[b - 1][:, -1]
        block = full if Qb[b].size2() == length else _sweep_block(
            vjp, n_state, n_force, Qb[b].size2(), "rollout_adjoint_tail")
        lam, adj_u[b] = block(q_prev, Qb[b], Ub[b], Ab[b], lam)
    return ca.Function("adj1_rollout", [q0, U, Q, A], [lam, ca.horzcat(*adj_u)], *names)


def segment_reverse(step: ca.Function, length: int, base: int, names: tuple) -> ca.Function:
    """The reverse derivative of one checkpointed segment, recomputing its states.

    ``adj1_segment_L(q_a (n_state,), U (n_force, L), q_b, adj_q_b) -> (adj_q_a, adj_U)``
    for the segment q_a -> q_b of L steps (:func:`ocp.rollout.checkpointed_states`).
    Only q_a was stored by the forward sweep: the L states of the segment are
    recomputed here by the same ``mapaccum`` as the forward sweep (so they are
    the very same numbers), then :func:`reverse_sweep` runs over them with
    the seed adj_q_b at the segment's end and zero seeds inside it (the
    objective only reads states at segment boundaries). So a backward sweep
    holds one segment's states at a time: two-level checkpointing.
    """
    n_state, n_force = step.nnz_in(0), step.nnz_in(1)
    q_a, U = ca.MX.sym("q_a", n_state), ca.MX.sym("U", n_force, length)
    q_b, adj_b = ca.MX.sym("q_b", n_state), ca.MX.sym("adj_q_b", n_state)
    states = step.mapaccum("segment_recompute", length, {"base": base})(q_a, U)
    seeds = adj_b if length == 1 else ca.horzcat(ca.MX.zeros(n_state, length - 1), adj_b)
    sweep = reverse_sweep(step, length, base, (["q0", "U", "out_Q", "adj_Q"], ["adj_q0", "adj_U"]))
    adj_a, adj_U = sweep(q_a, U, states, seeds)
    return ca.Function(f"adj1_segment_{length}", [q_a, U, q_b, adj_b], [adj_a, adj_U], *names)


# ---------------------------------------------------------------------------- the reference
def adjoint_gradient(problem, u) -> tuple[np.ndarray, np.ndarray]:
    """dφ/du by the explicit sweep of the module docstring, and the adjoint states.

    Parameters
    ----------
    problem : an :class:`ocp.KeyframeProblem`.
    u : controls, shaped ``problem.u_shape`` or flat (n_controls,).

    Returns
    -------
    grad : dφ/du shaped like ``problem.u_shape``.
    q_hat : (n_steps+1, n_state) adjoint states q̂_0 … q̂_N.
    """
    model, N = problem.model, problem.n_steps
    n_state = model.n_state
    u = problem.flat_u(u)
    p = problem.parameters
    Q = problem.simulate(u).q.T                                       # forward sweep, every state stored
    # the forces C_n u + e_n, and the pull-back of force adjoints through C
    us = ca.MX.sym("u", problem.n_controls)
    forces = applied_forces(problem, us)
    lam_f = ca.MX.sym("lam", forces.size1(), N)
    U = np.asarray(ca.Function("forces", [us], [forces])(u))          # (n*d, N)
    pull = ca.Function("pull", [us, lam_f], [ca.jtimes(forces, us, lam_f, True)])
    # ∂φ/∂q_n for every n, and ∂φ/∂u of the explicit effort term
    Qs, ps = ca.MX.sym("Q", n_state, N + 1), ca.MX.sym("p", p.size)
    phi = objective_of_states(problem, Qs, us, ps)
    dphi = ca.Function("dphi", [Qs, us, ps], [ca.gradient(phi, Qs), ca.gradient(phi, us)])
    dphi_dQ, dphi_du = (np.asarray(a) for a in dphi(Q, u, p))
    # one step's vector–Jacobian products
    q, un, lam = ca.MX.sym("q", n_state), ca.MX.sym("u_n", U.shape[0]), ca.MX.sym("lam", n_state)
    out = problem.step_function(q, un)
    vjp = ca.Function("vjp", [q, un, lam], [ca.jtimes(out, q, lam, True), ca.jtimes(out, un, lam, True)])
    # backward sweep
    q_hat = np.zeros((N + 1, n_state))
    q_hat[N] = dphi_dQ[:, N]
    grad_forces = np.zeros(U.shape)
    for i in range(N - 1, -1, -1):
        jq, ju = vjp(Q[:, i], U[:, i], q_hat[i + 1])
        grad_forces[:, i] = np.asarray(ju).ravel()
        q_hat[i] = np.asarray(jq).ravel() + dphi_dQ[:, i]
    grad = np.asarray(pull(u, grad_forces)).ravel() + dphi_du.ravel()
    return grad.reshape(problem.u_shape), q_hat
