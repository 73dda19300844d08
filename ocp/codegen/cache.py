"""The on-disk cache of compiled libraries used by :mod:`ocp.codegen`.

Layout of the cache folder (one entry per key, all in one flat folder)::

    kf-<key>.c       the generated C source the library was built from
    kf-<key>.so      the shared library
    kf-<key>.json    sidecar: key, SHA-256 of the .so, compiler, flags, CPU, timings

The key is the first 32 hex digits of a SHA-256 over the cache format, the
CasADi version, the generated source, the compiler (resolved path and its
``--version`` output), all its flags and the host CPU (machine, model name and
feature flags, which ``-march=native`` depends on).

Writes are atomic: every file is written under a temporary name in the same
folder (created exclusively, mode 0600, the library 0700) and moved into place,
so two processes building the same entry at once both succeed and a reader
never sees half a file. A library is loaded only if the SHA-256 of its bytes
matches its sidecar, so a truncated, overwritten or foreign ``.so`` is rebuilt
instead of loaded.

The cache trusts no one but the user. The sidecar is not a signature (anyone
who can write the folder can write a matching one), so a folder, or an entry's
file, that another user owns or that group or others can write is refused with
a :class:`~ocp.errors.CodegenWarning`, and the problem is built in a fresh
private temporary folder instead. Folders are created 0700. The library is never
loaded by its name in the cache: it is copied (opened without following links)
into a private file created exclusively, the hash of that copy is checked, and
the copy is what ``casadi.external`` loads, so swapping the cache file between
the check and the load changes nothing. A folder that is trusted but read-only
is still used for hits; new entries are then built privately. The compiler runs
under a time limit (:data:`COMPILE_TIMEOUT_ENV`, default
:data:`DEFAULT_COMPILE_TIMEOUT` seconds).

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
import stat
import subprocess
import tempfile
import warnings
from pathlib import Path
from typing import NamedTuple

import casadi as ca

from .._files import atomic_path, write_bytes
from ..errors import CodegenWarning, CompileError
from .compiler import COMPILE_TIMEOUT_ENV, DEFAULT_COMPILE_TIMEOUT, CompileTimeout, compile_timeout, run_compiler

__all__ = ["CACHE_ENV", "COMPILE_TIMEOUT_ENV", "DEFAULT_COMPILE_TIMEOUT", "FORMAT", "CacheDir", "CompileTimeout",
           "Entry", "compile_timeout", "compiler_identity", "cpu_identity", "default_cache_dir", "find_compiler",
           "make_key", "private_dir", "sha256_file", "untrusted", "usable_dir"]

CACHE_ENV = "OCP_CACHE_DIR"
FORMAT = 1  # bump when the layout or the sidecar changes
_PREFIX = "kf-"
#: Largest sidecar [bytes] and library [bytes] read from the cache.
MAX_SIDECAR_BYTES = 1 << 16
MAX_LIBRARY_BYTES = 1 << 30


class CacheDir(NamedTuple):
    """Where entries are looked up and built.

    path : the folder.  persistent : entries outlive this process.
    writable : new entries can be written here (else they are built privately).
    """

    path: Path
    persistent: bool
    writable: bool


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
def private_dir() -> Path:
    """A fresh per-process folder (mode 0700, from ``mkdtemp``), removed at exit.

    Used when the cache folder is unusable or untrusted, and for the private
    copies of libraries that are loaded.
    """
    path = Path(tempfile.mkdtemp(prefix="keyframe-ocp-codegen-"))
    atexit.register(shutil.rmtree, path, True)
    return path


def untrusted(st: os.stat_result, what: str) -> str | None:
    """Why a file or folder with status ``st`` must not be trusted ("" phrases naming ``what``), or None.

    Trusted: owned by this process's effective user and not writable by group or others.
    """
    if st.st_uid != os.geteuid():
        return f"{what} is owned by uid {st.st_uid}, not by you (uid {os.geteuid()})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"{what} is writable by group or others (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def _warn(message: str) -> None:
    warnings.warn(message, CodegenWarning, stacklevel=5)


def usable_dir(folder: Path | None) -> CacheDir:
    """The cache folder to use, created (mode 0700) if needed.

    If it cannot be created, is not a folder, or is untrusted (:func:`untrusted`),
    warn and return the private temporary folder (compiled code still works, it
    is just not kept). A trusted folder that is read-only is returned with
    ``writable=False``: its entries are used, new ones are built privately.
    """
    folder = default_cache_dir() if folder is None else Path(folder).expanduser()
    try:
        for missing in reversed([p for p in (folder, *folder.parents) if not p.exists()]):
            missing.mkdir(mode=0o700, exist_ok=True)  # every folder created here is private
            os.chmod(missing, 0o700)
        st = os.stat(folder)
    except OSError as exc:
        _warn(f"the code generation cache folder {str(folder)!r} is not usable ({exc.strerror or exc}); "
              f"compiling into a temporary folder for this process only. Set {CACHE_ENV} to a "
              "writable folder to keep compiled problems between runs.")
        return CacheDir(private_dir(), False, True)
    reason = untrusted(st, f"the code generation cache folder {str(folder)!r}")
    if reason is not None:
        _warn(f"{reason}: refusing it, since whoever can write it could make this process load their code; "
              f"compiling into a private temporary folder for this process only. Set {CACHE_ENV} to a folder "
              "only you can write (chmod 700).")
        return CacheDir(private_dir(), False, True)
    return CacheDir(folder, True, _writable(folder))


def _writable(folder: Path) -> bool:
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".probe-")
    except OSError:
        return False
    os.close(fd)
    return os.unlink(probe) is None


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


def _open_trusted(path: Path, limit: int):
    """(fd, size) of ``path`` opened read-only without following a link, or None if it is missing.

    Raises _Refused for a file that is not a regular file, is untrusted or is larger than ``limit`` bytes.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise _Refused(f"{path.name} cannot be opened ({exc.strerror or exc})") from None
    st = os.fstat(fd)
    reason = None if stat.S_ISREG(st.st_mode) else f"{path.name} is not a regular file"
    reason = reason or untrusted(st, path.name)
    if reason is None and st.st_size > limit:
        reason = f"{path.name} is larger than {limit} bytes"
    if reason is not None:
        os.close(fd)
        raise _Refused(reason)
    return fd, st.st_size


class _Refused(Exception):
    """An entry's file that must not be used (the message says why)."""


class Entry:
    """The three files of one cache entry."""

    def __init__(self, folder: Path, key: str):
        self.folder, self.key = folder, key
        self.source = folder / f"{_PREFIX}{key}.c"
        self.library = folder / f"{_PREFIX}{key}.so"
        self.sidecar = folder / f"{_PREFIX}{key}.json"
        self.load_error: str | None = None  # why a verified library failed to load, if it did

    def _sidecar_digest(self) -> str | None:
        opened = _open_trusted(self.sidecar, MAX_SIDECAR_BYTES)
        if opened is None:
            return None
        with os.fdopen(opened[0], "rb") as fh:
            text = fh.read(MAX_SIDECAR_BYTES + 1)
        try:
            meta = json.loads(text)
        except (ValueError, RecursionError):
            return None
        if not (isinstance(meta, dict) and meta.get("format") == FORMAT and meta.get("key") == self.key):
            return None
        digest = meta.get("library_sha256")
        return digest if isinstance(digest, str) else None

    def verified_copy(self, into: Path) -> Path | None:
        """A private copy (in folder ``into``) of the library whose SHA-256 matches the sidecar, or None.

        The library is opened once without following links, checked (a regular file
        of this user, not writable by group or others), copied into a file created
        exclusively (mode 0700), and the hash is taken of that copy: what is loaded
        is what was verified. An untrusted file warns and gives None (rebuilt).
        """
        try:
            digest = self._sidecar_digest()
            opened = None if digest is None else _open_trusted(self.library, MAX_LIBRARY_BYTES)
        except _Refused as exc:
            _warn(f"refusing the code generation cache entry {self.folder / self.library.stem}.*: {exc}; "
                  "it is rebuilt instead of loaded")
            return None
        if opened is None:
            return None
        copy = into / f"{_PREFIX}{self.key}-{secrets.token_hex(8)}.so"
        with os.fdopen(opened[0], "rb") as src:
            out = os.open(copy, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o700)
            with os.fdopen(out, "wb") as dst:
                shutil.copyfileobj(src, dst, 1 << 20)
        if sha256_file(copy) != digest:
            copy.unlink()
            return None
        return copy

    def verified(self) -> bool:
        """True if the library is trusted and its SHA-256 matches the sidecar of this key."""
        copy = self.verified_copy(private_dir())
        if copy is None:
            return False
        copy.unlink()
        return True

    def build(self, source: str, argv: list[str], flags: tuple[str, ...], meta: dict,
              timeout: float | None = None) -> float:
        """Write the source, compile it to a temporary file, move it into place.

        Returns the compile time [s]. The compiler runs in the cache folder on
        relative file names, so the library's bytes do not depend on where the
        folder is or which process built it. It is stopped after ``timeout``
        seconds (default :func:`compile_timeout`), raising :class:`CompileTimeout`.
        Raises OSError if the entry's files cannot be written (e.g. one is a folder).
        """
        timeout = compile_timeout() if timeout is None else timeout
        write_bytes(self.source, source.encode(), permissions=0o600)
        with atomic_path(self.library, permissions=0o700) as tmp:
            cmd = [*argv, *flags, self.source.name, "-o", tmp.name, "-lm"]
            elapsed, run = run_compiler(cmd, self.folder, timeout)
            if run.returncode != 0 or os.path.getsize(tmp) == 0:
                tail = "\n".join((run.stderr or run.stdout).strip().splitlines()[-20:])
                raise CompileError(f"compiling the generated C failed (exit code {run.returncode}).\n"
                                   f"command (in {self.folder}): {shlex.join(cmd)}\n{tail}\n"
                                   "Check the compiler and flags, or pass codegen=False.")
            os.chmod(tmp, 0o700)  # the linker wrote a new file of its own mode
            digest = sha256_file(tmp)
        record = dict(meta, format=FORMAT, key=self.key, library_sha256=digest,
                      command=shlex.join(cmd), time_compile=elapsed)
        write_bytes(self.sidecar, (json.dumps(record, indent=1) + "\n").encode(), permissions=0o600)
        return elapsed
