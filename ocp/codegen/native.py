"""Direct calls of the generated C: ctypes on the loaded library, a work vector of untouched pages.

Why. CasADi's own callers (``Function.buffer``, a plain call of a
``casadi.external``) allocate the Function's whole work vector of ``sz_w``
doubles and zero-fill it. For the gradient that is 8.7–11.4 times the stored
trajectory T = (N+1)·n_state·8 bytes, most of it slots for splits and
reshapes that the generated code never writes: the pages the C actually
writes are 4.9–5.2 T (benchmarks/README.md, "Peak memory"). Called here, the
generated entry point ``NAME(arg, res, iw, w, mem)`` gets a work vector mapped
with ``mmap`` and never written by the caller, so only the pages the C writes
become resident; it is kept and reused across calls.

The numbers are those of ``Function.buffer``, bit for bit: the same machine
code runs on the same inputs. That holds because the generated code never reads
a work-vector entry it has not written in the same call (checked by the tests
with a work vector filled with NaN between calls), so the zero-fill bought
nothing.

What is checked before the first call (:func:`bind`), against the
``casadi.Function`` the symbol replaces: the symbols exist (``NAME``,
``NAME_work``, ``NAME_n_in/out``, ``NAME_sparsity_in/out``), the library's
``casadi_int`` and ``casadi_real`` are 8 bytes, the numbers of inputs and
outputs agree, every input and output is dense with the same shape, and the
work sizes are sane. Any mismatch gives no direct call and a reason (the
caller then uses ``Function.buffer``; ``CompileInfo.direct_call_reason``).
Before every call (:meth:`NativeFunction.run`) each input and output must be a
C-contiguous float64 array of exactly its number of entries, so a wrong
argument is a ValueError, never a read or write out of bounds.

The library is the verified private copy that :mod:`ocp.codegen.compile`
already loaded with ``casadi.external``; ``ctypes.CDLL`` on the same path
shares that mapping (``dlopen`` counts references), so no second copy of the
code is loaded and nothing new is trusted.
"""

from __future__ import annotations

import ctypes
import mmap
import threading
import weakref
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = ["LIBRARY_NAME", "NativeFunction", "Workspace", "bind", "bind_all"]

#: The CodeGenerator name of the compiled library (:mod:`ocp.codegen.compile`): its helper
#: symbols are ``keyframe_ocp_casadi_int_size`` and so on.
LIBRARY_NAME = "keyframe_ocp"

_INT = ctypes.c_longlong                 # casadi_int of the generated code ("long long int")
_PTRS = ctypes.POINTER(ctypes.c_void_p)
#: entries of a work vector the check refuses as implausible (2^40 doubles = 8 TiB)
_MAX_WORK = 1 << 40


class Workspace:
    """The scratch memory of one call in flight: pointer arrays, iw and the work vector w.

    arg, res : ctypes arrays of ``sz_arg`` / ``sz_res`` pointers (the first n_in / n_out
        are the inputs / outputs; the generated code uses the rest for nested calls).
    iw : (sz_iw,) int64, zeroed (small).
    w : (sz_w,) float64 view of an anonymous ``mmap`` that the caller never writes: its pages
        become resident only where the generated code writes (no huge pages, so one written
        double costs one 4 KiB page, not 2 MiB).
    """

    def __init__(self, sz_arg: int, sz_res: int, sz_iw: int, sz_w: int):
        self.sizes = (sz_arg, sz_res, sz_iw, sz_w)
        self.arg = (ctypes.c_void_p * max(sz_arg, 1))()
        self.res = (ctypes.c_void_p * max(sz_res, 1))()
        self.iw = np.zeros(max(sz_iw, 1), dtype=np.int64)
        try:
            self._map = mmap.mmap(-1, 8 * max(sz_w, 1), flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
        except AttributeError:                   # no POSIX flags (Windows): anonymous memory all the same
            self._map = mmap.mmap(-1, 8 * max(sz_w, 1))
        if hasattr(mmap, "MADV_NOHUGEPAGE"):
            self._map.madvise(mmap.MADV_NOHUGEPAGE)
        self.w = np.frombuffer(self._map, dtype=np.float64)
        self.busy = threading.Lock()             # held by the one call in flight (NativeFunction.run)


class NativeFunction:
    """One generated entry point ``NAME(arg, res, iw, w, mem)`` of a loaded library, checked.

    fn : the ``casadi.Function`` (``casadi.external`` of the same symbol) it replaces;
        ``run`` gives its numbers bit for bit.
    nnz_in, nnz_out : entries of each (dense) input and output, column-major.
    sz_arg, sz_res, sz_iw, sz_w : the work sizes the library reports (``NAME_work``).
    Made by :func:`bind` only; thread-safe as long as each call in flight has its own
    :class:`Workspace` (``BufferedFunction`` in ``ocp/_buffers.py`` sees to that).
    """

    def __init__(self, lib: ctypes.CDLL, name: str, fn: ca.Function, sizes: tuple[int, int, int, int],
                 origin: tuple[str, str]):
        self.fn, self.name, self._lib = fn, name, lib
        self._origin = origin                    # (library path, helper-symbol prefix): what bind() read
        self.nnz_in = [fn.nnz_in(i) for i in range(fn.n_in())]
        self.nnz_out = [fn.nnz_out(i) for i in range(fn.n_out())]
        self.sz_arg, self.sz_res, self.sz_iw, self.sz_w = sizes
        self._eval = getattr(lib, name)
        self._eval.argtypes = [_PTRS, _PTRS, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        self._eval.restype = ctypes.c_int
        self._checkout = _optional(lib, name + "_checkout", ctypes.c_int, [])
        self._release = _optional(lib, name + "_release", None, [ctypes.c_int])
        incref = _optional(lib, name + "_incref", None, [])
        decref = _optional(lib, name + "_decref", None, [])
        if incref is not None:
            incref()
        if decref is not None:
            weakref.finalize(self, decref)

    def __reduce__(self):
        """Pickled as what it was bound from; unpickling binds the same library again (with the
        same checks), so a pickled compiled problem keeps its direct calls."""
        library, prefix = self._origin
        return _rebind, (library, self.name, self.fn, prefix)

    def workspace(self) -> Workspace:
        """A fresh :class:`Workspace` of this function's sizes (w mapped, not touched)."""
        return Workspace(self.sz_arg, self.sz_res, self.sz_iw, self.sz_w)

    def run(self, ws: Workspace, ins, outs) -> None:
        """Evaluate on ``ins`` into ``outs`` (lists of C-contiguous float64 arrays of ``nnz_in`` /
        ``nnz_out`` entries), using ``ws`` (one of this function's :meth:`workspace`). Raises
        TypeError / ValueError on a wrong argument (before any call), RuntimeError if the
        generated code returns a non-zero status."""
        if not isinstance(ws, Workspace) or ws.sizes != (self.sz_arg, self.sz_res, self.sz_iw, self.sz_w):
            raise ValueError(f"the workspace was not made for {self.name}: use its workspace()")
        if len(ins) != len(self.nnz_in) or len(outs) != len(self.nnz_out):
            raise ValueError(f"{self.name} takes {len(self.nnz_in)} inputs and {len(self.nnz_out)} outputs, "
                             f"got {len(ins)} and {len(outs)}")
        for i, (a, n) in enumerate(zip(ins, self.nnz_in)):
            _check_array(a, n, f"input {i} of {self.name}", writable=False)
        for i, (o, n) in enumerate(zip(outs, self.nnz_out)):
            _check_array(o, n, f"output {i} of {self.name}", writable=True)
        # the C call releases the GIL: a workspace shared by two calls in flight would have its
        # pointers and work vector overwritten mid-call, so a busy one is refused, never shared
        if not ws.busy.acquire(blocking=False):
            raise RuntimeError(f"this workspace of {self.name} is in use by another call; give each "
                               "concurrent call its own (NativeFunction.workspace())")
        try:
            for i, a in enumerate(ins):
                ws.arg[i] = a.ctypes.data
            for i, o in enumerate(outs):
                ws.res[i] = o.ctypes.data
            mem = self._checkout() if self._checkout is not None else 0
            if mem < 0:
                raise RuntimeError(f"{self.name}_checkout found no free memory object (status {mem})")
            try:
                status = self._eval(ws.arg, ws.res, ws.iw.ctypes.data, ws.w.ctypes.data, mem)
            finally:
                if self._release is not None:
                    self._release(mem)
        finally:
            ws.busy.release()
        if status:
            raise RuntimeError(f"the generated function {self.name} failed (status {status})")


def _check_array(a, n: int, what: str, writable: bool) -> None:
    if not isinstance(a, np.ndarray) or a.dtype != np.float64:
        raise TypeError(f"{what} must be a float64 numpy array, got {getattr(a, 'dtype', type(a).__name__)}")
    if a.size != n or not a.flags.c_contiguous:
        raise ValueError(f"{what} must be a C-contiguous array of {n} entries, got {a.size} "
                         f"({'contiguous' if a.flags.c_contiguous else 'not contiguous'})")
    if writable and not a.flags.writeable:
        raise ValueError(f"{what} must be writable")


def _optional(lib: ctypes.CDLL, symbol: str, restype, argtypes):
    try:
        f = getattr(lib, symbol)
    except AttributeError:
        return None
    f.restype, f.argtypes = restype, argtypes
    return f


# ---------------------------------------------------------------------------- checks
def _symbol(lib: ctypes.CDLL, symbol: str, restype, argtypes):
    f = _optional(lib, symbol, restype, argtypes)
    if f is None:
        raise _Mismatch(f"the library has no symbol {symbol}")
    return f


class _Mismatch(Exception):
    """Why a symbol cannot be called directly."""


def _sparsity(getter, i: int, fn_sp: ca.Sparsity, what: str) -> None:
    """The library's compressed sparsity of ``what`` must be dense (rows, cols, 1) and equal ``fn_sp``."""
    s = getter(i)
    if not s:
        raise _Mismatch(f"{what}: the library gives no sparsity")
    rows, cols, flag = s[0], s[1], s[2]
    if flag != 1:
        raise _Mismatch(f"{what} is sparse in the library; direct calls need dense inputs and outputs")
    if not fn_sp.is_dense() or (rows, cols) != (fn_sp.size1(), fn_sp.size2()):
        raise _Mismatch(f"{what} is {rows}×{cols} dense in the library, {fn_sp.size1()}×{fn_sp.size2()} "
                        f"({'dense' if fn_sp.is_dense() else 'sparse'}) in the Function")


def _check(lib: ctypes.CDLL, name: str, fn: ca.Function, prefix: str) -> tuple[int, int, int, int]:
    """The work sizes of symbol ``name``, after checking it against ``fn``; raises _Mismatch."""
    for what in ("int", "real"):
        size = _symbol(lib, f"{prefix}casadi_{what}_size", ctypes.c_int, [])()
        if size != 8:
            raise _Mismatch(f"the library's casadi_{what} has {size} bytes, not 8")
    _symbol(lib, name, ctypes.c_int, None)
    n_in = _symbol(lib, name + "_n_in", _INT, [])()
    n_out = _symbol(lib, name + "_n_out", _INT, [])()
    if (n_in, n_out) != (fn.n_in(), fn.n_out()):
        raise _Mismatch(f"{name} has {n_in} inputs and {n_out} outputs in the library, "
                        f"{fn.n_in()} and {fn.n_out()} in the Function")
    sp_in = _symbol(lib, name + "_sparsity_in", ctypes.POINTER(_INT), [_INT])
    sp_out = _symbol(lib, name + "_sparsity_out", ctypes.POINTER(_INT), [_INT])
    for i in range(n_in):
        _sparsity(sp_in, i, fn.sparsity_in(i), f"{name} input {i} ({fn.name_in(i)})")
    for i in range(n_out):
        _sparsity(sp_out, i, fn.sparsity_out(i), f"{name} output {i} ({fn.name_out(i)})")
    sizes = [_INT(-1) for _ in range(4)]
    work = _symbol(lib, name + "_work", ctypes.c_int, [ctypes.POINTER(_INT)] * 4)
    if work(*(ctypes.byref(s) for s in sizes)):
        raise _Mismatch(f"{name}_work failed")
    sz_arg, sz_res, sz_iw, sz_w = (int(s.value) for s in sizes)
    if sz_arg < n_in or sz_res < n_out or min(sz_iw, sz_w) < 0 or max(sz_iw, sz_w) > _MAX_WORK:
        raise _Mismatch(f"{name}_work gives implausible sizes (arg {sz_arg}, res {sz_res}, iw {sz_iw}, w {sz_w})")
    return sz_arg, sz_res, sz_iw, sz_w


def bind(library: Path | str, name: str, fn: ca.Function,
         prefix: str = LIBRARY_NAME + "_") -> tuple[NativeFunction | None, str]:
    """(the direct caller of symbol ``name`` of ``library``, "") or (None, why not).

    library : path of the (verified, already loaded) shared library.
    fn : the ``casadi.Function`` the symbol replaces (its inputs, outputs and shapes are the reference).
    prefix : the CodeGenerator's name prefix of the library's helper symbols (``PREFIXcasadi_int_size``).
    """
    try:
        lib = ctypes.CDLL(str(library))
        return NativeFunction(lib, name, fn, _check(lib, name, fn, prefix), (str(library), prefix)), ""
    except _Mismatch as exc:
        return None, str(exc)
    except OSError as exc:
        return None, f"the library cannot be opened by ctypes ({exc})"


def _rebind(library: str, name: str, fn: ca.Function, prefix: str) -> NativeFunction:
    """:func:`bind` for unpickling: the caller, or a RuntimeError saying why it cannot be bound."""
    found, reason = bind(library, name, fn, prefix)
    if found is None:
        raise RuntimeError(f"cannot bind {name} of {library} again: {reason}")
    return found


def bind_all(library: Path | str, functions: dict[str, ca.Function],
             prefix: str = LIBRARY_NAME + "_") -> tuple[dict[str, NativeFunction], str]:
    """Direct callers of every Function in ``functions`` (name -> Function) that passes the checks,
    and the reasons ("; "-joined, "" if all pass) for those that do not."""
    found, reasons = {}, []
    for name, fn in functions.items():
        native, reason = bind(library, name, fn, prefix)
        if native is None:
            reasons.append(f"{name}: {reason}")
        else:
            found[name] = native
    return found, "; ".join(reasons)
