"""Solvers and model types of one's own: the solver contract, register_solver and register_model.

A solver written here (scipy's nonlinear CG behind :class:`ocp.AbstractSolver`) and a model
written here (particles on springs to the origin) are registered and then named in a
scenario file that ``keyframe run`` solves, in this process (``ocp.cli.main``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np
import pytest
import scipy.optimize

import ocp
from ocp import cli
from ocp.scenario import MODEL_TYPES, SOLVERS, scenario_from_text
from ocp.solvers import StopSolve, stopping_status


# ---------------------------------------------------------------------------- a solver of one's own
@dataclass(frozen=True)
class ScipyCG(ocp.AbstractSolver):
    """Polak-Ribière nonlinear CG (scipy.optimize.minimize, method="CG") under the solver contract."""

    max_iter: int = 500
    gtol: float = 1e-8
    time_limit: float | None = None
    callback: Callable | None = None

    @property
    def name(self) -> str:
        return "scipy-cg"

    def run(self, problem, u0):
        t0 = time.perf_counter()
        best = {"f": np.inf, "u": np.array(u0, float)}
        history, history_time, counts = [], [], {"evaluations": 0, "iterations": 0}

        def fun(u):
            counts["evaluations"] += 1
            f, g = problem.objective_and_gradient(u)
            if f < best["f"]:
                best["f"], best["u"] = f, np.array(u)
            return f, g

        def record(u):
            f = problem.objective(u)
            history.append(f)
            history_time.append(time.perf_counter() - t0)
            if self.callback is not None:
                self.callback(ocp.Iterate(len(history) - 1, f, float("nan"), history_time[-1], 0.0, np.array(u)))
            if self.time_limit is not None and history_time[-1] > self.time_limit:
                raise StopSolve(ocp.Status.TIME_LIMIT)

        def step(u):
            counts["iterations"] += 1
            record(u)

        with stopping_status() as stop:
            record(u0)
            res = scipy.optimize.minimize(fun, u0, jac=True, method="CG", callback=step,
                                          options={"maxiter": self.max_iter, "gtol": self.gtol})
        status = stop.status or (ocp.Status.CONVERGED if res.success else ocp.Status.MAX_ITERATIONS
                                 if res.status == 1 else ocp.Status.LINE_SEARCH_FAILED)
        u = best["u"]
        traj = problem.simulate(u)
        return ocp.Solution(u=problem.shaped_u(u), x=traj.x, v=traj.v, objective=problem.objective(u),
                            keyframe_errors=problem.keyframe_errors(trajectory=traj),
                            iterations=counts["iterations"], n_evaluations=counts["evaluations"],
                            wall_time=time.perf_counter() - t0, status=status, history=np.array(history),
                            history_time=np.array(history_time), solver=self.name)


# ---------------------------------------------------------------------------- a model of one's own
@dataclass(frozen=True)
class Springs:
    """Particles of mass m, each on a spring of stiffness k to the origin (symplectic Euler)."""

    n_particles: int = 3
    dim: int = 2
    mass: float = 1.0        # [kg]
    stiffness: float = 4.0   # [N/m]

    @property
    def masses(self) -> np.ndarray:
        return np.full(self.n_particles, self.mass)

    @property
    def n_state(self) -> int:
        return 2 * self.n_particles * self.dim

    def step_function(self, dt: float) -> ca.Function:
        n = self.n_particles * self.dim
        q, u = ca.SX.sym("q", 2 * n), ca.SX.sym("u", n)
        x, v = q[:n], q[n:]
        v_next = v + dt * (-self.stiffness * x + u) / self.mass
        return ca.Function("step", [q, u], [ca.vertcat(x + dt * v_next, v_next)], ["q", "u"], ["q_next"])

    def initial_state(self, spacing: float = 1.0):
        """(x0, v0): the particles on the x axis, ``spacing`` [m] apart, at rest."""
        x = np.zeros((self.n_particles, self.dim))
        x[:, 0] = spacing * np.arange(1, self.n_particles + 1)
        return x, np.zeros_like(x)


SCENARIO = """
name = "springs"
n_steps = 20
dt = 0.05
alpha = 1e-3
[model]
type = "springs"
n_particles = 3
stiffness = 4.0
[initial_state]
spacing = 0.5
[[keyframes]]
type = "state"
step = 20
x = [[0.0, 1.0], [0.5, 1.0], [1.0, 1.0]]
[solver]
name = "scipy-cg"
"""


@pytest.fixture
def registered():
    """ScipyCG as "scipy-cg" and Springs as "springs", removed again afterwards."""
    solvers, models = dict(SOLVERS), dict(MODEL_TYPES)
    ocp.register_solver("scipy-cg", ScipyCG, description="scipy's nonlinear CG")
    ocp.register_model("springs", Springs, size_keys=("n_particles",))
    yield
    SOLVERS.clear()
    SOLVERS.update(solvers)
    MODEL_TYPES.clear()
    MODEL_TYPES.update(models)


def test_keyframe_run_solves_a_scenario_naming_a_registered_solver_and_model(registered, tmp_path, capsys):
    path = tmp_path / "springs.toml"
    path.write_text(SCENARIO)
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out"), "--no-pictures"]) == cli.EXIT_OK
    err = capsys.readouterr().err
    assert "[scipy-cg]" in err                      # the CLI's progress lines: its callback reached the solver
    result = ocp.load_result(tmp_path / "out" / "result.npz")
    assert result.solver == "scipy-cg" and result.status == "CONVERGED"
    # the same minimum as L-BFGS finds on the same (convex, quadratic) problem
    scenario = scenario_from_text(SCENARIO, smoke=False)
    assert isinstance(scenario.model, Springs)
    reference = ocp.solve(scenario.problem, ocp.LBFGS(gtol=1e-12))
    assert result.objective == pytest.approx(reference.objective, rel=1e-7)
    np.testing.assert_allclose(result.u, reference.u, atol=1e-4 * np.abs(reference.u).max())
    assert result.objective < 0.2 * scenario.problem.objective(None)   # and it moved: far below uncontrolled


def test_the_cli_settings_reach_a_registered_solver(registered, tmp_path, capsys):
    path = tmp_path / "springs.toml"
    path.write_text(SCENARIO)
    code = cli.main(["run", str(path), "--out", str(tmp_path / "out"), "--no-pictures", "--max-iter", "2",
                     "--quiet"])
    assert code == cli.EXIT_OK
    result = ocp.load_result(tmp_path / "out" / "result.npz")
    assert result.status == "MAX_ITERATIONS" and result.iterations == 2


def test_a_registered_model_reads_its_tables(registered):
    scenario = scenario_from_text(SCENARIO, smoke=False)
    model, problem = scenario.model, scenario.problem
    assert model == Springs(n_particles=3, stiffness=4.0)
    np.testing.assert_allclose(problem.x0, [[0.5, 0], [1.0, 0], [1.5, 0]])   # initial_state(spacing=0.5)
    explicit = SCENARIO.replace("spacing = 0.5", "x = [[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]")
    np.testing.assert_allclose(scenario_from_text(explicit, smoke=False).problem.x0[:, 0], [1, 2, 3])
    smoke = SCENARIO.replace("x = [[0.0, 1.0], [0.5, 1.0], [1.0, 1.0]]", "x = [0.0, 1.0]") + "[smoke]\nn_particles = 2"
    assert scenario_from_text(smoke, smoke=True).model.n_particles == 2     # [smoke] n_particles is a size key
    with pytest.raises(ValueError, match="stiffnes"):                   # an unknown key names the nearest
        scenario_from_text(SCENARIO.replace("stiffness = 4.0", "stiffnes = 4.0"), smoke=False)


# ---------------------------------------------------------------------------- bad registrations
@dataclass(frozen=True)
class NoCallback(ocp.AbstractSolver):
    max_iter: int = 10
    time_limit: float | None = None

    @property
    def name(self):
        return "no-callback"

    def run(self, problem, u0):
        raise NotImplementedError


@dataclass(frozen=True)
class NoDefault(ocp.AbstractSolver):
    tol: float
    max_iter: int = 10
    time_limit: float | None = None
    callback: Callable | None = None

    @property
    def name(self):
        return "no-default"

    def run(self, problem, u0):
        raise NotImplementedError


@pytest.mark.parametrize("args, error, match", [
    (("lbfgs", ScipyCG), ValueError, r"already registered \(ocp\.solvers\.lbfgs\.LBFGS\).*replace=True"),
    (("mine", dict, ()), TypeError, r"dict is not a solver: subclass ocp\.AbstractSolver"),
    (("mine", 42, ()), TypeError, "factory must be a solver class"),
    (("mine", NoCallback), TypeError, r"does not accept callback.*add the field\(s\) callback"),
    (("mine", NoDefault), TypeError, "give every option a default"),
    (("mine", lambda **kw: "not a solver", ()), TypeError, "returned a str, not a solver"),
    (("my solver", ScipyCG), ValueError, "letters, digits"),
    (("max_iter", ScipyCG), ValueError, "is an option key of the .solver. table"),
])
def test_a_bad_solver_registration_names_the_fix(args, error, match):
    before = dict(SOLVERS)
    with pytest.raises(error, match=match):
        ocp.register_solver(*args)
    assert SOLVERS == before


def test_replace_true_replaces_a_registered_solver(registered):
    ocp.register_solver("scipy-cg", ScipyCG, options=("max_iter",), replace=True)
    assert SOLVERS["scipy-cg"].options == {"max_iter"}


class NotAModel:
    def __init__(self, n_particles=2):
        self.n_particles = n_particles


@pytest.mark.parametrize("args, kwargs, error, match", [
    (("flock", Springs), {}, ValueError, r"already registered \(models\.flock\.Flock\).*replace=True"),
    (("mine", Springs()), {}, TypeError, "give the model's class"),
    (("mine", NotAModel), {}, TypeError, r"not a particle model: it has no step_function\(dt\)"),
    (("mine", Springs), {"size_keys": ("rows",)}, ValueError, "size key 'rows' is not a parameter of Springs"),
    (("my-model", Springs), {}, ValueError, "letters, digits or '_'"),
])
def test_a_bad_model_registration_names_the_fix(args, kwargs, error, match):
    before = dict(MODEL_TYPES)
    with pytest.raises(error, match=match):
        ocp.register_model(*args, **kwargs)
    assert MODEL_TYPES == before
