"""Staged solves: the ``[[stages]]`` tables, preparatory solves that warm-start the scenario's own solve.

A stage solves a variant of the scenario's problem for an iteration budget: a
subset of its keyframes, other weights W_n or α, or a coarser resolution
(coarse-to-fine). Its controls warm-start the next stage, and the last stage's
warm-start the scenario's problem itself (every keyframe, the ``[solver]``
settings), which is always solved last::

    [[stages]]                 # first steer the falling cloth above the ring
    name = "fall"
    keyframes = [1]            # numbers of [[keyframes]] tables, from 1, in file order
    max_iter = 40
    smoke = { max_iter = 20 }  # what changes in smoke runs

Keys: ``name``; ``keyframes`` (default all); ``weights`` (one per chosen
keyframe, replacing theirs); ``alpha``; ``smoothness`` (β); ``max_iter``; the sizes
``n_steps``, ``n_agents``, ``n_particles``, ``rows``, ``cols`` and a ``[stages.model]`` table,
merged into the scenario as ``[smoke]`` merges its own; ``smoke``, a table of
these keys that wins in smoke runs. At another resolution the keyframes are
read again (select particles by ``rows = [-1]`` or ``nearest`` so that they exist
at every size). Controls move between resolutions with
:func:`ocp.transfer_controls` (forces per unit mass, interpolated in space and time).

:func:`solve_stages` runs them (``keyframe run`` does the same, with progress).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..coarse_to_fine import transfer_controls
from ..problem import KeyframeProblem
from ..solution import Solution, Status
from ..solve import solve
from .locate import _Context, _Table
from .smoke import _SIZE_KEYS

__all__ = ["Stage", "carry_controls", "solve_stages"]

_RESOLUTION_KEYS = ("n_steps",) + _SIZE_KEYS
_STAGE_KEYS = ["name", "keyframes", "weights", "alpha", "smoothness", "max_iter", "model", "smoke",
               *_RESOLUTION_KEYS]


@dataclass(frozen=True, eq=False)
class Stage:
    """One preparatory solve of a scenario (``Scenario.stages``).

    name : the stage's name (default "stage k").
    problem : the :class:`ocp.KeyframeProblem` it solves.
    keyframes : (K_s,) numbers (from 1) of the scenario's keyframes it keeps.
    max_iter : its iteration budget, or None for the solver's.
    """

    name: str
    problem: KeyframeProblem
    keyframes: tuple[int, ...]
    max_iter: int | None = None


def _read_stages(ctx: _Context, data: dict, problem: KeyframeProblem, smoke: bool, build) -> tuple[Stage, ...]:
    """The stages of ``data`` (the scenario after its smoke overrides).

    build(data, keyframe_scale) -> KeyframeProblem builds the scenario's problem from
    a changed copy of ``data`` (for stages at another resolution).
    """
    specs = data.get("stages", [])
    if not isinstance(specs, list):
        ctx.fail(("stages",), "stages must be an array of tables: write each as [[stages]]")
    return tuple(_read_stage(ctx, data, spec, k, problem, smoke, build) for k, spec in enumerate(specs))


def _read_stage(ctx, data, spec, k, problem, smoke, build) -> Stage:
    path, where = ("stages", k), f"[[stages]] #{k + 1}"
    if not isinstance(spec, dict):
        ctx.fail(path, f"{where} must be a table")
    table = _Table(ctx, spec, path, _STAGE_KEYS, f"[[stages]] #{k + 1}")
    if smoke and "smoke" in spec:
        overlay = _Table(ctx, table.get("smoke", kind="table"), path + ("smoke",),
                         [key for key in _STAGE_KEYS if key not in ("smoke", "name")], "its smoke table")
        spec = {**spec, **overlay.data}
        table = _Table(ctx, spec, path, _STAGE_KEYS, f"[[stages]] #{k + 1}")
    name = table.get("name", f"stage {k + 1}", "str")
    max_iter = table.get("max_iter", None, "int") if "max_iter" in spec else None
    if max_iter is not None and max_iter < 0:
        table.fail("max_iter", f"{where}: max_iter must be >= 0")

    base = _at_resolution(ctx, data, table, problem, build)
    n_keyframes = len(base.keyframes)
    numbers = table.get("keyframes", list(range(1, n_keyframes + 1)), "list")
    if (not numbers or not all(isinstance(i, int) and not isinstance(i, bool) for i in numbers)
            or any(i < 1 or i > n_keyframes for i in numbers) or len(set(numbers)) != len(numbers)):
        table.fail("keyframes", f"{where}: keyframes must list distinct keyframe numbers 1..{n_keyframes} "
                                f"(the [[keyframes]] tables in file order), got {numbers!r}")
    chosen = [base.keyframes[i - 1] for i in numbers]
    if "weights" in spec:
        weights = table.get("weights", kind="list")
        if len(weights) != len(chosen) or not all(isinstance(w, (int, float)) and not isinstance(w, bool)
                                                 and w >= 0 for w in weights):
            table.fail("weights", f"{where}: weights must hold one number >= 0 per chosen keyframe ({len(chosen)})")
        chosen = [dataclasses.replace(kf, weight=float(w)) for kf, w in zip(chosen, weights)]
    changes = {"keyframes": chosen}
    for key, symbol in (("alpha", "alpha"), ("smoothness", "smoothness")):
        if key in spec:
            value = table.get(key, kind="real")
            if not np.isfinite(value) or value < 0:
                table.fail(key, f"{where}: {symbol} must be >= 0 and finite, got {value!r}")
            changes[key] = float(value)
    try:
        stage_problem = base.replace(**changes)
    except (TypeError, ValueError) as exc:
        ctx.fail(path, f"{where}: the stage's problem could not be built: {exc}")
    return Stage(name=name, problem=stage_problem, keyframes=tuple(numbers), max_iter=max_iter)


def _at_resolution(ctx, data, table: _Table, problem: KeyframeProblem, build) -> KeyframeProblem:
    """The scenario's problem, rebuilt at the stage's sizes if it sets any (else ``problem`` itself)."""
    sizes = {key: table.get(key, kind="int") for key in _RESOLUTION_KEYS if key in table}
    if not sizes and "model" not in table:
        return problem
    changed = {key: (dict(value) if isinstance(value, dict) else value) for key, value in data.items()}
    changed["model"] = dict(changed.get("model", {}))
    for key, value in sizes.items():
        if key == "n_steps":
            changed["n_steps"] = value
        else:
            changed["model"][key] = value
    stage_model = table.get("model", kind="table") if "model" in table else {}
    changed["model"].update(stage_model)
    scale = changed.get("n_steps", problem.n_steps) / problem.n_steps
    # an error in a key the stage set names the stage's line, not the top-level table's
    saved = dict(ctx.alias)
    for key in sizes:
        ctx.alias[(key,) if key == "n_steps" else ("model", key)] = table.path + (key,)
    for key in stage_model:
        ctx.alias[("model", key)] = table.path + ("model", key)
    try:
        return build(changed, scale)
    finally:
        ctx.alias = saved


# ---------------------------------------------------------------------------- running them
def carry_controls(source: KeyframeProblem, u, target: KeyframeProblem) -> np.ndarray:
    """Controls of ``source`` as a warm start of ``target``, shaped ``target.u_shape``.

    The same model and control shape: u itself. Otherwise :func:`ocp.transfer_controls`
    (another resolution in space or time).
    """
    if source.model is target.model and source.u_shape == target.u_shape and source.controls == target.controls:
        return source.shaped_u(u).copy()
    return transfer_controls(source, u, target)


def solve_stages(scenario, solver_name: str | None = None, *, u0=None,
                 **overrides) -> tuple[list[Solution], np.ndarray | None]:
    """Solve ``scenario.stages`` in order, each from the previous one's controls.

    solver_name, overrides : as :meth:`ocp.Scenario.solver` (a stage's ``max_iter``
        wins over an overridden one).
    u0 : controls of the first stage (default zeros).

    Returns the stages' solutions and the warm start of ``scenario.problem`` (shaped
    ``scenario.problem.u_shape``; ``u0`` itself when there are no stages). Stop a
    staged solve early by a stage's status (e.g. INTERRUPTED): the caller decides.
    """
    solutions, start = [], u0
    for stage in scenario.stages:
        options = dict(overrides)
        if stage.max_iter is not None:
            options["max_iter"] = stage.max_iter
        solution = solve(stage.problem, scenario.solver(solver_name, **options), u0=start)
        solutions.append(solution)
        start = solution.u
        if solution.status is Status.INTERRUPTED:
            break
    if not solutions:
        return solutions, None if u0 is None else scenario.problem.shaped_u(u0)
    last = scenario.stages[len(solutions) - 1]
    return solutions, carry_controls(last.problem, start, scenario.problem)
