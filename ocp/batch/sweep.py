"""Sweep files: a base scenario plus the values to vary, expanded into one scenario text per case.

A sweep file is TOML::

    base = "../examples/scenarios/flock_path.toml"   # the scenario, relative to this file
    name = "flock_alpha"     # prefix of the task names (default: the base scenario's name)
    starts = 3               # K starts per case: start 0 from zero controls, 1..K-1 perturbed
    seed = 0                 # seeds of the perturbed starts (start k uses default_rng([seed, k]))
    perturbation = 1e-3      # standard deviation of a perturbed start's controls [N]

    [sweep]                  # every key holds a list; the cases are their product
    alpha = [1e-3, 1e-2]
    "model.seed" = [1, 2]    # a dotted key reaches into a table; "keyframes.0.weight" into a list

    [[sweep.cases]]          # listed cases, each combined with every product case
    dt = 0.1
    n_steps = 100

Keys name the scenario's own keys (docs/scenario.md); the scenario loader checks
the result as it checks any file, so a misspelt key fails that task with the
loader's message. In smoke mode the ``[smoke]`` table still wins over the swept
``model``/``n_steps``/``solver`` sizes: sweep ``"smoke.n_steps"`` to vary those.
Each case's text is written by :func:`dumps` (comments of the base are not kept)
with ``name`` set to the case's task name.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
import re
import tomllib
from pathlib import Path

from .. import _checks
from .tasks import Case, safe_name

__all__ = ["read_sweep", "expand_sweep", "dumps", "set_key"]

_KEYS = ("base", "name", "starts", "seed", "perturbation", "sweep")
_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def read_sweep(path, text: str | None = None) -> list[Case]:
    """The cases of the sweep file ``path`` (its ``text`` if already read)."""
    path = Path(path)
    text = path.read_text(encoding="utf-8") if text is None else text
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML ({exc})") from None
    return expand_sweep(data, path)


def expand_sweep(data: dict, path) -> list[Case]:
    """The cases of a parsed sweep document; ``path`` (the sweep file) anchors ``base`` and names errors."""
    path = Path(path)
    where = str(path)
    for key in data:
        if key not in _KEYS:
            raise ValueError(f"{where}: unknown key {key!r}{_checks.suggest(key, _KEYS)}")
    if not isinstance(data.get("base"), str):
        raise ValueError(f"{where}: 'base' must name the base scenario file, e.g. base = \"flock_path.toml\"")
    base_path = (path.parent / data["base"]) if not Path(data["base"]).is_absolute() else Path(data["base"])
    try:
        base_text = base_path.read_text(encoding="utf-8")
        base = tomllib.loads(base_text)
    except FileNotFoundError:
        raise FileNotFoundError(f"{where}: base scenario {str(base_path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{where}: base scenario {base_path} is not valid TOML ({exc})") from None
    prefix = data.get("name", base.get("name", base_path.stem))
    if not isinstance(prefix, str):
        raise ValueError(f"{where}: 'name' must be a string")
    try:
        starts = _checks.integer("starts", data.get("starts", 1), minimum=1)
        seed = _checks.integer("seed", data.get("seed", 0), minimum=0)
        perturbation = _checks.real("perturbation", data.get("perturbation", 1e-3), nonnegative=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None
    sweep = data.get("sweep")
    if not isinstance(sweep, dict):
        raise ValueError(f"{where}: [sweep] must be a table of lists (and optionally [[sweep.cases]])")
    grid = {k: v for k, v in sweep.items() if k != "cases"}
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ValueError(f"{where}: [sweep] {key!r} must be a non-empty list of values, "
                             f"e.g. {key} = [{json.dumps(values)}]")
    listed = sweep.get("cases", [{}])
    if not isinstance(listed, list) or not all(isinstance(c, dict) for c in listed) or not listed:
        raise ValueError(f"{where}: [[sweep.cases]] must be tables of key = value")
    cases = []
    for number, (combo, extra) in enumerate(itertools.product(itertools.product(*grid.values()), listed)):
        values = dict(zip(grid, combo))
        values.update(_flatten(extra))
        name = safe_name("_".join([prefix, *(f"{k}-{_label(v)}" for k, v in values.items())]))
        doc = copy.deepcopy(base)
        for key, value in values.items():
            try:
                set_key(doc, key, value)
            except ValueError as exc:
                raise ValueError(f"{where}: [sweep] {exc}") from None
        doc["name"] = name
        cases.append(Case(name=name, text=dumps(doc), source=f"{where} [case {number}: {name}]",
                          values=values, starts=starts, seed=seed, perturbation=perturbation))
    return cases


def set_key(doc: dict, dotted: str, value) -> None:
    """Set ``doc[a][b]...`` for the dotted key "a.b..." (integers index lists); missing tables are made."""
    parts = dotted.split(".")
    node = doc
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ValueError(f"key {dotted!r}: {'.'.join(parts[:i]) or 'the list'} has {len(node)} "
                                 f"entries, {part!r} is not an index among them (0..{len(node) - 1})")
            part = int(part)
        elif not isinstance(node, dict):
            raise ValueError(f"key {dotted!r}: {'.'.join(parts[:i])!r} is a value, not a table")
        if last:
            node[part] = value
        else:
            if isinstance(node, dict) and part not in node:
                node[part] = {}
            node = node[part]


def _flatten(table: dict, prefix: str = "") -> dict:
    """{"model": {"seed": 1}} → {"model.seed": 1}, for the listed cases (dotted or nested keys)."""
    out = {}
    for key, value in table.items():
        full = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, full + "."))
        else:
            out[full] = value
    return out


def _label(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return format(value, ".12g")
    if isinstance(value, list):
        return "-".join(_label(v) for v in value)
    return str(value)


# ---------------------------------------------------------------------------- a small TOML writer
def dumps(doc: dict) -> str:
    """TOML text of a parsed document (strings, numbers, booleans, lists, tables, arrays of tables)."""
    lines: list[str] = []
    _table(lines, (), doc)
    return "\n".join(lines).lstrip("\n") + "\n"


def _is_table_array(value) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)


def _table(lines: list[str], path: tuple, table: dict) -> None:
    for key, value in table.items():
        if not isinstance(value, dict) and not _is_table_array(value):
            lines.append(f"{_key(key)} = {_value(value)}")
    for key, value in table.items():
        if isinstance(value, dict):
            lines.extend(["", f"[{'.'.join(_key(k) for k in (*path, key))}]"])
            _table(lines, (*path, key), value)
        elif _is_table_array(value):
            for item in value:
                lines.extend(["", f"[[{'.'.join(_key(k) for k in (*path, key))}]]"])
                for k, v in item.items():
                    lines.append(f"{_key(k)} = {_value(v)}")


def _key(key: str) -> str:
    return key if _BARE.match(key) else json.dumps(key)


def _value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"cannot write {type(value).__name__} {value!r} as TOML")
