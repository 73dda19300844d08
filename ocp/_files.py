"""Files written safely and values made JSON: the one copy of each, for every module of :mod:`ocp`.

* :func:`atomic_write` opens a temporary file beside the target and renames it
  onto the target only when the block succeeds (after an fsync), so a reader
  never sees half a file and an interrupted write leaves the old file in place.
* :func:`atomic_path` is the same for writers that want a file name, not a file
  object (matplotlib's ``savefig`` and animation writers).
* :func:`to_json` turns numpy scalars and small arrays into plain JSON values.
* :func:`safe_name` turns a name read from a file into one safe file name.
* :func:`clean_stale_temporaries` removes what a killed writer (``kill -9``) left behind.

Temporary names are unique per process and created exclusively (``mkstemp``:
``O_CREAT | O_EXCL``, so a planted file or symlink of that name is never opened
or followed); their names carry the writer's pid, ``.<stem>.<pid>.<random>.tmp<suffix>``,
so that the temporaries of dead processes can be recognised and removed.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import stat
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["atomic_path", "atomic_write", "check_regular_file", "clean_stale_temporaries", "safe_name",
           "to_json", "write_bytes"]

# ".<stem>.<pid>.<8 random>.tmp<suffix>"
_TEMPORARY = re.compile(r"^\..*\.(?P<pid>\d+)\.[A-Za-z0-9_]{8}\.tmp(dir|\.[^/]*)?$")

#: Arrays up to this many entries are written into JSON as lists; larger ones are dropped.
JSON_ARRAY_LIMIT = 64


#: Longest name :func:`safe_name` returns (file systems allow 255 bytes with the suffixes).
NAME_LIMIT = 100
_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]")


def safe_name(name, default: str = "scenario") -> str:
    """``name`` (e.g. a scenario name read from a file) as one plain file name inside a folder.

    Every character but letters, digits, '_', '-' and '.' becomes '_', leading dots
    are dropped (so no "..", no hidden file), and it is cut to :data:`NAME_LIMIT`
    characters: no separators, no absolute path, nothing that escapes the folder it
    is joined to. An empty result (or a non-string) gives ``default``.
    """
    if not isinstance(name, str):
        return default
    clean = _UNSAFE.sub("_", name).lstrip(".")[:NAME_LIMIT]
    return clean or default


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _prefix(path: Path) -> str:
    return f".{path.stem}.{os.getpid()}."


def _temporary(path: Path, permissions: int | None) -> tuple[int, str]:
    path.parent.mkdir(mode=0o777 if permissions is None else 0o700, parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=_prefix(path), suffix=f".tmp{path.suffix}")
    # on the descriptor: never follows a name
    os.fchmod(fd, 0o666 & ~_umask() if permissions is None else permissions)
    return fd, tmp


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb", *, permissions: int | None = None):
    """Open a temporary file next to ``path``; on success fsync it and rename it onto ``path``.

    On any exception (including KeyboardInterrupt) the temporary file is removed
    and ``path`` is left as it was. permissions : the file's mode bits (e.g. 0o600
    for a private file), set on the descriptor before anything is written; None
    (default) gives what ``open`` would (0o666 less the umask).
    """
    path = Path(path)
    fd, tmp = _temporary(path, permissions)
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_path(path, *, permissions: int | None = None):
    """Yield a temporary path with ``path``'s suffix; rename it onto ``path`` if the block succeeds.

    The temporary file exists (empty, created exclusively with ``permissions``, as
    in :func:`atomic_write`) when the block starts; a writer that replaces it
    (a compiler, a linker) sets the final mode itself.
    """
    path = Path(path)
    fd, tmp = _temporary(path, permissions)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_bytes(path, data: bytes, *, permissions: int | None = None) -> None:
    """Write ``data`` to ``path`` atomically (``permissions`` as in :func:`atomic_write`)."""
    with atomic_write(path, permissions=permissions) as f:
        f.write(data)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True  # someone else's live process (or not ours to judge)
    return True


def clean_stale_temporaries(folder) -> list[Path]:
    """Remove the temporaries in ``folder`` that this user's dead processes left (``kill -9`` mid-write).

    Only names of the form written here (``.<stem>.<pid>.<random>.tmp…``), owned by
    this user, whose pid is not a running process. Returns what was removed.
    """
    folder = Path(folder)
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    uid = os.getuid() if hasattr(os, "getuid") else None
    for entry in entries:
        m = _TEMPORARY.match(entry.name)
        if not m:
            continue
        try:
            info = entry.stat(follow_symlinks=False)
        except OSError:
            continue
        if (uid is not None and info.st_uid != uid) or _alive(int(m.group("pid"))):
            continue
        with contextlib.suppress(OSError):
            if stat.S_ISDIR(info.st_mode):
                shutil.rmtree(entry.path)
            else:
                os.unlink(entry.path)
            removed.append(Path(entry.path))
    return removed


def check_regular_file(path, what: str) -> Path:
    """``path`` if it names a regular file (symlinks to one included); else a clear error.

    A FIFO or a device would block or stream forever when read, a folder cannot be read:
    ValueError naming ``what`` (e.g. "scenario file") and what the path is instead.
    FileNotFoundError if nothing is there.
    """
    path = Path(path)
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} {str(path)!r} does not exist") from None
    except OSError as exc:
        raise ValueError(f"{what} {str(path)!r} cannot be read: {exc.strerror or exc}") from None
    if not stat.S_ISREG(mode):
        kind = ("a folder" if stat.S_ISDIR(mode) else "a FIFO (named pipe)" if stat.S_ISFIFO(mode) else
                "a device or socket")
        raise ValueError(f"{what} {str(path)!r} is {kind}, not a regular file; give the path of a file")
    return path


_DROP = object()


def to_json(value, *, unknown: str = "drop"):
    """``value`` as JSON values, recursively.

    numpy scalars become Python numbers, non-finite floats their ``repr`` ("nan",
    "inf"), arrays of at most ``JSON_ARRAY_LIMIT`` entries lists. Anything else
    (a large array, an object) is dropped with ``unknown="drop"`` or written as
    ``str(value)`` with ``unknown="str"``.
    """
    out = _clean(value, unknown)
    return None if out is _DROP else out


def _clean(value, unknown):
    if isinstance(value, dict):
        items = ((str(k), _clean(v, unknown)) for k, v in value.items())
        return {k: v for k, v in items if v is not _DROP}
    if isinstance(value, (list, tuple)):
        return [v for v in (_clean(v, unknown) for v in value) if v is not _DROP]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if np.isfinite(v) else repr(v)
    if isinstance(value, str) or value is None:
        return value
    if isinstance(value, np.ndarray) and value.size <= JSON_ARRAY_LIMIT:
        return _clean(value.tolist(), unknown)
    if unknown == "str":
        return str(value)
    return _DROP
