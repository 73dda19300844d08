"""Running the C compiler under a time limit.

:func:`run_compiler` starts the compiler in a session of its own and kills the whole
process group (cc1, as, ld) when the limit runs out, raising :class:`CompileTimeout`,
which :func:`ocp.codegen.compile_problem` turns into a warning and the VM fallback.
The limit is ``$OCP_COMPILE_TIMEOUT`` seconds (default :data:`DEFAULT_COMPILE_TIMEOUT`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from pathlib import Path

from ..errors import CompileError

__all__ = ["COMPILE_TIMEOUT_ENV", "DEFAULT_COMPILE_TIMEOUT", "CompileTimeout", "compile_timeout", "run_compiler"]

#: Environment variable with the compiler's time limit [s].
COMPILE_TIMEOUT_ENV = "OCP_COMPILE_TIMEOUT"
DEFAULT_COMPILE_TIMEOUT = 300.0


class CompileTimeout(CompileError):
    """The C compiler ran past its time limit and was stopped."""


def compile_timeout() -> float:
    """The compiler's time limit [s]: ``$OCP_COMPILE_TIMEOUT`` if set (a number > 0), else 300."""
    text = os.environ.get(COMPILE_TIMEOUT_ENV, "").strip() or str(DEFAULT_COMPILE_TIMEOUT)
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value < float("inf"):
        raise ValueError(f"{COMPILE_TIMEOUT_ENV} must be a number of seconds > 0, got {text!r}")
    return value


def run_compiler(cmd: list[str], cwd: Path, timeout: float) -> tuple[float, subprocess.CompletedProcess]:
    """(seconds, the finished process) of ``cmd``; its whole process group is killed after ``timeout`` s."""
    t0 = time.perf_counter()
    try:
        proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)
    except OSError as exc:
        raise CompileError(f"could not run the C compiler {cmd[0]!r}: {exc}") from None
    try:
        out, err = proc.communicate(timeout=timeout)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        if isinstance(exc, subprocess.TimeoutExpired):
            raise CompileTimeout(f"the C compiler {cmd[0]!r} ran longer than its time limit of {timeout:g} s "
                                 f"and was stopped (set {COMPILE_TIMEOUT_ENV} to change the limit)") from None
        raise
    return time.perf_counter() - t0, subprocess.CompletedProcess(cmd, proc.returncode, out, err)
