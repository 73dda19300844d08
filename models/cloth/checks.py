"""Validation of a :class:`models.Cloth`'s arguments (called from its ``__post_init__``).

Each function checks a group of fields of the frozen cloth and sets their normalised
values (arrays, tuples) in place; a bad value is a ValueError or TypeError naming the
field and the fix.
"""

from __future__ import annotations

import numpy as np

from .. import _checks, linear_solve
from .._checks import nonnegative_array, set_field
from ..integrators import LINEAR_SOLVERS
from ..obstacles import as_obstacles
from . import mesh, springs

__all__ = ["INTEGRATORS", "SPRING_FAMILIES", "validate_options", "validate_params", "validate_springs"]

SPRING_FAMILIES = ("stretch", "shear", "bend")
INTEGRATORS = ("symplectic_euler", "implicit_euler")


def _choice(name: str, value, valid: tuple) -> None:
    if value not in valid:
        raise ValueError(f"{name} must be one of {valid}, got {value!r}{_checks.suggest(str(value), valid)}")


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
        set_field(cloth, f"{fam}_springs", S)
    pairs = np.concatenate(fams, axis=0)
    set_field(cloth, "rest_lengths", springs.check_springs(X, pairs))
    set_field(cloth, "springs", pairs)
    set_field(cloth, "family", np.concatenate([np.full(len(S), k) for k, S in enumerate(fams)]).astype(int))


def validate_params(cloth, n: int) -> None:
    """Stiffness and damping per spring, masses, gravity, pinned particles and drag (n particles)."""
    stiff, damp = [], []
    for fam in SPRING_FAMILIES:
        shape = (len(getattr(cloth, f"{fam}_springs")),)
        stiff.append(nonnegative_array(f"{fam}_stiffness", getattr(cloth, f"{fam}_stiffness"), shape))
        damp.append(nonnegative_array(f"{fam}_damping", getattr(cloth, f"{fam}_damping"), shape))
    set_field(cloth, "stiffness", np.concatenate(stiff))
    set_field(cloth, "damping", np.concatenate(damp))
    set_field(cloth, "masses", _checks.float_array("mass", cloth.mass, (n,), positive=True))
    g = np.zeros(cloth.dim) if cloth.gravity is None else _checks.vector("gravity", cloth.gravity, cloth.dim)
    set_field(cloth, "_g", g)
    set_field(cloth, "pinned", _checks.indices("pinned", cloth.pinned, n))
    set_field(cloth, "drag", _checks.real("drag", cloth.drag, nonnegative=True))


def validate_options(cloth, n: int) -> None:
    """Obstacles, integrator, linear solver, preconditioner, compression, CG settings, implicit
    families and grid shape (n particles)."""
    set_field(cloth, "obstacles", as_obstacles(cloth.obstacles))
    _choice("integrator", cloth.integrator, INTEGRATORS)
    _choice("linear_solver", cloth.linear_solver, LINEAR_SOLVERS)
    _choice("preconditioner", cloth.preconditioner, linear_solve.PRECONDITIONERS)
    set_field(cloth, "compression", str(springs.check_compression(cloth.compression)))
    if cloth.compression == "clamped" and cloth.integrator != "implicit_euler":
        raise ValueError(f"compression='clamped' changes the implicit step's Jacobian only; with "
                         f"integrator={cloth.integrator!r} it would do nothing: use integrator='implicit_euler' "
                         "or drop compression")
    set_field(cloth, "cg_tolerance", _checks.real("cg_tolerance", cloth.cg_tolerance, positive=True))
    if cloth.cg_iterations is not None:
        set_field(cloth, "cg_iterations", _checks.integer("cg_iterations", cloth.cg_iterations, minimum=1))
    set_field(cloth, "implicit_families", _families(cloth.implicit_families))
    if cloth.grid_shape is not None:
        rows, cols = (int(s) for s in cloth.grid_shape)
        if rows * cols != n:
            raise ValueError(f"grid_shape {cloth.grid_shape} does not match {n} particles")
        set_field(cloth, "grid_shape", (rows, cols))
