"""Problems derived without a rebuild (with_functions, scaled) are made, not patched: their own call cache, frozen."""

import pickle

import helpers
import numpy as np
import pytest

import ocp
from ocp.problem import keyframe_problem


@pytest.fixture(scope="module")
def problem():
    return helpers.free_particles(control_scale="mass")


def _views(problem):
    return {"with_functions": problem.with_functions(problem.graph), "scaled": problem.scaled()}


@pytest.mark.parametrize("kind", ["with_functions", "scaled"])
def test_a_view_owns_its_call_cache_and_is_frozen(problem, kind):
    view = _views(problem)[kind]
    assert view._calls is not problem._calls and view._calls.functions is view.functions
    assert view._call("objective").fn is view.functions.objective
    with pytest.raises(AttributeError, match="immutable"):
        view.alpha = 1.0


def test_a_view_keeps_the_numbers_of_its_problem(problem):
    u = np.linspace(-1.0, 1.0, problem.n_controls)
    f, g = problem.objective_and_gradient(u)
    f1, g1 = _views(problem)["with_functions"].objective_and_gradient(u)
    assert f1 == f and np.array_equal(g1, g)
    scaled = problem.scaled()
    assert scaled.scale is None and scaled.keyframe_errors(problem.to_scaled(u)).tolist() == \
        problem.keyframe_errors(u).tolist()


def test_a_used_problem_pickles(problem):
    u = np.ones(problem.n_controls)
    f = problem.objective(u)                       # its call cache now holds a caller (a lock, a work vector)
    back = pickle.loads(pickle.dumps(problem))
    assert back.objective(u) == f and back._calls is not problem._calls


def test_compile_is_the_hook_codegen_fills():
    assert keyframe_problem._compiler is ocp.codegen.compile_problem
