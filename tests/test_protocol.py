"""models.protocol: the optional capabilities of a model, each read in one place with its default."""

from __future__ import annotations

import numpy as np
import pytest

import models
from models import capabilities


def test_a_model_without_capabilities_gets_every_default():
    caps = capabilities(models.FreeParticles(3))
    assert caps.gravity is None and caps.obstacles == () and caps.faces is None and caps.edges is None
    assert caps.grid_shape is None and caps.pinned.shape == (0,) and caps.pinned.dtype == np.int64
    assert caps.integrator is None and caps.linear_solver is None and caps.linear_residuals is None
    assert caps.exogenous_forces is None and caps.max_stable_dt is not None  # drag's limit (inf without drag)
    assert not caps.iterative_linear_solve


def test_a_cloth_declares_its_mesh_grid_pins_gravity_and_obstacles():
    ground = models.Ground(height=0.0)
    caps = capabilities(models.Cloth.grid(3, 4, obstacles=(ground,)))
    assert caps.faces.shape == (12, 3) and caps.faces.dtype == np.int64      # 2 (3−1)(4−1) triangles
    assert caps.grid_shape == (3, 4) and caps.pinned.tolist() == [0, 3]
    np.testing.assert_array_equal(caps.gravity, [0.0, 0.0, -9.81])
    assert caps.obstacles == (ground,) and caps.edges is None
    assert caps.integrator == "symplectic_euler" and not caps.iterative_linear_solve
    assert capabilities(models.Cloth.grid(3, 3, integrator="implicit_euler")).iterative_linear_solve
    assert not capabilities(models.Cloth.grid(3, 3, integrator="implicit_euler",
                                              linear_solver="ldl")).iterative_linear_solve


def test_a_flock_has_time_only_forces_and_a_chain_has_links():
    flock = capabilities(models.Flock(4))
    assert flock.exogenous_forces is not None and flock.exogenous_forces(5, 0.1).shape == (5, 4, 2)
    chain = capabilities(models.Chain(n_particles=5))
    assert chain.edges.tolist() == [[0, 1], [1, 2], [2, 3], [3, 4]] and chain.pinned.tolist() == [0]


class _Linked:
    """A stand-in model with the required attributes only and given ``edges``."""

    n_particles, dim = 3, 2

    def __init__(self, edges):
        self.edges = edges


@pytest.mark.parametrize("edges, fix", [([[0, 1, 2]], r"shape \(n_edges, 2\)"), ([[0, 3]], r"outside 0\.\.2"),
                                        ([[0.5, 1]], "integer")])
def test_malformed_edges_are_refused_naming_the_fix(edges, fix):
    with pytest.raises((ValueError, TypeError), match=fix):
        capabilities(_Linked(edges))


def test_no_edges_is_an_empty_table():
    assert capabilities(_Linked([])).edges.shape == (0, 2)
