"""Generated C for the rollout, φ and dφ/du: compiled, cached and loaded, or exported.

Two uses of CasADi's ``CodeGenerator`` on a :class:`ocp.KeyframeProblem`:

* :func:`compile_problem` (also ``problem.compile()`` and ``ocp.LBFGS(codegen=True)``)
  generates C for ``simulate``, ``objective``, ``objective_gradient`` and
  ``keyframe_errors`` (plus ``adj1_objective``, the reverse derivative IPOPT asks
  for), compiles it with the system C compiler into a shared library and loads
  it with ``casadi.external``. The result is a copy of the problem whose
  ``functions`` are the compiled ones; the Python API is unchanged.
* :func:`export` writes the same functions as a self-contained ``.c``/``.h`` pair
  with an example program, a data file, a Makefile and a README.

Every generated function takes (u, p): the controls u (n_controls,) and the
parameter vector p = [q_0, α, w_1…w_K, targets] of :mod:`ocp.objective`. So
x0, v0, α, weights and keyframe targets are inputs, never constants, and two
problems that differ only in them share one compiled library. What is baked
into the code is the structure: the model and its constants, n_steps, dt, the
keyframe steps and kinds, the particles they select, the control map.

The cache (:mod:`ocp._cache`) is keyed by the generated source, the compiler,
its flags and the host CPU, and lives in ``$OCP_CACHE_DIR`` or
``~/.cache/keyframe-ocp/codegen`` (``$XDG_CACHE_HOME`` honoured). An unchanged
problem never recompiles; a corrupt library is rebuilt; a missing compiler
warns once (:class:`CodegenWarning`) and falls back to CasADi's virtual machine.
"""

from __future__ import annotations

import copy
import re
import shlex
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from . import cache as _cache
from .cache import CACHE_ENV, CodegenWarning, CompileError, default_cache_dir

__all__ = [
    "CACHE_ENV",
    "DEFAULT_FLAGS",
    "CodegenWarning",
    "CompileError",
    "CompileInfo",
    "compile_problem",
    "default_cache_dir",
    "export",
    "generate_source",
]

#: Optimisation flags used unless ``flags`` is given (measurements in benchmarks/README.md).
#: ``-fno-semantic-interposition`` lets the compiler inline CasADi's small helpers
#: (``casadi_sq``, ``casadi_fmax``, …), which are exported symbols of the shared
#: library and were otherwise called through the PLT from every kernel evaluation:
#: 1.5× faster simulation of a 100-agent flock. ``-O3`` adds ~10 % over ``-O2``.
#: Neither reorders floating-point arithmetic, so results stay bit-identical to
#: the virtual machine. ``-march=native`` gained < 5 % and, without
#: ``-ffp-contract=off``, contracts a*b+c into FMAs (~1e-12 relative changes);
#: ``-ffast-math`` breaks the round-off equality and is never used.
DEFAULT_FLAGS: tuple[str, ...] = ("-O3", "-fno-semantic-interposition")
_LINK_FLAGS = ("-fPIC", "-shared")
_FUNCTIONS = ("simulate", "objective", "objective_gradient", "keyframe_errors")
_LIBRARY = "keyframe_ocp"  # CodeGenerator name: prefix of the library's exported helper symbols
_CG_OPTIONS = {"with_header": False, "main": False, "casadi_real": "double", "verbose": False}
_UNSUPPORTED = re.compile(r"^\s*#error\s+(.*)$", re.MULTILINE)  # CasADi's marker for parts it cannot generate


@dataclass(frozen=True)
class CompileInfo:
    """How a problem's functions are evaluated (``problem.compile_info``).

    compiled : True if the functions run as compiled C, False if this is the
        virtual-machine fallback (see ``reason``).
    library : path of the loaded shared library, or None.
    key : cache key (32 hex digits), or None.
    compiler : argv of the C compiler, or None.
    flags : the compiler flags used (optimisation flags, then ``-fPIC -shared``).
    cache_hit : True if the library came from the cache (the compiler did not run).
    persistent : False if the cache folder was unusable and a temporary folder was used.
    source_bytes : size of the generated C source [bytes].
    time_generate : seconds spent generating the C source.
    time_compile : seconds spent in the compiler (0 on a cache hit).
    time_load : seconds spent verifying and loading the library.
    reason : why the problem is not compiled ("" if it is).
    """

    compiled: bool
    library: Path | None = None
    key: str | None = None
    compiler: tuple[str, ...] | None = None
    flags: tuple[str, ...] = ()
    cache_hit: bool = False
    persistent: bool = True
    source_bytes: int = 0
    time_generate: float = 0.0
    time_compile: float = 0.0
    time_load: float = 0.0
    reason: str = ""


# ---------------------------------------------------------------------------- source
def _functions_to_generate(problem) -> list[ca.Function]:
    fns = [problem.functions[name] for name in _FUNCTIONS]
    # IPOPT differentiates φ through the external call; casadi.external finds
    # "adj1_objective" in the same library and uses it as φ's reverse derivative.
    fns.append(problem.functions["objective"].reverse(1))
    return fns


def generate_source(problem) -> str:
    """The C source (str) that :func:`compile_problem` compiles for ``problem``.

    Deterministic: the same problem structure gives the same text, whatever its
    parameters (x0, v0, α, weights, targets).
    """
    problem = _interpreted(problem)
    cg = ca.CodeGenerator(_LIBRARY, dict(_CG_OPTIONS))
    for f in _functions_to_generate(problem):
        cg.add(f)
    return cg.dump()


def _interpreted(problem):
    return getattr(problem, "interpreted", problem)


def _flags(flags) -> tuple[str, ...]:
    if flags is None:
        flags = DEFAULT_FLAGS
    elif isinstance(flags, str):
        flags = shlex.split(flags)
    flags = tuple(flags)
    if not all(isinstance(f, str) for f in flags):
        raise TypeError(f"flags must be a string or a sequence of strings, got {flags!r}")
    return tuple(f for f in flags if f not in _LINK_FLAGS) + _LINK_FLAGS


def _with_functions(problem, functions: dict, info: CompileInfo):
    """A shallow copy of ``problem`` evaluating through ``functions``."""
    out = copy.copy(problem)
    out.functions = {**problem.functions, **functions}
    symbols = dict(problem.symbols)
    if info.compiled:
        u, p = symbols["u"], symbols["p"]
        symbols["phi"] = functions["objective"](u, p)
        symbols["Q"] = functions["simulate"](u, p)
    out.symbols = symbols
    out.interpreted = problem
    out.compile_info = info
    return out


# ---------------------------------------------------------------------------- compile
def compile_problem(problem, *, compiler=None, flags=None, cache_dir=None):
    """``problem`` with its functions evaluated by generated, compiled C.

    Parameters
    ----------
    problem : an :class:`ocp.KeyframeProblem`. A compiled one is returned as it
        is when no option is given (so ``ocp.solve(compiled, LBFGS(codegen=True))``
        keeps its flags), else recompiled from its interpreted original.
    compiler : C compiler command, a string ("gcc", "ccache gcc") or an argv
        list; default ``$CC``, else the first of cc, gcc, clang on PATH.
    flags : optimisation flags, a string or a sequence (default
        :data:`DEFAULT_FLAGS`, ``-O3 -fno-semantic-interposition``); ``-fPIC -shared``
        are always added.
        ``-march=native`` is safe to cache: the key includes the host CPU.
    cache_dir : cache folder (default ``$OCP_CACHE_DIR``, else
        ``~/.cache/keyframe-ocp/codegen``). If it cannot be written, a warning
        is given and a temporary folder is used for this process.

    Returns
    -------
    A shallow copy of the problem whose ``functions`` ("simulate", "objective",
    "objective_gradient", "keyframe_errors", same inputs and outputs) are loaded
    from the compiled library, whose ``symbols["phi"]`` and ``symbols["Q"]``
    call them (so IPOPT uses them too), with ``interpreted`` (the original
    problem) and ``compile_info`` (a :class:`CompileInfo`). ``replace()`` on it
    returns an ordinary, interpreted problem; compile that again (a cache hit if
    only parameters changed).

    If no C compiler is found, one :class:`CodegenWarning` is given and the copy
    evaluates with CasADi's virtual machine (``compile_info.compiled`` False).
    A compiler that fails on the source raises :class:`CompileError`.
    """
    if compiler is None and flags is None and cache_dir is None and hasattr(problem, "compile_info"):
        return problem  # already compiled (or already fallen back): keep the user's choice of options
    base = _interpreted(problem)
    for attr in ("functions", "symbols"):
        if not hasattr(base, attr):
            raise TypeError(f"compile_problem needs an ocp.KeyframeProblem, got {type(problem).__name__}")
    flags = _flags(flags)
    argv, found = _cache.find_compiler(compiler)
    if argv is None:
        reason = found
        warnings.warn(f"{reason}; code generation falls back to CasADi's virtual machine (correct, but "
                      "slower). Install a C compiler or point CC at one, e.g. CC=gcc.",
                      CodegenWarning, stacklevel=2)
        return _with_functions(base, {}, CompileInfo(compiled=False, flags=flags, reason=reason))

    t0 = time.perf_counter()
    try:
        source = generate_source(base)
    except RuntimeError as exc:  # e.g. a casadi.Callback inside the model has no C code
        source, unsupported = "", str(exc).strip().splitlines()[-1]
    else:
        unsupported = "; ".join(sorted(set(_UNSUPPORTED.findall(source))))
    time_generate = time.perf_counter() - t0
    if unsupported:
        reason = f"CasADi cannot generate C for part of this problem ({unsupported})"
        warnings.warn(f"{reason}; code generation falls back to CasADi's virtual machine. For a cloth, "
                      "use linear_solver='ldl' or 'qr', which can be generated.", CodegenWarning, stacklevel=2)
        return _with_functions(base, {}, CompileInfo(compiled=False, flags=flags, reason=reason,
                                                     time_generate=time_generate))
    folder, persistent = _cache.usable_dir(cache_dir)
    key = _cache.make_key(source, _cache.compiler_identity(tuple(argv)), flags, _cache.cpu_identity())
    entry = _cache.Entry(folder, key)

    t1 = time.perf_counter()
    functions = _load(entry)
    hit, time_compile = functions is not None, 0.0
    if not hit:
        meta = {"compiler": argv, "flags": list(flags), "casadi": ca.__version__,
                "cpu": _cache.cpu_identity().splitlines()[:3], "problem": repr(base),
                "source_bytes": len(source.encode())}
        time_compile = entry.build(source, argv, flags, meta)
        t1 = time.perf_counter()
        for attempt in range(5):  # another process may be mid-way through the same build
            functions = _load(entry)
            if functions is not None:
                break
            time.sleep(0.05 * (attempt + 1))
        if functions is None:
            raise CompileError(f"the library {entry.library} was built but does not match its sidecar "
                               f"{entry.sidecar.name}; another process keeps replacing it. Remove the "
                               f"files kf-{key}.* from {folder} and try again.")
    info = CompileInfo(compiled=True, library=entry.library, key=key, compiler=tuple(argv), flags=flags,
                       cache_hit=hit, persistent=persistent, source_bytes=len(source.encode()),
                       time_generate=time_generate, time_compile=time_compile,
                       time_load=time.perf_counter() - t1)
    return _with_functions(base, functions, info)


def _load(entry: _cache.Entry) -> dict | None:
    """The verified library's functions, or None if it is missing, stale or corrupt."""
    if not entry.verified():
        return None
    try:
        return {name: ca.external(name, str(entry.library)) for name in _FUNCTIONS}
    except RuntimeError:
        return None


# ---------------------------------------------------------------------------- export
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def _renamed(f: ca.Function, name: str) -> ca.Function:
    """``f`` under another name, its graph inlined (so no extra call layer)."""
    args = f.mx_in()
    return ca.Function(name, args, f.call(args, True, False), f.name_in(), f.name_out())


def _writable_folder(folder) -> Path:
    path = Path(folder).expanduser()
    if path.exists() and not path.is_dir():
        raise ValueError(f"export folder {str(path)!r} exists and is not a folder; give a folder path")
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".keyframe-ocp-probe"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ValueError(f"cannot write to the export folder {str(path)!r}: {exc.strerror or exc}; "
                         "give a writable folder") from None
    return path


def export(problem, folder, u=None, *, name: str = "keyframe") -> dict[str, Path]:
    """Write standalone C for ``problem`` into ``folder`` (created if needed).

    Files (``<name>`` defaults to "keyframe"; existing files of these names are overwritten):

    * ``<name>.c``, ``<name>.h`` — self-contained C (only ``math.h``), with
      ``<name>_simulate(u, p) -> Q``, ``<name>_objective(u, p) -> phi``,
      ``<name>_objective_gradient(u, p) -> (phi, grad)`` and
      ``<name>_keyframe_errors(Q, p) -> errors`` in CasADi's calling convention.
    * ``main.c`` — an example that reads u and p from the data file, calls the
      rollout and objective+gradient and prints φ, a few entries of dφ/du and
      the final state of particle 0, as ``name = value`` lines.
    * ``<name>_data.txt`` — "n_controls n_parameters" on the first line, then
      u (n_controls values) and p (n_parameters values), one per line, exact
      (17 significant digits).
    * ``Makefile`` and ``README.md`` — how to build and run it; the README lists
      this problem's sizes and parameter layout.

    Parameters
    ----------
    problem : an :class:`ocp.KeyframeProblem` (compiled or not).
    folder : output folder.
    u : controls written to the data file, shaped ``problem.u_shape`` or flat
        (default zeros).
    name : C identifier prefixing the files and every exported symbol.

    Returns
    -------
    dict of file role ("source", "header", "main", "data", "makefile", "readme") to path.
    """
    problem = _interpreted(problem)
    if not isinstance(name, str) or not _IDENTIFIER.match(name):
        raise ValueError(f"name must be a C identifier (letters, digits, _; not starting with a digit), got {name!r}")
    if not isinstance(folder, (str, Path)):
        raise TypeError(f"folder must be a path (str or pathlib.Path), got {type(folder).__name__}")
    u = problem.flat_u(u)
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": True, "main": False, "casadi_real": "double",
                                        "verbose": False})
    for fname in _FUNCTIONS:
        cg.add(_renamed(problem.functions[fname], f"{name}_{fname}"))
    unsupported = sorted(set(_UNSUPPORTED.findall(cg.dump())))
    if unsupported:
        raise ValueError(f"CasADi cannot generate C for part of this problem ({'; '.join(unsupported)}); the "
                         "export would not compile. For a cloth, use linear_solver='ldl' or 'qr'.")
    path = _writable_folder(folder)
    cg.generate(str(path) + "/")
    files = {"source": path / f"{name}.c", "header": path / f"{name}.h", "main": path / "main.c",
             "data": path / f"{name}_data.txt", "makefile": path / "Makefile", "readme": path / "README.md"}
    p = np.asarray(problem.parameters, float)
    lines = [f"{u.size} {p.size}"] + [repr(float(x)) for x in u] + [repr(float(x)) for x in p]
    files["data"].write_text("\n".join(lines) + "\n")
    files["main"].write_text(_MAIN_C.replace("@NAME@", name))
    files["makefile"].write_text(_MAKEFILE.replace("@NAME@", name))
    files["readme"].write_text(_readme(problem, name))
    return files


def _readme(problem, name: str) -> str:
    m, L = problem.model, problem.layout
    rows = [f"| q_0 = [x_0; v_0] | {L.q0.start} | {L.n_state} |",
            f"| α | {L.alpha} | 1 |",
            f"| weights w_1…w_K | {L.weights.start} | {L.n_keyframes} |"]
    for k, kf in enumerate(problem.keyframes):
        s = L.target(k)
        rows.append(f"| target of keyframe {k + 1} ({type(kf).__name__}, step {kf.step}) | {s.start} | "
                    f"{s.stop - s.start} |")
    return _README.format(
        name=name, problem=repr(problem), n_controls=problem.n_controls, n_p=L.size, n_state=L.n_state,
        n_steps=problem.n_steps, n_cols=problem.n_steps + 1, u_shape=" × ".join(map(str, problem.u_shape)),
        n_particles=m.n_particles, dim=m.dim, n_keyframes=L.n_keyframes, layout="\n".join(rows),
        casadi=ca.__version__)


_MAIN_C = r"""/* Example: evaluate the exported keyframe problem once and print the results.
 *
 * Build: cc -O2 -o example main.c @NAME@.c -lm       Run: ./example [@NAME@_data.txt]
 *
 * The data file holds "n_controls n_parameters", then u and p, one value per line.
 * Every function uses CasADi's calling convention: arrays of input and output
 * pointers plus integer and real work arrays sized by <function>_work().
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "@NAME@.h"

typedef int (*eval_t)(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
typedef int (*work_t)(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw, casadi_int *sz_w);

/* Call one generated function on n_in inputs and n_out outputs; 0 on success. */
static int call(eval_t eval, work_t work, int (*checkout)(void), void (*release)(int),
                const casadi_real **in, int n_in, casadi_real **out, int n_out) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i;
  int mem, flag;
  const casadi_real **arg;
  casadi_real **res, *w;
  casadi_int *iw;
  if (work(&sz_arg, &sz_res, &sz_iw, &sz_w)) return 1;
  arg = malloc((sz_arg > 0 ? sz_arg : 1) * sizeof *arg);
  res = malloc((sz_res > 0 ? sz_res : 1) * sizeof *res);
  iw = malloc((sz_iw > 0 ? sz_iw : 1) * sizeof *iw);
  w = malloc((sz_w > 0 ? sz_w : 1) * sizeof *w);
  if (!arg || !res || !iw || !w) return 1;
  for (i = 0; i < sz_arg; ++i) arg[i] = i < n_in ? in[i] : 0;
  for (i = 0; i < sz_res; ++i) res[i] = i < n_out ? out[i] : 0;
  mem = checkout();
  flag = eval(arg, res, iw, w, mem);
  release(mem);
  free(arg); free(res); free(iw); free(w);
  return flag;
}

#define CALL(f, in, n_in, out, n_out) \
  call(f, f##_work, f##_checkout, f##_release, in, n_in, out, n_out)

int main(int argc, char **argv) {
  const char *data = argc > 1 ? argv[1] : "@NAME@_data.txt";
  FILE *fh = fopen(data, "r");
  long n_u, n_p, i;
  casadi_int n_state, n_cols;
  casadi_real *u, *p, *grad, *Q, phi = 0, norm = 0;
  if (!fh) { fprintf(stderr, "cannot open %s\n", data); return 1; }
  if (fscanf(fh, "%ld %ld", &n_u, &n_p) != 2) { fprintf(stderr, "bad header in %s\n", data); return 1; }
  if (n_u != @NAME@_objective_gradient_sparsity_in(0)[0] || n_p != @NAME@_objective_gradient_sparsity_in(1)[0]) {
    fprintf(stderr, "%s holds %ld controls and %ld parameters; this code expects %lld and %lld\n", data, n_u,
            n_p, (long long) @NAME@_objective_gradient_sparsity_in(0)[0],
            (long long) @NAME@_objective_gradient_sparsity_in(1)[0]);
    return 1;
  }
  u = malloc(n_u * sizeof *u);
  p = malloc(n_p * sizeof *p);
  grad = malloc(n_u * sizeof *grad);
  n_state = @NAME@_simulate_sparsity_out(0)[0];
  n_cols = @NAME@_simulate_sparsity_out(0)[1];
  Q = malloc(n_state * n_cols * sizeof *Q);
  if (!u || !p || !grad || !Q) { fprintf(stderr, "out of memory\n"); return 1; }
  for (i = 0; i < n_u; ++i) if (fscanf(fh, "%lf", &u[i]) != 1) { fprintf(stderr, "short data\n"); return 1; }
  for (i = 0; i < n_p; ++i) if (fscanf(fh, "%lf", &p[i]) != 1) { fprintf(stderr, "short data\n"); return 1; }
  fclose(fh);

  {  /* rollout: Q = [q_0 ... q_N], (n_state, N+1), column-major */
    const casadi_real *in[2] = {u, p};
    casadi_real *out[1] = {Q};
    if (CALL(@NAME@_simulate, in, 2, out, 1)) { fprintf(stderr, "simulate failed\n"); return 1; }
  }
  {  /* objective and gradient in one forward and one backward sweep */
    const casadi_real *in[2] = {u, p};
    casadi_real *out[2] = {&phi, grad};
    if (CALL(@NAME@_objective_gradient, in, 2, out, 2)) { fprintf(stderr, "objective_gradient failed\n"); return 1; }
  }
  for (i = 0; i < n_u; ++i) norm += grad[i] * grad[i];
  printf("n_controls = %ld\n", n_u);
  printf("n_parameters = %ld\n", n_p);
  printf("objective = %.17g\n", phi);
  for (i = 0; i < 3 && i < n_u; ++i) printf("gradient[%ld] = %.17g\n", i, grad[i]);
  printf("gradient[%ld] = %.17g\n", n_u - 1, grad[n_u - 1]);
  printf("gradient_norm = %.17g\n", sqrt(norm));
  printf("final_x0 = %.17g\n", Q[n_state * (n_cols - 1)]);
  free(u); free(p); free(grad); free(Q);
  return 0;
}
"""

_MAKEFILE = """# Build the example program (and a shared library) from the exported C.
CFLAGS ?= -O2

example: main.c @NAME@.c @NAME@.h
\t$(CC) $(CFLAGS) -o $@ main.c @NAME@.c -lm

lib@NAME@.so: @NAME@.c @NAME@.h
\t$(CC) $(CFLAGS) -fPIC -shared -o $@ @NAME@.c -lm

run: example
\t./example @NAME@_data.txt

clean:
\trm -f example lib@NAME@.so

.PHONY: run clean
"""

_README = """# Standalone C export of a keyframe control problem

Generated by `ocp.codegen.export` (CasADi {casadi}) for

    {problem}

| file | content |
|---|---|
| `{name}.c`, `{name}.h` | the rollout, the objective φ and its gradient dφ/du (the adjoint sweep), self-contained C (needs only `math.h`) |
| `main.c` | an example that reads u and p, calls the rollout and φ + dφ/du, prints the results |
| `{name}_data.txt` | `n_controls n_parameters`, then u, then p, one value per line |
| `Makefile` | `make` builds `example`, `make lib{name}.so` a shared library, `make run` runs the example |

## Build and run

    cc -O2 -o example main.c {name}.c -lm
    ./example {name}_data.txt

or `make run`. The program prints `name = value` lines: the objective, a few
gradient entries, the gradient's 2-norm and the final x-coordinate of particle 0.

## Functions

CasADi's calling convention: `int f(const casadi_real** arg, casadi_real** res,
casadi_int* iw, casadi_real* w, int mem)` returns 0 on success; size the work
arrays with `f_work(&sz_arg, &sz_res, &sz_iw, &sz_w)` and take `mem` from
`f_checkout()` (give it back with `f_release(mem)`). See `main.c`.

| function | inputs | outputs |
|---|---|---|
| `{name}_simulate` | u ({n_controls}), p ({n_p}) | Q ({n_state} × {n_cols}): q_0 … q_N, column-major |
| `{name}_objective` | u, p | φ (1) |
| `{name}_objective_gradient` | u, p | φ (1), dφ/du ({n_controls}) |
| `{name}_keyframe_errors` | Q ({n_state} × {n_cols}), p | RMS error of each keyframe ({n_keyframes}) |

u is the control array of shape {u_shape} (n_steps, n_particles, dim) in C
(row-major) order: the force [N] on particle i along axis j at step n is
`u[(n * {n_particles} + i) * {dim} + j]`. A state q_n is
`[x_n; v_n]`, positions [m] then velocities [m/s], particle-major.

## Parameters p

x0, v0, α, the keyframe weights and targets are inputs, not constants: change
them in p (or in the data file) without regenerating or recompiling.

| entry | offset | length |
|---|---|---|
{layout}

The model, n_steps = {n_steps}, dt, the keyframe steps and kinds and the
particles they select are compiled in; export again to change them.
"""
