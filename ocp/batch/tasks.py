"""Tasks of a batch: what one Dask task solves, with a stable name that is a safe folder name.

A :class:`Task` carries the scenario *text* (never a built problem or a pickled
CasADi object), the solver settings that override the scenario's, and the start
index and seed of a multi-start. :func:`ocp.batch.inputs.expand` turns the command
line's inputs (scenario files, folders, globs and sweep files) into tasks; a sweep
file (:mod:`ocp.batch.sweep`) expands into one scenario text per case.

Task names are the scenario name, then ``_key-value`` for each swept value, then
``_start-k`` when ``starts > 1``; characters outside ``[A-Za-z0-9._-]`` become
``-`` and no name contains ``..`` or a path separator, so ``OUT/<task>/`` never
leaves OUT (and the name is a valid scenario name too).
"""

from __future__ import annotations

import dataclasses
import hashlib
import re
from dataclasses import dataclass

from .. import _checks

__all__ = ["Task", "Case", "safe_name", "tasks_for"]

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")
_MAX_NAME = 120


def safe_name(name: str) -> str:
    """``name`` as a folder name: no separators, no ``..``, no leading dot, at most 120 characters.

    Characters outside ``[A-Za-z0-9._-]`` (what a scenario name may hold) become ``-``; a shortened name ends
    with 8 hex digits of its SHA-256 so different long names stay different.
    """
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"a task name must be a non-empty string, got {name!r}")
    out = _UNSAFE.sub("-", name.strip())
    while ".." in out:
        out = out.replace("..", ".")
    out = out.lstrip(".-") or "task"
    if len(out) > _MAX_NAME:
        out = out[:_MAX_NAME - 9] + "-" + hashlib.sha256(name.encode()).hexdigest()[:8]
    return out


@dataclass(frozen=True)
class Case:
    """One scenario of a batch before the starts are laid out.

    name : the safe base name (scenario name plus swept values).
    text : the scenario TOML text.
    source : how errors name it (a file name, or ``sweep.toml [case 3]``).
    path : the scenario file (its stem is the default scenario name), or None.
    values : {dotted key: value} of a sweep case ({} for a plain file).
    starts : K, the number of starts; seed, perturbation : of the perturbed starts.
    """

    name: str
    text: str
    source: str
    path: str | None = None
    values: dict = dataclasses.field(default_factory=dict)
    starts: int = 1
    seed: int = 0
    perturbation: float = 1e-3


@dataclass(frozen=True)
class Task:
    """One Dask task: solve one start of one scenario and write ``OUT/<name>/result.npz``.

    name : safe folder name; group : the case's name (the starts of one case share it).
    text, source, path : the scenario TOML text and where it came from.
    smoke : apply the scenario's ``[smoke]`` sizes.
    solver : solver name (None: the scenario's ``[solver] name``).
    max_iter, time_limit : override the scenario's solver options (None: keep them).
    start : 0 is the plain start (zero controls, as ``keyframe run``); start k ≥ 1
        begins from u0 = perturbation · N(0, 1) drawn with ``numpy.random.default_rng([seed, k])``
        (clipped into the control bounds) [control units, N for forces].
    pictures : write the pictures of ``keyframe run`` beside the result.
    values : the swept values of this case.
    """

    name: str
    group: str
    text: str
    source: str
    path: str | None = None
    smoke: bool = False
    solver: str | None = None
    max_iter: int | None = None
    time_limit: float | None = None
    start: int = 0
    seed: int = 0
    perturbation: float = 1e-3
    pictures: bool = True
    values: dict = dataclasses.field(default_factory=dict)

    def identity(self) -> dict:
        """What a saved result must match to count as this task's (plain JSON values)."""
        return {"task": self.name, "solver": self.solver, "max_iter": self.max_iter, "time_limit": self.time_limit,
                "start": self.start, "seed": self.seed if self.start else None,
                "perturbation": self.perturbation if self.start else None}


def tasks_for(cases, *, smoke: bool = False, solver: str | None = None, max_iter: int | None = None,
              time_limit: float | None = None, pictures: bool = True, starts: int | None = None) -> list[Task]:
    """The tasks of ``cases``: ``starts`` (default each case's own) per case, names checked unique."""
    tasks, seen = [], {}
    for case in cases:
        k = case.starts if starts is None else _checks.integer("starts", starts, minimum=1)
        for start in range(k):
            name = case.name if k == 1 else safe_name(f"{case.name}_start-{start}")
            if name in seen:
                raise ValueError(f"two tasks are both named {name!r} ({seen[name]} and {case.source}); "
                                 "give the scenarios different names (the 'name' key)")
            seen[name] = case.source
            tasks.append(Task(name=name, group=case.name, text=case.text, source=case.source, path=case.path,
                              smoke=smoke, solver=solver, max_iter=max_iter, time_limit=time_limit,
                              start=start, seed=case.seed, perturbation=case.perturbation,
                              pictures=pictures, values=dict(case.values)))
    return tasks
