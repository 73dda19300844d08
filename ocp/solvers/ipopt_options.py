"""The IPOPT options a user or a file may set: an allow-list, checked by :class:`ocp.Ipopt`.

IPOPT options can do more than tune the solve: ``hsllib`` and ``pardisolib`` make
IPOPT ``dlopen`` a library (its constructor runs in this process), ``output_file``
overwrites any file with IPOPT's log, ``option_file_name`` reads another file of
options, and CasADi's own ``nlpsol`` options (anything with a prefix other than
``ipopt.``, e.g. ``jit`` and ``compiler``) can run a compiler. A scenario file,
and a result file through the scenario it stores, reach ``Ipopt(options=...)``, so
files are data only if every option passes this list.

The list lives here and is applied in ``Ipopt.__post_init__``: every ``Ipopt``,
whether built by a script, a scenario file or ``keyframe resume``, is checked
the same way, and nothing reaches ``casadi.nlpsol`` without passing it. A key
is a bare IPOPT name or ``"ipopt.<name>"``; the value is checked for its kind
(a finite real, a non-negative integer, one of the listed strings). IPOPT checks
ranges itself when the solver is built.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

__all__ = ["ALLOWED_OPTIONS", "FORBIDDEN_OPTIONS", "LINEAR_SOLVERS", "check_options"]

#: Linear solvers that ship inside the casadi wheel (others need a library IPOPT would ``dlopen``).
LINEAR_SOLVERS = ("mumps", "spral")

_YES_NO = ("yes", "no")
_REAL = "a finite real"
_REAL_POSITIVE = "a real > 0"
_REAL_NONNEGATIVE = "a real >= 0"
_INTEGER = "an integer >= 0"

#: Option name -> its kind (a description string above) or the tuple of allowed strings.
ALLOWED_OPTIONS: dict[str, str | tuple[str, ...]] = {
    # termination: tolerances, limits
    **dict.fromkeys(("tol", "acceptable_tol", "dual_inf_tol", "constr_viol_tol", "compl_inf_tol",
                     "acceptable_dual_inf_tol", "acceptable_constr_viol_tol", "acceptable_compl_inf_tol",
                     "max_wall_time", "max_cpu_time", "diverging_iterates_tol", "mu_init", "mu_max",
                     "mu_min", "bound_push", "bound_frac", "slack_bound_push", "slack_bound_frac",
                     "nlp_scaling_max_gradient", "nlp_scaling_min_value", "obj_scaling_factor",
                     "mu_linear_decrease_factor", "mu_superlinear_decrease_power",
                     "limited_memory_init_val", "limited_memory_init_val_max",
                     "limited_memory_init_val_min"), _REAL_POSITIVE),
    **dict.fromkeys(("acceptable_obj_change_tol", "bound_relax_factor", "mu_target", "tiny_step_tol",
                     "tiny_step_y_tol", "constr_mult_init_max", "bound_mult_init_val", "kappa_d"),
                    _REAL_NONNEGATIVE),
    **dict.fromkeys(("nlp_lower_bound_inf", "nlp_upper_bound_inf"), _REAL),
    **dict.fromkeys(("max_iter", "acceptable_iter", "limited_memory_max_history", "print_level",
                     "max_soc", "watchdog_shortened_iter_trigger", "watchdog_trial_iter_max",
                     "limited_memory_max_skipping", "print_frequency_iter", "max_resto_iter"), _INTEGER),
    # algorithm choices
    "mu_strategy": ("monotone", "adaptive"),
    "mu_oracle": ("quality-function", "probing", "loqo"),
    "adaptive_mu_globalization": ("kkt-error", "obj-constr-filter", "never-monotone-mode"),
    "hessian_approximation": ("exact", "limited-memory"),
    "limited_memory_update_type": ("bfgs", "sr1"),
    "limited_memory_initialization": ("scalar1", "scalar2", "scalar3", "scalar4", "constant"),
    "linear_solver": LINEAR_SOLVERS,
    "nlp_scaling_method": ("none", "gradient-based", "equilibration-based"),
    "fixed_variable_treatment": ("make_parameter", "make_parameter_nodual", "make_constraint", "relax_bounds"),
    "line_search_method": ("filter", "cg-penalty", "penalty"),
    "derivative_test": ("none", "first-order", "second-order", "only-second-order"),
    **dict.fromkeys(("honor_original_bounds", "warm_start_init_point", "check_derivatives_for_naninf",
                     "accept_every_trial_step", "jac_c_constant", "jac_d_constant", "hessian_constant",
                     "mehrotra_algorithm", "mu_allow_fast_monotone_decrease", "sb",
                     "print_timing_statistics", "start_with_resto", "expect_infeasible_problem"), _YES_NO),
}

#: Options refused with a reason of their own (they load code or touch files).
FORBIDDEN_OPTIONS = {
    "hsllib": "it makes IPOPT load a shared library (native code)",
    "pardisolib": "it makes IPOPT load a shared library (native code)",
    "output_file": "it makes IPOPT write (and overwrite) a file",
    "option_file_name": "it makes IPOPT read options from another file",
    "file_print_level": "it only applies to output_file, which is not allowed",
}


def check_options(options, where: str = "Ipopt.options") -> dict:
    """``options`` checked against :data:`ALLOWED_OPTIONS`, as {"ipopt.<name>": value}.

    Raises TypeError for a non-dict, a non-string key or a value of the wrong kind,
    and ValueError naming the key for anything not on the list (with the reason
    for :data:`FORBIDDEN_OPTIONS`) or a string value not among its choices.
    """
    if not isinstance(options, dict):
        raise TypeError(f"{where} must be a dict of IPOPT option names to values, got {type(options).__name__}")
    out = {}
    for key, value in options.items():
        if not isinstance(key, str):
            raise TypeError(f"{where}: option names must be strings, got {key!r}")
        prefix, dot, name = key.rpartition(".")
        if dot and prefix != "ipopt":
            raise ValueError(f"{where}: option {key!r} is not allowed: only IPOPT's own options "
                             "(a bare name or 'ipopt.<name>') may be set, not CasADi's nlpsol options")
        if name in FORBIDDEN_OPTIONS:
            raise ValueError(f"{where}: option {name!r} is not allowed: {FORBIDDEN_OPTIONS[name]}")
        if name not in ALLOWED_OPTIONS:
            raise ValueError(f"{where}: option {name!r} is not on the list of allowed IPOPT options "
                             f"({', '.join(sorted(ALLOWED_OPTIONS))})")
        out[f"ipopt.{name}"] = _checked_value(where, name, value)
    return out


def _checked_value(where: str, name: str, value):
    kind = ALLOWED_OPTIONS[name]
    if isinstance(kind, tuple):
        if not isinstance(value, str) or value not in kind:
            raise ValueError(f"{where}: option {name!r} must be one of {list(kind)}, got {value!r}")
        return value
    if kind == _INTEGER:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral) or value < 0:
            raise TypeError(f"{where}: option {name!r} must be {kind}, got {value!r}")
        return int(value)
    if (isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real)
            or not math.isfinite(value)):
        raise TypeError(f"{where}: option {name!r} must be {kind}, got {value!r}")
    if (kind == _REAL_POSITIVE and value <= 0) or (kind == _REAL_NONNEGATIVE and value < 0):
        raise ValueError(f"{where}: option {name!r} must be {kind}, got {value!r}")
    return float(value)
