"""Reading a scenario's TOML tables with errors that name the file, the line and the key.

:class:`_Locator` maps a key path such as ``("keyframes", 1, "weight")`` to its
line in the TOML text; :class:`_Context` turns a failure at a key path into one
``ValueError`` "<file>, line <k>: <message>"; :class:`_Table` is one table whose
keys are checked against the valid names (suggesting the nearest one) and whose
values are read with a type check. :func:`_call` runs a library constructor and
locates its error at the key that the message names.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import re
import tomllib

import numpy as np

from .. import _checks

_MISSING = object()

# A table header, "[a.b]" or "[[a.b]]": group 1 is the bracket, group 2 the dotted name.
_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?\s*$")


def _parse_toml(text: str, source: str) -> dict:
    """``tomllib.loads(text)``; a syntax error becomes a ValueError quoting the bad line.

    A leading UTF-8 byte-order mark (U+FEFF, written by some Windows editors) is accepted and ignored.
    """
    text = strip_bom(text)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = re.search(r"line (\d+)", msg)
        line = ""
        if m:
            lines = text.splitlines()
            k = int(m.group(1))
            if 1 <= k <= len(lines):
                line = f"\n    {k} | {lines[k - 1]}"
        raise ValueError(f"{source}: malformed TOML: {msg}{line}") from None


def strip_bom(text: str) -> str:
    """``text`` without a leading byte-order mark U+FEFF (TOML forbids it; editors write it)."""
    return text[1:] if text.startswith("\ufeff") else text


def _strip_comment(line: str) -> str:
    """``line`` without its ``#`` comment (a ``#`` inside a quoted string is kept)."""
    out, quote = [], None
    for ch in line:
        if quote:
            if ch == quote:
                quote = None
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            break
        out.append(ch)
    return "".join(out)


class _Locator:
    """Maps a key path such as ("keyframes", 1, "weight") to its line in the TOML text.

    An integer in a path is the 0-based index of an array-of-tables entry
    (``[[keyframes]]`` #2 is ``("keyframes", 1)``).
    """

    def __init__(self, text: str):
        self.lines = [_strip_comment(line) for line in text.splitlines()]
        self.blocks: dict[tuple, tuple[int, int]] = {}  # table path -> (header line, end line), 0-based
        counts: dict[tuple, int] = {}
        current: list = []
        start = 0
        order = []
        for i, line in enumerate(self.lines):
            m = _HEADER.match(line)
            if not m:
                continue
            order.append((tuple(current), start, i))
            names = [n.strip().strip("\"'") for n in m.group(2).split(".")]
            path: list = []
            for j, n in enumerate(names):
                path.append(n)
                if j < len(names) - 1 and tuple(path) in counts:
                    path.append(counts[tuple(path)] - 1)
            if m.group(1) == "[[":
                counts[tuple(path)] = counts.get(tuple(path), 0) + 1
                path.append(counts[tuple(path)] - 1)
            current, start = path, i
        order.append((tuple(current), start, len(self.lines)))
        for path, a, b in order:
            self.blocks.setdefault(path, (a, b))

    def line(self, path: tuple) -> int | None:
        """1-based line of the key at ``path`` (or of its nearest enclosing table)."""
        for cut in range(len(path), -1, -1):
            if tuple(path[:cut]) in self.blocks:
                start, end = self.blocks[tuple(path[:cut])]
                rest = path[cut:]
                break
        else:
            return None
        found = start + 1 if cut else None
        pos = start
        for key in rest:
            if isinstance(key, int):
                continue
            pat = re.compile(r"(^|[\s{,.])(" + re.escape(str(key)) + r"|\"" + re.escape(str(key))
                             + r"\"|'" + re.escape(str(key)) + r"')\s*[=.]")
            for i in range(pos, end):
                if pat.search(self.lines[i]):
                    pos, found = i, i + 1
                    break
            else:
                break
        return found


def _label(path: tuple) -> str:
    """How an error names the table at ``path``: "[solver.ipopt]", "[[keyframes]] #2", ..."""
    if not path:
        return "the top level"
    parts, out = [], ""
    for p in path:
        if isinstance(p, int):
            out = f"[[{'.'.join(parts)}]] #{p + 1}"
        else:
            parts.append(p)
            out = f"[{'.'.join(parts)}]"
    return out


class _Context:
    """Where a scenario came from, for error messages."""

    def __init__(self, text: str, source: str):
        self.source = source
        self.locator = _Locator(text)
        self.alias: dict[tuple, tuple] = {}  # merged key path -> where it was written ([smoke])

    def fail(self, path: tuple, message: str):
        """Raise ValueError("<source>, line <k>: <message>") for the key at ``path``."""
        path = tuple(path)
        for cut in range(len(path), 0, -1):
            if path[:cut] in self.alias:
                path = self.alias[path[:cut]] + path[cut:]
                break
        line = self.locator.line(path)
        where = f"{self.source}, line {line}" if line else self.source
        raise ValueError(f"{where}: {message}")


_KINDS = {  # kind -> (test, how an error names it)
    "int": (lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer"),
    "real": (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v),
             "a number"),
    # a bound: ±inf means "no bound", NaN is still refused
    "bound": (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and not math.isnan(v),
              "a number (inf or -inf for no bound)"),
    "bool": (lambda v: isinstance(v, bool), "true or false"),
    "str": (lambda v: isinstance(v, str), "a string"),
    "table": (lambda v: isinstance(v, dict), "a table"),
    "list": (lambda v: isinstance(v, list), "an array"),
}


class _Table:
    """A TOML table whose keys are checked against a list of valid names.

    ctx : the :class:`_Context` errors go through.
    data : the table's dict (anything else fails: "<what> must be a table").
    path : its key path, e.g. ("keyframes", 0).
    valid : the keys it may hold; an unknown key fails with the nearest valid one.
    what : how errors name it (default :func:`_label` of ``path``).
    """

    def __init__(self, ctx: _Context, data, path: tuple, valid, what: str | None = None):
        self.ctx, self.path = ctx, tuple(path)
        self.what = what or _label(self.path)
        if not isinstance(data, dict):
            ctx.fail(self.path, f"{self.what} must be a table, got {type(data).__name__} {data!r}")
        self.data = data
        valid = list(valid)
        for key in data:
            if key not in valid:
                ctx.fail(self.path + (key,),
                         f"unknown key {key!r} in {self.what}{_checks.suggest(key, valid)}")

    def fail(self, key, message: str):
        """Raise the located ValueError for ``key`` (None: for the table itself)."""
        self.ctx.fail(self.path + ((key,) if key is not None else ()), message)

    def __contains__(self, key):
        return key in self.data

    def get(self, key, default=_MISSING, kind: str | None = None):
        """The value at ``key`` (``default`` if absent; required without one), checked to be a ``kind``.

        kind : "int", "real" (finite), "bound" (a number or ±inf, not NaN), "bool", "str",
        "table" or "list" (None: any value).
        """
        if key not in self.data:
            if default is _MISSING:
                self.fail(None, f"{self.what} needs the key {key!r}")
            return default
        value = self.data[key]
        if kind is not None:
            self._check(key, value, kind)
        return value

    def _check(self, key, value, kind):
        test, words = _KINDS[kind]
        if kind == "real" and isinstance(value, float) and not math.isfinite(value):
            words = "finite"  # inf, where a finite number is needed
        if not test(value):
            prefix = f"{self.what} " if self.path else ""
            self.fail(key, f"{prefix}{key} must be {words}, got {value!r}")

    def array(self, key, default=_MISSING, ndim: int | tuple | None = None):
        """The value at ``key`` as a finite float array with ``ndim`` dimensions (one of them if a tuple)."""
        value = self.get(key, default)
        if value is default and default is not _MISSING:
            return default
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError):
            self.fail(key, f"{self.what} {key} must be a numeric array (nested lists of numbers "
                           f"of equal length), got {value!r}")
        if not np.all(np.isfinite(arr)):
            self.fail(key, f"{self.what} {key} contains nan or inf; give finite numbers")
        if ndim is not None and arr.ndim not in np.atleast_1d(ndim):
            self.fail(key, f"{self.what} {key} must be a {' or '.join(f'{d}-D' for d in np.atleast_1d(ndim))} "
                           f"array, got shape {arr.shape}")
        return arr


def _call(table: _Table, key, fn, *args, **kwargs):
    """Call a library constructor; its TypeError/ValueError becomes one located ValueError.

    key : the key to point at; None points at the key the error message names
    (see :func:`_named_key`), or at the table if it names none.
    """
    try:
        return fn(*args, **kwargs)
    except (TypeError, ValueError) as exc:
        table.fail(key if key is not None else _named_key(table.data, str(exc)), f"{table.what}: {exc}")


def _named_key(keys, message: str):
    """The key among ``keys`` that an error message names as a whole word (the longest), or None.

    "gtol must be > 0" names "gtol", not "tol": a key only matches where no
    letter, digit or underscore touches it.
    """
    for name in sorted(keys, key=len, reverse=True):
        if re.search(r"(?<![\w])" + re.escape(str(name)) + r"(?![\w])", message):
            return name
    return None


# ---------------------------------------------------------------------------- table values -> constructors
def _init_params(cls) -> list[str]:
    """The keyword parameters of ``cls(...)``: a dataclass's init fields, else its signature."""
    if dataclasses.is_dataclass(cls):
        return [f.name for f in dataclasses.fields(cls) if f.init]
    return [n for n in inspect.signature(cls).parameters if n != "self"]


def _signature_params(fn) -> list[str]:
    """The named parameters of ``fn`` (no ``self``, ``*args`` or ``**kwargs``)."""
    return [n for n, p in inspect.signature(fn).parameters.items()
            if n != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]


def _plain(value):
    """TOML value -> value a constructor accepts (lists of numbers become arrays)."""
    if isinstance(value, list):
        try:
            return np.array(value, dtype=float)
        except (TypeError, ValueError):
            return value
    return value
