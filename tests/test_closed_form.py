"""A linear–quadratic keyframe problem with a closed-form optimum, solved by both solvers.

Free particles without gravity or drag under symplectic Euler are linear:
with v_{n+1} = v_n + dt u_n/m and x_{n+1} = x_n + dt v_{n+1},

    v_k = v_0 + (dt/m) Σ_{n<k} u_n
    x_k = x_0 + k dt v_0 + (dt²/m) Σ_{n<k} (k − n) u_n

so every keyframe residual is r = A u + b, and φ = ½‖W r‖² + ½ α ‖u‖² is
minimised by (Aᵀ W² A + α I) u* = −Aᵀ W² b. The matrix A is assembled from
these formulas in tests/helpers.py (``lq``), independently of the library's rollout.
"""

from __future__ import annotations

import helpers
import numpy as np
import pytest

import ocp

N = helpers.LQ_STEPS


@pytest.fixture(scope="module")
def lq():
    return helpers.lq()


def test_objective_matches_closed_form_at_its_optimum(lq):
    problem, u_star, phi_star = lq
    assert problem.objective(u_star) == pytest.approx(phi_star, rel=1e-12)
    assert np.max(np.abs(problem.gradient(u_star))) < 1e-10


@pytest.mark.parametrize("solver", [ocp.LBFGS(gtol=1e-12, codegen=False), ocp.Ipopt(tol=1e-12, codegen=False)],
                         ids=["lbfgs", "ipopt"])
def test_solvers_reach_the_closed_form_optimum(lq, solver):
    problem, u_star, phi_star = lq
    sol = ocp.solve(problem, solver)
    assert sol.status is ocp.Status.CONVERGED
    assert sol.objective == pytest.approx(phi_star, rel=1e-9)
    np.testing.assert_allclose(sol.u, u_star, atol=1e-6 * np.max(np.abs(u_star)))
    assert sol.u.shape == (N, 2, 2)
    assert sol.x.shape == sol.v.shape == (N + 1, 2, 2)
    # the history starts at u = 0 and ends at the optimum
    assert sol.history[0] == pytest.approx(problem.objective(np.zeros(problem.n_controls)))
    assert sol.history[-1] == pytest.approx(phi_star, rel=1e-8)
    assert sol.stats["time_evaluation"] + sol.stats["time_optimizer"] == pytest.approx(sol.wall_time, rel=1e-6)


def test_box_bounds_are_respected(lq):
    problem, u_star, _ = lq
    cap = 0.5 * np.max(np.abs(u_star))
    bounded = problem.replace(u_bounds=(-cap, cap))
    a = ocp.solve(bounded, ocp.LBFGS(codegen=False))
    b = ocp.solve(bounded, ocp.Ipopt(codegen=False, tol=1e-10))
    for sol in (a, b):
        assert np.max(np.abs(sol.u)) <= cap * (1 + 1e-8)
    assert a.objective == pytest.approx(b.objective, rel=1e-6)
    assert np.isclose(np.max(np.abs(a.u)), cap)  # the bound is active
