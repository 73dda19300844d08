"""The inputs of a batch: scenario files, folders, globs and sweep files, expanded into tasks."""

from __future__ import annotations

import glob
import tomllib
from pathlib import Path

from .sweep import read_sweep
from .tasks import Case, Task, safe_name, tasks_for

__all__ = ["expand"]


def expand(inputs, **options) -> list[Task]:
    """The tasks of scenario files, folders (their ``*.toml``), globs and sweep files, in order.

    A file with a ``[sweep]`` table is a sweep file (:func:`ocp.batch.sweep.read_sweep`);
    any other ``.toml`` is a scenario. ``options`` go to :func:`tasks_for`.
    Raises FileNotFoundError for an input that matches nothing, ValueError for a
    bad sweep file or two tasks with one name.
    """
    if isinstance(inputs, (str, Path)):
        inputs = [inputs]
    cases = []
    for path in _files(inputs):
        text = path.read_text(encoding="utf-8")
        data = _peek(text)
        if isinstance(data.get("sweep"), dict):
            cases.extend(read_sweep(path, text))
        else:
            name = data.get("name") if isinstance(data.get("name"), str) else path.stem
            cases.append(Case(name=safe_name(name), text=text, source=str(path), path=str(path)))
    if not cases:
        raise ValueError("the batch has no scenarios: give scenario .toml files, folders, globs or a sweep file")
    return tasks_for(cases, **options)


def _peek(text: str) -> dict:
    """The TOML document, or {} when it does not parse (the worker then reports the loader's error)."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return {}


def _files(inputs) -> list[Path]:
    files = []
    for item in inputs:
        item = str(item)
        path = Path(item)
        if path.is_dir():
            found = sorted(path.glob("*.toml"))
            if not found:
                raise FileNotFoundError(f"folder {item!r} holds no .toml scenario files")
        elif path.is_file():
            found = [path]
        elif glob.has_magic(item):
            found = sorted(Path(p) for p in glob.glob(item) if Path(p).is_file())
            if not found:
                raise FileNotFoundError(f"no file matches {item!r}")
        else:
            raise FileNotFoundError(f"scenario file {item!r} does not exist")
        files.extend(p for p in found if p not in files)
    return files
