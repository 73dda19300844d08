"""Reading a result ``.npz`` as untrusted data: bounded reads, the checksum, every field re-validated.

:func:`read_result_file` is what :func:`ocp.load_result` calls. A result file may come
from anyone (a shared folder, a download), so nothing in it is trusted:

* the zip is read member by member through :mod:`zipfile` with limits: at most
  :data:`MAX_MEMBERS` members, only the known array names, at most
  :data:`MAX_RESULT_BYTES` uncompressed in all (a zip bomb is refused before it is
  inflated, since a member never yields more than its declared size), and every
  ``.npy`` header is checked against its member's size before an array is allocated
  (a header claiming 10¹² elements is refused, not attempted);
* the JSON metadata must be an object of at most :data:`MAX_DEPTH` levels with
  every key the format needs, each of the right type and range (dt finite > 0,
  status a known name, counts non-negative integers, …);
* the arrays must be real floats (faces, edges: integers) with consistent shapes;
* the checksum (:func:`result_checksum`) covers the arrays *and* the metadata, so
  an edited field is refused as damage. It is not a signature: whoever can write a
  file can recompute it. That is why every field is validated as well, and why
  names are sanitised where they become paths (:func:`ocp._files.safe_name`) and
  IPOPT options pass an allow-list when a stored scenario is run again.

Any damage gives one ``ValueError`` naming the file and the problem.

Format versions: version 2 (current) hashes arrays and metadata; version 1 files
(checksum over the arrays only) still load: their array checksum is checked and
their metadata validated like any other, it just was not covered by the hash.
"""

from __future__ import annotations

import hashlib
import json
import math
import numbers
import os
import struct
import zipfile
import zlib
from pathlib import Path

import numpy as np
from numpy.lib import format as npy_format

from ..solution import Status

__all__ = ["FORMAT", "FORMAT_VERSION", "MAX_DEPTH", "MAX_MEMBERS", "MAX_RESULT_BYTES", "MAX_RESULT_BYTES_ENV",
           "max_result_bytes", "read_result_file",
           "result_checksum"]

FORMAT = "keyframe-ocp-result"
#: 2: the checksum covers the metadata too. 1: arrays only (still read).
FORMAT_VERSION = 2
ARRAYS = ("u", "x", "v", "keyframe_errors", "history", "history_time", "faces", "edges")
_FLOAT_ARRAYS = ARRAYS[:-2]
_INDEX_ARRAYS = {"faces": 3, "edges": 2}  # optional: particle indices, this many per row
#: Uncompressed bytes of all members together that a result file may hold (2 GiB), unless
#: ``$OCP_MAX_RESULT_BYTES`` says otherwise.
MAX_RESULT_BYTES = 2 << 30
MAX_RESULT_BYTES_ENV = "OCP_MAX_RESULT_BYTES"
MAX_MEMBERS = len(ARRAYS) + 1
#: Nesting levels the JSON metadata may have.
MAX_DEPTH = 64
#: Statuses a result may have besides the :class:`ocp.Status` names.
EXTRA_STATUSES = ("RUNNING", "SIMULATED")


class _Damaged(Exception):
    """A problem with the file; :func:`read_result_file` names the file."""


# ---------------------------------------------------------------------------- checksum
def _canonical(meta: dict) -> bytes:
    return json.dumps({k: v for k, v in meta.items() if k != "checksum"}, sort_keys=True,
                      separators=(",", ":"), ensure_ascii=True, allow_nan=False).encode()


def result_checksum(arrays: dict[str, np.ndarray], meta: dict | None) -> str:
    """"sha256:<hex>" over every array's name, dtype, shape and C-order bytes (name order), then the metadata.

    meta : the JSON document (its ``checksum`` key is ignored) as canonical JSON
    (sorted keys, no spaces); None gives the version-1 checksum of the arrays alone.
    """
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(a.dtype.str.encode())
        h.update(repr(tuple(a.shape)).encode())
        h.update(a.tobytes())
    if meta is not None:
        h.update(b"\0metadata\0" + _canonical(meta))
    return "sha256:" + h.hexdigest()


# ---------------------------------------------------------------------------- reading
def read_result_file(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """(validated metadata, validated arrays) of the result file ``path``; ValueError naming the file if damaged."""
    if not path.is_file():
        raise ValueError(f"{path}: not a regular file (a result file is a .npz)")
    try:
        arrays = _read_members(path)
        meta = _metadata(arrays.pop("metadata", None))
        _check_checksum(meta, arrays)
        _check_arrays(meta, arrays)
        _check_fields(meta)
    except _Damaged as exc:
        raise ValueError(f"{path}: {exc}") from None
    except (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, EOFError, OSError, ValueError, struct.error,
            MemoryError, RecursionError, UnicodeError, NotImplementedError, RuntimeError, OverflowError) as exc:
        raise ValueError(f"{path}: not a readable result file; it is damaged or truncated "
                         f"({type(exc).__name__}: {exc})") from None
    return meta, arrays


def _read_members(path: Path) -> dict[str, np.ndarray]:
    with zipfile.ZipFile(path) as zf:
        infos = zf.infolist()
        if len(infos) > MAX_MEMBERS:
            raise _Damaged(f"not a keyframe result file ({len(infos)} members; a result has at most {MAX_MEMBERS})")
        names = [i.filename for i in infos]
        unknown = sorted(n for n in names if n.removesuffix(".npy") not in ARRAYS + ("metadata",)
                         or not n.endswith(".npy"))
        if unknown or len(set(names)) != len(names):
            raise _Damaged(f"not a keyframe result file (unexpected members {unknown or names})")
        total, limit = sum(i.file_size for i in infos), max_result_bytes()
        if total > limit:
            raise _Damaged(f"the file would unpack to {total} bytes, more than a result may hold "
                           f"({limit} bytes, ${MAX_RESULT_BYTES_ENV}); refused (a zip bomb or not a result)")
        return {i.filename.removesuffix(".npy"): _read_array(zf, i) for i in infos}


def max_result_bytes() -> int:
    """The size limit of a result file, uncompressed [bytes]: ``$OCP_MAX_RESULT_BYTES`` or 2 GiB."""
    text = os.environ.get(MAX_RESULT_BYTES_ENV, "").strip()
    if not text:
        return MAX_RESULT_BYTES
    if not text.isdigit() or int(text) < 1:
        raise ValueError(f"{MAX_RESULT_BYTES_ENV} must be a whole number of bytes > 0, got {text!r}")
    return int(text)


def _read_array(zf: zipfile.ZipFile, info: zipfile.ZipInfo) -> np.ndarray:
    name = info.filename
    with zf.open(info) as fh:
        version = npy_format.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = npy_format.read_array_header_1_0(fh)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = npy_format.read_array_header_2_0(fh)
        else:
            raise _Damaged(f"array {name!r} has an unknown .npy version {version}")
        if dtype.hasobject:
            raise _Damaged(f"array {name!r} holds Python objects; result files hold numbers only "
                           "(nothing is unpickled)")
        nbytes = math.prod(shape) * dtype.itemsize
        if nbytes > info.file_size:
            raise _Damaged(f"array {name!r} claims {shape} of {dtype} ({nbytes} bytes) but its member holds "
                           f"{info.file_size} bytes; the file is damaged")
    with zf.open(info) as fh:
        array = npy_format.read_array(fh, allow_pickle=False)
        if fh.read(1):
            raise _Damaged(f"array {name!r} has trailing bytes; the file is damaged")
    return array


def _depth(value) -> int:
    deepest, stack = 0, [(value, 1)]
    while stack:
        v, d = stack.pop()
        deepest = max(deepest, d)
        if deepest > MAX_DEPTH:
            break
        if isinstance(v, dict):
            stack.extend((x, d + 1) for x in v.values())
        elif isinstance(v, list):
            stack.extend((x, d + 1) for x in v)
    return deepest


def _metadata(array) -> dict:
    if array is None:
        raise _Damaged("not a keyframe result file (no metadata)")
    if array.ndim != 0 or array.dtype.kind != "U":
        raise _Damaged(f"not a keyframe result file (metadata is a {array.dtype} array of shape {array.shape}, "
                       "not a JSON text)")
    try:
        meta = json.loads(str(array))
    except RecursionError:
        raise _Damaged(f"damaged metadata (nested more than {MAX_DEPTH} levels)") from None
    except json.JSONDecodeError as exc:
        raise _Damaged(f"damaged metadata ({exc})") from None
    if not isinstance(meta, dict):
        raise _Damaged(f"damaged metadata (a JSON {type(meta).__name__}, not an object)")
    if _depth(meta) > MAX_DEPTH:
        raise _Damaged(f"damaged metadata (nested more than {MAX_DEPTH} levels)")
    if meta.get("format") != FORMAT:
        raise _Damaged(f"not a keyframe result file (format {str(meta.get('format'))[:80]!r})")
    version = meta.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise _Damaged(f"damaged metadata: version must be a positive integer, got {str(version)[:80]!r}")
    if version > FORMAT_VERSION:
        raise _Damaged(f"result format version {version} is newer than this library reads "
                       f"({FORMAT_VERSION}); upgrade keyframe-ocp")
    return meta


def _check_checksum(meta: dict, arrays: dict) -> None:
    try:
        expected = result_checksum(arrays, meta if meta["version"] >= 2 else None)
    except ValueError:  # NaN or inf in the JSON: save_result never writes them
        raise _Damaged("damaged metadata (it holds NaN or Infinity, which result files never contain)") from None
    if meta.get("checksum") != expected:
        what = "arrays or metadata" if meta["version"] >= 2 else "arrays"
        raise _Damaged(f"checksum mismatch: the {what} were changed after the file was written "
                       "(damaged or tampered with); refused")


# ---------------------------------------------------------------------------- validation
def _check_arrays(meta: dict, arrays: dict) -> None:
    missing = [k for k in _FLOAT_ARRAYS if k not in arrays]
    if missing:
        raise _Damaged(f"result file lacks arrays {missing}")
    for name in _FLOAT_ARRAYS:
        if arrays[name].dtype.kind != "f":
            raise _Damaged(f"array {name!r} must hold real floats, got dtype {arrays[name].dtype}")
        arrays[name] = arrays[name].astype(float, copy=False)
    x, v, u = arrays["x"], arrays["v"], arrays["u"]
    if x.ndim != 3 or x.shape[0] < 1 or x.shape[1] < 1 or x.shape[2] not in (1, 2, 3):
        raise _Damaged(f"array 'x' must be (n_steps+1, n_particles, dim) with dim 1..3, got shape {x.shape}")
    if v.shape != x.shape:
        raise _Damaged(f"arrays 'x' {x.shape} and 'v' {v.shape} must have the same shape")
    if u.ndim < 1:
        raise _Damaged(f"array 'u' must have at least one axis, got shape {u.shape}")
    for name in ("keyframe_errors", "history", "history_time"):
        if arrays[name].ndim != 1:
            raise _Damaged(f"array {name!r} must be one-dimensional, got shape {arrays[name].shape}")
    if arrays["history"].shape != arrays["history_time"].shape:
        raise _Damaged(f"arrays 'history' {arrays['history'].shape} and 'history_time' "
                       f"{arrays['history_time'].shape} must have the same length")
    for name, width in _INDEX_ARRAYS.items():
        rows = arrays.get(name)
        if rows is None:
            continue
        if rows.dtype.kind not in "iu" or rows.ndim != 2 or rows.shape[1] != width:
            raise _Damaged(f"array {name!r} must be (n_{name}, {width}) integers, got {rows.dtype} {rows.shape}")
        if rows.size and (rows.min() < 0 or rows.max() >= x.shape[1]):
            raise _Damaged(f"array {name!r} has particle indices outside 0..{x.shape[1] - 1}")
    expected = {"n_steps": x.shape[0] - 1, "n_particles": x.shape[1], "dim": x.shape[2], "u_shape": list(u.shape)}
    for key, value in expected.items():
        if key in meta and meta[key] != value:
            raise _Damaged(f"metadata {key} = {str(meta[key])[:80]} does not match the arrays ({value})")
    errors = meta.get("keyframe_errors")
    if errors is not None and (not isinstance(errors, list) or len(errors) != arrays["keyframe_errors"].size):
        raise _Damaged("metadata keyframe_errors does not match the array 'keyframe_errors'")


def _fail(key: str, want: str, value) -> None:
    raise _Damaged(f"damaged metadata: {key} must be {want}, got {str(value)[:80]!r}")


def _real(meta: dict, key: str, *, minimum: float | None = None, strict: bool = False, finite: bool = True):
    value = meta[key]
    if isinstance(value, str) and not finite and value in ("nan", "inf", "-inf"):
        value = float(value)
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or (finite and not math.isfinite(value)):
        _fail(key, "a finite real" if finite else "a real", value)
    if minimum is not None and (value < minimum or (strict and value <= minimum)):
        _fail(key, f"{'>' if strict else '>='} {minimum}", value)
    meta[key] = float(value)


def _check_fields(meta: dict) -> None:
    required = ("dt", "objective", "status", "solver", "iterations", "n_evaluations", "wall_time")
    missing = [k for k in required if k not in meta]
    if missing:
        raise _Damaged(f"damaged metadata: missing keys {missing}")
    _real(meta, "dt", minimum=0.0, strict=True)
    _real(meta, "objective", finite=False)
    _real(meta, "wall_time", minimum=0.0)
    statuses = [s.name for s in Status] + list(EXTRA_STATUSES)
    if meta["status"] not in statuses:
        _fail("status", f"one of {statuses}", meta["status"])
    if not isinstance(meta["solver"], str) or len(meta["solver"]) > 64:
        _fail("solver", "a solver name", meta["solver"])
    for key in ("iterations", "n_evaluations"):
        if isinstance(meta[key], bool) or not isinstance(meta[key], int) or meta[key] < 0:
            _fail(key, "an integer >= 0", meta[key])
    for key, kind in (("stats", dict), ("scenario", dict), ("output", dict), ("sessions", list), ("created", str)):
        if key in meta and not isinstance(meta[key], kind):
            _fail(key, f"a JSON {'object' if kind is dict else kind.__name__}", meta[key])
    if not all(isinstance(s, dict) for s in meta.get("sessions", [])):
        _fail("sessions", "a list of objects", meta["sessions"])
    _check_scenario(meta.get("scenario", {}))
    _check_output(meta.get("output", {}))


def _check_scenario(record: dict) -> None:
    for key, kind in (("name", str), ("text", str), ("data", dict)):
        if key in record and not isinstance(record[key], kind):
            _fail(f"scenario.{key}", f"a JSON {'object' if kind is dict else 'string'}", record[key])
    if "path" in record and record["path"] is not None and not isinstance(record["path"], str):
        _fail("scenario.path", "a string or null", record["path"])
    if "smoke" in record and not isinstance(record["smoke"], bool):
        _fail("scenario.smoke", "true or false", record["smoke"])


def _check_output(output: dict) -> None:
    if "fps" in output:
        _real(output, "fps", minimum=0.0, strict=True)
    if "start_frame" in output:
        _real(output, "start_frame")
    if "steps_per_frame" in output:
        value = output["steps_per_frame"]
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            _fail("output.steps_per_frame", "an integer >= 1", value)
