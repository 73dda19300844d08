"""Generated C for the rollout, φ and dφ/du: compiled, cached and loaded, or exported.

A :class:`ocp.KeyframeProblem` evaluates four CasADi Functions
(:class:`ocp.problem.ProblemFunctions`): the rollout ``simulate`` (u, p) -> Q,
the objective φ, ``objective_gradient`` (φ and dφ/du by the adjoint sweep) and
``keyframe_errors``. CasADi's ``CodeGenerator`` writes them as C, used two ways:

* :func:`compile_problem` (also ``problem.compile()`` and ``ocp.LBFGS(codegen=True)``)
  compiles the C with the system compiler into a shared library, caches it and
  returns ``problem.with_functions(...)`` evaluating through it; the Python
  API is unchanged (:mod:`ocp.codegen.compile`).
* :func:`export` (also ``export_c``) writes the same functions as a
  self-contained ``.c``/``.h`` pair with an example program, a data file, a
  Makefile and a README (:mod:`ocp.codegen.standalone`, templates in
  ``ocp/codegen/templates/``).

Every generated function takes (u, p): the controls u (n_controls,) and the
parameter vector p = [q_0, α, w_1…w_K, targets] of :mod:`ocp.objective`. So
x0, v0, α, weights and keyframe targets are inputs, never constants, and two
problems that differ only in them share one compiled library. What is baked
into the code is the structure: the model and its constants, n_steps, dt, the
keyframe steps and kinds, the particles they select, the control map.

The cache (:mod:`ocp.codegen.cache`) is keyed by the generated source, the
compiler, its flags and the host CPU, and lives in ``$OCP_CACHE_DIR`` or
``~/.cache/keyframe-ocp/codegen`` (``$XDG_CACHE_HOME`` honoured). An unchanged
problem never recompiles; a corrupt library is rebuilt; a missing compiler
warns once (:class:`CodegenWarning`) and falls back to CasADi's virtual machine.

``problem.compile(**options)`` is :func:`compile_problem`: importing this package
registers it with :func:`ocp.problem.register_compiler` (``import ocp`` always
does), so the problem layer below never imports codegen.
"""

from __future__ import annotations

from ..errors import CodegenWarning, CompileError
from ..problem import register_compiler
from . import cache
from .cache import CACHE_ENV, default_cache_dir
from .compile import DEFAULT_FLAGS, CompileInfo, compile_problem, generate_source
from .standalone import export

export_c = export  # the C export, named apart from ocp.export (animation files)

register_compiler(compile_problem)  # what problem.compile() runs

__all__ = [
    "CACHE_ENV",
    "DEFAULT_FLAGS",
    "CodegenWarning",
    "CompileError",
    "CompileInfo",
    "cache",
    "compile_problem",
    "default_cache_dir",
    "export",
    "export_c",
    "generate_source",
]
