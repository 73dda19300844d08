"""Direct calls of the generated C (ocp/codegen/native.py) against Function.buffer and the interpreter.

A compiled problem's evaluation methods call the generated entry points through ctypes
with a work vector of untouched pages. That must give the numbers of the
``Function.buffer`` path bit for bit (the same machine code on the same inputs), and
those of CasADi's virtual machine to round-off; work with a work vector full of
garbage (the generated code never reads w before writing it); keep the thread-safety
contract; refuse bad arguments before any call; fall back to ``Function.buffer`` with a
recorded reason when a symbol does not check out; and cost less memory than the
zero-filled work vector (measured, with a generous bound).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import helpers
import numpy as np
import pytest

import ocp
from ocp import codegen
from ocp._buffers import BufferedFunction
from ocp.codegen import native
from ocp.problem import ProblemFunctions

pytestmark = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                                reason="no C compiler")
PROBLEMS = {
    "cloth": lambda: helpers.cloth(n=4, n_steps=20),
    "flock": lambda: helpers.shape_flock(),
    "cloth-checkpointed": lambda: helpers.cloth(n=4, n_steps=37).replace(checkpoints=6),
    "cloth-implicit": lambda: helpers.cloth(n=4, n_steps=12, integrator="implicit_euler"),
}


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("native-cache")


@pytest.fixture(scope="module", params=list(PROBLEMS))
def compiled(request, cache_dir):
    problem = PROBLEMS[request.param]()
    return problem, problem.compile(cache_dir=cache_dir)


def _controls(problem, seed=0, scale=0.2):
    return scale * np.random.default_rng(seed).normal(size=problem.n_controls)


def _inputs(problem, name, u):
    """The inputs of Function ``name``: (u, p), or (Q as (N+1, n_state), p) for keyframe_errors."""
    if name == "keyframe_errors":
        return problem.simulate(u).q, problem.parameters
    return u, problem.parameters


def _pair(problem, name):
    """(Function.buffer path, direct path) of ``functions.<name>``."""
    fn = getattr(problem.functions, name)
    return BufferedFunction(fn), BufferedFunction(fn, problem.compile_info.native[name])


def test_every_function_is_called_directly(compiled):
    _, c = compiled
    info = c.compile_info
    assert info.direct_calls == ProblemFunctions.NAMES and info.direct_call_reason == ""
    assert all(c._call(name).direct for name in ProblemFunctions.NAMES)


@pytest.mark.parametrize("name", ProblemFunctions.NAMES)
def test_direct_call_equals_function_buffer_bitwise(compiled, name):
    _, c = compiled
    old, new = _pair(c, name)
    for seed in range(3):
        args = _inputs(c, name, _controls(c, seed))
        for a, b in zip(old(*args), new(*args)):
            assert a.dtype == b.dtype and np.array_equal(a, b)


def test_api_equals_the_interpreter_to_round_off(compiled):
    problem, c = compiled
    u = _controls(problem, 3)
    f0, g0 = problem.objective_and_gradient(u)          # the interpreted graph (VM)
    f1, g1 = c.objective_and_gradient(u)                 # compiled, direct call
    assert abs(f1 - f0) <= 1e-12 * abs(f0)
    assert np.max(np.abs(g1 - g0)) <= 1e-12 * np.max(np.abs(g0))
    assert np.allclose(c.simulate(u).q, problem.simulate(u).q, rtol=1e-12, atol=1e-14)
    assert np.allclose(c.keyframe_errors(u), problem.keyframe_errors(u), rtol=1e-12, atol=1e-14)
    assert abs(c.objective(u) - f0) <= 1e-12 * abs(f0)


@pytest.mark.parametrize("name", ProblemFunctions.NAMES)
def test_garbage_in_the_work_vector_changes_nothing(compiled, name):
    """The reused w (and iw) filled with NaN / garbage between calls: the results stay bitwise."""
    _, c = compiled
    old, new = _pair(c, name)
    for seed in range(3):
        args = _inputs(c, name, _controls(c, seed))
        ref = old(*args)
        if new._shared is not None:
            new._shared.w[:] = np.nan if seed % 2 else -1e308
            new._shared.iw[:] = -(2 ** 40) - seed
        assert all(np.array_equal(a, b) for a, b in zip(ref, new(*args)))


def test_a_busy_buffer_sends_the_call_to_a_private_workspace(compiled):
    _, c = compiled
    call = c._call("objective_gradient")
    u = _controls(c, 5)
    f, g = call(u, c.parameters)
    shared = call._shared
    shared.w[:] = np.nan
    with call._lock:                                       # another thread "holds" the shared buffer
        f1, g1 = call(u, c.parameters)
    assert np.array_equal(f1, f) and np.array_equal(g1, g)
    assert call._shared is shared and np.isnan(shared.w).all()   # the private call left it alone


def test_a_workspace_in_use_is_refused_never_shared(cache_dir):
    """Two calls in flight on one Workspace would overwrite each other's pointers (the C call
    releases the GIL): the second is a RuntimeError, and every call that runs is exact."""
    c = helpers.cloth(n=6, n_steps=40).compile(cache_dir=cache_dir)
    nf = c.compile_info.native["objective_gradient"]
    ws = nf.workspace()
    us = [_controls(c, s) for s in range(2)]
    refs = [c.objective_and_gradient(u) for u in us]
    with ws.busy:                                          # a call "in flight"
        with pytest.raises(RuntimeError, match="in use by another call"):
            nf.run(ws, [us[0], c.parameters], [np.empty(1), np.empty(c.n_controls)])
    outcomes = [[] for _ in us]

    def work(k):
        for _ in range(30):
            out = [np.empty(1), np.empty(c.n_controls)]
            try:
                nf.run(ws, [us[k], c.parameters], out)
            except RuntimeError:
                outcomes[k].append("refused")
            else:
                outcomes[k].append(out[0][0] == refs[k][0] and np.array_equal(out[1], refs[k][1]))

    threads = [threading.Thread(target=work, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(o is True or o == "refused" for runs in outcomes for o in runs)
    assert any(o is True for runs in outcomes for o in runs)           # the free workspace is used


def test_threads_equal_serial_on_the_direct_path(cache_dir):
    c = helpers.cloth(n=6, n_steps=40).compile(cache_dir=cache_dir)
    assert c._call("objective_gradient").direct
    us = [_controls(c, s) for s in range(6)]
    serial = [c.objective_and_gradient(u) for u in us]
    results = [[] for _ in us]

    def work(i):
        for _ in range(4):
            results[i].append(c.objective_and_gradient(us[i]))

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(us))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for (f, g), runs in zip(serial, results):
        assert len(runs) == 4 and all(f1 == f and np.array_equal(g1, g) for f1, g1 in runs)


def test_bad_inputs_raise_before_the_call(compiled):
    _, c = compiled
    call = c._call("objective_gradient")
    u, p = _controls(c), c.parameters
    with pytest.raises(ValueError, match="entries"):
        call(u[:-1], p)
    with pytest.raises(ValueError, match="entries"):
        call(np.concatenate([u, u]), p)
    with pytest.raises(TypeError, match="complex"):
        call(u.astype(complex), p)
    with pytest.raises(TypeError, match="not an array of numbers"):
        call(np.array(["x"] * u.size), p)
    with pytest.raises(TypeError, match="inputs"):
        call(u)
    strided = np.zeros(2 * u.size)
    strided[::2] = u
    assert all(np.array_equal(a, b) for a, b in zip(call(strided[::2], p), call(u, p)))  # copied, same numbers
    assert all(np.array_equal(a, b) for a, b in zip(call(u.astype(np.float32), p), call(u.astype(np.float32)
                                                                                         .astype(float), p)))
    with pytest.raises(ValueError, match="output buffer"):
        call(u, p, out=[np.zeros(1), np.zeros(u.size - 1)])
    # the native layer itself refuses what BufferedFunction would never pass it
    direct = c.compile_info.native["objective_gradient"]
    ws = direct.workspace()
    good = [np.zeros(1), np.zeros(u.size)]
    with pytest.raises(TypeError, match="float64"):
        direct.run(ws, [u.astype(np.float32), p], good)
    with pytest.raises(ValueError, match="contiguous"):
        direct.run(ws, [strided[::2], p], good)
    with pytest.raises(ValueError, match="entries"):
        direct.run(ws, [u[:-1], p], good)
    readonly = np.zeros(u.size)
    readonly.flags.writeable = False
    with pytest.raises(ValueError, match="writable"):
        direct.run(ws, [u, p], [np.zeros(1), readonly])
    with pytest.raises(ValueError, match="inputs"):
        direct.run(ws, [u], good)
    with pytest.raises(ValueError, match="workspace"):     # another function's, smaller work vector
        direct.run(c.compile_info.native["keyframe_errors"].workspace(), [u, p], good)
    # NaN is handled as before: the methods refuse it in u; the Functions propagate it identically
    with pytest.raises(ValueError, match="NaN"):
        c.objective(np.full(c.n_controls, np.nan))
    bad = u.copy()
    bad[::7] = np.nan
    old, new = _pair(c, "objective_gradient")
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(old(bad, p), new(bad, p)))


def test_a_symbol_that_does_not_match_falls_back(cache_dir):
    c = helpers.cloth(n=4, n_steps=20).compile(cache_dir=cache_dir)
    copy = Path(c.compile_info.native["objective"]._lib._name)
    # the library's objective symbol checked against the simulate Function: outputs differ
    nf, reason = native.bind(copy, "objective", c.functions.simulate)
    assert nf is None and "objective output 0" in reason and "1×1" in reason
    nf, reason = native.bind(copy, "no_such_function", c.functions.objective)
    assert nf is None and "no symbol no_such_function" in reason
    # a native caller made for another Function is never used
    call = BufferedFunction(c.functions.simulate, c.compile_info.native["objective"])
    assert not call.direct
    u = _controls(c)
    assert np.array_equal(call(u, c.parameters)[0], np.asarray(c.functions.simulate(u, c.parameters)).ravel("F"))


def test_a_library_without_the_symbols_falls_back(tmp_path):
    """A real shared library exporting ``objective`` but none of its metadata symbols."""
    cc = shutil.which("cc") or shutil.which("gcc")
    (tmp_path / "bare.c").write_text("int objective(const double** a, double** r, long long* iw, double* w, int m)"
                                     " { r[0][0] = a[0][0]; return 0; }\n")
    subprocess.run([cc, "-shared", "-fPIC", "bare.c", "-o", "bare.so"], cwd=tmp_path, check=True)
    problem = helpers.free_particles()
    found, reason = native.bind_all(tmp_path / "bare.so", {"objective": problem.graph.objective})
    assert found == {} and reason.startswith("objective: the library has no symbol")


def test_compile_records_why_it_falls_back_and_still_gives_the_numbers(tmp_path, monkeypatch):
    """Every symbol check fails (a prefix whose helper symbols do not exist): Function.buffer runs."""
    real = native.bind_all
    monkeypatch.setattr(native, "bind_all", lambda lib, fns: real(lib, fns, prefix="not_this_library_"))
    problem = helpers.shape_flock()
    c = problem.compile(cache_dir=tmp_path)
    info = c.compile_info
    assert info.compiled and info.direct_calls == () and info.native == {}
    assert "no symbol not_this_library_casadi_int_size" in info.direct_call_reason
    assert not c._call("objective_gradient").direct
    u = _controls(problem)
    f, g = c.objective_and_gradient(u)
    f0, g0 = problem.objective_and_gradient(u)
    assert abs(f - f0) <= 1e-12 * abs(f0) and np.max(np.abs(g - g0)) <= 1e-12 * np.max(np.abs(g0))
    fg = c.functions.objective_gradient
    assert np.array_equal(g, np.asarray(fg(u, c.parameters)[1]).ravel())


def test_scaled_problems_keep_their_own_path(cache_dir):
    problem = helpers.cloth(n=4, n_steps=20).replace(control_scale="mass")
    c = problem.compile(cache_dir=cache_dir)
    u = _controls(problem)
    f, g = c.objective_and_gradient(u)
    f0, g0 = problem.objective_and_gradient(u)
    assert abs(f - f0) <= 1e-12 * abs(f0) and np.max(np.abs(g - g0)) <= 1e-12 * np.max(np.abs(g0))


# ---------------------------------------------------------------------------- memory (a measurement)
_CHILD = r"""
import json, sys
from pathlib import Path
import casadi as ca
import numpy as np
from ocp._buffers import BufferedFunction
from ocp.codegen import native

job = json.loads(sys.argv[1])
fg = ca.external("objective_gradient", job["library"])
direct = native.bind(job["library"], "objective_gradient", fg)[0] if job["direct"] else None
u, p = np.load(job["u"]), np.load(job["p"])
BufferedFunction(fg, direct)(u, p)         # warm-up (code pages in); its work vector is freed
call = BufferedFunction(fg, direct)        # a problem's first call: the work vector made inside

def kb(field):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])

Path("/proc/self/clear_refs").write_text("5")
before = kb("VmRSS")
f, g = call(u, p)
print(json.dumps({"extra": (kb("VmHWM") - before) * 1024, "g0": float(g[0])}))
"""


def test_a_direct_call_needs_less_memory_than_a_zero_filled_work_vector(cache_dir, tmp_path):
    problem = helpers.cloth(n=12, n_steps=100)
    c = problem.compile(cache_dir=cache_dir)
    sz_w = 8 * c.compile_info.native["objective_gradient"].sz_w
    np.save(tmp_path / "u.npy", _controls(problem, scale=0.01))
    np.save(tmp_path / "p.npy", c.parameters)
    env = {"MALLOC_MMAP_THRESHOLD_": "65536", "MALLOC_TRIM_THRESHOLD_": "65536", "PYTHONPATH": str(
        Path(ocp.__file__).resolve().parents[1]), "PATH": "/usr/bin:/bin", "OPENBLAS_NUM_THREADS": "1"}
    out = {}
    for direct in (False, True):
        job = {"library": str(c.compile_info.library), "u": str(tmp_path / "u.npy"), "p": str(tmp_path / "p.npy"),
               "direct": direct}
        run = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(job)], capture_output=True, text=True,
                             env=env, timeout=300, check=True)
        out[direct] = json.loads(run.stdout.strip().splitlines()[-1])
    assert out[True]["g0"] == out[False]["g0"]
    # Function.buffer zero-fills all of w; the direct call touches only what the C writes
    # (about 60 % of sz_w for this graph, benchmarks/README.md). Generous bounds:
    assert out[False]["extra"] >= 0.9 * sz_w
    assert out[True]["extra"] <= out[False]["extra"] - 0.2 * sz_w


def test_codegen_exports_the_record_fields():
    info = codegen.CompileInfo(compiled=False)
    assert info.direct_calls == () and info.direct_call_reason == "" and info.native == {}
    assert "native" not in repr(info)


def test_a_pickled_compiled_problem_keeps_its_direct_calls(cache_dir):
    import pickle
    c = helpers.cloth(n=4, n_steps=20).compile(cache_dir=cache_dir)
    back = pickle.loads(pickle.dumps(c))
    assert back.compile_info.direct_calls == c.compile_info.direct_calls
    assert back._call("objective_gradient").direct
    u = _controls(c, 3)
    f0, g0 = c.objective_and_gradient(u)
    f1, g1 = back.objective_and_gradient(u)
    assert f1 == f0 and np.array_equal(g1, g0)


def test_scaled_controls_report_which_calls_stay_direct(cache_dir):
    c = helpers.cloth(n=4, n_steps=20).replace(control_scale="mass").compile(cache_dir=cache_dir)
    assert set(c.compile_info.direct_calls) == set(ProblemFunctions.NAMES)
    view = c.scaled()
    assert view.compile_info.direct_calls == ("keyframe_errors",)
    assert "control_scale" in view.compile_info.direct_call_reason
    assert not view._call("objective_gradient").direct and view._call("keyframe_errors").direct
