"""The rollout: the one-step map f chained over the horizon, with its adjoint sweep.

For a step f(q, u) -> q_next the rollout is

    R(q_0, U) = [q_1, …, q_N]       U = [u_0, …, u_{N−1}]   (n_state, N)

The forward sweep is ``f.mapaccum(N, {"base": base})``: a tower of nested
loops of at most ``base`` unrolled steps each, so the graph stays small for
any N. The whole horizon is never expanded into one SX expression.

The reverse derivative of R is given explicitly (CasADi's ``cache`` option
holds it as ``adj1_rollout``): it is the backward sweep of the adjoint method,

    q̂ ← Q̂[:, n] + q̂,   (q̂, û_n) ← ((∂f/∂q)ᵀ q̂, (∂f/∂u)ᵀ q̂) at (q_n, u_n),   n = N−1 … 0,

with the vector–Jacobian products of one step, ``f.reverse(1)``, evaluated at
the *stored* states q_n, which the caller passes in as the nominal output of
R. Left to itself, reverse-mode AD of the nested mapaccum would instead re-run
the forward sweep inside every loop level to recover the states (measured:
1.9 extra forward sweeps for N = 100 with base 10), which is what this saves.
The sweep is written as blocks of ``base`` steps (one Function, called once per
block), so its graph and generated code stay small too. Its own derivatives
(for exact Hessians) are CasADi's AD of this sweep: correct, just not tuned.
"""

from __future__ import annotations

import casadi as ca

__all__ = ["build_rollout", "check_step"]


def check_step(step: ca.Function, n_state: int, n_force: int) -> None:
    """Validate a model's step Function against the protocol of :mod:`models.protocol`."""
    if not isinstance(step, ca.Function):
        raise TypeError(f"model.step_function(dt) must return a casadi.Function, got {type(step).__name__}")
    if step.n_in() != 2 or step.n_out() < 1:
        raise ValueError(f"the step Function must map (q, u) -> q_next; it has {step.n_in()} inputs "
                         f"and {step.n_out()} outputs")
    want = [(n_state, 1), (n_force, 1)]
    got = [step.size_in(0), step.size_in(1)]
    if got != want or step.size_out(0) != (n_state, 1):
        raise ValueError(f"the step Function has input sizes {got} and output size {step.size_out(0)}; "
                         f"the model protocol needs q {want[0]}, u {want[1]} -> q_next {want[0]}")
    if step.has_free():
        raise ValueError(f"the step Function has free variables {step.get_free()}; every symbol "
                         "must be an input")


def _single_output(step: ca.Function) -> ca.Function:
    """The step restricted to its first output q_next (the protocol allows more)."""
    if step.n_out() == 1:
        return step
    q, u = ca.MX.sym("q", step.sparsity_in(0)), ca.MX.sym("u", step.sparsity_in(1))
    return ca.Function("f", [q, u], [step(q, u)[0]], ["q", "u"], ["q_next"])


def _adjoint_block(vjp: ca.Function, n_state: int, n_force: int, length: int, name: str) -> ca.Function:
    """Backward sweep over ``length`` steps.

    ``(q_prev (n_state,), Q (n_state, L), U (n_force, L), A (n_state, L), lam (n_state,))
    -> (lam_out (n_state,), adj_U (n_force, L))``: the states before the L steps
    are [q_prev, Q[:, :-1]], the states after them Q; A holds the objective's
    adjoint seeds of those states and lam the adjoint flowing in from the end.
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


def _adjoint_sweep(step: ca.Function, n_steps: int, base: int, names: tuple) -> ca.Function:
    """``adj1_rollout(q0, U, out_Q, adj_Q) -> (adj_q0, adj_U)``: the reverse derivative of R."""
    n_state, n_force = step.nnz_in(0), step.nnz_in(1)
    vjp = step.reverse(1)
    q0, U = ca.MX.sym("q0", n_state), ca.MX.sym("U", n_force, n_steps)
    Q, A = ca.MX.sym("out_Q", n_state, n_steps), ca.MX.sym("adj_Q", n_state, n_steps)
    length = min(base, n_steps)
    full = _adjoint_block(vjp, n_state, n_force, length, "rollout_adjoint_block")
    n_full, rest = divmod(n_steps, length)
    offsets = [k * length for k in range(n_full + 1)] + ([n_steps] if rest else [])
    Qb, Ub, Ab = (ca.horzsplit(M, offsets) for M in (Q, U, A))
    lam = ca.MX.zeros(n_state, 1)
    adj_u = [None] * len(Qb)
    for b in reversed(range(len(Qb))):
        q_prev = q0 if b == 0 else Qb[b - 1][:, -1]
        block = full if Qb[b].size2() == length else _adjoint_block(
            vjp, n_state, n_force, Qb[b].size2(), "rollout_adjoint_tail")
        lam, adj_u[b] = block(q_prev, Qb[b], Ub[b], Ab[b], lam)
    return ca.Function("adj1_rollout", [q0, U, Q, A], [lam, ca.horzcat(*adj_u)], *names)


def build_rollout(step: ca.Function, n_steps: int, base: int = 10) -> ca.Function:
    """``rollout(q0 (n_state,), U (n_force, N)) -> Q (n_state, N)``, states 1..N.

    A ``mapaccum`` of the step, wrapped in a Function (never inlined, so its
    call node stays in the caller's graph) whose reverse derivative is the
    explicit backward sweep of the module docstring.
    """
    step = _single_output(step)
    n_state, n_force = step.nnz_in(0), step.nnz_in(1)
    i0, i1, o0 = step.name_in(0), step.name_in(1), step.name_out(0)
    names = ([i0, i1, f"out_{o0}", f"adj_{o0}"], [f"adj_{i0}", f"adj_{i1}"])
    forward = step.mapaccum("rollout_forward", n_steps, {"base": base})
    q0, U = ca.MX.sym(i0, n_state), ca.MX.sym(i1, n_force, n_steps)
    return ca.Function("rollout", [q0, U], [forward(q0, U)], [i0, i1], [o0],
                       {"never_inline": True, "cache": {"adj1_rollout": _adjoint_sweep(step, n_steps, base, names)}})
