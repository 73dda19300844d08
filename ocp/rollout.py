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

import os

import casadi as ca
import numpy as np

from . import _checks
from .adjoint import reverse_sweep, segment_reverse

__all__ = ["STORED_WORK_FACTOR", "StoredColumns", "build_rollout", "build_segment", "build_segmented_rollout",
           "check_step", "checkpoint_setting", "checkpointed_states", "segment_bounds", "segments_wanted",
           "single_output", "stored_sweep_bytes"]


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


# ---------------------------------------------------------------------------- checkpointed rollout
def segment_bounds(n_steps: int, checkpoints: int, keep=()) -> list[int]:
    """Segment boundaries 0 = b_0 < b_1 < … = N: ``checkpoints`` segments of ~N/K steps,
    split further at every step in ``keep`` (the keyframe steps, so the objective
    reads only stored states)."""
    length = -(-n_steps // checkpoints)
    return sorted(set(range(0, n_steps, length)) | {int(s) for s in keep if 0 < s < n_steps} | {n_steps})


def build_segment(step: ca.Function, length: int, base: int = 10) -> ca.Function:
    """``segment_L(q_a (n_state,), U (n_force, L)) -> q_b (n_state,)``: L steps, only the last state out.

    Its reverse derivative (CasADi ``cache`` option, ``adj1_segment_L``) is
    :func:`ocp.adjoint.segment_reverse`, which recomputes the L states.
    """
    step = single_output(step)
    n_state, n_force = step.nnz_in(0), step.nnz_in(1)
    q_a, U = ca.MX.sym("q_a", n_state), ca.MX.sym("U", n_force, length)
    states = step.mapaccum("segment_forward", length, {"base": base})(q_a, U)
    names = (["q_a", "U", "out_q_b", "adj_q_b"], ["adj_q_a", "adj_U"])
    name = f"segment_{length}"
    return ca.Function(name, [q_a, U], [states[:, -1]], ["q_a", "U"], ["q_b"],
                       {"never_inline": True,
                        "cache": {f"adj1_{name}": segment_reverse(step, length, base, names)}})


def checkpointed_states(step: ca.Function, q0, U, bounds: list[int], base: int = 10) -> dict:
    """The states at the segment boundaries, {b_k: q_{b_k} (MX)}, from a chain of segment calls.

    U : MX (n_force, N), column n acting at step n. Only these K+1 states are
    stored by the forward sweep; each backward segment recomputes its own.
    """
    segments: dict[int, ca.Function] = {}
    pieces = ca.horzsplit(U, bounds)
    states, q = {bounds[0]: q0}, q0
    for a, b, Uk in zip(bounds[:-1], bounds[1:], pieces):
        if b - a not in segments:
            segments[b - a] = build_segment(step, b - a, base)
        q = states[b] = segments[b - a](q, Uk)
    return states


def build_segmented_rollout(step: ca.Function, bounds: list[int], base: int = 10) -> ca.Function:
    """The rollout ``(q0, U) -> [q_1 … q_N]`` as one ``mapaccum`` per segment of ``bounds``.

    The same steps in the same order as :func:`build_rollout` (the same numbers),
    but built from segment-length loops: CasADi's ``mapaccum`` takes time
    proportional to N to build, and a checkpointed problem needs only these.
    Used for ``simulate``; the gradient goes through :func:`checkpointed_states`.
    """
    step = single_output(step)
    n_state, n_force, n_steps = step.nnz_in(0), step.nnz_in(1), bounds[-1]
    loops: dict[int, ca.Function] = {}
    q0, U = ca.MX.sym(step.name_in(0), n_state), ca.MX.sym(step.name_in(1), n_force, n_steps)
    q, pieces = q0, []
    for a, b, Uk in zip(bounds[:-1], bounds[1:], ca.horzsplit(U, bounds)):
        if b - a not in loops:
            loops[b - a] = step.mapaccum(f"rollout_forward_{b - a}", b - a, {"base": base})
        pieces.append(loops[b - a](q, Uk))
        q = pieces[-1][:, -1]
    return ca.Function("rollout", [q0, U], [ca.horzcat(*pieces)], [step.name_in(0), step.name_in(1)],
                       [step.name_out(0)], {"never_inline": True})


class StoredColumns:
    """Q_all[:, n] for the stored states {n: q_n} of a checkpointed sweep (what keyframe costs read)."""

    def __init__(self, states: dict):
        self.states = states

    def __getitem__(self, key):
        """``[:, n]`` gives q_n (n_state, 1); ``[:, [n_1, n_2, …]]`` their columns side by side
        (n_state, len) — what keyframes packed into one mapped cost read."""
        rows, n = key
        steps = list(n) if isinstance(n, (list, tuple, np.ndarray)) else [n]
        if rows != slice(None) or not steps or any(not isinstance(s, (int, np.integer)) or int(s) not in self.states
                                                   for s in steps):
            raise IndexError(f"only whole stored states q_n, n in {sorted(self.states)}, can be read")
        if isinstance(n, (list, tuple, np.ndarray)):
            return ca.horzcat(*(self.states[int(s)] for s in steps))
        return self.states[int(n)]


def checkpoint_setting(checkpoints, memory_budget, n_steps: int):
    """Validated (checkpoints, memory_budget): checkpoints None, "auto" or an int in 0..N."""
    if memory_budget is None:
        memory_budget = _default_memory_budget()
    memory_budget = _checks.real("memory_budget", memory_budget, positive=True)
    if checkpoints is None or (isinstance(checkpoints, str) and checkpoints == "auto"):
        return checkpoints, memory_budget
    if isinstance(checkpoints, str):
        raise ValueError(f"checkpoints must be None, 'auto' or a number of segments 1..n_steps, got {checkpoints!r}")
    k = _checks.integer("checkpoints", checkpoints, minimum=0)
    if k > n_steps:
        raise ValueError(f"checkpoints = {k} exceeds n_steps = {n_steps}; give at most one segment per step")
    return k, memory_budget


def _default_memory_budget() -> float:
    """A quarter of the machine's physical memory [bytes] (4 GiB where it cannot be read)."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") / 4
    except (ValueError, OSError, AttributeError):
        return 4.0 * 2**30


#: Work of the stored sweep's compiled gradient per byte of stored trajectory: measured
#: 8.9–10.8 (benchmarks/results.md, CasADi's sz_w), rounded up.
STORED_WORK_FACTOR = 12


def stored_sweep_bytes(n_state: int, n_steps: int) -> int:
    """Estimated work [bytes] of the stored sweep's gradient: STORED_WORK_FACTOR × (N+1)·n_state·8."""
    return STORED_WORK_FACTOR * (n_steps + 1) * n_state * 8


def segments_wanted(checkpoints, budget: float, n_state: int, n_steps: int) -> int:
    """0 for the stored sweep, else the number of segments K of the checkpointed one.

    "auto" decides from :func:`stored_sweep_bytes` (an estimate, so that a
    problem too large for the stored sweep never builds it).
    """
    if checkpoints == "auto":
        return 0 if stored_sweep_bytes(n_state, n_steps) <= budget else int(np.ceil(np.sqrt(n_steps)))
    return int(checkpoints or 0)
