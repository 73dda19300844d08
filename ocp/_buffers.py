"""Zero-copy calls of CasADi Functions on numpy memory (``Function.buffer``).

Calling a ``casadi.Function`` with numpy arrays converts every entry into a
``DM`` and every result back (~100 ns per double in, ~45 ns out): at cloth-50
that is more than the compiled gradient itself (benchmarks/README.md).
``Function.buffer()`` instead binds raw memory to the Function's inputs and
outputs and evaluates in place, with its own work vector allocated once.

:class:`BufferedFunction` wraps one Function that way. Inputs are read where
they lie (contiguous float64 arrays are not copied); outputs are written into
arrays the caller owns (fresh ones by default, so a result never changes
under its holder). The numbers are those of the plain call, bit for bit: the
same evaluation routine runs, only the conversion is skipped.

Compiled problems: given the ``native`` caller of the same generated symbol
(:mod:`ocp.codegen.native`, bound by ``compile_problem``), the C is called
directly instead of through ``Function.buffer``, with a work vector whose pages
the caller never touches (CasADi's buffer zero-fills all ``sz_w`` doubles,
most of which the generated code never writes). Same numbers, bit for bit;
less memory (benchmarks/README.md, "Peak memory").

Thread safety: one buffer (and work vector) is not reentrant, so each
BufferedFunction holds a lock. A thread that finds it busy evaluates through
a private buffer (or private native workspace) of its own instead of waiting,
allocating one work vector for that call, so concurrent calls from several
threads are safe and give the same numbers as serial ones.
"""

from __future__ import annotations

import math
import threading

import casadi as ca
import numpy as np

__all__ = ["BufferedFunction", "all_finite"]


class BufferedFunction:
    """``fn`` called zero-copy on numpy arrays; a lock guards its one reusable buffer.

    fn : any ``casadi.Function`` (compiled C or the interpreted graph) with dense
        inputs and outputs; input i has ``fn.nnz_in(i)`` entries, column-major.
    native : None, or the direct caller of ``fn``'s generated symbol (an
        ``ocp.codegen.native.NativeFunction`` whose ``fn`` is this very Function; one
        made for another Function is ignored). ``direct`` says which path runs.
    """

    def __init__(self, fn: ca.Function, native=None):
        self.fn = fn
        self.native = native if native is not None and native.fn is fn else None
        self.direct = self.native is not None
        self.nnz_in = [fn.nnz_in(i) for i in range(fn.n_in())]
        self.nnz_out = [fn.nnz_out(i) for i in range(fn.n_out())]
        self._lock = threading.Lock()
        self._shared = None                      # (buffer, trigger), made at the first call

    def __call__(self, *args, out=None) -> list[np.ndarray]:
        """Evaluate at ``args``: array-likes of ``nnz_in`` entries each, read flat in C order.

        A matrix input (rows, cols) is read column-major by CasADi, so pass its
        transpose's C-order array: e.g. states Q (n_state, N+1) as a (N+1, n_state) array.

        out : None (fresh output arrays) or a sequence of writable contiguous
            float64 arrays of ``nnz_out`` entries each, written in place.
        Returns the output arrays (flat views of ``out`` where given).
        """
        if len(args) != len(self.nnz_in):
            raise TypeError(f"{self.fn.name()} takes {len(self.nnz_in)} inputs, got {len(args)}")
        ins = [_flat_input(a, n, self.fn.name_in(i)) for i, (a, n) in enumerate(zip(args, self.nnz_in))]
        outs = [np.empty(n) for n in self.nnz_out] if out is None else [_flat_output(o, n) for o, n in
                                                                          zip(out, self.nnz_out)]
        acquired = False
        try:
            acquired = self._lock.acquire(blocking=False)
            if acquired:
                if self._shared is None:
                    self._shared = self._new_buffer()
                buffer = self._shared
            else:                                # another thread holds the shared buffer
                buffer = self._new_buffer()
            self._run(buffer, ins, outs)
        finally:
            if acquired:
                self._lock.release()
        return outs

    def _new_buffer(self):
        return self.native.workspace() if self.direct else self.fn.buffer()

    def _run(self, buffer, ins, outs) -> None:
        if self.direct:
            self.native.run(buffer, ins, outs)
        else:
            _run(*buffer, ins, outs)


def _run(buf, trigger, ins, outs) -> None:
    for i, a in enumerate(ins):
        buf.set_arg(i, memoryview(a))
    for i, o in enumerate(outs):
        buf.set_res(i, memoryview(o))
    trigger()                                    # an evaluation error raises, as in a plain call
    if buf.ret():
        raise RuntimeError(f"the Function's evaluation failed (status {buf.ret()})")


def _flat_input(a, n: int, name: str) -> np.ndarray:
    if np.iscomplexobj(a):
        raise TypeError(f"input {name!r} is complex; the Function takes real (float64) values")
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"input {name!r} is not an array of numbers ({exc}); pass float64 values") from None
    if arr.size != n:
        raise ValueError(f"input {name!r} has {arr.size} entries; the Function takes {n}")
    arr = arr.reshape(-1)                        # memory order: pass a matrix input column-major
    return arr if arr.flags.c_contiguous else np.ascontiguousarray(arr)


def _flat_output(o, n: int) -> np.ndarray:
    if not (isinstance(o, np.ndarray) and o.dtype == np.float64 and o.flags.c_contiguous
            and o.flags.writeable and o.size == n):
        raise ValueError(f"an output buffer must be a writable contiguous float64 array of {n} entries")
    return o.reshape(-1)


def all_finite(a: np.ndarray) -> bool:
    """No NaN or inf in ``a``: a finite sum proves it without a temporary array (NaN and inf
    propagate through a sum); only a sum that overflowed is checked entry by entry."""
    return math.isfinite(float(np.sum(a))) or bool(np.all(np.isfinite(a)))
