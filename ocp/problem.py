"""The keyframe control problem: model, initial state, horizon, keyframes and α.

    minimise_u  φ(u, Q) = ½ Σ_{n=0}^{N} ‖W_n (q_n − q*_n)‖² + ½ α Σ_{n=0}^{N−1} ‖C_n u‖²
                          + ½ β Σ_{n=0}^{N−2} ‖C_{n+1} u − C_n u‖²
    subject to  q_{n+1} = f(q_n, C_n u),  q_0 = (x_0, v_0)

The states are eliminated by the rollout (:mod:`ocp.rollout`), so φ is a
function of u alone, and dφ/du comes from the adjoint method: one forward sweep
storing q_n, one backward sweep for q̂_n (:mod:`ocp.adjoint`).

A problem holds two sets of :class:`ProblemFunctions`: ``graph``, always the
interpreted CasADi graph (the transcriptions and exact Hessians are built from
it), and ``functions``, what evaluates — the same graph, or the compiled C that
:func:`ocp.codegen.compile_problem` loads (``problem.compile()``).
"""

from __future__ import annotations

import copy
import dataclasses
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import casadi as ca
import numpy as np

from models import ParticleModel, pack_state, unpack_state

from . import _checks
from ._buffers import BufferedFunction, all_finite
from .controls import ControlMap, PerParticleForces
from .errors import DivergenceError, StabilityWarning
from .keyframes import Keyframe
from .objective import ParameterLayout, applied_forces, control_forces, keyframe_costs, objective_of_states
from .rollout import (
    StoredColumns,
    build_rollout,
    build_segmented_rollout,
    check_step,
    checkpoint_setting,
    checkpointed_states,
    segment_bounds,
    segments_wanted,
    single_output,
)
from .scaling import ScaledControls, physical_callback, scaled_functions
from .scaling import control_scale as _control_scale
from .trajectory import Trajectory

__all__ = ["KeyframeProblem", "ProblemFunctions", "memory_estimate", "rollout_divergence"]

#: A state farther than this many scene sizes L (or faster than L / T this many times) has diverged.
ABSURD_SCALE = 1e6
#: A diverging rollout is named at the first step of its run of states beyond this many L.
ONSET_SCALE = 10.0

#: Upper bound of ``base``: mapaccum unrolls up to ``base`` steps per loop level, so a large base
#: is a fully unrolled graph (base = 10**9 took 21.7 GB); 1000 is far past any speed-up.
MAX_BASE = 1000

# Copies of the trajectory and of the controls that a solve holds at once (see memory_estimate).
_TRAJECTORY_COPIES = 4
_CONTROL_COPIES = 32


@dataclass(frozen=True, eq=False)
class ProblemFunctions:
    """The CasADi Functions a problem evaluates, all of (u (n_controls,), p (n_p,)) unless stated.

    simulate : (u, p) -> Q (n_state, N+1), the states q_0 … q_N.
    objective : (u, p) -> φ (1,).
    objective_gradient : (u, p) -> (φ (1,), dφ/du (n_controls,)).
    keyframe_errors : (Q (n_state, N+1), p) -> (K,) RMS error of each keyframe [m or m/s].
    compile_info : None for the interpreted graph; an :class:`ocp.codegen.CompileInfo`
        for functions from :func:`ocp.codegen.compile_problem` (compiled C, or the
        graph itself when compilation fell back to the VM).
    """

    simulate: ca.Function
    objective: ca.Function
    objective_gradient: ca.Function
    keyframe_errors: ca.Function
    compile_info: object | None = None

    NAMES: ClassVar[tuple[str, ...]] = ("simulate", "objective", "objective_gradient", "keyframe_errors")


class KeyframeProblem:
    """A keyframe control problem for any model meeting :mod:`models.protocol`.

    Parameters
    ----------
    model : a particle model (``n_particles``, ``dim``, ``masses``, ``n_state``,
        ``step_function(dt)``).
    x0, v0 : (n_particles, dim) initial positions [m] and velocities [m/s].
    n_steps : N >= 1; states q_0 … q_N, controls u_0 … u_{N−1}.
    dt : step size [s] > 0.
    keyframes : non-empty sequence of :class:`ocp.Keyframe` (steps in 0..N).
    alpha : α >= 0, the weight of the control effort.
    smoothness : β >= 0, the weight of the change of the control forces between
        steps, ½ β Σ_n ‖C_{n+1} u − C_n u‖² (default 0, off; see :mod:`ocp.objective`).
        A parameter in p like α: one β > 0 for another never rebuilds or recompiles;
        β = 0 builds a leaner graph without the term.
    u_bounds : None or (lower, upper), each a scalar or an array broadcast to
        the shape of u (use ±inf for no bound); used by both solvers.
    controls : the control map C (default :class:`ocp.PerParticleForces`).
    base : the ``base`` option of ``Function.mapaccum`` (>= 2; steps unrolled per
        loop level; default 10).
    force_limit : None, or F_max > 0 [N]: the nonlinear constraint ‖(C_n u)_i‖ <= F_max
        on the force of every particle i at every step n (see
        ``ControlMap.force_vectors``). Only :class:`ocp.Ipopt` imposes it;
        :class:`ocp.LBFGS` refuses such a problem.
    checkpoints : how the gradient's forward sweep keeps states. None or 0: every
        state q_0 … q_N (the stored sweep). K >= 1: only ~K states, at the ends
        of K segments of ~N/K steps (split further at keyframe steps); the
        backward sweep recomputes one segment at a time (two-level
        checkpointing, :func:`ocp.rollout.checkpointed_states`): the same
        gradient to round-off, at the cost of one more forward sweep. "auto"
        (default): the stored sweep unless its estimated work,
        ``ocp.rollout.stored_sweep_bytes`` (12 × the trajectory's (N+1)·n_state·8
        bytes; measured 9–11×), would exceed ``memory_budget``; then K = ⌈√N⌉.
    memory_budget : bytes the gradient may use for "auto" (default a quarter
        of the machine's RAM).
    control_scale : the variables the solver works on, ũ with u = S ũ (:mod:`ocp.scaling`):
        None or "none" (ũ = u [N]), "mass" (ũ = u / m̄, accelerations [m/s²]),
        "impulse" (ũ = u dt / m̄, velocity changes per step [m/s]), "jacobi" (s = 1 / √H_jj,
        the diagonal of φ's Gauss–Newton Hessian for free particles), or an array of
        positive numbers broadcast to u. It changes neither φ nor its optimum, only
        what the solver sees; u, bounds and everything returned stay in N.

    Attributes
    ----------
    n_controls : length of the flat control vector u.
    u_shape : shape of the control array, (n_steps, n_particles, dim) by default.
    parameters : the numeric parameter vector p (see :mod:`ocp.objective`).
    layout : the :class:`ocp.objective.ParameterLayout` of p.
    step_function : the model's one-step Function f(q, u) -> q_next.
    rollout : (q0, U) -> [q_1 … q_N], the mapaccum of f (:mod:`ocp.rollout`; one per segment when checkpointed).
    graph : the interpreted :class:`ProblemFunctions`.
    functions : the :class:`ProblemFunctions` that evaluate (``graph``, or compiled C).
    compile_info : ``functions.compile_info`` (None unless from ``compile()``).
    segments : the checkpointed segment boundaries [0, b_1, …, N], or None for the stored sweep.
    scale : s (n_controls,), the diagonal of S from ``control_scale``, or None (S = I).

    A problem is immutable: ``replace()`` gives a changed copy, ``compile()`` a
    copy evaluating through generated C.
    """

    def __init__(self, model, x0, v0, n_steps: int, dt: float, keyframes: Sequence[Keyframe],
                 alpha: float = 1e-3, u_bounds=None, controls: ControlMap | None = None,
                 base: int = 10, force_limit: float | None = None, checkpoints="auto",
                 memory_budget: float | None = None, smoothness: float = 0.0, control_scale=None):
        if not isinstance(model, ParticleModel):
            missing = [a for a in ("n_particles", "dim", "masses", "n_state", "step_function")
                       if not hasattr(model, a)]
            raise TypeError(f"model must meet the model protocol (models.protocol); it has no {missing[0]!r}")
        n, d = int(model.n_particles), int(model.dim)
        masses = np.asarray(model.masses, dtype=float)
        if masses.shape != (n,) or not np.all(np.isfinite(masses)) or np.any(masses <= 0):
            raise ValueError(f"model.masses must be ({n},) finite and > 0 (a non-positive mass cannot be "
                             "integrated); fix the model's mass")
        self.model = model
        self.n_steps = _checks.integer("n_steps", n_steps, minimum=1)
        self.dt = _checks.real("dt", dt, positive=True)
        self.alpha = _checks.real("alpha", alpha, nonnegative=True)
        self.smoothness = _checks.real("smoothness", smoothness, nonnegative=True)
        self.base = _checks.integer("base", base, minimum=2, maximum=MAX_BASE)
        self.x0 = _checks.array("x0", x0, (n, d))
        self.v0 = _checks.array("v0", v0, (n, d))
        self.controls = PerParticleForces() if controls is None else controls
        if not isinstance(self.controls, ControlMap):
            raise TypeError(f"controls must be an ocp.ControlMap, got {type(self.controls).__name__}")
        if isinstance(keyframes, Keyframe):
            keyframes = [keyframes]
        keyframes = tuple(keyframes or ())
        if not keyframes:
            raise ValueError("keyframes is empty; give at least one keyframe (e.g. ocp.StateKeyframe)")
        for kf in keyframes:
            if not isinstance(kf, Keyframe):
                raise TypeError(f"keyframes must hold ocp keyframes, got {type(kf).__name__}")
            kf.validate(model, self.n_steps)
        self.keyframes = keyframes
        self.u_shape = tuple(self.controls.shape(self.n_steps, n, d))
        self.n_controls = int(np.prod(self.u_shape))
        _checks.check_memory(f"this problem (n_steps = {self.n_steps}, n_state = {model.n_state}, "
                             f"n_controls = {self.n_controls})", memory_estimate(model.n_state, self.n_steps,
                                                                                  self.n_controls),
                             "use fewer steps (n_steps), fewer particles, or a coarser control map "
                             "(ocp.SplineForces)")
        self.u_bounds = _box_bounds(u_bounds, self.u_shape, self.n_controls)
        self.control_scale = control_scale
        self.scale = _control_scale(control_scale, self.controls, masses, self.n_steps, d, self.dt, keyframes,
                                    self.alpha, model)
        self.force_limit = (None if force_limit is None
                            else _checks.real("force_limit", force_limit, positive=True))
        targets = [kf.target_vector(model) for kf in keyframes]
        self.layout = ParameterLayout(model.n_state, tuple(t.size for t in targets))
        self.parameters = self.layout.pack(pack_state(self.x0, self.v0), self.alpha,
                                           [kf.weight for kf in keyframes], targets, self.smoothness)
        self.parameters.setflags(write=False)    # p follows the problem: change it with replace(...)
        self.exogenous = _exogenous_forces(model, self.n_steps, self.dt)
        _warn_if_unstable(model, self.dt)
        self.checkpoints, self.memory_budget = checkpoint_setting(checkpoints, memory_budget, self.n_steps)
        self._build()
        self._frozen = True

    def __setattr__(self, name, value):
        if getattr(self, "_frozen", False):
            raise AttributeError(f"KeyframeProblem is immutable; use problem.replace({name}=...) for a "
                                 "changed copy")
        object.__setattr__(self, name, value)

    # ------------------------------------------------------------------ construction
    def _build(self):
        model, N = self.model, self.n_steps
        step = model.step_function(self.dt)
        check_step(step, model.n_state, model.n_particles * model.dim)
        self.step_function = single_output(step)
        n_segments = segments_wanted(self.checkpoints, self.memory_budget, model.n_state, N)
        self.segments = (segment_bounds(N, n_segments, [kf.step for kf in self.keyframes])
                         if n_segments else None)
        self.rollout = (build_rollout(self.step_function, N, self.base) if self.segments is None
                        else build_segmented_rollout(self.step_function, self.segments, self.base))
        u = ca.MX.sym("u", self.n_controls)
        p = ca.MX.sym("p", self.layout.size)
        q0 = p[self.layout.q0]
        F = control_forces(self, u)
        applied = applied_forces(self, u, F)
        Q_all = ca.horzcat(q0, self.rollout(q0, applied))
        if self.segments is None:
            phi = objective_of_states(self, Q_all, u, p, F)
        else:       # the gradient's forward sweep keeps only the segment-end states
            states = checkpointed_states(self.step_function, q0, applied, self.segments, self.base)
            phi = objective_of_states(self, StoredColumns(states), u, p, F)
        Qs = ca.MX.sym("Q", model.n_state, N + 1)
        counts = ca.DM([kf.count(model) for kf in self.keyframes])
        errors = ca.sqrt(keyframe_costs(Qs, p, self.layout, self.keyframes, model, method="error_cost") / counts)
        self.graph = ProblemFunctions(
            simulate=ca.Function("simulate", [u, p], [Q_all], ["u", "p"], ["Q"]),
            objective=ca.Function("objective", [u, p], [phi], ["u", "p"], ["phi"]),
            objective_gradient=ca.Function("objective_gradient", [u, p], [phi, ca.gradient(phi, u)],
                                           ["u", "p"], ["phi", "grad"]),
            keyframe_errors=ca.Function("keyframe_errors", [Qs, p], [errors], ["Q", "p"], ["errors"]))
        self.functions = self.graph

    # ------------------------------------------------------------------ views
    @property
    def step(self) -> ca.Function:
        """The former name of :attr:`step_function`."""
        return self.step_function

    @property
    def mapaccum_base(self) -> int:
        """Steps unrolled per loop level of the rollout's ``mapaccum`` (the ``base=`` argument)."""
        return self.base

    @property
    def compile_info(self):
        """How ``functions`` evaluate: None (the interpreted graph) or an :class:`ocp.codegen.CompileInfo`."""
        return self.functions.compile_info

    def with_functions(self, functions: ProblemFunctions) -> KeyframeProblem:
        """This problem evaluating through ``functions`` (same inputs and outputs as ``graph``).

        The one way a problem gets compiled functions; used by
        :func:`ocp.codegen.compile_problem`. Everything else is shared.
        """
        if not isinstance(functions, ProblemFunctions):
            raise TypeError(f"functions must be an ocp.ProblemFunctions, got {type(functions).__name__}")
        out = copy.copy(self)
        object.__setattr__(out, "functions", functions)
        return out

    # ------------------------------------------------------------------ helpers
    def flat_u(self, u) -> np.ndarray:
        """u as a flat float vector (n_controls,); accepts the shaped array too."""
        if u is None:
            return np.zeros(self.n_controls)
        arr = _checks.numeric("u", u)
        if arr.size != self.n_controls:
            raise ValueError(f"u has {arr.size} entries (shape {arr.shape}); expected shape "
                             f"{self.u_shape} or a flat vector of n_controls = {self.n_controls}")
        if arr.ndim != 1 and arr.shape != self.u_shape:
            raise ValueError(f"u has shape {arr.shape}; expected {self.u_shape} or ({self.n_controls},)")
        if not all_finite(arr):
            raise ValueError("u contains NaN or inf; give finite controls")
        return arr.ravel()

    def shaped_u(self, u) -> np.ndarray:
        """u as the shaped array ``u_shape``."""
        return self.flat_u(u).reshape(self.u_shape)

    def _like(self, g, u):
        return g.reshape(np.shape(u)) if np.ndim(u) > 1 else g

    # ------------------------------------------------------------------ evaluation
    def _call(self, name: str) -> BufferedFunction:
        """The zero-copy caller of ``functions.<name>``, made once per Function and reused.

        Kept in a dict shared by copies of the problem (``with_functions``),
        keyed by the Function it wraps, so a copy with other functions gets its own.
        Safe to use from several threads (see :mod:`ocp._buffers`).
        """
        fn = getattr(self.functions, name)
        calls = self.__dict__.get("_calls")
        if calls is None:
            calls = {}
            object.__setattr__(self, "_calls", calls)
        call = calls.get((name, id(fn)))
        if call is None or call.fn is not fn:
            native = getattr(self.functions.compile_info, "native", None) or {}   # compiled: direct C calls
            call = calls[(name, id(fn))] = BufferedFunction(fn, native.get(name))
        return call

    def _states(self, u) -> np.ndarray:
        """(N+1, n_state) states q_0 … q_N in a fresh array (the simulate Function's output, no copy)."""
        (Q,) = self._call("simulate")(self.flat_u(u), self.parameters)
        return Q.reshape(self.n_steps + 1, self.model.n_state)

    def simulate(self, u=None, check: bool = True) -> Trajectory:
        """Roll out q_0 … q_N under controls u (zeros if None).

        With ``check`` a rollout that becomes NaN or inf raises
        :class:`ocp.DivergenceError` naming the first bad step. ``x`` and ``v``
        of the result are views into one fresh (N+1, n_state) array.
        """
        Q = self._states(u)
        error = None if not check or _surely_calm(Q, self.model, self.dt) else _divergence(Q, self.model, self.dt)
        if error is not None:
            raise error
        x, v = unpack_state(Q, self.model.n_particles, self.model.dim)
        return Trajectory(x, v, self.dt)

    def first_nonfinite_step(self, u) -> int | None:
        """The first step n whose state is NaN or inf under u, or None if the rollout is finite."""
        try:
            self.simulate(u)
        except DivergenceError as exc:
            return exc.step
        return None

    def objective(self, u) -> float:
        """φ(u) (float)."""
        return float(self._call("objective")(self.flat_u(u), self.parameters)[0][0])

    def gradient(self, u) -> np.ndarray:
        """dφ/du by reverse-mode AD (the adjoint method), shaped like u."""
        return self.objective_and_gradient(u)[1]

    def objective_and_gradient(self, u) -> tuple[float, np.ndarray]:
        """(φ(u), dφ/du) in one forward and one backward sweep; gradient shaped like u.

        Zero-copy: u is read in place and dφ/du written straight into the returned array.
        """
        f, g = self._call("objective_gradient")(self.flat_u(u), self.parameters)
        return float(f[0]), self._like(g, u)

    def keyframe_errors(self, u=None, trajectory: Trajectory | None = None) -> np.ndarray:
        """(K,) RMS error √(c_k / m_k) of each keyframe [m or m/s]."""
        Q = self._states(u) if trajectory is None else trajectory.q      # (N+1, n_state): Q column-major
        return self._call("keyframe_errors")(Q, self.parameters)[0]

    def compile(self, **options) -> KeyframeProblem:
        """This problem with its functions evaluated by generated, compiled C.

        See :func:`ocp.codegen.compile_problem` for the options and the cache.
        The one upward import of the package (codegen sits above problem), kept
        so that the method reads naturally; tests/test_layers.py lists it.
        """
        from .codegen import compile_problem  # the documented exception to the layer order

        return compile_problem(self, **options)

    # ------------------------------------------------------------------ scaled controls
    def scaled(self) -> KeyframeProblem:
        """The view of this problem in the solver's variables ũ = u / s (``scale``; itself if S = I).

        Its controls are :class:`ocp.scaling.ScaledControls` (C̃ = C S), its bounds
        l / s <= ũ <= h / s, its functions φ̃(ũ) = φ(s ⊙ ũ) and ∇φ̃ = s ⊙ ∇φ(s ⊙ ũ) wrap
        this problem's (compiled C stays compiled; the graph is inlined, so exact
        Hessians exist), its trajectories and keyframe errors are this problem's.
        :func:`ocp.solve` runs the solver on it and maps the result back (:meth:`physical_solution`).
        """
        if self.scale is None:
            return self
        s = self.scale
        out = copy.copy(self)
        fields = {"controls": ScaledControls(self.controls, s), "scale": None, "control_scale": None,
                  "u_bounds": None if self.u_bounds is None else (self.u_bounds[0] / s, self.u_bounds[1] / s),
                  "graph": scaled_functions(self.graph, s, inline=True), "_calls": {}}
        fields["functions"] = (fields["graph"] if self.functions is self.graph
                               else scaled_functions(self.functions, s, inline=False))
        for name, value in fields.items():
            object.__setattr__(out, name, value)
        return out

    def to_scaled(self, u) -> np.ndarray:
        """ũ = u / s (n_controls,) of the controls u [N] (any shape of n_controls)."""
        u = self.flat_u(u)
        return u if self.scale is None else u / self.scale

    def physical_solution(self, solution):
        """The :class:`ocp.Solution` of :meth:`scaled` in this problem's units: u = s ⊙ ũ [N].

        Trajectories, φ, keyframe errors and the history are the same in both;
        ``stats["control_scale"]`` names the scaling (the gradient norms a solver
        printed on the way were those of ∇φ̃ = s ⊙ ∇φ).
        """
        if self.scale is None:
            return solution
        u = solution.u.reshape(-1) * self.scale
        return dataclasses.replace(solution, u=u.reshape(self.u_shape),
                                   stats={**solution.stats, "control_scale": self._scale_name()})

    def physical_callback(self, callback):
        """``callback`` receiving each :class:`ocp.Iterate` with u = s ⊙ ũ [N] (the solver's sees ũ)."""
        return physical_callback(callback, self.scale)

    def replace(self, **changes) -> KeyframeProblem:
        """A copy with some constructor arguments changed (x0, v0, keyframes, alpha, …)."""
        args = dict(model=self.model, x0=self.x0, v0=self.v0, n_steps=self.n_steps, dt=self.dt,
                    keyframes=self.keyframes, alpha=self.alpha,
                    u_bounds=None if self.u_bounds is None else (self.u_bounds[0].reshape(self.u_shape),
                                                                  self.u_bounds[1].reshape(self.u_shape)),
                    controls=self.controls, base=self.base, force_limit=self.force_limit,
                    checkpoints=self.checkpoints, memory_budget=self.memory_budget,
                    smoothness=self.smoothness, control_scale=self.control_scale)
        unknown = set(changes) - set(args)
        if unknown:
            key = sorted(unknown)[0]
            raise ValueError(f"replace() got unknown argument {key!r}{_checks.suggest(key, args)}")
        args.update(changes)
        return KeyframeProblem(**args)

    def __repr__(self):
        m = self.model
        return (f"KeyframeProblem({type(m).__name__}: {m.n_particles} particles in {m.dim}-D, "
                f"n_steps={self.n_steps}, dt={self.dt}, {len(self.keyframes)} keyframes, "
                f"alpha={self.alpha}{f', smoothness={self.smoothness}' if self.smoothness else ''}, "
                f"n_controls={self.n_controls}"
                + ("" if self.scale is None else f", control_scale={self._scale_name()!r}") + ")")

    def _scale_name(self) -> str:
        return self.control_scale if isinstance(self.control_scale, str) else "array"


# ---------------------------------------------------------------------------- checks at construction
def rollout_divergence(problem, Q: np.ndarray) -> DivergenceError | None:
    """The :class:`ocp.DivergenceError` of the rollout Q (N+1, n_state) of ``problem``, or None (see _divergence)."""
    return _divergence(np.asarray(Q, dtype=float), problem.model, problem.dt)


def memory_estimate(n_state: int, n_steps: int, n_controls: int) -> float:
    """Bytes a single-shooting solve of this size holds at once (an estimate, for the size guard).

    The stored trajectory Q (n_state × (N+1) float64) several times (the rollout's output, the
    states the reverse sweep reads, the adjoints q̂_n, a simulated copy) and the controls
    (n_controls float64) about 32 times (u, the gradient, the best iterate, L-BFGS's 2m = 20
    correction vectors and its work vectors).
    """
    return 8.0 * (_TRAJECTORY_COPIES * n_state * (n_steps + 1) + _CONTROL_COPIES * n_controls)


def _exogenous_forces(model, n_steps: int, dt: float) -> np.ndarray | None:
    """The model's time-only forces e_n as a (n_particles*dim, n_steps) array, or None."""
    make = getattr(model, "exogenous_forces", None)  # optional part of the model protocol
    if not callable(make):
        return None
    n, d = model.n_particles, model.dim
    e = np.asarray(make(n_steps, dt), dtype=float)
    if e.shape != (n_steps, n, d) or not np.all(np.isfinite(e)):
        raise ValueError(f"model.exogenous_forces(n_steps, dt) must return finite values of shape "
                         f"{(n_steps, n, d)}, got {e.shape}")
    return e.reshape(n_steps, n * d).T.copy() if np.any(e) else None


def _stability_limit(model) -> float | None:
    """The model's explicit-integration limit on dt [s] (``max_stable_dt``, optional), or None."""
    estimate = getattr(model, "max_stable_dt", None)  # optional part of the model protocol
    return float(estimate()) if callable(estimate) else None


def _warn_if_unstable(model, dt: float) -> None:
    dt_max = _stability_limit(model)
    if dt_max is not None and dt > dt_max:
        warnings.warn(StabilityWarning(
            f"dt = {dt:g} s exceeds {type(model).__name__}.max_stable_dt() = {dt_max:.3g} s, "
            "the estimated stability limit of explicit integration for its stiffest force: the "
            f"rollout will likely diverge. Use dt <= {dt_max:.3g} s, softer forces, or an implicit "
            "integrator where the model has one (e.g. models.Cloth(integrator='implicit_euler'))."),
            stacklevel=3)


def _box_bounds(u_bounds, u_shape: tuple, n_controls: int):
    """(lower, upper), each flat (n_controls,), from None or a pair of scalars/arrays broadcast to u_shape."""
    if u_bounds is None:
        return None
    if not isinstance(u_bounds, (tuple, list)) or len(u_bounds) != 2:
        raise ValueError("u_bounds must be None or a pair (lower, upper)")
    bounds = []
    for name, b in zip(("lower", "upper"), u_bounds):
        if b is None:
            b = -np.inf if name == "lower" else np.inf
        arr = _checks.numeric(f"u_bounds {name}", b)
        if arr.size == n_controls:
            arr = arr.reshape(u_shape)
        try:
            bounds.append(np.broadcast_to(arr, u_shape).ravel().copy())
        except ValueError:
            raise ValueError(f"u_bounds {name} has shape {arr.shape}; give a scalar or an array "
                             f"that broadcasts to u's shape {u_shape}") from None
    lo, hi = bounds
    for name, b in (("lower", lo), ("upper", hi)):
        if np.any(np.isnan(b)):
            raise ValueError(f"u_bounds {name} contains NaN; use ±inf for no bound")
    if np.any(lo > hi):
        raise ValueError("u_bounds lower exceeds upper somewhere; give lower <= upper")
    if np.any(lo == np.inf) or np.any(hi == -np.inf):
        raise ValueError("u_bounds has lower = inf or upper = -inf somewhere, which no control satisfies; "
                         "use -inf (lower) and inf (upper) for no bound")
    if np.any(lo == hi):
        k = int(np.argmax(lo == hi))
        raise ValueError(f"u_bounds lower = upper = {lo[k]:g} at control {k}: a fixed control cannot be optimised "
                         "(and L-BFGS-B has nothing to do); give lower < upper, or fix forces with a control "
                         "map that leaves them out (ocp.SubsetForces)")
    if np.all(lo == -np.inf) and np.all(hi == np.inf):
        return None  # ±inf everywhere is no bound
    return lo, hi


def _scene_scale(Q: np.ndarray, model) -> float:
    """L [m], the scene's size from q_0 = Q[0]: the larger of the initial positions' extent and their
    distance from the origin, and at least 1 m (a single particle at the origin has no extent)."""
    x0, _ = unpack_state(Q[:1], model.n_particles, model.dim)
    x0 = x0[0]
    if not np.all(np.isfinite(x0)):
        return 1.0
    return float(max(np.ptp(x0, axis=0).max(initial=0.0), np.abs(x0).max(initial=0.0), 1.0))


def _surely_calm(Q: np.ndarray, model, dt: float) -> bool:
    """True if Q is finite and so small that :func:`_divergence` cannot find anything (two passes, no copies).

    |x − centroid| <= |x| + L and |v| dt / L <= ABSURD_SCALE follow from max |q| <= the bound below.
    """
    if not all_finite(Q):
        return False
    L = _scene_scale(Q, model)
    bound = min((ABSURD_SCALE - 1.0) * L, ABSURD_SCALE * L / dt)
    return max(float(Q.max()), -float(Q.min())) <= bound


def _divergence(Q: np.ndarray, model, dt: float) -> DivergenceError | None:
    """The error naming where the rollout Q (N+1, n_state) diverged, or None if it did not.

    A rollout has diverged when a state is NaN or inf, or when it grows past a physically
    absurd bound taken from the scene itself: a position farther than ABSURD_SCALE × L from the
    initial centroid, or a speed above ABSURD_SCALE × L / dt (crossing a million scenes in one
    step), L = :func:`_scene_scale`. The step reported is where the blow-up started: the first
    step of the run of positions beyond ONSET_SCALE × L from the centroid that leads to
    the breach, so an explicit cloth past its stability limit is named at step ~6, not at the
    step ~90 where floats overflow.
    """
    n, d = model.n_particles, model.dim
    with np.errstate(all="ignore"):
        x, v = unpack_state(Q, n, d)
        L = _scene_scale(Q, model)
        centre = x[0].mean(axis=0)
        far = np.abs(x - centre).max(axis=(1, 2)) / L
        fast = np.abs(v).max(axis=(1, 2)) * dt / L
        bad = ~np.all(np.isfinite(Q), axis=1)
        far[bad] = np.inf
        size = np.fmax(far, fast)
        size[bad] = np.inf
    beyond = ~(size <= ABSURD_SCALE)
    if not beyond.any():
        return None
    breach = int(np.argmax(beyond))
    calm = np.flatnonzero(far[:breach] <= ONSET_SCALE)
    onset = int(calm[-1]) + 1 if calm.size else 0
    onset = min(onset, breach)
    dt_max = _stability_limit(model)
    hint = f" (the model's stability estimate is dt <= {dt_max:.3g} s)" if dt_max is not None else ""
    what = ("is NaN or inf" if not np.all(np.isfinite(Q[breach])) else
            f"is beyond {ABSURD_SCALE:.0e} × the scene's size (L = {L:.3g} m, or L per step dt)")
    start = (f"from step {onset} (t = {onset * dt:g} s), where it first grows past {ONSET_SCALE:g} L: "
             if onset < breach else f"at step {onset} (t = {onset * dt:g} s): ")
    return DivergenceError(
        f"the rollout diverged {start}state q_{breach} at step {breach} {what}. "
        f"Use a smaller dt than {dt:g} s{hint}, or an implicit integrator "
        "(models.Cloth(integrator='implicit_euler')), or smaller controls.", onset)
