from .loader import *  # noqa: F401,F403  (temporary skeleton)
from .loader import SOLVERS, Output, SolverEntry, available_solvers, register_solver, scenario_from_text  # noqa: F401
