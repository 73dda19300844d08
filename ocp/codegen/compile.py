"""Compile a problem's functions to C, cache the library, load it back.

:func:`compile_problem` (also ``problem.compile()`` and ``ocp.LBFGS(codegen=True)``)
generates C for the four :class:`ocp.problem.ProblemFunctions` of
``problem.graph`` (plus ``adj1_objective``, the reverse derivative of φ that
IPOPT asks for), compiles it with the system C compiler into a shared library
kept in the cache (:mod:`ocp.codegen.cache`) and loads it with
``casadi.external``. The result is ``problem.with_functions(compiled)``: the
same problem, evaluating through the library.

Steps: :func:`_generate` (C source and the parts CasADi cannot generate),
:func:`_lookup_or_build` (a verified cache entry, else compile and load it),
:func:`_info` (the :class:`CompileInfo` record).
"""

from __future__ import annotations

import dataclasses
import re
import shlex
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import casadi as ca

from ..errors import CodegenWarning, CompileError
from ..problem import KeyframeProblem, ProblemFunctions
from . import cache, native

__all__ = ["DEFAULT_FLAGS", "CompileInfo", "compile_problem", "generate_source"]

#: Optimisation flags used unless ``flags`` is given. Neither reorders floating-point
#: arithmetic, so compiled results stay bit-identical to CasADi's virtual machine
#: (``-ffast-math`` would break that, and ``-march=native`` without
#: ``-ffp-contract=off`` contracts a*b+c into FMAs, changing round-off).
#: ``-fno-semantic-interposition`` lets the compiler inline CasADi's small helpers
#: (``casadi_sq``, ``casadi_fmax``, …), which are exported symbols of the shared
#: library and would otherwise be called through the PLT. Timings: benchmarks/README.md.
DEFAULT_FLAGS: tuple[str, ...] = ("-O3", "-fno-semantic-interposition")
_LINK_FLAGS = ("-fPIC", "-shared")
_LIBRARY = native.LIBRARY_NAME  # CodeGenerator name: prefix of the library's exported helper symbols
_UNSUPPORTED = re.compile(r"^\s*#error\s+(.*)$", re.MULTILINE)  # CasADi's marker for parts it cannot generate

# Another process may replace the library between our build and our load (it
# built the same entry at the same moment): try loading this many times, waiting
# _LOAD_BACKOFF * attempt seconds between tries.
#: Generated C larger than this warns that gcc may take minutes (668 KB took 83 s at -O3, 1.2 MB 226 s:
#: benchmarks/README.md); larger than SOURCE_FALLBACK_BYTES is not compiled (the VM evaluates it).
SOURCE_WARN_BYTES = 1 << 20
SOURCE_FALLBACK_BYTES = 4 << 20
_LOAD_ATTEMPTS = 5
_LOAD_BACKOFF = 0.05  # [s]


@dataclass(frozen=True)
class CompileInfo:
    """How a problem's functions are evaluated (``problem.compile_info``).

    compiled : True if the functions run as compiled C, False if this is the
        virtual-machine fallback (see ``reason``).
    library : path of the shared library in the cache (what is loaded is a verified private copy of it), or None.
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
    direct_calls : the functions called straight through ctypes with an untouched work vector
        (:mod:`ocp.codegen.native`); the others go through ``Function.buffer``.
    direct_call_reason : why a compiled function is not in ``direct_calls`` ("" if all are).
    native : name -> :class:`ocp.codegen.native.NativeFunction` of ``direct_calls``
        (what the problem's evaluation methods call; not part of the record's value).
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
    direct_calls: tuple[str, ...] = ()
    direct_call_reason: str = ""
    native: dict = field(default_factory=dict, repr=False, compare=False)


# ---------------------------------------------------------------------------- source
def code_generator(name: str, *, with_header: bool) -> ca.CodeGenerator:
    """CasADi's ``CodeGenerator`` with the options of both the compiled library and the export."""
    return ca.CodeGenerator(name, {"with_header": with_header, "main": False, "casadi_real": "double",
                                   "verbose": False})


#: [bytes] the most a generated function may keep in local arrays on the C stack. CasADi's
#: ``ldl`` puts its factor there (``casadi_real lt[nnz(L)]``: 7.4 MiB for a 50×50 cloth), which
#: crashes the process (SIGSEGV) beyond the thread's stack (8 MiB on Linux, less in threads).
STACK_LIMIT = 1 << 20
_STACK_ARRAYS = re.compile(r"^\s+casadi_real ((?:\w+\[\d+\](?:, )?)+);", re.M)
_ARRAY = re.compile(r"(\w+)\[(\d+)\]")


def stack_arrays(source: str) -> str:
    """The local ``casadi_real`` arrays of ``source`` over :data:`STACK_LIMIT` bytes ("" if none)."""
    found = []
    for decl in _STACK_ARRAYS.finditer(source):
        arrays = _ARRAY.findall(decl.group(1))
        size = 8 * sum(int(n) for _, n in arrays)
        if size > STACK_LIMIT:
            found.append(f"{size / 2**20:.1f} MiB of local arrays on the C stack "
                         f"({', '.join(f'{a}[{n}]' for a, n in arrays)}), over the {STACK_LIMIT >> 20} MiB limit")
    return "; ".join(sorted(set(found)))


def unsupported_parts(source: str) -> str:
    """The parts CasADi could not generate, from its ``#error`` lines, and local arrays too large
    for the C stack (:func:`stack_arrays`) ("; "-joined, "" if none)."""
    return "; ".join(sorted(set(_UNSUPPORTED.findall(source)))
                     + ([stack_arrays(source)] if stack_arrays(source) else []))


def _check_problem(problem, caller: str) -> None:
    if not isinstance(problem, KeyframeProblem):
        raise TypeError(f"{caller} needs an ocp.KeyframeProblem, got {type(problem).__name__}")


def _functions_to_generate(graph: ProblemFunctions) -> list[ca.Function]:
    fns = [graph.simulate, graph.objective, graph.objective_gradient, graph.keyframe_errors]
    # IPOPT differentiates φ through the external call; casadi.external finds
    # "adj1_objective" in the same library and uses it as φ's reverse derivative.
    fns.append(graph.objective.reverse(1))
    return fns


def _source(graph: ProblemFunctions) -> str:
    cg = code_generator(_LIBRARY, with_header=False)
    for f in _functions_to_generate(graph):
        cg.add(f)
    return cg.dump()


def generate_source(problem: KeyframeProblem) -> str:
    """The C source (str) that :func:`compile_problem` compiles for ``problem``.

    Generated from ``problem.graph`` (so a compiled problem gives its original's
    source). Deterministic: the same problem structure gives the same text,
    whatever its parameters (x0, v0, α, weights, targets).
    """
    _check_problem(problem, "generate_source")
    return _source(problem.graph)


def _generate(graph: ProblemFunctions) -> tuple[str, str]:
    """(C source, the parts CasADi cannot generate: "" if none)."""
    try:
        source = _source(graph)
    except RuntimeError as exc:  # e.g. a casadi.Callback inside the model has no C code
        return "", str(exc).strip().splitlines()[-1]
    return source, unsupported_parts(source)


def _flags(flags) -> tuple[str, ...]:
    if flags is None:
        flags = DEFAULT_FLAGS
    elif isinstance(flags, str):
        flags = shlex.split(flags)
    flags = tuple(flags)
    if not all(isinstance(f, str) for f in flags):
        raise TypeError(f"flags must be a string or a sequence of strings, got {flags!r}")
    return tuple(f for f in flags if f not in _LINK_FLAGS) + _LINK_FLAGS


# ---------------------------------------------------------------------------- compile
def compile_problem(problem: KeyframeProblem, *, compiler=None, flags=None, cache_dir=None) -> KeyframeProblem:
    """``problem`` with its functions evaluated by generated, compiled C.

    Parameters
    ----------
    problem : an :class:`ocp.KeyframeProblem`. One from ``compile()`` is returned
        as it is when no option is given (so ``ocp.solve(compiled, LBFGS(codegen=True))``
        keeps its flags), else compiled again from its ``graph``.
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
    ``problem.with_functions(f)``: a problem whose ``functions`` f (simulate,
    objective, objective_gradient, keyframe_errors: same inputs and outputs as
    ``problem.graph``) are loaded from the compiled library, with
    ``f.compile_info`` (also ``problem.compile_info``) a :class:`CompileInfo`.
    ``replace()`` on it returns an ordinary, interpreted problem; compile that
    again (a cache hit if only parameters changed).

    If no C compiler is found, or CasADi cannot generate C for part of the
    problem, one :class:`CodegenWarning` is given and the result evaluates
    ``problem.graph`` with CasADi's virtual machine (``compile_info.compiled``
    False). A compiler that fails on the source raises :class:`CompileError`.
    """
    _check_problem(problem, "compile_problem")
    if compiler is None and flags is None and cache_dir is None and problem.compile_info is not None:
        return problem  # already compiled (or already fallen back): keep the user's choice of options
    flags = _flags(flags)
    argv, found = cache.find_compiler(compiler)
    if argv is None:
        return _fallback(problem, CompileInfo(compiled=False, flags=flags, reason=found),
                         " (correct, but slower). Install a C compiler or point CC at one, e.g. CC=gcc.")

    t0 = time.perf_counter()
    source, unsupported = _generate(problem.graph)
    time_generate = time.perf_counter() - t0
    if unsupported:
        reason = f"CasADi cannot generate C for part of this problem ({unsupported})"
        return _fallback(problem, CompileInfo(compiled=False, flags=flags, reason=reason,
                                              time_generate=time_generate),
                         ". For a cloth, use linear_solver='cg' (the default) or 'qr', which can be generated "
                         "at any size.")

    size = len(source)
    if size > SOURCE_FALLBACK_BYTES:
        reason = (f"the generated C is {size / 2**20:.1f} MB, more than {SOURCE_FALLBACK_BYTES / 2**20:.0f} MB, "
                  "which gcc would take a very long time to compile")
        return _fallback(problem, CompileInfo(compiled=False, flags=flags, reason=reason, time_generate=time_generate),
                         ". Keyframes of one structure are packed into one term; many keyframes of different "
                         "structures, or codegen=False, avoid this.")
    if size > SOURCE_WARN_BYTES:
        warnings.warn(f"the generated C is {size / 2**20:.1f} MB; compiling it may take minutes (once: the "
                      "library is cached)", CodegenWarning, stacklevel=2)
    folder = cache.usable_dir(cache_dir)
    key = cache.make_key(source, cache.compiler_identity(tuple(argv)), flags, cache.cpu_identity())
    try:
        loaded = _lookup_or_build(folder, key, source, argv, flags, repr(problem))
    except cache.CompileTimeout as exc:
        return _fallback(problem, CompileInfo(compiled=False, flags=flags, reason=str(exc),
                                              time_generate=time_generate),
                         ". Raise the limit, or pass codegen=False to skip compiling.")
    info = _info(loaded, argv, flags, source, time_generate)
    return problem.with_functions(ProblemFunctions(**loaded.functions, compile_info=info))


def _fallback(problem: KeyframeProblem, info: CompileInfo, advice: str) -> KeyframeProblem:
    """Warn that ``info.reason`` keeps the problem on the VM; the problem evaluating its graph, with ``info``."""
    warnings.warn(f"{info.reason}; code generation falls back to CasADi's virtual machine{advice}",
                  CodegenWarning, stacklevel=3)
    return problem.with_functions(dataclasses.replace(problem.graph, compile_info=info))


class _Loaded(NamedTuple):
    """What :func:`_lookup_or_build` found or built."""

    entry: cache.Entry
    functions: dict[str, ca.Function]  # ProblemFunctions.NAMES -> casadi.external
    copy: Path  # the verified private copy of the library that was loaded
    cache_hit: bool
    persistent: bool  # the entry is in the cache folder (not a private temporary one)
    time_compile: float  # [s], 0 on a hit
    time_load: float  # [s]


def _lookup_or_build(folder: cache.CacheDir, key: str, source: str, argv: list[str], flags: tuple[str, ...],
                     description: str) -> _Loaded:
    """Load the verified library of entry ``key``; if there is none, compile it first.

    A folder that is read-only, or an entry whose files cannot be written (one is
    a folder, say), makes the build go to the private temporary folder, with a
    warning. Raises :class:`CompileError` if the compiler fails (CompileTimeout
    if it runs out of time), or if the library it built keeps failing verification
    (another process replacing it).
    """
    t0 = time.perf_counter()
    entry = cache.Entry(folder.path, key)
    found = _load(entry)
    if found is not None:
        return _Loaded(entry, *found, True, folder.persistent, 0.0, time.perf_counter() - t0)
    meta = {"compiler": argv, "flags": list(flags), "casadi": ca.__version__,
            "cpu": cache.cpu_identity().splitlines()[:3], "problem": description,
            "source_bytes": len(source.encode())}
    persistent = folder.persistent
    if not folder.writable:
        warnings.warn(f"the code generation cache folder {str(folder.path)!r} is read-only; its entries are "
                      "used, but this new one is compiled into a temporary folder for this process only",
                      CodegenWarning, stacklevel=4)
        entry, persistent = cache.Entry(cache.private_dir(), key), False
    try:
        time_compile = entry.build(source, argv, flags, meta)
    except OSError as exc:
        warnings.warn(f"the code generation cache entry {entry.folder / entry.library.stem}.* cannot be "
                      f"written ({exc.strerror or exc}); compiling into a temporary folder for this process only",
                      CodegenWarning, stacklevel=4)
        entry, persistent = cache.Entry(cache.private_dir(), key), False
        time_compile = entry.build(source, argv, flags, meta)
    t1 = time.perf_counter()
    for attempt in range(1, _LOAD_ATTEMPTS + 1):
        found = _load(entry)
        if found is not None:
            return _Loaded(entry, *found, False, persistent, time_compile, time.perf_counter() - t1)
        if attempt < _LOAD_ATTEMPTS:
            time.sleep(_LOAD_BACKOFF * attempt)
    if entry.load_error:  # verified, but not a library CasADi can load
        raise CompileError(f"the C compiler {argv[0]!r} produced {entry.library}, which is not a loadable "
                           f"library ({entry.load_error}). Check the compiler and flags, or pass codegen=False.")
    raise CompileError(f"the library {entry.library} was built but does not match its sidecar "
                       f"{entry.sidecar.name}; another process keeps replacing it. Remove the "
                       f"files kf-{entry.key}.* from {entry.folder} and try again.")


def _load(entry: cache.Entry) -> tuple[dict[str, ca.Function], Path] | None:
    """(The verified library's functions by name, the private copy loaded), or None if it is missing,
    stale, corrupt or untrusted.

    What is loaded is a private copy whose hash was checked (:meth:`cache.Entry.verified_copy`),
    never the cache file itself, so the file cannot be swapped between the check and the load.
    """
    copy = entry.verified_copy(cache.private_dir())
    if copy is None:
        return None
    try:
        return {name: ca.external(name, str(copy)) for name in ProblemFunctions.NAMES}, copy
    except RuntimeError as exc:
        entry.load_error = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        return None


def _info(loaded: _Loaded, argv: list[str], flags: tuple[str, ...], source: str,
          time_generate: float) -> CompileInfo:
    direct, why_not = native.bind_all(loaded.copy, loaded.functions)
    return CompileInfo(compiled=True, library=loaded.entry.library, key=loaded.entry.key, compiler=tuple(argv),
                       flags=flags, cache_hit=loaded.cache_hit, persistent=loaded.persistent,
                       source_bytes=len(source.encode()), time_generate=time_generate,
                       time_compile=loaded.time_compile, time_load=loaded.time_load,
                       direct_calls=tuple(direct), direct_call_reason=why_not, native=direct)
