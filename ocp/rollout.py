"""The rollout: the one-step map f chained over the horizon with ``Function.mapaccum``.

For a step f(q, u) -> q_next the rollout is

    R(q_0, U) = [q_1, …, q_N]       U = [u_0, …, u_{N−1}]   (n_state, N)

built as ``f.mapaccum(N, {"base": base})``: a tower of nested loops of at most
``base`` unrolled steps each, so the graph (and its reverse-mode adjoint, the
backward sweep of the adjoint method) stays small for any N. The whole horizon
is never expanded into one SX expression.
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


def build_rollout(step: ca.Function, n_steps: int, base: int = 10) -> ca.Function:
    """``rollout(q0 (n_state,), U (n_force, N)) -> Q (n_state, N)``, states 1..N."""
    return step.mapaccum("rollout", n_steps, {"base": base})
