"""What every solver is: the interface :func:`ocp.solve` drives, the registry of named solvers,
and the one path from a stop request to a :class:`ocp.Status`.

A solver is a frozen settings object (Optimistix's strategy objects): its fields
are its options, and ``run(problem, u0) -> Solution`` solves a problem from a
flat initial guess. Scenario files, ``--solver`` and ``keyframe compare`` name
solvers through :data:`SOLVERS`.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..solution import Solution, Status

__all__ = ["SOLVERS", "AbstractSolver", "SolverEntry", "StopSolve", "available_solvers", "register_solver",
           "renamed_field", "stopping_status"]


class AbstractSolver(abc.ABC):
    """The interface of a solver.

    name : a short name for tables and plots ("lbfgs", "ipopt", …).
    codegen : True if :func:`ocp.solve` should compile the problem first.
    run(problem, u0) : minimise φ from the flat controls u0 (n_controls,) and
        return a :class:`ocp.Solution` holding the best iterate found.
    """

    codegen: bool = False

    @property
    @abc.abstractmethod
    def name(self) -> str: ...

    @abc.abstractmethod
    def run(self, problem, u0: np.ndarray) -> Solution: ...


class StopSolve(Exception):
    """Raised from a callback (or by the tracker) to end a solve with ``status``."""

    def __init__(self, status: Status):
        super().__init__(status.name)
        self.status = status


class StopRecord:
    """Where :func:`stopping_status` writes the status of an interrupted solve (None if it ran out)."""

    status: Status | None = None


class stopping_status:  # noqa: N801 (used as a function: ``with stopping_status() as stop``)
    """Turn a :class:`StopSolve` or a KeyboardInterrupt inside the block into a status.

    ::

        with stopping_status() as stop:
            run_the_optimiser()
        status = stop.status or status_from_the_optimiser

    A Ctrl-C that lands inside a CasADi call (e.g. in a progress callback that
    CasADi calls) surfaces as a SystemError ("… returned a result with an
    exception set") whose cause is the KeyboardInterrupt: it counts as one.
    A class rather than a generator: a Ctrl-C on entering cannot leave it half set up.
    """

    def __enter__(self) -> StopRecord:
        self.record = StopRecord()
        return self.record

    def __exit__(self, kind, exc, traceback) -> bool:
        if kind is None:
            return False
        if issubclass(kind, StopSolve):
            self.record.status = exc.status
        elif issubclass(kind, KeyboardInterrupt) or (
                issubclass(kind, SystemError) and isinstance(exc.__cause__, KeyboardInterrupt)):
            self.record.status = Status.INTERRUPTED
        else:
            return False
        return True


def renamed_field(old: str, new: str):
    """Class decorator for a dataclass whose field ``new`` used to be called ``old``.

    ``cls(old=value)`` still works, as ``cls(new=value)``, and ``obj.old`` still
    reads ``obj.new``; both warn with a DeprecationWarning. Giving both is a TypeError.
    """

    def decorate(cls):
        init = cls.__init__
        message = f"{cls.__name__}.{old} is deprecated: use {cls.__name__}.{new}"

        @functools.wraps(init)
        def __init__(self, *args, **kwargs):
            if old in kwargs:
                if new in kwargs:
                    raise TypeError(f"{cls.__name__}() got both {new} and {old} (its deprecated name); give {new}")
                warnings.warn(message, DeprecationWarning, stacklevel=2)
                kwargs[new] = kwargs.pop(old)
            init(self, *args, **kwargs)

        def read_old(self):
            warnings.warn(message, DeprecationWarning, stacklevel=2)
            return getattr(self, new)

        cls.__init__ = __init__
        setattr(cls, old, property(read_old, doc=f"Deprecated name of {new}."))
        return cls

    return decorate


# ---------------------------------------------------------------------------- registry
@dataclass(frozen=True)
class SolverEntry:
    """A solver a scenario can name.

    name : the name used in ``[solver]``, ``--solver`` and ``compare``.
    factory : ``factory(**options) -> solver`` (an object :func:`ocp.solve` accepts).
    options : the option names a scenario may set for it.
    description : one line for ``--help``.
    """

    name: str
    factory: Callable[..., Any]
    options: frozenset
    description: str = ""


SOLVERS: dict[str, SolverEntry] = {}

# Settings the command line drives itself; a scenario cannot set them.
_RESERVED_OPTIONS = frozenset({"callback", "verbose"})


def dataclass_options(cls, drop=()) -> frozenset:
    """The init fields of dataclass ``cls`` a scenario may set (all but ``drop`` and the reserved ones)."""
    return frozenset(f.name for f in dataclasses.fields(cls) if f.init) - _RESERVED_OPTIONS - set(drop)


def register_solver(name: str, factory: Callable[..., Any], options=None, description: str = "") -> None:
    """Make a solver available to scenarios, ``--solver`` and ``compare``.

    ``options`` defaults to the init fields of ``factory`` when it is a dataclass.
    """
    if options is None:
        if not dataclasses.is_dataclass(factory):
            raise ValueError(f"register_solver({name!r}): give options (the option names) for a "
                             "factory that is not a dataclass")
        options = dataclass_options(factory)
    SOLVERS[name] = SolverEntry(name, factory, frozenset(options) - _RESERVED_OPTIONS, description)


def available_solvers() -> list[str]:
    """Names of the registered solvers, in registration order."""
    return list(SOLVERS)
