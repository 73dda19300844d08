"""Bounds on the controls: box bounds (both solvers) and the force limit ‖(C_n u)_i‖ <= F_max (IPOPT).

The problems are the convex linear–quadratic ones of the catalogue (free
particles, linear drag), so each bounded optimum is unique and every solver
must find it. Optimality is checked by the KKT conditions themselves:

* box: the projected gradient vanishes (g_j = 0 where l_j < u_j < h_j,
  g_j >= 0 at a lower bound, g_j <= 0 at an upper one);
* force limit: for each force f = (C_n u)_i, either ‖f‖ < F_max and its block
  of dφ/du is zero, or ‖f‖ = F_max and the block is −λ f with λ >= 0.
"""

from __future__ import annotations

import casadi as ca
import helpers
import numpy as np
import pytest
import scipy.optimize
from helpers import CONTROL_MAPS as MAPS
from helpers import quadratic_optimum

import ocp

N, DIM = 12, 2


def free_problem(controls, **kw):
    return helpers.free_particles(DIM, n_steps=N, controls=controls, **kw)

LBFGS = ocp.LBFGS(gtol=1e-12, ftol=1e-15, codegen=False)
IPOPT = ocp.Ipopt(tol=1e-11, codegen=False)
IPOPT_MS = ocp.Ipopt(tol=1e-11, codegen=False, transcription="multiple_shooting")
SOLVERS = {"lbfgs": LBFGS, "ipopt": IPOPT, "ipopt-ms": IPOPT_MS}


def box_kkt_residual(problem, u):
    """max |projected gradient| / max |dφ/du at 0|."""
    u = problem.flat_u(u)
    g = problem.gradient(u)
    lo, hi = problem.u_bounds
    tol = 1e-7 * (1 + np.abs(u))
    at_lo, at_hi = u <= lo + tol, u >= hi - tol
    r = np.where(at_lo, np.minimum(g, 0), np.where(at_hi, np.maximum(g, 0), g))
    return np.max(np.abs(r)) / np.max(np.abs(problem.gradient(np.zeros(problem.n_controls)))), at_lo | at_hi


@pytest.mark.parametrize("name", ["per_particle", "spline", "shared", "subset_spline"])
def test_active_box_bound_every_solver_finds_the_same_kkt_point(name):
    unbounded = free_problem(MAPS[name])
    u_star = quadratic_optimum(unbounded)
    shape = unbounded.u_shape
    b = 0.4 * np.max(np.abs(u_star.reshape(shape)), axis=tuple(range(len(shape) - 1)))   # (dim,) per axis
    problem = free_problem(MAPS[name], u_bounds=(-b, b))                               # broadcast to u_shape
    sols = {k: ocp.solve(problem, s) for k, s in SOLVERS.items()}
    ref = sols["lbfgs"]
    for key, sol in sols.items():
        assert sol.success, sol.summary()
        u = sol.u.ravel()
        assert np.all(u >= -b.max() - 1e-12) and np.all(np.abs(sol.u) <= b + 1e-9)
        residual, active = box_kkt_residual(problem, u)
        assert residual <= 1e-6, (key, residual)
        assert active.sum() >= 2, key                                                   # the bound binds
        assert sol.objective == pytest.approx(ref.objective, rel=1e-8), key
        np.testing.assert_allclose(sol.u, ref.u, rtol=0, atol=1e-5 * b.max())
    assert ref.objective > unbounded.objective(u_star) * (1 + 1e-6)                    # it costs something


def test_box_bounds_on_spline_knots_bound_the_forces():
    unbounded = free_problem(ocp.SplineForces(5))
    b = 0.3 * np.max(np.abs(quadratic_optimum(unbounded)))
    problem = free_problem(ocp.SplineForces(5), u_bounds=(-b, b))
    sol = ocp.solve(problem, LBFGS)
    forces = problem.controls.apply(sol.u, N, 3, DIM)
    assert np.max(np.abs(forces)) <= b * (1 + 1e-12)                                 # convex hull property


def test_one_sided_and_per_entry_bounds():
    unbounded = free_problem(None)
    u_star = quadratic_optimum(unbounded).reshape(unbounded.u_shape)
    lower = np.full(unbounded.u_shape, -np.inf)
    lower[:, 0, 1] = u_star[:, 0, 1] + 0.5                                             # push particle 0 up
    problem = free_problem(None, u_bounds=(lower, np.inf))
    a, b = ocp.solve(problem, LBFGS), ocp.solve(problem, IPOPT)
    assert np.all(a.u[:, 0, 1] >= lower[:, 0, 1] - 1e-12)
    assert a.objective == pytest.approx(b.objective, rel=1e-8)
    assert box_kkt_residual(problem, a.u)[0] <= 1e-6


# ---------------------------------------------------------------------------- force limit
def limit_kkt(problem, u, F_max):
    """(worst inactive gradient, worst misalignment, smallest λ) over the per-particle forces."""
    g = problem.gradient(u).reshape(-1, DIM)
    f = np.asarray(u).reshape(-1, DIM)
    norm = np.linalg.norm(f, axis=1)
    active = norm >= F_max * (1 - 1e-5)
    scale = np.max(np.abs(problem.gradient(np.zeros(problem.n_controls))))
    inactive_g = np.max(np.abs(g[~active])) / scale if np.any(~active) else 0.0
    lam = -np.sum(g[active] * f[active], axis=1) / norm[active] ** 2                 # g = −λ f
    misalign = np.max(np.abs(g[active] + lam[:, None] * f[active])) / scale if np.any(active) else 0.0
    return inactive_g, misalign, (lam.min() if lam.size else np.inf), active.sum()


def test_force_limit_ipopt_transcriptions_agree_with_slsqp_and_meet_kkt():
    unbounded = free_problem(None)
    u_star = quadratic_optimum(unbounded)
    F_max = 0.5 * np.max(np.linalg.norm(u_star.reshape(-1, DIM), axis=1))
    problem = free_problem(None, force_limit=F_max)
    ss = ocp.solve(problem, IPOPT)
    ms = ocp.solve(problem, IPOPT_MS)
    # an independent reference: SLSQP on φ with the constraints F_max² − ‖f‖² >= 0
    n_f = problem.n_controls // DIM

    def cons(u):
        return F_max**2 - np.sum(u.reshape(n_f, DIM) ** 2, axis=1)

    def cons_jac(u):
        J = np.zeros((n_f, u.size))
        for j in range(n_f):
            J[j, j * DIM:(j + 1) * DIM] = -2 * u[j * DIM:(j + 1) * DIM]
        return J

    ref = scipy.optimize.minimize(lambda u: problem.objective_and_gradient(u), np.zeros(problem.n_controls),
                                  jac=True, method="SLSQP", constraints=[{"type": "ineq", "fun": cons,
                                                                          "jac": cons_jac}],
                                  options={"ftol": 1e-12, "maxiter": 1000})
    assert ref.success, ref.message
    for sol in (ss, ms):
        assert sol.success, sol.summary()
        assert np.max(np.linalg.norm(sol.u.reshape(-1, DIM), axis=1)) <= F_max * (1 + 1e-6)
        assert sol.objective == pytest.approx(ref.fun, rel=1e-7)
        inactive_g, misalign, lam_min, n_active = limit_kkt(problem, sol.u, F_max)
        assert n_active >= 2 and inactive_g <= 1e-5 and misalign <= 1e-5 and lam_min >= -1e-8
        assert sol.stats["constraint_violation"] <= 1e-7 * F_max**2   # IPOPT relaxes bounds by 1e-8
    np.testing.assert_allclose(ms.u, ss.u, rtol=0, atol=1e-4 * F_max)
    assert ss.stats["n_constraints"] == N * 3


@pytest.mark.parametrize("name, n_limits", [("spline", N * 3), ("shared", N), ("subset_spline", N)])
def test_force_limit_with_other_maps_limits_every_applied_force(name, n_limits):
    unbounded = free_problem(MAPS[name])
    F0 = unbounded.controls.apply(quadratic_optimum(unbounded), N, 3, DIM)
    F_max = 0.5 * np.max(np.linalg.norm(F0, axis=-1))
    problem = free_problem(MAPS[name], force_limit=F_max)
    ss, ms = ocp.solve(problem, IPOPT), ocp.solve(problem, IPOPT_MS)
    for sol in (ss, ms):
        assert sol.success, sol.summary()
        norms = np.linalg.norm(problem.controls.apply(sol.u, N, 3, DIM), axis=-1)
        assert norms.max() <= F_max * (1 + 1e-6) and norms.max() >= F_max * (1 - 1e-4)
        assert sol.stats["n_constraints"] - (0 if sol.solver == "ipopt" else problem.model.n_state * N) == n_limits
    assert ms.objective == pytest.approx(ss.objective, rel=1e-7)


def test_force_limit_and_box_bounds_together():
    unbounded = free_problem(None)
    u_star = quadratic_optimum(unbounded)
    F_max = 0.6 * np.max(np.linalg.norm(u_star.reshape(-1, DIM), axis=1))
    problem = free_problem(None, force_limit=F_max, u_bounds=(-0.5 * F_max, np.inf))
    sol = ocp.solve(problem, IPOPT)
    assert sol.success
    assert np.all(sol.u >= -0.5 * F_max - 1e-9)
    assert np.max(np.linalg.norm(sol.u.reshape(-1, DIM), axis=1)) <= F_max * (1 + 1e-6)


def test_lbfgs_refuses_a_force_limit_and_names_the_fix():
    problem = free_problem(None, force_limit=1.0)
    with pytest.raises(ValueError, match=r"ocp.Ipopt\(\).*u_bounds"):
        ocp.solve(problem, LBFGS)
    # the suggested replacement: a box inside the ball
    F = 1.0 / np.sqrt(DIM)
    boxed = problem.replace(force_limit=None, u_bounds=(-F, F))
    sol = ocp.solve(boxed, LBFGS)
    assert np.max(np.linalg.norm(sol.u.reshape(-1, DIM), axis=1)) <= 1.0 + 1e-12


def test_force_limit_validation_and_replace():
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError, match="force_limit"):
            free_problem(None, force_limit=bad)
    with pytest.raises(TypeError, match="force_limit"):
        free_problem(None, force_limit="1")
    problem = free_problem(None, force_limit=2.0)
    assert problem.replace(alpha=0.1).force_limit == 2.0
    assert problem.replace(force_limit=None).force_limit is None


def spline_limit_kkt(problem, u, F_max):
    """(KKT residual / max|dφ/du at 0|, smallest λ, number active, largest inactive ‖f‖/F_max) of the
    force limit ‖f_j‖² <= F_max², f_j = C_j u, for any control map; λ by least squares on the active set."""
    u = problem.flat_u(u)
    C = problem.controls.matrix(N, 3, DIM).toarray()
    f = (C @ u).reshape(-1, DIM)
    norm = np.linalg.norm(f, axis=1)
    active = norm >= F_max * (1 - 1e-7)
    g = problem.gradient(u)
    J = np.stack([2 * C[j * DIM:(j + 1) * DIM].T @ f[j] for j in np.flatnonzero(active)], axis=1)
    lam = np.linalg.lstsq(J, -g, rcond=None)[0]
    scale = np.max(np.abs(problem.gradient(np.zeros(problem.n_controls))))
    return np.max(np.abs(g + J @ lam)) / scale, lam.min(), active.sum(), norm[~active].max() / F_max


def test_force_limited_spline_converges_from_perturbed_starts_and_options():
    """The spline's force limit holds particle 1 at F_max along the whole horizon: it touches the
    limit at 5 steps and stays within 1e-4 of it at the 7 others. Written ‖f‖² <= F_max², the
    limited-memory Hessian ended in Restoration_Failed or Infeasible_Problem_Detected on 5 of 20 such
    starts and options here (and on the test above on AMD EPYC); written ‖f / F_max‖² <= 1 every one
    converges to multiple shooting's optimum, and the exact Hessian converges in under 20 iterations."""
    unbounded = free_problem(MAPS["spline"])
    F_max = 0.5 * np.max(np.linalg.norm(unbounded.controls.apply(quadratic_optimum(unbounded), N, 3, DIM), axis=-1))
    problem = free_problem(MAPS["spline"], force_limit=F_max)
    ms = ocp.solve(problem, IPOPT_MS)
    assert ms.stats["return_status"] == "Solve_Succeeded"
    rng = np.random.default_rng(0)
    zero = np.zeros(problem.n_controls)
    starts = [(zero, {})]
    starts += [(s * F_max * rng.standard_normal(problem.n_controls), {}) for s in (1e-8, 1e-6, 1e-6, 1e-4)]
    starts += [(zero, opt) for opt in ({"mu_strategy": "monotone"}, {"linear_solver": "spral"},
                                       {"slack_bound_push": 1e-3})]
    runs = [(u0, options, "limited-memory") for u0, options in starts] + [(u0, {}, "exact") for u0, _ in starts[:3]]
    for u0, options, hessian in runs:
        sol = ocp.solve(problem, ocp.Ipopt(tol=1e-11, codegen=False, options=options, hessian=hessian), u0=u0)
        where = (hessian, options, float(np.abs(u0).max()), sol.summary())
        assert sol.success and sol.stats["hessian"] == hessian, where     # limited-memory: "acceptable"
        exact = hessian == "exact"
        if exact:
            assert sol.stats["return_status"] == "Solve_Succeeded" and sol.iterations <= 40, where  # 18 here
        assert sol.objective == pytest.approx(ms.objective, rel=1e-12 if exact else 1e-8), where
        residual, lam_min, n_active, inactive = spline_limit_kkt(problem, sol.u, F_max)
        assert residual <= (1e-10 if exact else 1e-7) and lam_min > 0 and n_active >= 3 and inactive < 1, \
            (where, residual, lam_min)
        # of ‖f / F_max‖² <= 1, which IPOPT relaxes by its bound_relax_factor (1e-8)
        assert sol.stats["constraint_violation"] <= 2e-8, where
    # the same problem perturbed by 1e-9 in x0 (a different rounding history) converges as well
    moved = problem.replace(x0=problem.x0 + 1e-9 * rng.standard_normal(problem.x0.shape))
    a, b = ocp.solve(moved, IPOPT), ocp.solve(moved, IPOPT_MS)
    assert a.success and a.objective == pytest.approx(b.objective, rel=1e-8)


def test_the_force_limit_is_dimensionless():
    """‖f / F_max‖² <= 1: the constraint values are O(1) whatever the units of force."""
    problem = free_problem(MAPS["spline"], force_limit=0.25)
    nlp = IPOPT.transcribe(problem, np.zeros(problem.n_controls))
    assert np.all(nlp.ubg[nlp.force_rows] == 1.0) and np.all(nlp.lbg[nlp.force_rows] == -np.inf)
    u = np.random.default_rng(1).standard_normal(problem.n_controls)
    g = ca.Function("g", [nlp.nlp["x"], nlp.nlp["p"]], [nlp.nlp["g"]])(u, problem.parameters)   # w = u
    forces = problem.controls.apply(u, N, 3, DIM).reshape(-1, DIM)
    np.testing.assert_allclose(np.sort(np.asarray(g).ravel()[nlp.force_rows]),
                               np.sort(np.sum(forces**2, axis=1) / 0.25**2), rtol=1e-12)
