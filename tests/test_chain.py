"""models.Chain: a pinned rope of damped springs with gravity, its links as the model's edges."""

from __future__ import annotations

import helpers
import numpy as np
import pytest

import models
from ocp.scenario import scenario_from_text


def _rollout(chain, dt, n_steps):
    """States q_0 … q_N (n_state, N+1) of the uncontrolled chain from rest."""
    x, v = chain.initial_state()
    q0 = models.pack_state(x, v)
    Q = np.array(chain.step_function(dt).mapaccum(n_steps)(q0, np.zeros((3 * chain.n_particles, n_steps))))
    return np.column_stack([q0, Q])


def test_the_rest_chain_is_a_line_of_equal_springs_pinned_at_its_start():
    chain = models.Chain(n_particles=5, length=0.8, origin=(1.0, 0.0, 2.0), direction=(0.0, 3.0, 0.0))
    np.testing.assert_allclose(chain.rest_positions, [[1.0, 0.2 * i, 2.0] for i in range(5)])
    assert chain.edges.tolist() == [[0, 1], [1, 2], [2, 3], [3, 4]] and chain.n_springs == 4
    np.testing.assert_allclose(chain.spring_lengths(chain.rest_positions), 0.2)
    assert chain.pinned.tolist() == [0] and chain.n_state == 30 and chain.masses.shape == (5,)
    x, v = chain.initial_state()
    np.testing.assert_allclose(chain.force(x, v), chain.masses[:, None] * [0.0, 0.0, -9.81],
                               atol=1e-6)  # springs at rest (a safe norm: ~1e-7 N)


def test_a_hanging_chain_settles_where_each_spring_holds_the_weight_below_it():
    chain = models.Chain(n_particles=6, length=0.5, drag=0.05, damping=0.5)   # k = 100 N/m, m = 0.05 kg
    x, v = models.unpack_state(_rollout(chain, 0.005, 2000)[:, -1], 6, 3)     # 10 s
    below = np.arange(5, 0, -1)                                                # particles under spring i
    np.testing.assert_allclose(chain.spring_lengths(x), 0.1 + 0.05 * 9.81 * below / 100.0, atol=2e-4)
    np.testing.assert_allclose(x[0], chain.rest_positions[0])                  # the pin holds
    assert np.abs(v).max() < 0.05


def test_an_undamped_chain_keeps_its_energy():
    chain = models.Chain(n_particles=6, length=0.5, damping=0.0)
    dt = 0.005
    assert dt < 0.3 * chain.max_stable_dt()
    Q = _rollout(chain, dt, 400)                                               # a swing of 2 s
    energies = [chain.energy(*models.unpack_state(q, 6, 3)) for q in Q.T[::50]]
    assert np.ptp(energies) < 0.02 * abs(energies[0])


@pytest.mark.parametrize("kw, match", [({"n_particles": 1}, "n_particles"), ({"direction": (0, 0, 0)}, "direction"),
                                       ({"stiffness": -1.0}, "stiffness"), ({"pinned": [10]}, "pinned"),
                                       ({"length": 0.0}, "length")])
def test_bad_arguments_name_the_field(kw, match):
    with pytest.raises((ValueError, TypeError), match=match):
        models.Chain(**kw)


CHAIN_SCENARIO = helpers.rope_text("velocity = [0.0, 0.5, 0.0]")


def test_a_scenario_builds_a_chain_at_rest_with_its_links():
    scenario = scenario_from_text(CHAIN_SCENARIO)
    assert isinstance(scenario.model, models.Chain) and scenario.model.n_particles == 6
    assert scenario.edges.tolist() == [[i, i + 1] for i in range(5)] and scenario.faces is None
    np.testing.assert_allclose(scenario.problem.x0, scenario.model.rest_positions)
    np.testing.assert_allclose(scenario.problem.v0[1:], [[0.0, 0.5, 0.0]] * 5)
    np.testing.assert_allclose(scenario.problem.v0[0], 0.0)                      # pinned: at rest
