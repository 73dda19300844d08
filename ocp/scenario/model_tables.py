"""The ``[model]`` and ``[initial_state]`` tables: build the particle model and x0, v0.

``[model] type`` picks one entry of :data:`MODEL_TYPES`; the table's other keys are
that model's constructor parameters. ``[initial_state]`` holds explicit ``x``
(n_particles, dim) [m] and ``v`` [m/s], or the keys of the model's generator
(a flock's ``Flock.initial_state``, a lattice of free particles, a cloth's rest shape).
:func:`register_model` adds a type: a model class of one's own, named in scenario files.
"""

from __future__ import annotations

import inspect
import re

import numpy as np

from models import Chain, Cloth, Flock, FreeParticles, capabilities, obstacles
from models.flock import lattice

from .. import _checks
from .locate import _call, _Context, _init_params, _plain, _signature_params, _Table
from .selection import _grid_indices

__all__ = ["MODEL_TYPES", "register_model"]


def _snake(name: str) -> str:
    """CamelCase -> snake_case ("Ground" -> "ground")."""
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).lower()


class _ModelType:
    """How one ``[model] type`` is built from its table and gets its initial state.

    model_class : the model's class; the table's keys are its constructor parameters.
    size_keys : the keys that set the model's size (what ``[smoke]`` may replace).
    """

    name = ""
    size_keys: tuple = ()
    model_class: type

    def keys(self) -> list[str]:
        """The keys ``[model]`` may hold besides ``type``."""
        return _init_params(self.model_class)

    def build(self, table: _Table):
        params = {k: _plain(v) for k, v in table.data.items() if k != "type"}
        return _call(table, None, self.model_class, **params)

    def initial_keys(self) -> list[str]:
        """The keys ``[initial_state]`` may hold."""
        return ["x", "v"]

    def initial_state(self, model, table: _Table):
        """(x0, v0), each (n_particles, dim) [m], [m/s]."""
        return self._explicit(model, table)

    @staticmethod
    def _explicit(model, table: _Table, x=None, v=None):
        """x0, v0 from the table's ``x`` and ``v`` (each winning over the given default; v defaults to 0)."""
        n, d = model.n_particles, model.dim
        if "x" in table:
            x = table.array("x", ndim=2)
            if x.shape != (n, d):
                table.fail("x", f"{table.what} x has shape {x.shape}; the model has {n} particles in "
                                f"{d}-D, so give ({n}, {d})")
        if "v" in table:
            v = table.array("v", ndim=(1, 2))
            try:
                v = np.broadcast_to(v, (n, d)).copy()
            except ValueError:
                table.fail("v", f"{table.what} v has shape {v.shape}; give ({n}, {d}) or one ({d},) velocity")
        if x is None:
            table.fail(None, f"{table.what} needs x, an ({n}, {d}) array of initial positions [m]")
        return x, np.zeros((n, d)) if v is None else v


class _ClassType(_ModelType):
    """A model class built from its constructor's keywords (``models.Flock``, a registered model).

    The initial state is explicit x, v or, when the class has a method
    ``initial_state(...) -> (x0, v0)``, that method's parameters (a flock's).
    """

    def __init__(self, name: str, model_class: type, size_keys=()):
        self.name, self.model_class, self.size_keys = name, model_class, tuple(size_keys)

    def _generator(self):
        generator = getattr(self.model_class, "initial_state", None)
        return generator if callable(generator) else None

    def initial_keys(self):
        generator = self._generator()
        return ["x", "v"] + ([] if generator is None else _signature_params(generator))

    def initial_state(self, model, table):
        if "x" in table or self._generator() is None:
            extra = [k for k in table.data if k not in ("x", "v")]
            if extra:
                table.fail(extra[0], f"{table.what} {extra[0]!r} cannot be combined with explicit x")
            return self._explicit(model, table)
        params = {k: _plain(v) for k, v in table.data.items()}
        return _call(table, None, model.initial_state, **params)


class _FreeParticlesType(_ModelType):
    """``models.FreeParticles``; the initial state is explicit or a lattice (spacing, center, velocity)."""

    name = "free_particles"
    size_keys = ("n_particles",)
    model_class = FreeParticles

    def initial_keys(self):
        return ["x", "v", "spacing", "center", "velocity"]

    def initial_state(self, model, table):
        if "x" in table:
            return self._explicit(model, table)
        spacing = table.get("spacing", 1.0, "real")
        center = table.array("center", None, ndim=1)
        x = lattice(model.n_particles, model.dim, float(spacing))
        x = x + (np.zeros(model.dim) if center is None else np.asarray(center, float))
        vel = table.array("velocity", np.zeros(model.dim), ndim=1)
        return self._explicit(model, table, x=x, v=np.broadcast_to(vel, x.shape).copy())


class _AtRestType(_ModelType):
    """A model with ``rest_positions`` (cloth, chain): it starts at rest there unless x is given,
    moved by ``offset`` (dim,) [m] with one ``velocity`` (dim,) [m/s]; pinned particles stay at rest."""

    def initial_keys(self):
        return ["x", "v", "offset", "velocity"]

    def initial_state(self, model, table):
        if "x" in table:
            return self._explicit(model, table)
        x = np.array(model.rest_positions, float)
        off = table.array("offset", np.zeros(model.dim), ndim=1)
        if off.shape != (model.dim,):
            table.fail("offset", f"[initial_state] offset must have {model.dim} entries")
        vel = table.array("velocity", np.zeros(model.dim), ndim=1)
        if vel.shape != (model.dim,):
            table.fail("velocity", f"[initial_state] velocity must have {model.dim} entries")
        v = np.broadcast_to(vel, x.shape).copy()
        pinned = capabilities(model).pinned
        if pinned.size:
            v[pinned] = 0.0  # pinned particles never move
        return self._explicit(model, table, x=x + off, v=v)


def _obstacle_types() -> dict:
    """``[[model.obstacles]] type`` -> obstacle class: every subclass of models.obstacles.Obstacle."""
    base = obstacles.Obstacle
    return {_snake(name): obj for name, obj in vars(obstacles).items()
            if inspect.isclass(obj) and issubclass(obj, base) and obj is not base}


class _ClothType(_AtRestType):
    """``models.Cloth.grid(rows, cols, ...)``; obstacles as ``[[model.obstacles]]`` tables.

    Keys: the parameters of ``Cloth.grid`` (rows, cols, spacing, origin, plane,
    pinned) and of ``Cloth`` (mass, stiffnesses, dampings, gravity, drag,
    integrator, ...), plus ``obstacles``: tables with ``type`` = "plane",
    "ground", "sphere" or "torus" and that obstacle's parameters.
    """

    name = "cloth"
    size_keys = ("rows", "cols")
    model_class = Cloth
    _STRUCTURE = ("rest_positions", "faces", "stretch_springs", "shear_springs", "bend_springs",
                  "grid_shape")  # Cloth fields that Cloth.grid computes

    def keys(self):
        keys = _signature_params(Cloth.grid)
        return keys + [k for k in _init_params(Cloth) if k not in self._STRUCTURE and k not in keys]

    def build(self, table):
        for key in ("rows", "cols"):
            table.get(key, kind="int")
        params = {k: _plain(v) for k, v in table.data.items() if k not in ("type", "obstacles")}
        if "pinned" in params and isinstance(table.data["pinned"], dict):
            params["pinned"] = _grid_indices(_Table(table.ctx, table.data["pinned"],
                                                    table.path + ("pinned",), ["rows", "cols"],
                                                    "[model] pinned"),
                                             (table.data.get("rows"), table.data.get("cols")))
        elif isinstance(params.get("pinned"), np.ndarray):
            params["pinned"] = params["pinned"].tolist()  # Cloth checks them: 0.5 is no index
        if "obstacles" in table:
            params["obstacles"] = self._obstacles(table)
        rows, cols = params.pop("rows"), params.pop("cols")
        return _call(table, None, Cloth.grid, rows, cols, **params)

    @staticmethod
    def _obstacles(table: _Table) -> tuple:
        """The obstacles of the ``[[model.obstacles]]`` tables, in order."""
        specs = table.get("obstacles", kind="list")
        kinds = _obstacle_types()
        built = []
        for i, spec in enumerate(specs):
            path = table.path + ("obstacles", i)
            if not isinstance(spec, dict) or "type" not in spec:
                table.ctx.fail(path, f"[[model.obstacles]] #{i + 1} needs type = one of {', '.join(sorted(kinds))}")
            kind = spec["type"]
            if not isinstance(kind, str) or kind not in kinds:
                table.ctx.fail(path + ("type",), f"unknown obstacle type {kind!r}"
                                                 f"{_checks.suggest(str(kind), kinds)}")
            sub = _Table(table.ctx, spec, path, ["type"] + _init_params(kinds[kind]),
                         f"[[model.obstacles]] #{i + 1}")
            built.append(_call(sub, None, kinds[kind], **{k: _plain(v) for k, v in spec.items() if k != "type"}))
        return tuple(built)


class _ChainType(_AtRestType):
    """``models.Chain(n_particles, length, ...)``; obstacles as ``[[model.obstacles]]`` tables (as for a cloth)."""

    name = "chain"
    size_keys = ("n_particles",)
    model_class = Chain

    def build(self, table):
        params = {k: _plain(v) for k, v in table.data.items() if k not in ("type", "obstacles")}
        if isinstance(params.get("pinned"), np.ndarray):
            params["pinned"] = params["pinned"].tolist()  # Chain checks them: 0.5 is no index
        if "obstacles" in table:
            params["obstacles"] = _ClothType._obstacles(table)
        return _call(table, None, Chain, **params)


#: ``[model] type`` -> how it is built; :func:`register_model` adds entries.
MODEL_TYPES: dict[str, _ModelType] = {t.name: t for t in (_ClassType("flock", Flock, ("n_agents",)),
                                                          _FreeParticlesType(), _ClothType(), _ChainType())}
_TYPE_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


def register_model(name: str, model_class: type, *, size_keys=(), replace: bool = False) -> None:
    """Make ``[model] type = name`` in scenario files build ``model_class``.

    name : letters, digits and "_", starting with a letter. A name already registered
        (flock, free_particles, cloth, chain, or an earlier registration) is refused unless ``replace``.
    model_class : the model's class. The keyword parameters of its constructor (a dataclass's
        init fields) are the ``[model]`` keys besides ``type``; its instances are particle models
        (:class:`models.ParticleModel`: n_particles, dim, masses, n_state, ``step_function(dt)``).
        ``[initial_state]`` holds explicit ``x`` (n_particles, dim) [m] and ``v`` [m/s] (default 0)
        or, when the class has a method ``initial_state(...) -> (x0, v0)``, that method's parameters.
    size_keys : the ``[model]`` keys that set the model's size and that ``[smoke]`` may replace
        (``[smoke]`` knows n_agents, n_particles, rows and cols).

    Registration is per process (a batch's worker processes need it too). Every refusal is
    a ValueError or TypeError naming the fix.
    """
    if not isinstance(name, str) or not _TYPE_NAME.fullmatch(name):
        raise ValueError(f"register_model: the name must be letters, digits or '_', starting with a letter "
                         f"(it is [model] type), got {name!r}")
    if name in MODEL_TYPES and not replace:
        existing = MODEL_TYPES[name].model_class
        raise ValueError(f"register_model({name!r}): a model type named {name!r} is already registered "
                         f"({existing.__module__}.{existing.__qualname__}); choose another name, or pass "
                         "replace=True to replace it")
    if not inspect.isclass(model_class):
        raise TypeError(f"register_model({name!r}): give the model's class (its constructor's keywords are the "
                        f"[model] keys), got {type(model_class).__name__} {model_class!r}")
    if not callable(getattr(model_class, "step_function", None)):
        raise TypeError(f"register_model({name!r}): {model_class.__qualname__} is not a particle model: it has no "
                        "step_function(dt) method (see models.ParticleModel: n_particles, dim, masses, n_state, "
                        "step_function(dt) -> casadi.Function)")
    keys = _init_params(model_class)
    if "type" in keys:
        raise ValueError(f"register_model({name!r}): {model_class.__qualname__} has a parameter 'type', which "
                         "[model] uses for the model type; rename the parameter")
    unknown = [k for k in size_keys if k not in keys]
    if unknown:
        raise ValueError(f"register_model({name!r}): size key {unknown[0]!r} is not a parameter of "
                         f"{model_class.__qualname__} (its parameters: {', '.join(keys)})")
    MODEL_TYPES[name] = _ClassType(name, model_class, size_keys)


def _read_model(ctx: _Context, top: _Table) -> tuple[_ModelType, object]:
    """(model type, model) from the ``[model]`` table."""
    model_data = top.get("model", kind="table")
    if "type" not in model_data:
        ctx.fail(("model",), f"[model] needs type = one of {', '.join(MODEL_TYPES)}")
    kind = model_data["type"]
    if not isinstance(kind, str) or kind not in MODEL_TYPES:
        ctx.fail(("model", "type"), f"unknown model type {kind!r}{_checks.suggest(str(kind), MODEL_TYPES)}")
    model_type = MODEL_TYPES[kind]
    model_table = _Table(ctx, model_data, ("model",), ["type"] + model_type.keys())
    return model_type, model_type.build(model_table)


def _read_initial_state(ctx: _Context, top: _Table, model_type: _ModelType, model) -> tuple:
    """(x0, v0), each (n_particles, dim) [m], [m/s], from the ``[initial_state]`` table."""
    initial_table = _Table(ctx, top.get("initial_state", {}, "table"), ("initial_state",),
                           model_type.initial_keys())
    return model_type.initial_state(model, initial_table)
