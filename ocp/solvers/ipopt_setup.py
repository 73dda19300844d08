"""IPOPT's set-up: the cost estimate of an exact-Hessian NLP build, a build that honours the time
limit and Ctrl-C, and the iteration count that a failed set-up leaves behind.

``casadi.nlpsol`` with the exact Hessian of multiple shooting builds the Lagrangian's Hessian over
every step; for flock_shapes.toml at full size that took 669 s and 6.3 GB, during which Python
handled no signal. :func:`build_interruptibly` runs it in a worker thread (CasADi releases the
GIL while it builds) and watches the clock and SIGINT; :func:`check_build_cost` warns before a
build of minutes and refuses one that cannot fit in memory.
"""

from __future__ import annotations

import threading
import time
import warnings
from collections.abc import Callable

from .. import _checks
from .._signals import on_sigint
from ..solution import Status

__all__ = ["BUILD_WARN_SECONDS", "build_interruptibly", "check_build_cost", "iteration_count"]


def iteration_count(ipopt_stats: dict, n_recorded: int) -> int:
    """IPOPT's ``iter_count``, or the iterations the callback saw when that is not believable.

    When IPOPT fails during its set-up (an unknown linear solver, no HSL library, …) its
    statistics hold uninitialised memory (counts such as 1684369006 were seen); the callback,
    which records the start and every iteration, then saw none: the count is 0.
    """
    seen = max(n_recorded - 1, 0)
    count = ipopt_stats.get("iter_count")
    if not _checks.is_int(count) or not 0 <= count <= seen + 1 or n_recorded == 0:
        return seen
    return int(count)


# The exact-Hessian build's cost grows with x = nnz(∂f/∂q) · N (the step Jacobian's nonzeros
# times the steps) about as x^1.2: measured 7.2 s and ~100 MB at x = 245,760 (a 16-agent flock,
# 80 steps), within a factor 2.5 for flocks of 8–100 agents and cloths of 6×6–10×10
# (benchmarks/README.md). A rough estimate: it only warns (above BUILD_WARN_SECONDS) or refuses
# what would not fit in memory.
_BUILD_REFERENCE = (245_760, 7.2, 100e6)  # (x, seconds, bytes)
_BUILD_EXPONENT = 1.2
BUILD_WARN_SECONDS = 60.0


def check_build_cost(problem) -> None:
    """Warn (SizeWarning) when the exact-Hessian NLP build is estimated to take minutes; refuse
    (ValueError) when its memory estimate exceeds the memory available."""
    x = problem.step_function.sparsity_jac(0, 0).nnz() * problem.n_steps
    ref, seconds, nbytes = _BUILD_REFERENCE
    scale = (x / ref) ** _BUILD_EXPONENT
    fix = ("use Ipopt(hessian='limited-memory') or the single-shooting transcription, which build in "
           "seconds, or a smaller problem")
    _checks.check_memory("IPOPT's exact-Hessian NLP build", nbytes * scale, fix)
    if seconds * scale > BUILD_WARN_SECONDS:
        warnings.warn(_checks.SizeWarning(
            f"IPOPT's exact-Hessian NLP build is estimated to take about {seconds * scale:.0f} s (roughly: "
            f"the step Jacobian's {x // problem.n_steps} nonzeros × {problem.n_steps} steps); time_limit "
            f"and Ctrl-C stop it; {fix}"), stacklevel=3)


#: Seconds between looks at Ctrl-C and the time limit while IPOPT builds its NLP.
_BUILD_POLL = 0.1


def build_interruptibly(make: Callable, time_limit: float | None):
    """(``make()``, None), or (None, the Status that stopped it): TIME_LIMIT, INTERRUPTED.

    ``casadi.nlpsol`` with the exact Hessian of multiple shooting can take minutes (an
    exact Lagrangian Hessian over every step: 669 s for flock_shapes at full size), and a
    C++ call holds off Python's signal handling until it returns. So it runs in a worker
    thread (CasADi releases the GIL while it builds) and this thread watches Ctrl-C and the
    time limit; a stopped build is abandoned (the daemon thread ends on its own or with
    the process). Its own errors: ValueError "IPOPT rejected …", MemoryError if it ran out.
    """
    box: dict = {}

    def work():
        try:
            box["solver"] = make()
        except BaseException as exc:  # handed to the waiting thread
            box["error"] = exc

    worker = threading.Thread(target=work, name="keyframe-ipopt-build", daemon=True)
    stop: list[Status] = []
    with on_sigint(lambda signum, frame: stop.append(Status.INTERRUPTED)):
        t0 = time.perf_counter()
        try:
            worker.start()
            while worker.is_alive() and not stop:
                worker.join(_BUILD_POLL)
                if time_limit is not None and time.perf_counter() - t0 > time_limit:
                    stop.append(Status.TIME_LIMIT)
        except KeyboardInterrupt:
            stop.append(Status.INTERRUPTED)
    if stop:
        return None, stop[0]
    error = box.get("error")
    if error is not None:
        text = str(error)
        if isinstance(error, MemoryError) or "bad_alloc" in text:
            raise MemoryError("IPOPT ran out of memory while building the NLP (for multiple shooting, "
                              "hessian='limited-memory' needs far less)") from None
        if isinstance(error, RuntimeError):
            raise ValueError(f"IPOPT rejected its options: {text}") from None
        raise error
    return box["solver"], None
