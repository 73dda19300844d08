"""The ``[controls]`` table: the control map C_n, the bounds on u and the force limit F_max."""

from __future__ import annotations

import numpy as np

from .. import _checks
from ..controls import PerParticleForces, SharedForce, SplineForces, SubsetForces
from ..scaling import CONTROL_SCALES
from .locate import _call, _Context, _init_params, _plain, _Table
from .selection import _selection

#: ``[controls] type`` -> (ControlMap class, its option keys).
_CONTROL_TYPES = {"per_particle": (PerParticleForces, [])}
_CONTROL_TYPES.update({name: (cls, _init_params(cls)) for name, cls in
                       (("spline", SplineForces), ("shared", SharedForce), ("subset", SubsetForces))})


def _read_controls(ctx: _Context, top: _Table, model, x0):
    """(control map C_n, u_bounds, F_max, control_scale) from the ``[controls]`` table.

    type = "per_particle" (default) | "spline" | "shared" | "subset", with that map's
    parameters (n_knots, degree; subset: particles, selected like a keyframe's);
    lower / upper: bounds on u [N] (None if absent); force_limit: F_max on each particle's
    force [N] (None if absent); scale: the variables the solver works on,
    ``KeyframeProblem(control_scale=...)`` (one of :data:`ocp.scaling.CONTROL_SCALES`;
    None if absent, the problem's default).
    x0 : (n_particles, dim) initial positions [m], for a ``nearest`` selection.
    """
    data = top.get("controls", {}, "table")
    kind = data.get("type", "per_particle")
    if not isinstance(kind, str) or kind not in _CONTROL_TYPES:
        ctx.fail(("controls", "type"),
                 f"unknown controls type {kind!r}{_checks.suggest(str(kind), _CONTROL_TYPES)}")
    cls, params = _CONTROL_TYPES[kind]
    table = _Table(ctx, data, ("controls",), ["type", "lower", "upper", "force_limit", "scale"] + params)
    kwargs = {}
    for key in params:
        if key not in table:
            continue
        if key == "particles":
            sel = _selection(table, model, x0)
            kwargs[key] = tuple(range(model.n_particles)) if sel is None else tuple(int(i) for i in sel)
        else:
            kwargs[key] = _plain(table.get(key))
    controls = _call(table, None, cls, **kwargs)
    bounds = None
    if "lower" in table or "upper" in table:
        lo = float(table.get("lower", -np.inf, "bound"))
        hi = float(table.get("upper", np.inf, "bound"))
        if lo == np.inf:
            table.fail("lower", "[controls] lower = inf leaves no admissible control; give a finite lower "
                                "bound, or -inf (or no lower key) for none")
        if hi == -np.inf:
            table.fail("upper", "[controls] upper = -inf leaves no admissible control; give a finite upper "
                                "bound, or inf (or no upper key) for none")
        if lo > hi:
            table.fail("lower", f"[controls] lower = {lo} exceeds upper = {hi}")
        if lo == hi:
            table.fail("lower", f"[controls] lower = upper = {lo} fixes every control, leaving nothing to "
                                "optimise; give lower < upper")
        # lower = -inf and upper = inf is no bound at all
        bounds = None if (lo, hi) == (-np.inf, np.inf) else (lo, hi)
    force_limit = None
    if "force_limit" in table:
        force_limit = float(table.get("force_limit", kind="real"))
    scale = None
    if "scale" in table:
        scale = table.get("scale", kind="str")
        if scale not in CONTROL_SCALES:
            table.fail("scale", f"[controls] scale = {scale!r} is unknown{_checks.suggest(scale, CONTROL_SCALES)}; "
                                f"use one of {', '.join(map(repr, CONTROL_SCALES))}")
    return controls, bounds, force_limit, scale
