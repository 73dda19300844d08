"""KeyframeProblem: the settings of a keyframe control problem, checked, built and frozen.

Checks at construction: :mod:`.checks`; the graph: :mod:`.functions`; the
evaluation methods: :mod:`.evaluation`; divergence of a rollout: :mod:`.divergence`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from models import pack_state

from .. import _checks
from ..controls import ControlMap, PerParticleForces
from ..keyframes import Keyframe
from ..objective import ParameterLayout
from ..rollout import checkpoint_setting
from ..scaling import ScaledControls, physical_callback, scaled_functions
from ..scaling import control_scale as _control_scale
from .checks import (
    MAX_BASE,
    box_bounds,
    check_keyframes,
    check_model,
    check_size,
    exogenous_forces,
    warn_if_unstable,
)
from .evaluation import Calls, Evaluation
from .functions import ProblemFunctions, build_functions

__all__ = ["KeyframeProblem", "register_compiler"]

#: What ``KeyframeProblem.compile(**options)`` calls: ``ocp.codegen.compile_problem``, set by
#: :func:`register_compiler` when ocp.codegen is imported (``import ocp`` imports it), so that
#: this layer never imports the codegen layer above it.
_compiler = None


def register_compiler(compile_problem) -> None:
    """Make ``problem.compile(**options)`` return ``compile_problem(problem, **options)``.

    Called once, by :mod:`ocp.codegen` as it is imported.
    """
    global _compiler
    _compiler = compile_problem


class KeyframeProblem(Evaluation):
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
    copy evaluating through generated C. Its evaluation methods (``simulate``,
    ``objective``, ``gradient``, …) are those of :class:`ocp.problem.evaluation.Evaluation`.
    """

    #: The attributes that make a problem: what :meth:`_view` carries over (all but the call cache).
    _STATE = ("model", "n_steps", "dt", "alpha", "smoothness", "base", "x0", "v0", "controls", "keyframes",
              "u_shape", "n_controls", "u_bounds", "control_scale", "scale", "force_limit", "layout",
              "parameters", "exogenous", "checkpoints", "memory_budget", "step_function", "segments",
              "rollout", "graph", "functions")

    def __init__(self, model, x0, v0, n_steps: int, dt: float, keyframes: Sequence[Keyframe],
                 alpha: float = 1e-3, u_bounds=None, controls: ControlMap | None = None,
                 base: int = 10, force_limit: float | None = None, checkpoints="auto",
                 memory_budget: float | None = None, smoothness: float = 0.0, control_scale=None):
        masses = check_model(model)
        n, d = int(model.n_particles), int(model.dim)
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
        self.keyframes = check_keyframes(keyframes, model, self.n_steps)
        self.u_shape = tuple(self.controls.shape(self.n_steps, n, d))
        self.n_controls = int(np.prod(self.u_shape))
        check_size(model.n_state, self.n_steps, self.n_controls)
        self.u_bounds = box_bounds(u_bounds, self.u_shape, self.n_controls)
        self.control_scale = control_scale
        self.scale = _control_scale(control_scale, self.controls, masses, self.n_steps, d, self.dt,
                                    self.keyframes, self.alpha, model)
        self.force_limit = (None if force_limit is None
                            else _checks.real("force_limit", force_limit, positive=True))
        targets = [kf.target_vector(model) for kf in self.keyframes]
        self.layout = ParameterLayout(model.n_state, tuple(t.size for t in targets))
        self.parameters = self.layout.pack(pack_state(self.x0, self.v0), self.alpha,
                                           [kf.weight for kf in self.keyframes], targets, self.smoothness)
        self.parameters.setflags(write=False)    # p follows the problem: change it with replace(...)
        self.exogenous = exogenous_forces(model, self.n_steps, self.dt)
        warn_if_unstable(model, self.dt)         # warns at the line that called KeyframeProblem(...)
        self.checkpoints, self.memory_budget = checkpoint_setting(checkpoints, memory_budget, self.n_steps)
        self.step_function, self.segments, self.rollout, self.graph = build_functions(self)
        self.functions = self.graph
        self._seal()

    def _seal(self) -> None:
        """The last step of making a problem: its own call cache, then no more changes."""
        self._calls = Calls(self.functions)
        self._frozen = True

    def _view(self, **changes) -> KeyframeProblem:
        """A new problem with this one's :attr:`_STATE` but ``changes``, sealed like any other.

        For the derived problems that must not rebuild their graph (``with_functions``, ``scaled``).
        """
        unknown = set(changes) - set(self._STATE)
        if unknown:
            raise TypeError(f"not an attribute of a problem: {sorted(unknown)}")
        view = object.__new__(type(self))
        for name in self._STATE:
            setattr(view, name, changes[name] if name in changes else getattr(self, name))
        view._seal()
        return view

    def __setattr__(self, name, value):
        if getattr(self, "_frozen", False):
            raise AttributeError(f"KeyframeProblem is immutable; use problem.replace({name}=...) for a "
                                 "changed copy")
        object.__setattr__(self, name, value)

    # ------------------------------------------------------------------ views
    @property
    def step(self):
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
        :func:`ocp.codegen.compile_problem`. Everything else is shared; the call cache is its own.
        """
        if not isinstance(functions, ProblemFunctions):
            raise TypeError(f"functions must be an ocp.ProblemFunctions, got {type(functions).__name__}")
        return self._view(functions=functions)

    def compile(self, **options) -> KeyframeProblem:
        """This problem with its functions evaluated by generated, compiled C.

        See :func:`ocp.codegen.compile_problem` for the options and the cache; it is
        what runs (:func:`register_compiler`: the codegen layer fills this hook, so
        the problem never imports it).
        """
        if _compiler is None:   # only if ocp.codegen was never imported, which `import ocp` rules out
            raise RuntimeError("no compiler registered: import ocp.codegen (import ocp does)")
        return _compiler(self, **options)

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
        controls = ScaledControls(self.controls, s)
        u_bounds = None if self.u_bounds is None else (self.u_bounds[0] / s, self.u_bounds[1] / s)
        graph = scaled_functions(self.graph, s, inline=True)
        functions = graph if self.functions is self.graph else scaled_functions(self.functions, s, inline=False)
        return self._view(controls=controls, scale=None, control_scale=None, u_bounds=u_bounds, graph=graph,
                          functions=functions)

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
