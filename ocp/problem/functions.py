"""The CasADi Functions of a problem (:class:`ProblemFunctions`) and their build from its settings.

:func:`build_functions` is the one place the graph is made: the model's step f,
the rollout (:mod:`ocp.rollout`; checkpointed segments when asked), φ of the
states (:mod:`ocp.objective`; its gradient is the adjoint sweep) and the keyframe
errors. Compiled C (:func:`ocp.codegen.compile_problem`) is another
:class:`ProblemFunctions` with the same inputs and outputs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import casadi as ca

from ..objective import applied_forces, control_forces, keyframe_costs, objective_of_states
from ..rollout import (
    StoredColumns,
    build_rollout,
    build_segmented_rollout,
    check_step,
    checkpointed_states,
    segment_bounds,
    segments_wanted,
    single_output,
)

__all__ = ["Built", "ProblemFunctions", "build_functions"]


@dataclass(frozen=True, eq=False)
class ProblemFunctions:
    """The CasADi Functions a problem evaluates, all of (u (n_controls,), p (n_p,)) unless stated.

    simulate : (u, p) -> Q (n_state, N+1), the states q_0 … q_N.
    objective : (u, p) -> φ (1,).
    objective_gradient : (u, p) -> (φ (1,), dφ/du (n_controls,)).
    keyframe_errors : (Q (n_state, N+1), p) -> (K,) RMS error of each keyframe [m or m/s].
    compile_info : None for the interpreted graph; an :class:`ocp.codegen.CompileInfo`
        for functions from :func:`ocp.codegen.compile_problem` (compiled C, or the
        graph itself when compilation fell back to the VM).
    """

    simulate: ca.Function
    objective: ca.Function
    objective_gradient: ca.Function
    keyframe_errors: ca.Function
    compile_info: object | None = None

    NAMES: ClassVar[tuple[str, ...]] = ("simulate", "objective", "objective_gradient", "keyframe_errors")


class Built(NamedTuple):
    """What :func:`build_functions` makes: the problem's attributes of the same names."""

    step_function: ca.Function   # f(q, u) -> q_next
    segments: list[int] | None   # checkpointed segment boundaries [0, b_1, …, N], or None (stored sweep)
    rollout: ca.Function         # (q0, U) -> [q_1 … q_N]
    graph: ProblemFunctions      # the interpreted graph


def build_functions(problem) -> Built:
    """The graph of a problem whose settings are made (model, n_steps, dt, keyframes, controls, layout, …).

    ``problem`` is read, never changed: :class:`ocp.KeyframeProblem` calls this
    while it is being made, before it holds the results.
    """
    model, N = problem.model, problem.n_steps
    step = model.step_function(problem.dt)
    check_step(step, model.n_state, model.n_particles * model.dim)
    step_function = single_output(step)
    n_segments = segments_wanted(problem.checkpoints, problem.memory_budget, model.n_state, N)
    segments = (segment_bounds(N, n_segments, [kf.step for kf in problem.keyframes])
                if n_segments else None)
    rollout = (build_rollout(step_function, N, problem.base) if segments is None
               else build_segmented_rollout(step_function, segments, problem.base))
    u = ca.MX.sym("u", problem.n_controls)
    p = ca.MX.sym("p", problem.layout.size)
    q0 = p[problem.layout.q0]
    F = control_forces(problem, u)
    applied = applied_forces(problem, u, F)
    Q_all = ca.horzcat(q0, rollout(q0, applied))
    if segments is None:
        phi = objective_of_states(problem, Q_all, u, p, F)
    else:       # the gradient's forward sweep keeps only the segment-end states
        states = checkpointed_states(step_function, q0, applied, segments, problem.base)
        phi = objective_of_states(problem, StoredColumns(states), u, p, F)
    Qs = ca.MX.sym("Q", model.n_state, N + 1)
    counts = ca.DM([kf.count(model) for kf in problem.keyframes])
    errors = ca.sqrt(keyframe_costs(Qs, p, problem.layout, problem.keyframes, model, method="error_cost") / counts)
    graph = ProblemFunctions(
        simulate=ca.Function("simulate", [u, p], [Q_all], ["u", "p"], ["Q"]),
        objective=ca.Function("objective", [u, p], [phi], ["u", "p"], ["phi"]),
        objective_gradient=ca.Function("objective_gradient", [u, p], [phi, ca.gradient(phi, u)],
                                       ["u", "p"], ["phi", "grad"]),
        keyframe_errors=ca.Function("keyframe_errors", [Qs, p], [errors], ["Q", "p"], ["errors"]))
    return Built(step_function, segments, rollout, graph)
