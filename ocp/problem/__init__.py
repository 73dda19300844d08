"""The keyframe control problem: model, initial state, horizon, keyframes and α.

    minimise_u  φ(u, Q) = ½ Σ_{n=0}^{N} ‖W_n (q_n − q*_n)‖² + ½ α Σ_{n=0}^{N−1} ‖C_n u‖²
                          + ½ β Σ_{n=0}^{N−2} ‖C_{n+1} u − C_n u‖²
    subject to  q_{n+1} = f(q_n, C_n u),  q_0 = (x_0, v_0)

The states are eliminated by the rollout (:mod:`ocp.rollout`), so φ is a
function of u alone, and dφ/du comes from the adjoint method: one forward sweep
storing q_n, one backward sweep for q̂_n (:mod:`ocp.adjoint`).

A problem holds two sets of :class:`ProblemFunctions`: ``graph``, always the
interpreted CasADi graph (the transcriptions and exact Hessians are built from
it), and ``functions``, what evaluates — the same graph, or the compiled C that
:func:`ocp.codegen.compile_problem` loads (``problem.compile()``).

One concept per file:

* :mod:`.keyframe_problem`: :class:`KeyframeProblem`, its settings, ``replace``, the
  views ``with_functions`` and ``scaled``, the ``compile`` hook ocp.codegen fills.
* :mod:`.checks`: what the constructor validates (model, size, bounds, dt, exogenous forces).
* :mod:`.functions`: :class:`ProblemFunctions` and :func:`~.functions.build_functions`, the graph.
* :mod:`.evaluation`: the zero-copy callers each problem owns, and the evaluation methods.
* :mod:`.divergence`: whether, and from which step, a rollout diverged.
"""

from __future__ import annotations

from .checks import memory_estimate
from .divergence import rollout_divergence
from .functions import ProblemFunctions
from .keyframe_problem import KeyframeProblem, register_compiler

__all__ = ["KeyframeProblem", "ProblemFunctions", "memory_estimate", "register_compiler", "rollout_divergence"]
