"""The rollout: the one-step map f chained over the horizon.

For a step f(q, u) -> q_next the rollout is

    R(q_0, U) = [q_1, …, q_N]       U = [u_0, …, u_{N−1}]   (n_state, N)

The forward sweep is ``f.mapaccum(N, {"base": base})``: a tower of nested
loops of at most ``base`` unrolled steps each, so the graph stays small for
any N. The whole horizon is never expanded into one SX expression.

The reverse derivative of R is the backward sweep of the adjoint method,
:func:`ocp.adjoint.reverse_sweep`, registered with CasADi through the ``cache``
option as ``adj1_rollout``: it reads the states the forward sweep stored.
Its own derivatives (for exact Hessians) are CasADi's AD of that sweep:
correct, just not tuned.
"""

from __future__ import annotations

import casadi as ca

from .adjoint import reverse_sweep

__all__ = ["build_rollout", "check_step", "single_output"]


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


def single_output(step: ca.Function) -> ca.Function:
    """The step restricted to its first output q_next (the protocol ignores further outputs)."""
    if step.n_out() == 1:
        return step
    q, u = ca.MX.sym("q", step.sparsity_in(0)), ca.MX.sym("u", step.sparsity_in(1))
    return ca.Function("f", [q, u], [step(q, u)[0]], ["q", "u"], ["q_next"])


def build_rollout(step: ca.Function, n_steps: int, base: int = 10) -> ca.Function:
    """``rollout(q0 (n_state,), U (n_force, N)) -> Q (n_state, N)``, states 1..N.

    A ``mapaccum`` of the step, wrapped in a Function (never inlined, so its
    call node stays in the caller's graph) whose reverse derivative is
    :func:`ocp.adjoint.reverse_sweep`.
    """
    step = single_output(step)
    n_state, n_force = step.nnz_in(0), step.nnz_in(1)
    i0, i1, o0 = step.name_in(0), step.name_in(1), step.name_out(0)
    names = ([i0, i1, f"out_{o0}", f"adj_{o0}"], [f"adj_{i0}", f"adj_{i1}"])
    forward = step.mapaccum("rollout_forward", n_steps, {"base": base})
    q0, U = ca.MX.sym(i0, n_state), ca.MX.sym(i1, n_force, n_steps)
    return ca.Function("rollout", [q0, U], [forward(q0, U)], [i0, i1], [o0],
                       {"never_inline": True, "cache": {"adj1_rollout": reverse_sweep(step, n_steps, base, names)}})
