"""The NLP a transcription produces, and the constraints every transcription shares.

    minimise_w f(w; p)   subject to   lbx <= w <= ubx,  lbg <= g(w; p) <= ubg

The controls u are always the first ``n_u`` entries of w; box bounds on u
(``problem.u_bounds``) become bounds on those entries, and the force limit
``problem.force_limit`` = F_max becomes one smooth constraint ‖f / F_max‖² <= 1
per distinct force vector f (``ControlMap.force_vectors``).

The force limit is written dimensionless, ‖f / F_max‖² <= 1 rather than
‖f‖² <= F_max²: IPOPT's tolerances, its slack push and its filter are absolute,
so constraint values of order F_max² (hundreds of N² for forces of tens of N)
would weigh those constraints by the units of force. Written this way the
constraint values, their Jacobian rows and their multipliers are O(1) whatever
the units, and the same problem in kN or N is the same NLP.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["NLP", "control_bounds", "force_limit_constraints"]


@dataclass(frozen=True, eq=False)
class NLP:
    """A keyframe problem written as an NLP for ``casadi.nlpsol``.

    Attributes
    ----------
    nlp : {"x": w, "p": p, "f": f, "g": g} (MX; g may be empty).
    x0 : (n_w,) initial guess of w.
    lbx, ubx : (n_w,) bounds on w (±inf where unbounded).
    lbg, ubg : (n_g,) bounds on g.
    n_u : the controls u are ``w[:n_u]`` (C-order ravel of ``problem.u_shape``).
    force_rows : slice of g holding the force-limit constraints ‖f / F_max‖² (empty if none).
    name : the transcription, "single_shooting" or "multiple_shooting".
    """

    nlp: dict
    x0: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    n_u: int
    force_rows: slice
    name: str

    @property
    def n_w(self) -> int:
        return int(self.x0.size)

    @property
    def n_g(self) -> int:
        return int(self.lbg.size)


def control_bounds(problem) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) bounds of the flat controls u (n_controls,), ±inf where unbounded."""
    if problem.u_bounds is None:
        return np.full(problem.n_controls, -np.inf), np.full(problem.n_controls, np.inf)
    return problem.u_bounds[0].copy(), problem.u_bounds[1].copy()


def force_limit_constraints(problem, u) -> tuple[ca.MX, np.ndarray, np.ndarray]:
    """(g, lbg, ubg) of the force limit: g = ‖f / F_max‖² <= 1 (M,) for each distinct force f = (C_n u)_i.

    Dimensionless (module docstring). Empty when ``problem.force_limit`` is None.
    u is the flat MX control vector.
    """
    if problem.force_limit is None:
        return ca.MX(0, 1), np.zeros(0), np.zeros(0)
    model = problem.model
    V = problem.controls.force_vectors(u, problem.n_steps, model.n_particles, model.dim)
    g = ca.sum1((V / problem.force_limit) ** 2).T
    M = g.numel()
    return g, np.full(M, -np.inf), np.ones(M)
