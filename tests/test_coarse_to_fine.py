"""Coarse-to-fine: the control transfer in space and time, and the two-level solve.

The interpolations are checked on fields they must reproduce exactly:
constants in time, affine fields in space (bilinear interpolation on a grid of
the same sheet is exact for them), and the identity for the same problem.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import load_example
from helpers import com_flock as flock_problem
from helpers import free_cloth as cloth_problem

import models
import ocp
from ocp.coarse_to_fine import space_weights, time_weights


# ---------------------------------------------------------------------------- the weights
def test_time_weights():
    np.testing.assert_array_equal(time_weights(7, 7), np.eye(7))
    W = time_weights(5, 20)
    np.testing.assert_allclose(W.sum(axis=1), 1.0)
    assert np.all(W >= 0)
    # a force linear in time is reproduced between the first and last coarse midpoints
    s_c, s_f = (np.arange(5) + 0.5) / 5, (np.arange(20) + 0.5) / 20
    inside = (s_f >= s_c[0]) & (s_f <= s_c[-1])
    np.testing.assert_allclose((W @ (3 * s_c + 1))[inside], (3 * s_f + 1)[inside], atol=1e-14)
    # coarsening averages neighbours: a constant stays constant
    np.testing.assert_allclose(time_weights(20, 5) @ np.full(20, 2.5), 2.5)


def test_grid_weights_reproduce_affine_fields():
    coarse, fine = cloth_problem(3, 10), cloth_problem(7, 10)
    S = space_weights(coarse, fine)                                   # auto: two grids -> bilinear
    assert S.shape == (49, 9)
    np.testing.assert_allclose(S.sum(axis=1), 1.0)
    A, b = np.array([[1.0, 2.0, 0.0], [-0.5, 0.3, 0.0], [0.2, 0.1, 0.0]]), np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(S @ (coarse.x0 @ A.T + b), fine.x0 @ A.T + b, atol=1e-13)
    np.testing.assert_allclose(space_weights(coarse, cloth_problem(3, 12)), np.eye(9))   # same grid


def test_nearest_weights_put_coincident_particles_on_their_coarse_twin():
    fine = flock_problem(9)
    coarse = fine.replace(model=models.Flock(4, dim=2, seed=0), x0=fine.x0[[0, 2, 6, 8]], v0=fine.v0[[0, 2, 6, 8]])
    S = space_weights(coarse, fine, "nearest")
    np.testing.assert_allclose(S.sum(axis=1), 1.0)
    for j, i in enumerate([0, 2, 6, 8]):
        np.testing.assert_allclose(S[i], np.eye(4)[j], atol=1e-12)
    assert np.all(S[4] > 0)                                            # the middle agent mixes all four


# ---------------------------------------------------------------------------- the transfer
@pytest.mark.parametrize("per_mass", [True, False])
def test_transfer_to_the_same_problem_is_the_identity(per_mass, rng):
    problem = cloth_problem(4, 10)
    u = rng.normal(size=problem.u_shape)
    np.testing.assert_allclose(ocp.transfer_controls(problem, u, problem, per_mass=per_mass), u, atol=1e-13)


def test_transfer_in_space_and_time_scales_with_mass_and_keeps_constant_fields(rng):
    coarse, fine = cloth_problem(3, 10), cloth_problem(6, 30)
    a = np.array([0.2, -0.1, 0.5])                                     # one acceleration everywhere [m/s²]
    u_c = np.broadcast_to(coarse.model.masses[None, :, None] * a, coarse.u_shape)
    u_f = ocp.transfer_controls(coarse, u_c, fine)
    assert u_f.shape == fine.u_shape
    np.testing.assert_allclose(u_f, np.broadcast_to(fine.model.masses[None, :, None] * a, u_f.shape), rtol=1e-12)
    # the same force everywhere without the mass scaling
    u_c = np.broadcast_to([1.0, 2.0, 3.0], coarse.u_shape)
    np.testing.assert_allclose(ocp.transfer_controls(coarse, u_c, fine, per_mass=False),
                               np.broadcast_to([1.0, 2.0, 3.0], fine.u_shape), rtol=1e-12)


def test_transfer_between_control_maps_and_into_bounds(rng):
    coarse = cloth_problem(3, 10)
    a = np.array([0.3, 0.0, -0.2])
    u_c = np.broadcast_to(coarse.model.masses[None, :, None] * a, coarse.u_shape)
    spline = cloth_problem(5, 20, controls=ocp.SplineForces(4))
    u_s = ocp.transfer_controls(coarse, u_c, spline)                  # a constant is in the spline space
    assert u_s.shape == (4, 25, 3)
    np.testing.assert_allclose(u_s, np.broadcast_to(spline.model.masses[None, :, None] * a, u_s.shape), rtol=1e-9)
    shared = cloth_problem(5, 20, controls=ocp.SharedForce())          # least squares: the mean force
    u_w = ocp.transfer_controls(coarse, u_c, shared)
    np.testing.assert_allclose(u_w, np.broadcast_to(spline.model.masses.mean() * a, (20, 3)), rtol=1e-9)
    bounded = cloth_problem(5, 20, u_bounds=(-1e-3, 1e-3))
    u_b = ocp.transfer_controls(coarse, 100 * rng.normal(size=coarse.u_shape), bounded)
    assert np.max(np.abs(u_b)) <= 1e-3


def test_transfer_validation(rng):
    cloth = cloth_problem(3, 10)
    with pytest.raises(ValueError, match=r"3-D and the fine one 2-D"):
        ocp.transfer_controls(cloth, np.zeros(cloth.u_shape), flock_problem(4))
    with pytest.raises(ValueError, match=r"space='identity' needs the same particles"):
        ocp.transfer_controls(cloth, np.zeros(cloth.u_shape), cloth_problem(4, 10), space="identity")
    with pytest.raises(ValueError, match=r"space='grid' needs two grid cloths"):
        space_weights(flock_problem(4), flock_problem(9), "grid")
    with pytest.raises(ValueError, match=r"space must be one of"):
        space_weights(cloth, cloth, "cubic")
    with pytest.raises(ValueError, match=r"expected \(n_fine, n_coarse\)"):
        ocp.transfer_controls(cloth, np.zeros(cloth.u_shape), cloth_problem(4, 10), space=np.eye(3))
    with pytest.raises(ValueError, match=r"u has"):
        ocp.transfer_controls(cloth, np.zeros(5), cloth)
    with pytest.raises(TypeError, match=r"fine must be an ocp.KeyframeProblem"):
        ocp.transfer_controls(cloth, np.zeros(cloth.u_shape), "fine")


# ---------------------------------------------------------------------------- the two-level solve
def test_solve_coarse_to_fine_warm_starts_the_fine_level():
    coarse, fine = cloth_problem(3, 10), cloth_problem(6, 20)
    solver = ocp.LBFGS(max_iter=40, codegen=False)
    result = ocp.solve_coarse_to_fine([coarse, fine], solver)
    assert isinstance(result, ocp.CoarseToFine) and len(result.solutions) == 2
    assert result.solution is result.solutions[-1]
    np.testing.assert_array_equal(result.warm_starts[0], 0.0)
    np.testing.assert_allclose(result.warm_starts[1], ocp.transfer_controls(coarse, result.solutions[0].u, fine))
    # the warm start is already far better than doing nothing, and the fine solve starts there
    cold = fine.objective(np.zeros(fine.u_shape))
    assert result.solution.history[0] == pytest.approx(fine.objective(result.warm_starts[1]))
    assert result.solution.history[0] < 0.05 * cold
    assert result.solution.objective <= result.solution.history[0]
    assert "level 1" in result.summary()
    with pytest.raises(ValueError, match=r"at least two problems"):
        ocp.solve_coarse_to_fine([fine], solver)
    with pytest.raises(ValueError, match=r"one per level"):
        ocp.solve_coarse_to_fine([coarse, fine], solvers=[solver])


def test_coarse_to_fine_example_smoke(tmp_path):
    result = load_example("coarse_to_fine").main(smoke=True, out=tmp_path)
    assert result["picture"].exists() and result["picture"].stat().st_size > 10_000
    warm, cold = result["warm"], result["cold"]
    assert warm.history[0] < cold.history[0]                          # the transfer is a better start
    assert result["table"]
