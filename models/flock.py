"""A flock: agents are particles under the four forces of Reynolds-style flocking.

Every pair (a, b) of agents interacts, with d = x_b − x_a and s = |d|² (the
squared distance; no square root is ever taken, so every force is smooth). All
weights use the compact-support bump w(s; R) = (1 − s/R²)³₊ of
:func:`models.kernels.smooth_bump`, which is C² and vanishes at radius R.

Force on agent a from agent b (agent b receives the opposite force):

* **Collision avoidance** (separation):
  f = −k_sep · w(s; R_sep) · d / (s + ε²), peak near r = ε, zero beyond R_sep.
* **Velocity matching** (alignment):
  f = (k_ali / n) · w(s; R_ali) · (v_b − v_a).
* **Flock centering** (cohesion):
  f = (k_coh / n) · w(s; R_coh) · d, a spring towards neighbours' centre.

Per agent, with no partner:

* **Wander** (default ``wander="time"``): a random force per agent that varies
  smoothly in time, f_i(t) = A / √K · Σ_k a_ik sin(ω_ik t + φ_ik), with K modes,
  random unit directions a_ik, angular frequencies ω_ik = 2π/T · U(0.5, 1.5)
  and phases φ_ik, all drawn once from ``seed`` and held fixed during
  optimisation; the same seed gives the same flock. It does not depend on the
  state, so it is an exogenous force: :meth:`exogenous_forces` returns it per
  step and :class:`ocp.KeyframeProblem` adds it to the controls (the step
  Function itself carries no wander). ``wander="space"`` instead uses a fixed
  random field in space, f_i(x) = A / √K · Σ_k a_ik sin(ω_ik · x + φ_ik) with
  |ω_ik| = 2π/L, inside the step. Space wander makes the landscape non-convex;
  it is used by the reliability tests (see benchmarks/README.md).
* **Drag**: −c v_i, which keeps speeds bounded.

The pair kernel is one small SX Function lifted over the n(n−1)/2 pairs with
``Function.map`` (:func:`models.kernels.lift_pairs`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from . import _checks
from .integrators import symplectic_euler
from .kernels import lift_pairs, smooth_bump

__all__ = ["Flock"]

_FREQUENCY_SPREAD = (0.5, 1.5)  # ω_ik = 2π/T · U(0.5, 1.5): time-wander frequencies around 1/T
MAX_JITTER = 1e3  # jitter is a fraction of the lattice spacing
MAX_WANDER_MODES = 1000  # wander is a sum of this many sinusoids per agent at most
# Memory of building a flock and its step Function: bytes per agent pair (index arrays while
# building them ~17 B, the CasADi graph of the pair kernel ~600 B measured at 80k pairs).
_BYTES_PER_PAIR = 1000
_VELOCITY_NOISE = 0.05  # std of the initial velocity noise, relative to |velocity| + the floor below
_VELOCITY_NOISE_FLOOR = 0.1  # [m/s] added to |velocity| in the noise scale, so a resting flock still moves


@dataclass(frozen=True, eq=False)
class Flock:
    """A flock of ``n_agents`` agents in 2-D or 3-D.

    Parameters (lengths in m, forces in N, masses in kg)
    ----------
    n_agents : number of agents (>= 1).
    dim : 2 or 3.
    seed : seed of the wander field and of :meth:`initial_state`.
    mass : scalar or (n_agents,) masses.
    separation_strength, separation_radius, separation_softening : k_sep, R_sep, ε.
    alignment_strength, alignment_radius : k_ali, R_ali.
    cohesion_strength, cohesion_radius : k_coh, R_coh.
    wander : "time" (default, exogenous, see above) or "space".
    wander_strength, wander_period, wander_length, wander_modes : A, T [s],
        L [m] (space mode only) and K of the wander force.
    drag : c, linear drag [kg/s].

    The defaults are chosen so that the flock is not chaotic over a few hundred
    steps of dt = 0.1 s: the separation stiffness near contact, k_sep/ε², stays
    well inside symplectic Euler's stability limit, and alignment plus drag damp
    the gas-like scattering that makes the adjoint (and finite differences)
    blow up exponentially backwards in time.
    """

    n_agents: int
    dim: int = 2
    seed: int = 0
    mass: ArrayLike = 1.0
    separation_strength: float = 2.0
    separation_radius: float = 1.0
    separation_softening: float = 0.3
    alignment_strength: float = 3.0
    alignment_radius: float = 2.0
    cohesion_strength: float = 0.5
    cohesion_radius: float = 6.0
    wander: str = "time"
    wander_strength: float = 0.3
    wander_period: float = 4.0
    wander_length: float = 2.0
    wander_modes: int = 3
    drag: float = 0.5
    masses: np.ndarray = field(init=False, repr=False)
    pairs: np.ndarray = field(init=False, repr=False)
    _wander: tuple = field(init=False, repr=False)

    def __post_init__(self):
        n = _checks.integer("n_agents", self.n_agents, minimum=1)
        if self.dim not in (2, 3) or isinstance(self.dim, bool):
            raise ValueError(f"dim must be 2 or 3, got {self.dim!r}")
        _checks.integer("seed", self.seed, minimum=0)
        object.__setattr__(self, "masses", _checks.float_array("mass", self.mass, (n,), positive=True))
        if self.wander not in ("time", "space"):
            raise ValueError(f"wander must be 'time' or 'space', got {self.wander!r}")
        for name in ("separation_radius", "separation_softening", "alignment_radius",
                     "cohesion_radius", "wander_length", "wander_period"):
            _checks.real(name, getattr(self, name), positive=True)
        for name in ("separation_strength", "alignment_strength", "cohesion_strength",
                     "wander_strength", "drag"):
            _checks.real(name, getattr(self, name), nonnegative=True)
        _checks.integer("wander_modes", self.wander_modes, minimum=1, maximum=MAX_WANDER_MODES)
        _checks.check_memory(f"Flock(n_agents={n})", _construction_bytes(n, self.wander_modes, self.dim),
                             "use fewer agents (the pair interactions grow as n_agents²)")
        ia, ib = np.triu_indices(n, k=1)
        object.__setattr__(self, "pairs", np.stack([ia, ib], axis=1))
        rng = np.random.default_rng(self.seed)
        K, d = self.wander_modes, self.dim
        a = rng.normal(size=(K, d, n))
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        w = rng.normal(size=(K, d, n))
        w *= (2 * np.pi / self.wander_length) / np.linalg.norm(w, axis=1, keepdims=True)
        if self.wander == "time":  # angular frequencies per agent and mode, (K, 1, n)
            w = (2 * np.pi / self.wander_period) * rng.uniform(*_FREQUENCY_SPREAD, size=(K, 1, n))
        phi = rng.uniform(0, 2 * np.pi, size=(K, 1, n))
        object.__setattr__(self, "_wander", (a, w, phi))

    @property
    def n_particles(self) -> int:
        return self.n_agents

    @property
    def n_state(self) -> int:
        return 2 * self.n_agents * self.dim

    def pair_kernel(self) -> ca.Function:
        """SX kernel ``(x_a, x_b, v_a, v_b) -> f_a``, each (dim,): the force on a from b."""
        d = self.dim
        xa, xb, va, vb = (ca.SX.sym(s, d) for s in ("x_a", "x_b", "v_a", "v_b"))
        dx = xb - xa
        s = ca.sumsqr(dx)
        n = float(self.n_agents)
        f = (-self.separation_strength * smooth_bump(s, self.separation_radius)
             * dx / (s + self.separation_softening**2)
             + self.alignment_strength / n * smooth_bump(s, self.alignment_radius) * (vb - va)
             + self.cohesion_strength / n * smooth_bump(s, self.cohesion_radius) * dx)
        return ca.Function("flock_pair", [xa, xb, va, vb], [f], ["x_a", "x_b", "v_a", "v_b"], ["f_a"])

    def exogenous_forces(self, n_steps: int, dt: float) -> np.ndarray:
        """The time wander f_i(t_n) at t_n = n·dt, n = 0..n_steps−1: (n_steps, n_agents, dim) [N].

        Zero for ``wander="space"`` (that wander lives inside the step).
        """
        a, w, phi = self._wander
        out = np.zeros((n_steps, self.n_agents, self.dim))
        if self.wander != "time" or self.wander_strength == 0:
            return out
        t = np.arange(n_steps)[:, None, None, None] * dt                 # (N, 1, 1, 1)
        out = np.sum(a[None] * np.sin(w[None] * t + phi[None]), axis=1)  # (N, dim, n)
        return self.wander_strength / np.sqrt(self.wander_modes) * out.transpose(0, 2, 1)

    def wander_force(self, x):
        """Space wander on flat positions (n_agents*dim,) -> (n_agents*dim,) [N] (zero in time mode)."""
        if self.wander != "space":
            return ca.DM.zeros(self.n_agents * self.dim)
        a, w, phi = self._wander
        d, n = self.dim, self.n_agents
        X = ca.reshape(x, d, n)
        F = 0
        for k in range(self.wander_modes):
            phase = ca.sum1(ca.DM(w[k]) * X) + ca.DM(phi[k])
            F = F + ca.DM(a[k]) * ca.repmat(ca.sin(phase), d, 1)
        F = self.wander_strength / np.sqrt(self.wander_modes) * F
        return ca.reshape(F, n * d, 1)

    def force(self, x, v):
        """Total force F(x, v) on flat vectors (n_agents*dim,) [N]."""
        f = self.wander_force(x) - self.drag * v
        if self.n_agents > 1:
            pair = lift_pairs(self.pair_kernel(), self.pairs[:, 0], self.pairs[:, 1],
                              self.n_agents, self.dim)
            f = f + pair(x, v)
        return f

    def max_stable_dt(self) -> float:
        """Estimate of the largest dt [s] symplectic Euler keeps stable for this flock.

        The stiffest force is separation near contact, stiffness k_sep/ε² per
        neighbour; with about four close neighbours an agent oscillates at
        ω² ≈ 4 k_sep / (ε² m_min), and symplectic Euler is stable for ω·dt < 2,
        giving dt < ε √(m_min / k_sep). Drag adds dt < 2 m_min / c.
        """
        m = np.float64(np.min(self.masses))
        limits = [np.inf]
        with np.errstate(over="ignore", divide="ignore"):
            if self.separation_strength > 0:
                limits.append(self.separation_softening * np.sqrt(m / self.separation_strength))
            if self.drag > 0:
                limits.append(2 * m / self.drag)
        return float(min(limits))

    def step_function(self, dt: float) -> ca.Function:
        """Symplectic-Euler step f(q, u) -> q_next (see :mod:`models.integrators`)."""
        dt = _checks.real("dt", dt, positive=True)
        return symplectic_euler(self.force, self.masses, self.dim, dt)

    def initial_state(self, spacing: float = 0.7, velocity=None, jitter: float = 0.1,
                      center=None) -> tuple[np.ndarray, np.ndarray]:
        """A jittered square (or cubic) lattice of agents, reproducible from ``seed``.

        Returns x0, v0, each (n_agents, dim): positions ``spacing`` apart around
        ``center`` (default origin), plus uniform jitter of ±jitter·spacing;
        velocities equal to ``velocity`` (default zero) plus Gaussian noise of standard
        deviation 0.05 (|velocity| + 0.1 m/s).
        """
        spacing = _checks.real("spacing", spacing, positive=True)
        jitter = _checks.real("jitter", jitter, nonnegative=True)
        if jitter > MAX_JITTER:
            raise ValueError(f"jitter = {jitter:g} is a fraction of the spacing; give 0 <= jitter <= {MAX_JITTER:g}")
        d, n = self.dim, self.n_agents
        rng = np.random.default_rng([self.seed, 1])
        x0 = lattice(n, d, spacing)
        x0 += rng.uniform(-jitter, jitter, size=x0.shape) * spacing
        if center is not None:
            x0 += _checks.vector("center", center, d)
        vel = np.zeros(d) if velocity is None else _checks.vector("velocity", velocity, d)
        v0 = vel + _VELOCITY_NOISE * (np.linalg.norm(vel) + _VELOCITY_NOISE_FLOOR) * rng.normal(size=(n, d))
        return x0, v0


#: Subtracted from n^(1/dim) before rounding up, so that a perfect power whose root
#: rounds to just above an integer (e.g. 1000^(1/3)) does not get one side too many.
_ROOT_ROUNDING = 1e-9


def lattice(n: int, dim: int, spacing: float) -> np.ndarray:
    """(n, dim) points of a square (cubic) lattice ``spacing`` [m] apart, filled in index order, centred on 0."""
    side = int(np.ceil(n ** (1.0 / dim) - _ROOT_ROUNDING))
    grid = np.stack(np.meshgrid(*[np.arange(side)] * dim, indexing="ij"), -1).reshape(-1, dim)[:n]
    return (grid - grid.mean(axis=0)) * spacing
def _construction_bytes(n: int, modes: int, dim: int) -> float:
    """Estimated bytes of building a flock of n agents: its pair arrays and graph, and the wander tables."""
    pairs = n * (n - 1) / 2
    return pairs * _BYTES_PER_PAIR + n * n + 3 * modes * dim * n * 8
