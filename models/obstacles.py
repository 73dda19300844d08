"""Smooth penalty obstacles: a plane (or ground), a sphere and a ring (torus).

Every obstacle is a signed distance φ(x) [m], positive outside, and a penalty
force that is differentiable everywhere (so reverse-mode AD through a contact
is exact, and finite differences agree with it).

Penalty
-------
With the penetration depth δ = −φ(x) [m] and the smooth ramp

    ρ_ε(δ) = ½ (δ + √(δ² + ε²))          (C^∞; → δ for δ ≫ ε, → ε²/(4|δ|) for δ ≪ −ε)

the penalty energy of one particle is

    ψ(x) = ½ k ρ_ε(δ)²                     [J]

and its force is f = −∇ψ = k ρ_ε(δ) ρ_ε'(δ) ∇φ [N], pushing along the outward
normal. ``stiffness`` is k [N/m]: deep inside, f ≈ k δ, like a linear spring.
``smoothing`` is ε [m]: the width over which the force switches on. At the
surface (φ = 0) the force is k ε / 4; at a distance D ≫ ε outside it decays as
k ε⁴ / (16 D³), so a particle 10 ε away feels 6e-5 k ε.

An optional normal damping adds f_d = −c ρ_ε'(δ) (v·∇φ) ∇φ, with ``damping``
c [N s/m]: the smooth contact indicator ρ_ε'(δ) ∈ (0, 1) is ≈ 1 inside and ≈ 0
outside. An optional viscous friction adds f_t = −μ ρ_ε'(δ) (v − (v·∇φ) ∇φ),
with ``friction`` μ [N s/m]: it resists sliding along the surface in
proportion to the sliding speed (a smooth stand-in for Coulomb friction, which
has a kink at zero speed). Both are off by default.

The distances use a safe norm (:func:`models.kernels.safe_norm`), so φ and the
force stay differentiable at the centre of a sphere, on the axis of a torus
and on its core circle.

Stability of explicit integration: a particle of mass m in contact behaves as
a spring of stiffness ≈ k, so symplectic Euler needs dt < 2 √(m / k).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from . import _checks
from .kernels import safe_norm, smooth_ramp, smooth_ramp_and_slope

__all__ = ["Obstacle", "Plane", "Ground", "Sphere", "Torus", "as_obstacles", "smooth_ramp"]

_MIN_NORM = 1e-12  # a normal or axis shorter than this is taken for the zero vector
_HELPER_AXIS_LIMIT = 0.9  # |n_x| above this: n is too close to x̂ to build a frame from x̂, use ŷ

Surface = tuple[np.ndarray, np.ndarray, np.ndarray]


@dataclass(frozen=True, kw_only=True)
class Obstacle:
    """Base class: a signed distance φ(x) and the smooth penalty of the module docstring.

    Parameters (shared by every obstacle)
    ----------
    stiffness : k >= 0 [N/m], the penalty stiffness.
    smoothing : ε > 0 [m], the width of the smooth switch-on.
    damping : c >= 0 [N s/m], normal damping inside the contact zone.
    friction : μ >= 0 [N s/m], viscous tangential friction inside the contact zone.
    """

    stiffness: float = 1e3
    smoothing: float = 5e-3
    damping: float = 0.0
    friction: float = 0.0

    def __post_init__(self):
        name = type(self).__name__
        object.__setattr__(self, "stiffness", _checks.real(f"{name}.stiffness", self.stiffness, nonnegative=True))
        object.__setattr__(self, "smoothing", _checks.real(f"{name}.smoothing", self.smoothing, positive=True))
        object.__setattr__(self, "damping", _checks.real(f"{name}.damping", self.damping, nonnegative=True))
        object.__setattr__(self, "friction", _checks.real(f"{name}.friction", self.friction, nonnegative=True))

    # -- the two methods each obstacle defines -----------------------------------------
    def signed_distance(self, x):
        """φ(x) [m] of one point x (3,) (CasADi SX/MX): > 0 outside, < 0 inside."""
        raise NotImplementedError

    def surface(self, extent: float = 1.0, center=None) -> Surface:
        """The surface φ = 0 as grids X, Y, Z [m] of one shape (for matplotlib's ``plot_surface``).

        A plane has no edge, so planes give a square patch of half-width
        ``extent`` [m] around ``center`` (3,) [m] projected into the plane;
        closed shapes (sphere, torus) ignore both arguments.
        """
        raise NotImplementedError

    def surface_around(self, lo, hi) -> Surface:
        """:meth:`surface` for a scene in the box ``lo`` … ``hi`` (3,) [m], as pictures and
        exports show it: a plane is a patch centred on the box, reaching 0.6 of its
        largest side beyond the centre in each direction."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        return self.surface(extent=0.6 * float(np.max(hi - lo)) + 1e-9, center=0.5 * (lo + hi))

    # -- the penalty, shared ------------------------------------------------------------
    def energy(self, x):
        """ψ(x) = ½ k ρ_ε(−φ(x))² [J] of one point x (3,) (CasADi expression)."""
        return 0.5 * self.stiffness * smooth_ramp(-self.signed_distance(x), self.smoothing) ** 2

    def force(self, x, v):
        """Penalty, damping and friction force f(x, v) (3,) [N] on one particle.

        x, v : CasADi SX symbols (3,) (the normal ∇φ is taken with respect to x).
        """
        phi = self.signed_distance(x)
        normal = ca.gradient(phi, x)
        delta = -phi
        ramp, indicator = smooth_ramp_and_slope(delta, self.smoothing)  # ρ_ε(δ), ρ_ε'(δ)
        f = self.stiffness * ramp * indicator * normal
        v_normal = ca.dot(v, normal) * normal
        if self.damping > 0:
            f = f - self.damping * indicator * v_normal
        if self.friction > 0:
            f = f - self.friction * indicator * (v - v_normal)
        return f

    def kernel(self) -> ca.Function:
        """SX Function ``(x, v) -> (f, psi, phi)`` for one particle, each x, v, f (3,)."""
        x, v = ca.SX.sym("x", 3), ca.SX.sym("v", 3)
        return ca.Function(type(self).__name__.lower(), [x, v],
                           [self.force(x, v), self.energy(x), self.signed_distance(x)],
                           ["x", "v"], ["f", "psi", "phi"])

    def distance(self, points) -> np.ndarray:
        """Numeric φ of points (n, 3) [m] -> (n,)."""
        P = np.atleast_2d(np.asarray(points, dtype=float))
        if P.shape[-1] != 3:
            raise ValueError(f"points must have shape (n, 3), got {P.shape}")
        out = self.kernel().map(P.shape[0])(x=P.T, v=np.zeros_like(P.T))
        return np.asarray(out["phi"]).ravel()


def _unit(name, value):
    vec = _checks.vector(name, value, 3)
    norm = np.linalg.norm(vec)
    if norm < _MIN_NORM:
        raise ValueError(f"{name} must be a non-zero vector, got {tuple(vec)}")
    return vec / norm


def _frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors e1, e2 (3,) such that (e1, e2, n) is an orthonormal frame, for a unit vector n (3,)."""
    helper = [1.0, 0, 0] if abs(n[0]) < _HELPER_AXIS_LIMIT else [0, 1.0, 0]
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


@dataclass(frozen=True, kw_only=True)
class Plane(Obstacle):
    """The half-space below a plane: φ(x) = n·(x − p), n the unit ``normal``.

    point : (3,) a point p on the plane [m].  normal : (3,) the outward normal n
    (normalised here).  Plus the penalty parameters of :class:`Obstacle`.
    """

    point: ArrayLike = (0.0, 0.0, 0.0)
    normal: ArrayLike = (0.0, 0.0, 1.0)

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "point", _checks.vector("Plane.point", self.point, 3))
        object.__setattr__(self, "normal", _unit("Plane.normal", self.normal))

    def signed_distance(self, x):
        return ca.dot(ca.DM(self.normal), x - ca.DM(self.point))

    def surface(self, extent: float = 1.0, center=None) -> Surface:
        """A square patch of half-width ``extent`` [m] around ``center`` (3,) projected into the
        plane (default: the plane's ``point``)."""
        n = self.normal
        e1, e2 = _frame(n)
        s, t = np.meshgrid(np.linspace(-extent, extent, 2), np.linspace(-extent, extent, 2))
        c = self.point if center is None else np.asarray(center, float)
        c = c - n * (n @ (c - self.point))  # the patch centre, projected onto the plane
        P = c[:, None, None] + e1[:, None, None] * s + e2[:, None, None] * t
        return P[0], P[1], P[2]


@dataclass(frozen=True, kw_only=True)
class Ground(Obstacle):
    """A horizontal ground: φ(x) = x_z − height (z is up).

    height : ground level [m].  Plus the penalty parameters of :class:`Obstacle`.
    """

    height: float = 0.0

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "height", _checks.real("Ground.height", self.height))

    def signed_distance(self, x):
        return x[2] - self.height

    def surface(self, extent: float = 1.0, center=None) -> Surface:
        """A square patch of half-width ``extent`` [m] around ``center`` (x, y) or (x, y, z) [m]
        projected onto the ground (only x and y count; default: the origin)."""
        center = (0.0, 0.0) if center is None else center
        s, t = np.meshgrid(np.linspace(-extent, extent, 2) + center[0],
                           np.linspace(-extent, extent, 2) + center[1])
        return s, t, np.full_like(s, self.height)


@dataclass(frozen=True, kw_only=True)
class Sphere(Obstacle):
    """A solid ball: φ(x) = |x − c| − R (safe norm at the centre).

    center : (3,) c [m].  radius : R > 0 [m].  Plus the penalty parameters.
    """

    center: ArrayLike = (0.0, 0.0, 0.0)
    radius: float = 0.5

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "center", _checks.vector("Sphere.center", self.center, 3))
        object.__setattr__(self, "radius", _checks.real("Sphere.radius", self.radius, positive=True))

    def signed_distance(self, x):
        return safe_norm(x - ca.DM(self.center)) - self.radius

    def surface(self, extent: float = 1.0, center=None) -> Surface:
        """The sphere (a 16 × 32 latitude–longitude grid); ``extent`` and ``center`` are ignored."""
        th, ph = np.meshgrid(np.linspace(0, np.pi, 16), np.linspace(0, 2 * np.pi, 32))
        c, R = self.center, self.radius
        return (c[0] + R * np.sin(th) * np.cos(ph), c[1] + R * np.sin(th) * np.sin(ph),
                c[2] + R * np.cos(th))


@dataclass(frozen=True, kw_only=True)
class Torus(Obstacle):
    """A solid ring: the points within ``minor_radius`` r of a circle of radius R.

    With r⃗ = x − c, height h = a·r⃗ along the unit axis a and in-plane radius
    ρ = |r⃗ − h a|, φ(x) = √((ρ − R)² + h²) − r (safe norms on the axis and on
    the core circle).

    center : (3,) c [m].  axis : (3,) a (normalised here).
    major_radius : R > 0 [m], the radius of the core circle (the hole's
    radius is R − r).  minor_radius : r, 0 < r < R [m], the tube radius.
    Plus the penalty parameters of :class:`Obstacle`.
    """

    center: ArrayLike = (0.0, 0.0, 0.0)
    axis: ArrayLike = (0.0, 0.0, 1.0)
    major_radius: float = 0.3
    minor_radius: float = 0.05

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "center", _checks.vector("Torus.center", self.center, 3))
        object.__setattr__(self, "axis", _unit("Torus.axis", self.axis))
        R = _checks.real("Torus.major_radius", self.major_radius, positive=True)
        r = _checks.real("Torus.minor_radius", self.minor_radius, positive=True)
        if r >= R:
            raise ValueError(f"Torus.minor_radius ({r}) must be smaller than major_radius ({R}); "
                             "a ring needs a hole")
        object.__setattr__(self, "major_radius", R)
        object.__setattr__(self, "minor_radius", r)

    def signed_distance(self, x):
        a = ca.DM(self.axis)
        rel = x - ca.DM(self.center)
        h = ca.dot(a, rel)
        rho = safe_norm(rel - h * a)
        return safe_norm(ca.vertcat(rho - self.major_radius, h)) - self.minor_radius

    def surface(self, extent: float = 1.0, center=None) -> Surface:
        """The ring (a 48 × 16 grid around the core circle and the tube); ``extent`` and ``center``
        are ignored."""
        a = self.axis
        e1, e2 = _frame(a)
        th, ph = np.meshgrid(np.linspace(0, 2 * np.pi, 48), np.linspace(0, 2 * np.pi, 16))
        radial = self.major_radius + self.minor_radius * np.cos(ph)
        P = (self.center[:, None, None] + radial * (np.cos(th) * e1[:, None, None]
                                                     + np.sin(th) * e2[:, None, None])
             + self.minor_radius * np.sin(ph) * a[:, None, None])
        return P[0], P[1], P[2]


def as_obstacles(value) -> tuple:
    """One obstacle or a sequence of them, as a tuple (a model's ``obstacles`` field)."""
    obstacles = (value,) if isinstance(value, Obstacle) else tuple(value)
    for ob in obstacles:
        if not isinstance(ob, Obstacle):
            raise TypeError(f"obstacles must hold models.obstacles objects (Plane, Ground, Sphere, "
                            f"Torus), got {type(ob).__name__}")
    return obstacles
