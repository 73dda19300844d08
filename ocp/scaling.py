"""Scaled controls: the solver works on ũ with u = S ũ, S a diagonal from the problem's structure.

Controls of very different effect make φ badly scaled: a force of 1 N on a
1.5 g cloth particle is an acceleration of 650 m/s², on a 1 kg flock agent one
of 1 m/s². With u = S ũ the solver minimises

    φ̃(ũ) = φ(S ũ),        ∇φ̃(ũ) = S ∇φ(S ũ),        S = diag(s), s: (n_controls,) > 0

the same objective in other variables: the same optimum u* = S ũ*, and box bounds
l <= u <= h become l / s <= ũ <= h / s. Scalings (``KeyframeProblem(control_scale=...)``):

=============  ===============================  =====================================================
setting        s_j                              ũ_j is
=============  ===============================  =====================================================
``"none"``     1                                the force [N] itself
``"mass"``     m̄_j                              an acceleration [m/s²] (force per particle mass)
``"impulse"``  m̄_j / dt                         a velocity change per step [m/s] (impulse per mass)
``"jacobi"``   1 / √H_jj                        dimensionless: a unit step in ũ_j changes φ by ~½
array          the array (broadcast to u)       u_j / s_j
=============  ===============================  =====================================================

m̄_j is the mass of the particle control j drives, or for a control driving several
(a shared force, a spline knot over steps) the mean of their masses weighted by
|C_rj|: m̄_j = Σ_r |C_rj| m_r / Σ_r |C_rj| over the rows r of C (:meth:`ControlMap.matrix`).
H_jj is the diagonal of the Gauss–Newton Hessian of φ for the same particles without
interaction forces (free particles, symplectic Euler: a force u_n on particle i moves
x_k by dt²(k−n)/m_i and v_k by dt/m_i for k > n):

    H_jj = α (CᵀC)_jj + Σ_k w_k² [ (Σ_r |C_rj| √a_{k,r} dt²(k−n_r)/m_r)² + (Σ_r |C_rj| √b_{k,r} dt/m_r)² ]

over the rows r = (n_r, particle, axis) of C with n_r < k, where a_{k,r}, b_{k,r} are the
curvatures of keyframe k's cost in that particle's position and velocity, which each
keyframe kind gives (:meth:`ocp.Keyframe.curvatures`): 1 for a particle a state (or
shape) keyframe selects, (m_i / Σm)² for a centre-of-mass keyframe.
It equalises the effect of forces early and late in the shot, on light and heavy
particles, and before and after the keyframes (where only α acts).

Users never see ũ: :func:`ocp.solve` hands the solver the scaled view of the
problem (:meth:`ocp.KeyframeProblem.scaled`) and maps its result back to forces [N].
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sps

from . import _checks
from .controls import ControlMap

__all__ = ["CONTROL_SCALES", "ScaledControls", "control_scale", "physical_callback", "scaled_functions"]

#: The named settings of ``control_scale`` (see the module docstring).
CONTROL_SCALES = ("none", "mass", "impulse", "jacobi")


def control_scale(setting, controls: ControlMap, masses, n_steps: int, dim: int, dt: float,
                  keyframes=(), alpha: float = 0.0, model=None) -> np.ndarray | None:
    """The diagonal s (n_controls,) of S for ``setting``, or None for the identity.

    setting : None, "none", "mass", "impulse", or an array of positive finite numbers
        broadcast to u's shape ``controls.shape(n_steps, n_particles, dim)``.
    controls : the control map C; masses : (n_particles,) [kg]; dim : 2 or 3; dt : step [s];
    keyframes, alpha, model : the problem's (used by "jacobi" only; the model for the
        keyframes' particle selections).
    """
    masses = np.asarray(masses, dtype=float)
    n = masses.size
    shape = tuple(controls.shape(n_steps, n, dim))
    if setting is None or (isinstance(setting, str) and setting == "none"):
        return None
    if isinstance(setting, str):
        if setting not in CONTROL_SCALES:
            raise ValueError(f"control_scale = {setting!r} is unknown{_checks.suggest(setting, CONTROL_SCALES)}; "
                             f"use one of {', '.join(map(repr, CONTROL_SCALES))} or an array of positive numbers")
        if setting == "jacobi":
            return _jacobi(controls, masses, n_steps, dim, dt, keyframes, alpha, model)
        s = _mean_masses(controls, masses, n_steps, dim)
        if setting == "impulse":
            s = s / dt
    else:
        arr = _checks.numeric("control_scale", setting)
        try:
            s = np.broadcast_to(arr.reshape(shape) if arr.size == np.prod(shape) else arr, shape).ravel().copy()
        except ValueError:
            raise ValueError(f"control_scale has shape {arr.shape}; give a scalar or an array that broadcasts "
                             f"to u's shape {shape}") from None
    if not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise ValueError("control_scale must be finite and > 0 everywhere (u = S ũ needs an invertible S); "
                         "fix the array, or use 'mass' or 'none'")
    return None if np.all(s == 1.0) else s


def _mean_masses(controls: ControlMap, masses: np.ndarray, n_steps: int, dim: int) -> np.ndarray:
    """m̄_j = Σ_r |C_rj| m_r / Σ_r |C_rj| (n_controls,) [kg]; m̄_j = 1 for a control that drives nothing."""
    C = abs(sps.csc_matrix(controls.matrix(n_steps, masses.size, dim)))
    row_mass = np.tile(np.repeat(masses, dim), n_steps)           # rows of C: (step, particle, axis)
    weight = np.asarray(C.sum(axis=0)).ravel()
    mass = C.T @ row_mass
    return np.where(weight > 0, mass / np.where(weight > 0, weight, 1.0), 1.0)


def _curvatures(kf, masses: np.ndarray, model) -> tuple[np.ndarray, np.ndarray]:
    """(a, b) of ``kf.curvatures``, checked: (n_particles,) each, finite and >= 0."""
    out = kf.curvatures(masses, _Sized(masses.size) if model is None else model)
    out = tuple(np.asarray(c, dtype=float) for c in out)
    if len(out) != 2 or any(c.shape != masses.shape or not np.all(np.isfinite(c)) or np.any(c < 0) for c in out):
        raise ValueError(f"{type(kf).__name__}.curvatures must return (a, b), two ({masses.size},) arrays of "
                         "finite numbers >= 0 (the curvatures of its cost in each particle's position and velocity)")
    return out


@dataclass(frozen=True)
class _Sized:
    """The least of a model a keyframe's ``selection`` reads: its number of particles."""

    n_particles: int


def _jacobi(controls, masses, n_steps, dim, dt, keyframes, alpha, model) -> np.ndarray:
    """s_j = 1 / √H_jj (module docstring), (n_controls,)."""
    C = abs(sps.csc_matrix(controls.matrix(n_steps, masses.size, dim)))
    step = np.repeat(np.arange(n_steps), masses.size * dim)                  # n_r of every row of C
    row_mass = np.tile(np.repeat(masses, dim), n_steps)
    H = alpha * np.asarray(C.multiply(C).sum(axis=0)).ravel()
    for kf in keyframes:
        a, b = (np.tile(np.repeat(c, dim), n_steps) for c in _curvatures(kf, masses, model))
        before = step < kf.step
        lever_x = np.where(before, np.sqrt(a) * dt**2 * (kf.step - step) / row_mass, 0.0)
        lever_v = np.where(before, np.sqrt(b) * dt / row_mass, 0.0)
        H += kf.weight**2 * ((C.T @ lever_x) ** 2 + (C.T @ lever_v) ** 2)
    if np.any(H <= 0):
        j = int(np.argmax(H <= 0))
        raise ValueError(f"control_scale = 'jacobi' finds control {j} without effect on φ (no keyframe after it "
                         "and alpha = 0); use alpha > 0, or control_scale = 'mass'")
    return 1.0 / np.sqrt(H)


@dataclass(frozen=True, eq=False)
class ScaledControls(ControlMap):
    """The control map C̃ = C S of the scaled controls ũ (module docstring): C̃ ũ = C (s ⊙ ũ).

    base : the map C of the physical controls u [N]; scale : s (n_controls,) > 0.
    Forces, effort and force vectors are those of u = s ⊙ ũ, in N and N².
    """

    base: ControlMap
    scale: np.ndarray

    def _u(self, u):
        return ca.DM(self.scale) * u

    def shape(self, n_steps, n_particles, dim):
        return self.base.shape(n_steps, n_particles, dim)

    def forces(self, u, n_steps, n_particles, dim):
        return self.base.forces(self._u(u), n_steps, n_particles, dim)

    def effort(self, u, n_steps, n_particles, dim):
        return self.base.effort(self._u(u), n_steps, n_particles, dim)

    def force_vectors(self, u, n_steps, n_particles, dim):
        return self.base.force_vectors(self._u(u), n_steps, n_particles, dim)

    def matrix(self, n_steps, n_particles, dim):
        return sps.csr_matrix(self.base.matrix(n_steps, n_particles, dim) @ sps.diags(self.scale))

    def fit(self, forces, n_steps, n_particles, dim):
        u = self.base.fit(forces, n_steps, n_particles, dim)
        return u / self.scale.reshape(u.shape)


def scaled_functions(functions, s: np.ndarray, inline: bool):
    """A problem's ``functions`` (:class:`ocp.ProblemFunctions`) of u as functions of ũ = u / s.

    simulate Q(s ⊙ ũ), objective φ(s ⊙ ũ), objective_gradient (φ, s ⊙ ∇φ)(s ⊙ ũ); keyframe_errors
    (of the states) and compile_info unchanged. inline : inline the wrapped graph (an interpreted
    graph, so that second derivatives exist); otherwise a call (compiled C stays one call).
    """
    S = ca.DM(s)
    u = ca.MX.sym("u", s.size)
    p = ca.MX.sym("p", functions.objective.size1_in(1))

    def call(fn):
        return fn.call([S * u, p], inline, False)
    (Q,), (phi,), (f, g) = call(functions.simulate), call(functions.objective), call(functions.objective_gradient)
    info = functions.compile_info
    wrapped = ("simulate", "objective", "objective_gradient")
    if info is not None and any(name in wrapped for name in getattr(info, "direct_calls", ())):
        # the wrappers are CasADi Functions of ũ around the compiled ones: they go through
        # Function.buffer, so only keyframe_errors stays a direct call of the generated C
        info = dataclasses.replace(
            info, direct_calls=tuple(n for n in info.direct_calls if n not in wrapped),
            direct_call_reason="; ".join(filter(None, [info.direct_call_reason, (
                "control_scale: simulate, objective and objective_gradient are wrapped as Functions of "
                "the scaled controls and called through Function.buffer")])))
    return dataclasses.replace(
        functions, compile_info=info,
        simulate=ca.Function("simulate", [u, p], [Q], ["u", "p"], ["Q"]),
        objective=ca.Function("objective", [u, p], [phi], ["u", "p"], ["phi"]),
        objective_gradient=ca.Function("objective_gradient", [u, p], [f, S * g], ["u", "p"], ["phi", "grad"]))


def physical_callback(callback, s: np.ndarray | None):
    """``callback`` receiving each :class:`ocp.Iterate` with u = s ⊙ ũ [N] (the solver's iterates are ũ)."""
    if s is None or callback is None:
        return callback

    def physical(iterate):
        return callback(iterate if iterate.u is None else dataclasses.replace(iterate, u=iterate.u * s))
    return physical
