"""The paper's scale: examples/scenarios/cloth_ring_50.toml and cloth_free_edge_50.toml.

At full size they load, validate and hold the physics of the 14 × 14 / 16 × 16 shots
(total mass, drag and contact per unit mass, spring constants), with coarse-to-fine
stages; their [smoke] tables land from `keyframe run` in seconds, and every stage's
result file (saved at its own resolution) reads back.
"""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import ocp

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "examples" / "scenarios"


def _load(name, smoke=False):
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # e.g. "CG needs more than 200 iterations"
        return ocp.load_scenario(SCENARIOS / f"{name}.toml", smoke=smoke)


def _contact_per_mass(cloth):
    """(stiffness, damping, friction) / particle mass of each obstacle: what the files keep across sizes."""
    m = float(cloth.masses[0])
    return [(o.stiffness / m, o.damping / m, o.friction / m) for o in cloth.obstacles]


@pytest.fixture(scope="module")
def ring():
    return _load("cloth_ring_50"), _load("cloth_ring")


@pytest.fixture(scope="module")
def free_edge():
    return _load("cloth_free_edge_50"), _load("cloth_free_edge")


def _definiteness_margin(cloth, dt):
    """dt² k / m of the stiffest spring on the lightest particle: where compressed springs can make
    the implicit step's M − dt² K indefinite (about 1 and above)."""
    return dt ** 2 * float(np.max(cloth.stiffness)) / float(np.min(cloth.masses))


def _same_physics(fine, coarse):
    """fine and coarse are the same sheet at two resolutions: size, total mass, drag, springs, contact."""
    assert fine.integrator == coarse.integrator == "implicit_euler"
    assert fine.linear_solver == "cg"
    np.testing.assert_allclose(fine.masses.sum(), coarse.masses.sum(), rtol=1e-12)
    np.testing.assert_allclose(np.ptp(fine.rest_positions, axis=0), np.ptp(coarse.rest_positions, axis=0),
                               atol=1e-12)
    np.testing.assert_allclose(fine.drag / fine.masses[0], coarse.drag / coarse.masses[0], rtol=1e-12)
    for family in ("stretch", "shear", "bend"):
        for kind in ("stiffness", "damping"):
            assert np.all(getattr(fine, f"{family}_{kind}") == getattr(coarse, f"{family}_{kind}"))
    np.testing.assert_allclose(_contact_per_mass(fine), _contact_per_mass(coarse), rtol=1e-12)
    np.testing.assert_array_equal(fine.gravity, coarse.gravity)


def test_ring_50_is_the_ring_shot_at_2500_particles(ring):
    scenario, small = ring
    cloth, problem = scenario.model, scenario.problem
    assert cloth.grid_shape == (50, 50) and problem.x0.shape == (2500, 3)
    # the same 1 s shot in 2.5 ms steps (a quarter of the 14 × 14 file's: M − dt² K stays definite)
    assert problem.n_steps * problem.dt == pytest.approx(small.problem.n_steps * small.problem.dt)
    assert problem.dt == small.problem.dt / 4 and problem.alpha == small.problem.alpha
    assert _definiteness_margin(cloth, problem.dt) <= _definiteness_margin(small.model, small.problem.dt)
    assert np.asarray(cloth.pinned).size == 0
    _same_physics(cloth, small.model)
    # the same keyframes: centre-of-mass targets and steps, and the central 2 × 2 hanging through the hole
    assert [kf.step for kf in problem.keyframes] == [4 * kf.step for kf in small.problem.keyframes]
    for fine_kf, coarse_kf in zip(problem.keyframes[:2], small.problem.keyframes[:2], strict=True):
        np.testing.assert_array_equal(fine_kf.target, coarse_kf.target)
    middle = problem.x0[problem.keyframes[2].particles]
    np.testing.assert_allclose(middle.mean(axis=0), [0.5, 0.0, 0.9], atol=1e-12)
    assert np.ptp(middle[:, 0]) == pytest.approx(0.5 / 49)
    # coarse to fine: 14 × 14 (the 14 × 14 file's own physics), 14 × 14, 26 × 26, then 50 × 50
    assert [s.problem.model.grid_shape for s in scenario.stages] == [(14, 14), (14, 14), (26, 26)]
    assert scenario.stages[0].keyframes == (1,) and scenario.stages[1].keyframes == (1, 2, 3)
    for stage in scenario.stages:
        _same_physics(stage.problem.model, small.model)
    assert all(s.max_iter for s in scenario.stages) and scenario.solver().max_iter <= 50


def test_free_edge_50_is_the_free_edge_shot_at_2500_particles(free_edge):
    scenario, small = free_edge
    cloth, problem = scenario.model, scenario.problem
    assert cloth.grid_shape == (50, 50) and problem.x0.shape == (2500, 3)
    # the same 120 steps of 10 ms: dt² k / m = 25, so the step's Jacobian clamps compressed springs
    assert (problem.n_steps, problem.dt) == (small.problem.n_steps, small.problem.dt)
    assert _definiteness_margin(cloth, problem.dt) > 5 * _definiteness_margin(small.model, small.problem.dt)
    assert cloth.compression == "clamped" and small.model.compression == "exact"
    assert cloth.masses.sum() == pytest.approx(0.5) and cloth.drag / cloth.masses[0] == pytest.approx(0.5)
    np.testing.assert_array_equal(np.sort(np.asarray(cloth.pinned)), np.arange(50))  # the whole top row
    assert cloth.cg_iteration_count(problem.dt) <= 200          # no warning either (_load turns it into an error)
    # the bottom row draws the sine wave (step 60), then the V (step 120), as at 16 × 16
    sine, vee = problem.keyframes
    assert (sine.step, vee.step) == (60, 120)
    np.testing.assert_array_equal(sine.particles, np.arange(2450, 2500))
    j = np.arange(50)
    np.testing.assert_allclose(sine.x[:, 1], 0.15 * np.sin(2 * np.pi * j / 49), atol=1e-12)
    np.testing.assert_allclose(vee.x[[0, -1], 1], 0.15, atol=1e-12)
    assert vee.x[:, 1].min() == pytest.approx(-0.15, abs=0.01)   # the V's tip, between two particles
    assert [s.problem.model.grid_shape for s in scenario.stages] == [(16, 16), (26, 26)]
    for stage in scenario.stages:
        model = stage.problem.model
        assert model.masses.sum() == pytest.approx(0.5) and model.drag / model.masses[0] == pytest.approx(0.5)
        assert model.stretch_stiffness == cloth.stretch_stiffness and model.bend_stiffness == cloth.bend_stiffness
        assert model.compression == "clamped"
    # α and β weigh the same motion at every level: the 16 × 16 file's, times (m_16 / m)(cols / 16)
    m16 = small.model.masses[0]
    for p in [s.problem for s in scenario.stages] + [problem]:
        scale = m16 / p.model.masses[0] * p.model.grid_shape[1] / 16
        assert p.alpha == pytest.approx(small.problem.alpha * scale, rel=5e-3)
        assert p.smoothness == pytest.approx(small.problem.smoothness * scale, rel=5e-3)


@pytest.mark.parametrize("name, sizes", [("cloth_ring_50", [36, 36, 64, 100]),
                                         ("cloth_free_edge_50", [16, 25, 36])])
def test_smoke_lands_from_the_command_line(tmp_path, name, sizes):
    """`keyframe run FILE --smoke`: every stage at its own size, the result within 5 cm of each keyframe."""
    done = subprocess.run([sys.executable, "-m", "ocp", "run", str(SCENARIOS / f"{name}.toml"), "--smoke",
                           "--no-pictures", "--quiet", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    files = [tmp_path / f"stage-{k}.npz" for k in range(1, len(sizes))] + [tmp_path / "result.npz"]
    results = [ocp.load_result(f) for f in files]   # a stage at another resolution reads back (its own faces)
    assert [r.x.shape[1] for r in results] == sizes
    assert all(r.faces.max() < n for r, n in zip(results, sizes, strict=True))
    final = results[-1]
    assert final.status in ("CONVERGED", "MAX_ITERATIONS")
    assert np.all(final.keyframe_errors < 0.05), final.keyframe_errors
    # the warm start carried the stages' work: the final solve starts far below the cold start's φ
    scenario = ocp.load_scenario(SCENARIOS / f"{name}.toml", smoke=True)
    assert final.history[0] < 0.2 * scenario.problem.objective(None)
