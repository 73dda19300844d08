"""Validation of a :class:`models.Cloth`'s arguments (called from its ``__post_init__``).

Each function checks a group of fields of the frozen cloth and sets their normalised
values (arrays, tuples) in place; a bad value is a ValueError or TypeError naming the
field and the fix.
"""

from __future__ import annotations

import numpy as np

from .. import _checks, linear_solve
from ..integrators import LINEAR_SOLVERS
from ..obstacles import Obstacle
from . import mesh, springs

__all__ = ["INTEGRATORS", "SPRING_FAMILIES", "validate_options", "validate_params", "validate_springs"]

SPRING_FAMILIES = ("stretch", "shear", "bend")
INTEGRATORS = ("symplectic_euler", "implicit_euler")


def _set(obj, name: str, value) -> None:
    """Set a field of a frozen dataclass (during __post_init__)."""
    object.__setattr__(obj, name, value)


def _nonnegative(name: str, value, shape: tuple) -> np.ndarray:
    arr = _checks.float_array(name, value, shape)
    if np.any(arr < 0):
        raise ValueError(f"{name} must be >= 0, got min {arr.min()}; stiffness and damping "
                         "cannot be negative")
    return arr


def _choice(name: str, value, valid: tuple) -> None:
    if value not in valid:
        raise ValueError(f"{name} must be one of {valid}, got {value!r}{_checks.suggest(str(value), valid)}")


def _obstacles(value) -> tuple:
    """One obstacle or a sequence of them, as a tuple."""
    obstacles = (value,) if isinstance(value, Obstacle) else tuple(value)
    for ob in obstacles:
        if not isinstance(ob, Obstacle):
            raise TypeError(f"obstacles must hold models.obstacles objects (Plane, Ground, Sphere, "
                            f"Torus), got {type(ob).__name__}")
    return obstacles


def _families(value) -> tuple:
    """One spring family or a sequence of them, as a tuple in the order of SPRING_FAMILIES."""
    families = (value,) if isinstance(value, str) else tuple(value)
    for fam in families:
        if fam not in SPRING_FAMILIES:
            raise ValueError(f"implicit_families holds {fam!r}; valid families are {SPRING_FAMILIES}")
    return tuple(f for f in SPRING_FAMILIES if f in families)


def validate_springs(cloth, X: np.ndarray) -> None:
    """The three spring families of ``cloth`` (a :class:`models.Cloth` in its ``__post_init__``), and
    from them ``springs``, ``family`` and ``rest_lengths``; X (n_particles, 3) rest positions [m]."""
    fams = [mesh.index_rows(f"{fam}_springs", getattr(cloth, f"{fam}_springs"), X.shape[0], 2)
            for fam in SPRING_FAMILIES]
    for fam, S in zip(SPRING_FAMILIES, fams, strict=True):
        _set(cloth, f"{fam}_springs", S)
    pairs = np.concatenate(fams, axis=0)
    _set(cloth, "rest_lengths", springs.check_springs(X, pairs))
    _set(cloth, "springs", pairs)
    _set(cloth, "family", np.concatenate([np.full(len(S), k) for k, S in enumerate(fams)]).astype(int))


def validate_params(cloth, n: int) -> None:
    """Stiffness and damping per spring, masses, gravity, pinned particles and drag (n particles)."""
    stiff, damp = [], []
    for fam in SPRING_FAMILIES:
        shape = (len(getattr(cloth, f"{fam}_springs")),)
        stiff.append(_nonnegative(f"{fam}_stiffness", getattr(cloth, f"{fam}_stiffness"), shape))
        damp.append(_nonnegative(f"{fam}_damping", getattr(cloth, f"{fam}_damping"), shape))
    _set(cloth, "stiffness", np.concatenate(stiff))
    _set(cloth, "damping", np.concatenate(damp))
    _set(cloth, "masses", _checks.float_array("mass", cloth.mass, (n,), positive=True))
    g = np.zeros(cloth.dim) if cloth.gravity is None else _checks.vector("gravity", cloth.gravity, cloth.dim)
    _set(cloth, "_g", g)
    _set(cloth, "pinned", _checks.indices("pinned", cloth.pinned, n))
    _set(cloth, "drag", _checks.real("drag", cloth.drag, nonnegative=True))


def validate_options(cloth, n: int) -> None:
    """Obstacles, integrator, linear solver, preconditioner, compression, CG settings, implicit
    families and grid shape (n particles)."""
    _set(cloth, "obstacles", _obstacles(cloth.obstacles))
    _choice("integrator", cloth.integrator, INTEGRATORS)
    _choice("linear_solver", cloth.linear_solver, LINEAR_SOLVERS)
    _choice("preconditioner", cloth.preconditioner, linear_solve.PRECONDITIONERS)
    _set(cloth, "compression", str(springs.check_compression(cloth.compression)))
    if cloth.compression == "clamped" and cloth.integrator != "implicit_euler":
        raise ValueError(f"compression='clamped' changes the implicit step's Jacobian only; with "
                         f"integrator={cloth.integrator!r} it would do nothing: use integrator='implicit_euler' "
                         "or drop compression")
    _set(cloth, "cg_tolerance", _checks.real("cg_tolerance", cloth.cg_tolerance, positive=True))
    if cloth.cg_iterations is not None:
        _set(cloth, "cg_iterations", _checks.integer("cg_iterations", cloth.cg_iterations, minimum=1))
    _set(cloth, "implicit_families", _families(cloth.implicit_families))
    if cloth.grid_shape is not None:
        rows, cols = (int(s) for s in cloth.grid_shape)
        if rows * cols != n:
            raise ValueError(f"grid_shape {cloth.grid_shape} does not match {n} particles")
        _set(cloth, "grid_shape", (rows, cols))
