"""The on-disk cache of compiled libraries used by :mod:`ocp.codegen`.

Layout of the cache folder (one entry per key, all in one flat folder)::

    kf-<key>.c       the generated C source the library was built from
    kf-<key>.so      the shared library
    kf-<key>.json    sidecar: key, SHA-256 of the .so, compiler, flags, CPU, timings

The key is the first 32 hex digits of a SHA-256 over the cache format, the
CasADi version, the generated source, the compiler (resolved path and its
``--version`` output), all its flags and the host CPU (machine, model name and
feature flags, which ``-march=native`` depends on).

Writes are atomic (:mod:`ocp._files`): every file is written under a temporary
name in the same folder and moved into place, so two processes building
the same entry at once both succeed and a reader never sees half a file. A
library is loaded only if the SHA-256 of its bytes matches its sidecar, so a
truncated, overwritten or foreign ``.so`` is rebuilt instead of loaded.

The folder is ``$OCP_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/keyframe-ocp/codegen``,
else ``~/.cache/keyframe-ocp/codegen``.
"""

from __future__ import annotations

import atexit
import functools
import hashlib
import json
import os
import platform
import secrets
import shlex
import shutil
import subprocess
import tempfile
import time
import warnings
from pathlib import Path

import casadi as ca

from .._files import atomic_path, write_bytes
from ..errors import CodegenWarning, CompileError

__all__ = ["CACHE_ENV", "FORMAT", "Entry", "compiler_identity", "cpu_identity", "default_cache_dir", "find_compiler",
           "make_key", "sha256_file", "usable_dir"]

CACHE_ENV = "OCP_CACHE_DIR"
FORMAT = 1  # bump when the layout or the sidecar changes
_PREFIX = "kf-"


# ---------------------------------------------------------------------------- folder
def default_cache_dir() -> Path:
    """The cache folder: ``$OCP_CACHE_DIR``, else the user cache dir (XDG)."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME")
    base = Path(base).expanduser() if base else Path.home() / ".cache"
    return base / "keyframe-ocp" / "codegen"


@functools.cache
def _private_dir() -> Path:
    """A per-process temporary folder, removed at exit (used when the cache is unusable)."""
    path = Path(tempfile.mkdtemp(prefix="keyframe-ocp-codegen-"))
    atexit.register(shutil.rmtree, path, True)
    return path


def usable_dir(folder: Path | None) -> tuple[Path, bool]:
    """(folder to build in, persistent?): the cache folder, created if needed.

    If it cannot be created or written, warn once per call and return a private
    temporary folder instead (compiled code still works, it is just not kept).
    """
    folder = default_cache_dir() if folder is None else Path(folder).expanduser()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".probe-{os.getpid()}-{secrets.token_hex(4)}"
        probe.write_bytes(b"")
        probe.unlink()
        return folder, True
    except OSError as exc:
        warnings.warn(f"the code generation cache folder {str(folder)!r} is not usable ({exc.strerror or exc}); "
                      f"compiling into a temporary folder for this process only. Set {CACHE_ENV} to a "
                      "writable folder to keep compiled problems between runs.", CodegenWarning, stacklevel=4)
        return _private_dir(), False


# ---------------------------------------------------------------------------- compiler
def find_compiler(compiler=None) -> tuple[list[str] | None, str]:
    """(argv of the C compiler or None, description).

    ``compiler`` (a command string or argv list) wins, then ``$CC``, then the first
    of ``cc``, ``gcc``, ``clang`` on PATH. A command string may carry arguments,
    e.g. ``CC="ccache gcc"``.
    """
    source = "compiler argument"
    if compiler is None and os.environ.get("CC"):
        compiler, source = os.environ["CC"], "CC environment variable"
    if compiler is not None:
        argv = shlex.split(compiler) if isinstance(compiler, str) else [str(a) for a in compiler]
        if not argv:
            return None, f"the {source} is empty"
        exe = shutil.which(argv[0])
        if exe is None:
            return None, f"the C compiler {argv[0]!r} (from the {source}) was not found"
        return [exe, *argv[1:]], exe
    for name in ("cc", "gcc", "clang"):
        exe = shutil.which(name)
        if exe is not None:
            return [exe], exe
    return None, "no C compiler (cc, gcc or clang) was found on PATH and CC is not set"


@functools.lru_cache(maxsize=32)
def compiler_identity(argv: tuple[str, ...]) -> str:
    """Resolved path and ``--version`` output of a compiler (part of the key)."""
    try:
        out = subprocess.run([*argv, "--version"], capture_output=True, text=True, timeout=60)
        version = (out.stdout + out.stderr).strip()
    except (OSError, subprocess.SubprocessError) as exc:
        version = f"unknown ({exc})"
    return f"{os.path.realpath(argv[0])} {' '.join(argv[1:])}\n{version}"


@functools.lru_cache(maxsize=1)
def cpu_identity() -> str:
    """Machine, CPU model and feature flags of this host (part of the key)."""
    parts = [platform.system(), platform.machine()]
    try:
        text = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        parts.append(platform.processor())
    else:
        wanted = {"model name": None, "flags": None, "Features": None, "CPU part": None}
        for line in text.splitlines():
            name, _, value = line.partition(":")
            name = name.strip()
            if name in wanted and wanted[name] is None:
                wanted[name] = value.strip()
        parts += [f"{k}={v}" for k, v in wanted.items() if v is not None]
    return "\n".join(parts)


def make_key(source: str, compiler_id: str, flags: tuple[str, ...], cpu: str) -> str:
    """The cache key: 32 hex digits of a SHA-256 over the format, CasADi, compiler, flags, CPU and source."""
    h = hashlib.sha256()
    for part in (f"format={FORMAT}", f"casadi={ca.__version__}", f"compiler={compiler_id}",
                 f"flags={shlex.join(flags)}", f"cpu={cpu}"):
        h.update(part.encode() + b"\0")
    h.update(source.encode())
    return h.hexdigest()[:32]


# ---------------------------------------------------------------------------- entries
def sha256_file(path: Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class Entry:
    """The three files of one cache entry."""

    def __init__(self, folder: Path, key: str):
        self.folder, self.key = folder, key
        self.source = folder / f"{_PREFIX}{key}.c"
        self.library = folder / f"{_PREFIX}{key}.so"
        self.sidecar = folder / f"{_PREFIX}{key}.json"

    def verified(self) -> bool:
        """True if the library exists and its SHA-256 matches the sidecar of this key."""
        try:
            meta = json.loads(self.sidecar.read_text())
            ok = (isinstance(meta, dict) and meta.get("format") == FORMAT and meta.get("key") == self.key
                  and meta.get("library_sha256") == sha256_file(self.library))
        except (OSError, ValueError):
            return False
        return bool(ok)

    def build(self, source: str, argv: list[str], flags: tuple[str, ...], meta: dict) -> float:
        """Write the source, compile it to a temporary file, move it into place.

        Returns the compile time [s]. The compiler runs in the cache folder on
        relative file names, so the library's bytes do not depend on where the
        folder is or which process built it.
        """
        write_bytes(self.source, source.encode())
        with atomic_path(self.library) as tmp:
            cmd = [*argv, *flags, self.source.name, "-o", tmp.name, "-lm"]
            t0 = time.perf_counter()
            try:
                run = subprocess.run(cmd, cwd=self.folder, capture_output=True, text=True)
            except OSError as exc:
                raise CompileError(f"could not run the C compiler {argv[0]!r}: {exc}") from None
            elapsed = time.perf_counter() - t0
            if run.returncode != 0 or not tmp.exists() or tmp.stat().st_size == 0:
                tail = "\n".join((run.stderr or run.stdout).strip().splitlines()[-20:])
                raise CompileError(f"compiling the generated C failed (exit code {run.returncode}).\n"
                                   f"command (in {self.folder}): {shlex.join(cmd)}\n{tail}\n"
                                   "Check the compiler and flags, or pass codegen=False.")
            digest = sha256_file(tmp)
        record = dict(meta, format=FORMAT, key=self.key, library_sha256=digest,
                      command=shlex.join(cmd), time_compile=elapsed)
        write_bytes(self.sidecar, (json.dumps(record, indent=1) + "\n").encode())
        return elapsed
