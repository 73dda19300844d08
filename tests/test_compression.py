"""The compression clamp of the implicit step's Jacobian (Cloth(compression="clamped")).

The clamp replaces the springs' transverse factor t = (L − L₀)/r in ∂F/∂x by the smooth
ρ_ε(t) = ½ (t + √(t² + ε²)) >= 0 and leaves the force exact. The tests check the force
bitwise, one spring's block against its closed form, the definiteness of
A = M − dt D − dt² K on a compressed light cloth (eigenvalues), ∇φ against central
differences at the rest shape (every spring at t = 0, where ρ_ε must be smooth) and at a
compressed shape, generated C against the interpreter, and the residual check of a rollout.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import casadi as ca
import helpers
import numpy as np
import pytest
import scipy.sparse as sps

import models
import ocp
from models.cloth.springs import COMPRESSION_SOFTENING, spring_linearization_kernel
from ocp.scenario import scenario_from_text

FD_STEP = 1e-5   # central differences along random directions: O(h²) truncation, ~1e-9 relative
FD_RTOL = 1e-6
DT = 0.01

# the 50 × 50 free edge's physics on a small grid: k dt² / m = 25 for the stretch springs
LIGHT = dict(mass=0.0002, stretch_stiffness=50.0, shear_stiffness=20.0, bend_stiffness=1.0,
             stretch_damping=0.02, shear_damping=0.02, bend_damping=0.005, integrator="implicit_euler",
             cg_tolerance=1e-8)


def light_cloth(n, compression, **params):
    return models.Cloth.grid(n, n, compression=compression, **{**LIGHT, **params})


def compressed(cloth, squeeze=0.8, noise=0.002, seed=0):
    """The rest shape squeezed to ``squeeze`` of its width and height, plus out-of-plane noise [m]."""
    x0, _ = cloth.initial_state()
    rng = np.random.default_rng(seed)
    return squeeze * x0 + noise * rng.normal(size=x0.shape)


def implicit_matrix(cloth, x, v, dt=DT):
    """A = M − dt D − dt² K (3n, 3n) of the implicit step at x, v (n, 3), as a dense array."""
    K, D = cloth.jacobians(x, v)
    return (sps.diags(np.repeat(cloth.masses, 3)) - dt * D - dt**2 * K).toarray()


# ---------------------------------------------------------------------- the force and one spring
def test_the_default_is_exact_and_bad_values_name_the_field():
    assert light_cloth(3, "exact").compression == models.Cloth.grid(3, 3).compression == "exact"
    with pytest.raises(ValueError, match=r"compression must be one of \('exact', 'clamped'\), got 'clamp'"):
        light_cloth(3, "clamp")
    with pytest.raises(TypeError, match="compression must be a string"):
        light_cloth(3, True)
    with pytest.raises(ValueError, match="compression='clamped' changes the implicit step's Jacobian only"):
        light_cloth(3, "clamped", integrator="symplectic_euler")
    assert type(light_cloth(3, np.str_("clamped")).compression) is str


def test_the_force_is_unchanged_and_only_the_jacobian_is_clamped():
    exact, clamped = light_cloth(5, "exact"), light_cloth(5, "clamped")
    x, v = compressed(exact), 0.1 * np.random.default_rng(1).normal(size=(25, 3))
    np.testing.assert_array_equal(clamped.force(x, v), exact.force(x, v))
    (Ke, De), (Kc, Dc) = exact.jacobians(x, v), clamped.jacobians(x, v)
    assert (Dc - De).count_nonzero() == 0            # ∂F/∂v is untouched
    assert abs(Kc - Ke).max() > 1.0                  # compressed springs: the transverse term changed
    # far stretched, t >> ε: ρ_ε(t) − t = O(ε² / t), the Jacobians nearly agree
    stretched = 1.3 * exact.initial_state()[0]
    Ks, Kcs = exact.jacobians(stretched, 0 * v)[0], clamped.jacobians(stretched, 0 * v)[0]
    assert abs(Kcs - Ks).max() <= 1e-3 * abs(Ks).max()


@pytest.mark.parametrize("length", [0.5, 0.98, 1.0, 1.02, 1.5])
def test_one_springs_block_is_the_closed_form(length):
    """G_x = k [d̂ d̂ᵀ + ρ_ε(t)(I − d̂ d̂ᵀ)] without damping, t = 1 − L₀/L (ε_safe negligible)."""
    k, L0 = 50.0, 1.0
    d = length * np.array([0.6, 0.0, 0.8])
    dhat = d / np.linalg.norm(d)
    t = 1 - L0 / length
    rho = 0.5 * (t + np.hypot(t, COMPRESSION_SOFTENING))
    args = (np.zeros(3), d, np.zeros(3), np.zeros(3), [k, 0.0, L0])
    for compression, factor in (("exact", t), ("clamped", rho)):
        f, gx, _ = spring_linearization_kernel(3, True, compression)(*args)
        P = np.outer(dhat, dhat)
        np.testing.assert_allclose(np.asarray(gx).reshape(3, 3, order="F"), k * (P + factor * (np.eye(3) - P)),
                                   rtol=0, atol=1e-6)  # the safe norm ε = 1e-9 m shifts t by ~1e-9
        np.testing.assert_allclose(np.asarray(f).ravel(), k * (length - L0) * dhat, rtol=0, atol=1e-6)
    assert rho > 0 and rho >= t


# ---------------------------------------------------------------------- the implicit matrix
def test_clamped_matrix_is_positive_definite_where_the_exact_one_is_not():
    exact, clamped = light_cloth(6, "exact", pinned=[]), light_cloth(6, "clamped", pinned=[])
    x, v = compressed(exact), np.zeros((36, 3))
    Ae, Ac = implicit_matrix(exact, x, v), implicit_matrix(clamped, x, v)
    np.testing.assert_allclose(Ac, Ac.T, rtol=0, atol=1e-15)
    lam_e, lam_c = np.linalg.eigvalsh(Ae), np.linalg.eigvalsh(Ac)
    assert lam_e.min() < -10 * exact.masses[0]       # indefinite: eigenvalues far below 0
    # the springs' part of −K is positive semidefinite: A >= M (to round-off)
    assert lam_c.min() >= (1 - 1e-9) * clamped.masses.min()


def test_a_light_cloth_at_10_ms_passes_the_residual_check_only_with_the_clamp():
    n, steps = 8, 10
    residuals = {}
    for compression in ("exact", "clamped"):
        cloth = light_cloth(n, compression, pinned=[])
        x0 = compressed(cloth)
        problem = ocp.KeyframeProblem(cloth, x0, np.zeros_like(x0), steps, DT,
                                      [ocp.StateKeyframe(steps, x=cloth.rest_positions)], alpha=1e-3)
        traj = problem.simulate()
        forces = np.zeros((steps, 3 * n * n))
        if compression == "exact":
            with pytest.warns(RuntimeWarning, match="compression='clamped'"):
                residuals[compression] = cloth.linear_residuals(traj.q, forces, DT)
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("error", RuntimeWarning)
                residuals[compression] = cloth.linear_residuals(traj.q, forces, DT)
            assert np.abs(traj.x).max() < 1.0                # the squeezed cloth springs back in place
    assert residuals["exact"].max() > 1e-3                   # CG on the indefinite matrix: no solve at all
    assert residuals["clamped"].max() <= 1e-8


# ---------------------------------------------------------------------- gradients and generated C
def edge_problem(x0, compression="clamped", n_steps=8):
    """A pinned light 4 × 4 cloth whose free bottom edge is pulled sideways, from x0 at rest."""
    cloth = light_cloth(4, compression, cg_tolerance=1e-13, cg_iterations=250)  # κ ≈ 190: 1e-13 needs ~230
    edge = cloth.index(-1, range(4))
    target = cloth.rest_positions[edge] + [0.0, 0.05, 0.02]
    return ocp.KeyframeProblem(cloth, x0, np.zeros_like(x0), n_steps, DT,
                               [ocp.StateKeyframe(n_steps, x=target, particles=edge)], alpha=1e-3, smoothness=1e-3)


def starts():
    cloth = light_cloth(4, "clamped")
    x0 = cloth.rest_positions.copy()
    squeezed = compressed(cloth, squeeze=0.85, noise=0.001)
    squeezed[cloth.pinned] = x0[cloth.pinned]
    return {"rest": x0, "compressed": squeezed}


@pytest.mark.parametrize("start", ["rest", "compressed"])
def test_gradient_with_the_clamp_matches_central_differences(start):
    problem = edge_problem(starts()[start])
    rng = np.random.default_rng(4)
    u = 1e-3 * rng.normal(size=problem.n_controls)
    helpers.assert_gradient_along_random_directions(problem, u, rng, FD_STEP, FD_RTOL)


def test_the_step_has_no_kink_at_the_rest_length():
    """∂f/∂q of the clamped step is continuous through L = L₀: just below and above the rest
    shape it differs by O(δ), as the exact step's does."""
    cloth = light_cloth(4, "clamped")
    step = cloth.step_function(DT)
    q, u = ca.MX.sym("q", cloth.n_state), ca.MX.sym("u", cloth.n_state // 2)
    jac = ca.Function("J", [q, u], [ca.jacobian(step(q, u), q)])
    x0 = cloth.rest_positions
    u0 = np.zeros(cloth.n_state // 2)

    def at(scale):
        return np.asarray(jac(np.concatenate([(scale * x0).ravel(), np.zeros(x0.size)]), u0))

    jumps = [np.abs(at(1 + delta) - at(1 - delta)).max() for delta in (1e-3, 1e-4, 1e-5)]
    # a hard clamp max(t, 0) would leave a jump of O(dt² k / m) however small δ; ρ_ε's is O(δ)
    assert 0 < jumps[1] < 0.15 * jumps[0] and jumps[2] < 0.015 * jumps[0]


def test_generated_c_equals_the_interpreter_with_the_clamp():
    problem = edge_problem(starts()["compressed"])
    compiled = problem.compile()
    assert compiled.compile_info.compiled
    u = 1e-3 * np.random.default_rng(5).normal(size=problem.n_controls)
    (f1, g1), (f2, g2) = problem.objective_and_gradient(u), compiled.objective_and_gradient(u)
    assert f2 == pytest.approx(f1, rel=1e-13)
    np.testing.assert_allclose(g2, g1, rtol=0, atol=1e-12 * np.abs(g1).max())


# ---------------------------------------------------------------------- scenario files
SCENARIO = Path(__file__).resolve().parents[1] / "examples" / "scenarios" / "cloth_free_edge.toml"


@pytest.mark.parametrize("value, error", [('"clamped"', None), ('"clampd"', "compression must be one of"),
                                          ("1", "compression must be a string")])
def test_a_scenario_sets_the_clamp_in_its_model_table(value, error):
    text = SCENARIO.read_text().replace('integrator = "implicit_euler"',
                                        f'integrator = "implicit_euler"\ncompression = {value}', 1)
    if error is None:
        assert scenario_from_text(text).model.compression == "clamped"
        return
    with pytest.raises(ValueError, match=error) as info:
        scenario_from_text(text)
    assert "line" in str(info.value)            # the scenario error names where
