"""Scenario files: one TOML file describes a whole keyframe control experiment.

A scenario names the model and its parameters, the initial state (x_0, v_0), the
horizon (N = ``n_steps``, ``dt``), the keyframes q*_n with their weights W_n, the
control map C_n and its bounds, the control effort weight α, the solver and its
options, and the output frame rate; a ``[smoke]`` table gives small sizes for fast runs.
:func:`load_scenario` reads one (stdlib :mod:`tomllib`), checks every key and builds the
model, the :class:`ocp.KeyframeProblem` and the solver settings. Any unknown key or
malformed file gives one ``ValueError`` naming the file, the line and the key, and
suggesting the nearest valid key. The file layout is documented in docs/scenario.md.
:func:`register_solver` and :func:`register_model` make a solver or a model class of
one's own available to ``[solver] name`` and ``[model] type``.
"""

from ..solvers import SOLVERS, SolverEntry, available_solvers, register_solver
from .loader import Output, Scenario, load_scenario, scenario_from_text
from .model_tables import MODEL_TYPES, register_model
from .smoke import smoke_enabled
from .stages import Stage, carry_controls, solve_stages

__all__ = ["Scenario", "Output", "SolverEntry", "load_scenario", "register_solver", "register_model", "MODEL_TYPES",
           "available_solvers", "SOLVERS", "smoke_enabled", "scenario_from_text", "Stage", "carry_controls",
           "solve_stages"]
