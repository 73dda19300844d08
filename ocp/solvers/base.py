"""What every solver is: the contract :func:`ocp.solve`, scenario files, the command line and
batches rely on, the registry of named solvers, and the one path from a stop request to a
:class:`ocp.Status`.

A solver is a frozen settings object (Optimistix's strategy objects): its fields
are its options, and ``run(problem, u0) -> Solution`` solves a problem from a
flat initial guess. Scenario files, ``--solver``, ``keyframe compare`` and
``keyframe batch`` name solvers through :data:`SOLVERS`; :func:`register_solver`
adds one, and checks that it keeps the contract of :class:`AbstractSolver`.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
import inspect
import re
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..solution import Solution, Status

__all__ = ["RUN_SETTINGS", "SOLVERS", "AbstractSolver", "SolverEntry", "StopSolve", "available_solvers",
           "register_solver", "renamed_field", "stopping_status"]

#: The settings the command line and batches set on every solver they build, by keyword, through
#: its registered factory (``factory(**options, callback=..., max_iter=..., time_limit=...)``):
#: every registered solver must accept them (see :class:`AbstractSolver`).
RUN_SETTINGS = ("callback", "max_iter", "time_limit")


class AbstractSolver(abc.ABC):
    """The contract of a solver: what :func:`ocp.solve`, scenario files, ``keyframe run``,
    ``resume``, ``compare`` and ``keyframe batch`` use, and nothing else.

    Write a solver as a frozen dataclass subclassing this class, its options as fields
    with defaults, and register it (:func:`ocp.register_solver`) to name it in scenario
    files and on the command line.

    Must define
    -----------
    name : (property) a short name for tables, plots and ``Solution.solver`` ("lbfgs", …).
    run(problem, u0) -> Solution : minimise φ of the :class:`ocp.KeyframeProblem` from the flat
        controls u0 (n_controls,) and return a :class:`ocp.Solution` holding the best iterate
        found, whatever the reason it stopped (``status``). It may leave ``Solution.dt``
        None: :func:`ocp.solve` sets it to ``problem.dt``.

    Settings the command line and batches drive (:data:`RUN_SETTINGS`)
    --------------------------------------------------------------------
    A registered solver takes each as a keyword of its constructor (a dataclass field);
    the defaults below are the class's, so a field may be omitted only by a solver that
    is never registered.

    callback : ``callback(iterate)`` with an :class:`ocp.Iterate` at the start (iteration 0)
        and after every iteration, or None. The command line's progress lines, periodic saves
        and Ctrl-C run in it, as do a batch's periodic saves. Whatever it raises ends the
        solve with the best iterate so far, not an error: a KeyboardInterrupt with status
        INTERRUPTED, a :class:`StopSolve` with its status (:class:`stopping_status` does both).
    max_iter : the iteration limit (None: the solver's own); ``--max-iter``, a stage's
        ``max_iter`` and ``[smoke] max_iter`` set it. Reaching it: status MAX_ITERATIONS.
    time_limit : seconds of wall time (None: none); ``--time-limit`` and ``[smoke] time_limit``
        set it. Reaching it: status TIME_LIMIT.

    Optional
    --------
    codegen : True if :func:`ocp.solve` (and the command line, which announces it) should
        compile the problem to C first; default False.
    replace(**changes) : a copy with some settings changed (default :func:`dataclasses.replace`,
        so a solver that is not a dataclass overrides it). :func:`ocp.solve` uses it to hand
        the callback physical controls when the problem scales them.

    A scenario file builds every registered solver once with its options, so every option
    needs a default and building one must be cheap (no work before ``run``).
    """

    codegen: bool = False
    callback: Callable | None = None
    max_iter: int | None = None
    time_limit: float | None = None

    @property
    @abc.abstractmethod
    def name(self) -> str: ...

    @abc.abstractmethod
    def run(self, problem, u0: np.ndarray) -> Solution: ...

    def replace(self, **changes) -> AbstractSolver:
        """A copy of this solver with the settings ``changes`` (e.g. ``callback=``) changed."""
        if not dataclasses.is_dataclass(self):
            raise TypeError(f"{type(self).__name__} is not a dataclass: define {type(self).__name__}.replace"
                            "(**changes) returning a changed copy (or make it a frozen dataclass)")
        return dataclasses.replace(self, **changes)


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
    factory : ``factory(**options) -> solver`` (an :class:`AbstractSolver`).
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
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]*")


def dataclass_options(cls, drop=()) -> frozenset:
    """The init fields of dataclass ``cls`` a scenario may set (all but ``drop`` and the reserved ones)."""
    return frozenset(f.name for f in dataclasses.fields(cls) if f.init) - _RESERVED_OPTIONS - set(drop)


def register_solver(name: str, factory: Callable[..., Any], options=None, description: str = "", *,
                    replace: bool = False) -> None:
    """Make a solver available to scenario files (``[solver] name``), ``--solver``, ``compare`` and batches.

    name : letters, digits, "-" and "_", starting with a letter; also the name of its
        ``[solver.<name>]`` table. A name already registered is refused unless ``replace``.
    factory : the solver's class (a subclass of :class:`AbstractSolver`, normally a frozen
        dataclass), or a function ``factory(**options)`` returning one. It must accept the
        keywords of :data:`RUN_SETTINGS` (callback, max_iter, time_limit), which the command
        line and batches always may pass, and build with no arguments (all options have defaults).
    options : the option names a scenario may set; default the init fields of a dataclass
        ``factory`` (callback and verbose are never scenario options).
    description : one line for ``--help``.

    Registration is per process: a batch on worker processes needs the solver registered
    in the workers too (import the module that registers it there, e.g. with a Dask
    ``WorkerPlugin``). Every refusal is a ValueError or TypeError naming the fix.
    """
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ValueError(f"register_solver: the name must be letters, digits, '-' or '_', starting with a letter "
                         f"(it names the [solver.<name>] table), got {name!r}")
    if name in SOLVERS and not replace:
        raise ValueError(f"register_solver({name!r}): a solver named {name!r} is already registered "
                         f"({_qualname(SOLVERS[name].factory)}); choose another name, or pass replace=True "
                         "to replace it")
    if not callable(factory):
        raise TypeError(f"register_solver({name!r}): factory must be a solver class (a subclass of "
                        f"ocp.AbstractSolver) or a function returning one, got {type(factory).__name__}")
    if inspect.isclass(factory) and not issubclass(factory, AbstractSolver):
        raise TypeError(f"register_solver({name!r}): {factory.__qualname__} is not a solver: subclass "
                        "ocp.AbstractSolver (a frozen dataclass with name, run(problem, u0) and the fields "
                        "callback, max_iter, time_limit)")
    if options is None:
        if not dataclasses.is_dataclass(factory):
            raise ValueError(f"register_solver({name!r}): give options (the option names) for a "
                             "factory that is not a dataclass")
        options = dataclass_options(factory)
    options = frozenset(options) - _RESERVED_OPTIONS
    _check_run_settings(name, factory)
    _check_names(name, options, replace)
    try:
        built = factory()
    except (TypeError, ValueError) as exc:
        raise TypeError(f"register_solver({name!r}): {_qualname(factory)}() failed ({exc}); give every "
                        "option a default, since every scenario file builds each registered solver once "
                        "to check its options") from None
    if not isinstance(built, AbstractSolver):
        raise TypeError(f"register_solver({name!r}): {_qualname(factory)}() returned a "
                        f"{type(built).__name__}, not a solver: return an instance of a subclass of "
                        "ocp.AbstractSolver")
    SOLVERS[name] = SolverEntry(name, factory, options, description)


def _check_run_settings(name: str, factory) -> None:
    """Refuse a factory that cannot take callback, max_iter and time_limit (what ``keyframe run`` passes)."""
    try:
        parameters = inspect.signature(factory).parameters
    except (TypeError, ValueError):  # no signature to read (a builtin): building it will tell
        return
    if any(p.kind is p.VAR_KEYWORD for p in parameters.values()):
        return
    missing = [s for s in RUN_SETTINGS if s not in parameters]
    if missing:
        fields = "; ".join(f"{s}: {t} = None" for s, t in
                           (("callback", "Callable | None"), ("max_iter", "int | None"),
                            ("time_limit", "float | None")) if s in missing)
        raise TypeError(f"register_solver({name!r}): {_qualname(factory)} does not accept {', '.join(missing)}, "
                        "which keyframe run, resume, compare and batch pass to every solver (see "
                        f"ocp.AbstractSolver): add the field(s) {fields} and honour them in run()")


def _check_names(name: str, options: frozenset, replace: bool) -> None:
    """A solver's name and options share the ``[solver]`` table with every other solver's: no clashes."""
    others = {n: e for n, e in SOLVERS.items() if not (replace and n == name)}
    shared = set().union(*(e.options for e in others.values())) if others else set()
    if name == "name" or name in shared:
        raise ValueError(f"register_solver({name!r}): {name!r} is an option key of the [solver] table; "
                         "choose another name")
    clash = sorted(options & (set(others) | {"name"}))
    if clash:
        raise ValueError(f"register_solver({name!r}): option {clash[0]!r} is the name of a registered solver "
                         "(or the [solver] name key); rename the option")


def _qualname(factory) -> str:
    return f"{getattr(factory, '__module__', '?')}.{getattr(factory, '__qualname__', repr(factory))}"


def available_solvers() -> list[str]:
    """Names of the registered solvers, in registration order."""
    return list(SOLVERS)
