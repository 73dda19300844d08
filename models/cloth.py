"""A mass-spring cloth: particles joined by stretch, shear and bend springs.

Force law
---------
Spring s joins particles a and b, with d = x_b − x_a, L = |d|, d̂ = d / L,
stiffness k_s [N/m], damping c_s [N s/m] and rest length L₀_s [m] (the distance
of a and b in ``rest_positions``). The force on a is

    f_a = (k_s (L − L₀_s) + c_s (v_b − v_a)·d̂) d̂          and f_b = −f_a.

It is made safe as L → 0 with r = √(|d|² + ε²), L = r − ε and d̂ = d / r,
ε = 1e-9 m (:func:`models.kernels.safe_norm`): f is C^∞ and vanishes at L = 0.
On top of the springs every particle i feels

* gravity m_i g (``gravity`` g [m/s²], default 9.81 m/s² along −z);
* air drag −c_air v_i (``drag`` c_air [kg/s], off by default; isotropic, linear);
* the smooth penalty forces of ``obstacles`` (:mod:`models.obstacles`).

The total is F(x, v) = Σ springs + Σ per-particle forces [N]; the control
u_n adds per-particle forces in the integrator.

Springs of a grid (``Cloth.grid``)
----------------------------------
Particle (i, j), 0 <= i < rows, 0 <= j < cols, has row-major index i·cols + j.

* stretch (structural): (i, j)–(i, j+1) and (i, j)–(i+1, j);
* shear: (i, j)–(i+1, j+1) and (i, j+1)–(i+1, j);
* bend: (i, j)–(i, j+2) and (i, j)–(i+2, j).

Springs of a triangle mesh (``Cloth.from_mesh``)
------------------------------------------------
* stretch: every edge of the mesh;
* shear: for every interior edge, shared by two triangles, a spring between
  the two vertices opposite it (the other diagonal of the quad they form);
* bend: springs that skip one vertex along the straightest path: for each
  edge a → b, the neighbour c of b that continues a → b most nearly straight,
  if it turns by less than 45°, gives the spring a–c.

A pair already joined by an earlier family is not joined again. On a
triangulated grid this gives the stretch springs, the grid's diagonals as
shear springs (plus shear springs across the rows and columns), and bend
springs that skip one vertex along rows, columns and the diagonals.

Pinned particles keep their position: their velocity is zero after every
update (inside the linear system for the implicit integrator, see
:mod:`models.integrators`).

Build for scale
---------------
The spring kernel is one small SX Function lifted over all springs with
``Function.map``; the end points are gathered by MX indexing and the forces
scatter-added with one sparse product (:func:`models.kernels.lift_pairs`). The
implicit integrator's Jacobians ∂F/∂x and ∂F/∂v come from the same kernel as
per-spring 3×3 blocks, placed into a sparse matrix by one constant sparse
product. The step therefore stays a small MX graph around mapped SX kernels.

Self-collision is not modelled.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from typing import ClassVar

import casadi as ca
import numpy as np
import scipy.sparse as sps

from . import _checks
from .integrators import LINEAR_SOLVERS, linearized_implicit_euler, symplectic_euler
from .kernels import lift_pairs, scatter_matrix
from .obstacles import Obstacle

__all__ = ["Cloth", "INTEGRATORS", "SPRING_FAMILIES"]

SPRING_FAMILIES = ("stretch", "shear", "bend")
INTEGRATORS = ("symplectic_euler", "implicit_euler")
_EPS = 1e-9  # [m], the safe-norm softening of the spring length
_BEND_MAX_TURN = np.deg2rad(45.0)


def _int_pairs(name: str, value, n: int, width: int) -> np.ndarray:
    """(k, width) int array of particle indices in 0..n−1 (empty allowed)."""
    arr = np.asarray(value if value is not None else [], dtype=float)
    if arr.size == 0:
        return np.zeros((0, width), dtype=int)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise ValueError(f"{name} must have shape (k, {width}), got {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
        raise TypeError(f"{name} must hold integer particle indices")
    arr = arr.astype(int)
    if arr.min() < 0 or arr.max() >= n:
        bad = arr.min() if arr.min() < 0 else arr.max()
        raise ValueError(f"{name} holds particle index {bad}, outside 0..{n - 1}")
    return arr


def _nonnegative(name: str, value, shape: tuple) -> np.ndarray:
    arr = _checks.float_array(name, value, shape)
    if np.any(arr < 0):
        raise ValueError(f"{name} must be >= 0, got min {arr.min()}; stiffness and damping "
                         "cannot be negative")
    return arr


@dataclass(frozen=True, eq=False, kw_only=True)
class Cloth:
    """A mass-spring cloth in 3-D (see the module docstring for the force law).

    Build one with :meth:`grid` or :meth:`from_mesh`; the constructor takes
    the springs explicitly. All arguments are keywords.

    Parameters (lengths in m, masses in kg, time in s)
    ----------
    rest_positions : (n_particles, 3) rest positions; they define the rest lengths.
    faces : (n_faces, 3) int triangles (for drawing and exports).
    stretch_springs, shear_springs, bend_springs : (k, 2) int particle pairs.
    mass : scalar or (n_particles,) masses m_i > 0 [kg].
    stretch_stiffness, shear_stiffness, bend_stiffness : k >= 0 [N/m], a scalar
        or one value per spring of the family.
    stretch_damping, shear_damping, bend_damping : c >= 0 [N s/m], likewise.
    gravity : (3,) g [m/s²], or None for none.
    pinned : indices of pinned particles (velocity held at zero).
    drag : c_air >= 0 [kg/s], linear air drag −c_air v on every particle.
    obstacles : sequence of :mod:`models.obstacles` obstacles.
    integrator : "symplectic_euler" (default) or "implicit_euler" (linearized
        backward Euler, Baraff & Witkin 1998; :mod:`models.integrators`).
    linear_solver : the sparse solver of the implicit step: "ldl" (default,
        sparse LDLᵀ) or "qr" / "csparse" (LU). "ldl" needs a symmetric system,
        so with it ∂F/∂x is replaced by its symmetric part ½(K + Kᵀ); only the
        position derivative of the damping (and obstacle friction) forces is
        not symmetric, so without damping both are the same. "qr" and
        "csparse" use ∂F/∂x exactly (they factorize a few times slower).
    implicit_families : the spring families whose Jacobians enter the implicit
        system (default all three). A family left out is integrated explicitly
        within the implicit step (its force stays in F, its blocks leave
        ∂F/∂x and ∂F/∂v): e.g. ``("stretch", "shear")`` keeps the stiff springs
        implicit and cuts the factorization's work on a 50×50 cloth about
        eightfold (the whole step two to three times), because bend springs
        widen the matrix's stencil.
    grid_shape : (rows, cols) for a grid cloth (set by :meth:`grid`), else None.

    Attributes
    ----------
    n_particles, dim (= 3), masses (n_particles,), n_state.
    springs : (n_springs, 2) all springs, stretch then shear then bend.
    family : (n_springs,) int, 0 stretch, 1 shear, 2 bend.
    stiffness, damping, rest_lengths : (n_springs,) per spring.
    """

    rest_positions: object
    faces: object = None
    stretch_springs: object = None
    shear_springs: object = None
    bend_springs: object = None
    mass: object = 0.1
    stretch_stiffness: object = 50.0
    shear_stiffness: object = 50.0
    bend_stiffness: object = 50.0
    stretch_damping: object = 0.5
    shear_damping: object = 0.5
    bend_damping: object = 0.5
    gravity: object = (0.0, 0.0, -9.81)
    pinned: object = ()
    drag: float = 0.0
    obstacles: tuple = ()
    integrator: str = "symplectic_euler"
    linear_solver: str = "ldl"
    implicit_families: tuple = SPRING_FAMILIES
    grid_shape: tuple | None = None
    masses: np.ndarray = field(init=False, repr=False)
    springs: np.ndarray = field(init=False, repr=False)
    family: np.ndarray = field(init=False, repr=False)
    stiffness: np.ndarray = field(init=False, repr=False)
    damping: np.ndarray = field(init=False, repr=False)
    rest_lengths: np.ndarray = field(init=False, repr=False)
    _g: np.ndarray = field(init=False, repr=False)
    _cache: dict = field(init=False, repr=False, default_factory=dict)

    dim: ClassVar[int] = 3

    # ------------------------------------------------------------------ validation
    def __post_init__(self):
        X = _checks.float_array("rest_positions", self.rest_positions, np.shape(self.rest_positions))
        if X.ndim != 2 or X.shape[1] != 3 or X.shape[0] < 2:
            raise ValueError(f"rest_positions must have shape (n_particles, 3) with n_particles >= 2, "
                             f"got {X.shape}")
        n = X.shape[0]
        set_ = lambda name, val: object.__setattr__(self, name, val)  # noqa: E731
        set_("rest_positions", X)
        set_("faces", _int_pairs("faces", self.faces, n, 3))
        fams = [_int_pairs(f"{fam}_springs", getattr(self, f"{fam}_springs"), n, 2)
                for fam in SPRING_FAMILIES]
        for fam, S in zip(SPRING_FAMILIES, fams):
            set_(f"{fam}_springs", S)
        springs = np.concatenate(fams, axis=0)
        if springs.shape[0] == 0:
            raise ValueError("the cloth has no springs; give stretch_springs (or use Cloth.grid / "
                             "Cloth.from_mesh)")
        if np.any(springs[:, 0] == springs[:, 1]):
            s = int(np.flatnonzero(springs[:, 0] == springs[:, 1])[0])
            raise ValueError(f"spring {s} joins particle {springs[s, 0]} to itself")
        key = np.sort(springs, axis=1)
        if np.unique(key, axis=0).shape[0] != key.shape[0]:
            raise ValueError("the same pair of particles is joined by two springs; give each pair once")
        L0 = np.linalg.norm(X[springs[:, 1]] - X[springs[:, 0]], axis=1)
        scale = max(np.ptp(X, axis=0).max(), 1e-300)
        if np.any(L0 <= 1e-9 * scale):
            s = int(np.argmin(L0))
            raise ValueError(f"spring {s} ({springs[s, 0]}–{springs[s, 1]}) has zero rest length: "
                             "its particles coincide in rest_positions")
        set_("springs", springs)
        set_("family", np.concatenate([np.full(len(S), k) for k, S in enumerate(fams)]).astype(int))
        set_("rest_lengths", L0)
        stiff, damp = [], []
        for fam, S in zip(SPRING_FAMILIES, fams):
            stiff.append(_nonnegative(f"{fam}_stiffness", getattr(self, f"{fam}_stiffness"), (len(S),)))
            damp.append(_nonnegative(f"{fam}_damping", getattr(self, f"{fam}_damping"), (len(S),)))
        set_("stiffness", np.concatenate(stiff))
        set_("damping", np.concatenate(damp))
        set_("masses", _checks.float_array("mass", self.mass, (n,), positive=True))
        set_("_g", np.zeros(3) if self.gravity is None else _checks.vector("gravity", self.gravity, 3))
        set_("pinned", _checks.indices("pinned", self.pinned, n))
        set_("drag", _checks.finite_float("drag", self.drag, nonnegative=True))
        obstacles = (self.obstacles,) if isinstance(self.obstacles, Obstacle) else tuple(self.obstacles)
        for ob in obstacles:
            if not isinstance(ob, Obstacle):
                raise TypeError(f"obstacles must hold models.obstacles objects (Plane, Ground, Sphere, "
                                f"Torus), got {type(ob).__name__}")
        set_("obstacles", obstacles)
        for name, valid in (("integrator", INTEGRATORS), ("linear_solver", LINEAR_SOLVERS)):
            val = getattr(self, name)
            if val not in valid:
                close = difflib.get_close_matches(str(val), valid, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise ValueError(f"{name} must be one of {valid}, got {val!r}{hint}")
        fams_implicit = ((self.implicit_families,) if isinstance(self.implicit_families, str)
                         else tuple(self.implicit_families))
        for fam in fams_implicit:
            if fam not in SPRING_FAMILIES:
                raise ValueError(f"implicit_families holds {fam!r}; valid families are {SPRING_FAMILIES}")
        set_("implicit_families", tuple(f for f in SPRING_FAMILIES if f in fams_implicit))
        if self.grid_shape is not None:
            rows, cols = (int(s) for s in self.grid_shape)
            if rows * cols != n:
                raise ValueError(f"grid_shape {self.grid_shape} does not match {n} particles")
            set_("grid_shape", (rows, cols))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def grid(cls, rows: int, cols: int, *, spacing: float | None = None, origin=(0.0, 0.0, 1.0),
             plane: str = "xz", pinned=None, **params) -> "Cloth":
        """A rows × cols grid of particles (see the module docstring for its springs).

        Particle (i, j) has index i·cols + j and rest position
        origin + (j·h, 0, −i·h) for ``plane="xz"`` (a hanging sheet) or
        origin + (j·h, −i·h, 0) for ``plane="xy"`` (a horizontal one), with the
        spacing h = ``spacing`` or, by default, 1/(cols − 1) (the sheet is 1 m wide).

        With every default, ``Cloth.grid(n, n)`` is the benchmark cloth: rest
        position (j·h, 0, 1 − i·h) with h = 1/(n−1), mass 0.1 kg per particle,
        stiffness 50 N/m and damping 0.5 N s/m on every spring, gravity 9.81 m/s²
        along −z, particles (0, 0) and (0, n−1) pinned, symplectic Euler.

        Parameters
        ----------
        rows, cols : grid size, each >= 2.
        spacing : h [m] > 0, or None for 1/(cols − 1).
        origin : (3,) position of particle (0, 0) [m].
        plane : "xz" or "xy".
        pinned : None for the two top corners (0, 0) and (0, cols−1), or indices.
        **params : any other :class:`Cloth` argument (mass, stiffness, obstacles, ...).
        """
        rows = _checks.positive_int("rows", rows, minimum=2)
        cols = _checks.positive_int("cols", cols, minimum=2)
        h = 1.0 / (cols - 1) if spacing is None else _checks.finite_float("spacing", spacing, positive=True)
        origin = _checks.vector("origin", origin, 3)
        if plane not in ("xz", "xy"):
            raise ValueError(f"plane must be 'xz' or 'xy', got {plane!r}")
        i, j = np.divmod(np.arange(rows * cols), cols)
        zero = np.zeros(rows * cols)
        offset = np.stack([j * h, zero, -i * h] if plane == "xz" else [j * h, -i * h, zero], axis=1)
        idx = np.arange(rows * cols).reshape(rows, cols)

        def pairs(a, b):
            return np.stack([a.ravel(), b.ravel()], axis=1)

        stretch = np.concatenate([pairs(idx[:, :-1], idx[:, 1:]), pairs(idx[:-1, :], idx[1:, :])])
        shear = np.concatenate([pairs(idx[:-1, :-1], idx[1:, 1:]), pairs(idx[:-1, 1:], idx[1:, :-1])])
        bend = np.concatenate([pairs(idx[:, :-2], idx[:, 2:]), pairs(idx[:-2, :], idx[2:, :])])
        a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
        faces = np.concatenate([np.stack([a, c, d], 1), np.stack([a, d, b], 1)])
        if pinned is None:
            pinned = [0, cols - 1]
        return cls(rest_positions=origin + offset, faces=faces, stretch_springs=stretch,
                   shear_springs=shear, bend_springs=bend, pinned=pinned, grid_shape=(rows, cols),
                   **params)

    @classmethod
    def from_mesh(cls, vertices, triangles, *, mass=0.1, density: float | None = None,
                  **params) -> "Cloth":
        """A cloth on a triangle mesh (springs as in the module docstring).

        Parameters
        ----------
        vertices : (n_particles, 3) rest positions [m].
        triangles : (n_faces, 3) int vertex indices.
        mass : scalar or (n_particles,) masses [kg] (ignored if ``density`` is given).
        density : None, or an areal density ρ [kg/m²]: each vertex then gets a
            third of the area of its triangles times ρ (lumped mass).
        **params : any other :class:`Cloth` argument.

        Raises ValueError for a degenerate mesh: repeated or out-of-range
        indices in a triangle, zero-area triangles, repeated triangles,
        edges shared by more than two triangles, unused or coincident vertices.
        """
        V = _checks.float_array("vertices", vertices, np.shape(vertices))
        if V.ndim != 2 or V.shape[1] != 3 or V.shape[0] < 3:
            raise ValueError(f"vertices must have shape (n, 3) with n >= 3, got {V.shape}")
        n = V.shape[0]
        T = _int_pairs("triangles", triangles, n, 3)
        if T.shape[0] == 0:
            raise ValueError("triangles is empty; a mesh needs at least one triangle")
        bad = (T[:, 0] == T[:, 1]) | (T[:, 1] == T[:, 2]) | (T[:, 0] == T[:, 2])
        if np.any(bad):
            t = int(np.flatnonzero(bad)[0])
            raise ValueError(f"degenerate mesh: triangle {t} {tuple(T[t])} repeats a vertex")
        if np.unique(np.sort(T, axis=1), axis=0).shape[0] != T.shape[0]:
            raise ValueError("degenerate mesh: a triangle is given twice")
        area = 0.5 * np.linalg.norm(np.cross(V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]]), axis=1)
        scale = max(np.ptp(V, axis=0).max(), 1e-300)
        if np.any(area <= 1e-12 * scale**2):
            t = int(np.argmin(area))
            raise ValueError(f"degenerate mesh: triangle {t} {tuple(T[t])} has zero area")
        unused = np.setdiff1d(np.arange(n), T.ravel())
        if unused.size:
            raise ValueError(f"degenerate mesh: vertex {int(unused[0])} belongs to no triangle")
        # edges and the triangles' vertices opposite them
        edges = np.sort(np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]]), axis=1)
        opposite = np.concatenate([T[:, 2], T[:, 0], T[:, 1]])
        uniq, inverse, counts = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
        if np.any(counts > 2):
            e = uniq[np.argmax(counts)]
            raise ValueError(f"degenerate mesh: edge {tuple(e)} is shared by more than two triangles "
                             "(non-manifold)")
        stretch = uniq
        taken = {tuple(e) for e in stretch.tolist()}
        shear = []
        inverse = inverse.ravel()
        for k in np.flatnonzero(counts == 2):
            a, b = np.sort(opposite[inverse == k])
            if (a, b) not in taken:
                taken.add((a, b))
                shear.append((a, b))
        neighbours = [[] for _ in range(n)]
        for a, b in stretch.tolist():
            neighbours[a].append(b)
            neighbours[b].append(a)
        bend = []
        for a in range(n):
            for b in neighbours[a]:
                ab = V[b] - V[a]
                best, best_turn = None, _BEND_MAX_TURN
                for c in neighbours[b]:
                    if c == a:
                        continue
                    bc = V[c] - V[b]
                    cos = ab @ bc / (np.linalg.norm(ab) * np.linalg.norm(bc))
                    turn = np.arccos(np.clip(cos, -1.0, 1.0))
                    if turn < best_turn:
                        best, best_turn = c, turn
                if best is not None:
                    pair = (min(a, best), max(a, best))
                    if pair not in taken:
                        taken.add(pair)
                        bend.append(pair)
        if density is not None:
            rho = _checks.finite_float("density", density, positive=True)
            mass = np.zeros(n)
            np.add.at(mass, T.ravel(), np.repeat(area / 3.0, 3) * rho)
        return cls(rest_positions=V, faces=T, stretch_springs=stretch,
                   shear_springs=np.array(shear, dtype=int).reshape(-1, 2),
                   bend_springs=np.array(bend, dtype=int).reshape(-1, 2), mass=mass, **params)

    # ------------------------------------------------------------------ protocol
    @property
    def n_particles(self) -> int:
        return self.rest_positions.shape[0]

    @property
    def n_state(self) -> int:
        return 2 * self.n_particles * 3

    @property
    def n_springs(self) -> int:
        return self.springs.shape[0]

    def step_function(self, dt: float) -> ca.Function:
        """The step f(q, u) -> q_next of ``self.integrator`` (see :mod:`models.integrators`)."""
        dt = _checks.finite_float("dt", dt, positive=True)
        if self.integrator == "symplectic_euler":
            return symplectic_euler(self._force, self.masses, 3, dt, self.pinned)
        return linearized_implicit_euler(self._linearize, self.masses, 3, dt, self.pinned,
                                         self.linear_solver)

    def max_stable_dt(self) -> float:
        """Estimate [s] of the largest dt the integrator keeps stable (inf if it needs none).

        Symplectic Euler on one mode m ẍ = −k x − c ẋ is stable iff
        ω² dt² + 2 γ dt < 4, with ω² = k/m and γ = c/m. The largest ω² and γ
        of the cloth are estimated per particle i from its springs' rest
        directions d̂_s: ω² ≈ λ_max(Σ_s 2 k_s d̂_s d̂_sᵀ) / m_i (plus the stiffest
        obstacle's k / m_i) and γ ≈ λ_max(Σ_s 2 c_s d̂_s d̂_sᵀ) / m_i (plus drag
        and the obstacles' damping and friction over m_i), which is exact for a
        chain of springs. The result is the positive root
        dt = (√(γ² + 4ω²) − γ) / ω², times a safety factor 0.9; measured on
        grids (5×5 to 20×20, damped and undamped) it is 0.7 to 0.93 times the
        true limit. For the implicit integrator only the springs left out of
        ``implicit_families`` count (inf if none).
        """
        if self.integrator == "implicit_euler":
            explicit = np.setdiff1d(np.arange(self.n_springs), self._implicit_springs)
            contact_k = contact_c = drag = 0.0
        else:
            explicit = np.arange(self.n_springs)
            contact_k = max((ob.stiffness for ob in self.obstacles), default=0.0)
            contact_c = max((ob.damping + ob.friction for ob in self.obstacles), default=0.0)
            drag = self.drag
        n = self.n_particles
        d = self.rest_positions[self.springs[explicit, 1]] - self.rest_positions[self.springs[explicit, 0]]
        dd = np.einsum("si,sj->sij", d, d) / self.rest_lengths[explicit, None, None] ** 2
        K, C = np.zeros((n, 3, 3)), np.zeros((n, 3, 3))
        for end in (0, 1):
            np.add.at(K, self.springs[explicit, end], 2 * self.stiffness[explicit, None, None] * dd)
            np.add.at(C, self.springs[explicit, end], 2 * self.damping[explicit, None, None] * dd)
        free = np.ones(n, bool)
        free[self.pinned] = False
        m = self.masses[free]
        omega2 = np.max((np.linalg.eigvalsh(K[free])[:, -1] + contact_k) / m, initial=0.0)
        gamma = np.max((np.linalg.eigvalsh(C[free])[:, -1] + drag + contact_c) / m, initial=0.0)
        if omega2 == 0:
            return 0.9 * 2.0 / gamma if gamma > 0 else float("inf")
        return float(0.9 * (np.sqrt(gamma**2 + 4 * omega2) - gamma) / omega2)

    # ------------------------------------------------------------------ helpers
    def index(self, i, j):
        """Particle index i·cols + j of grid node (i, j) (ints or integer arrays; negatives wrap)."""
        if self.grid_shape is None:
            raise ValueError("index(i, j) needs a grid cloth (Cloth.grid)")
        rows, cols = self.grid_shape
        return np.mod(i, rows) * cols + np.mod(j, cols)

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """x0 = rest_positions (copy) and v0 = 0, each (n_particles, 3)."""
        return self.rest_positions.copy(), np.zeros_like(self.rest_positions)

    # ------------------------------------------------------------------ kernels
    def _spring_params(self, sel=None) -> ca.DM:
        """(3, n_selected) columns [k_s, c_s, L₀_s] of the springs ``sel`` (all by default)."""
        sel = slice(None) if sel is None else sel
        return ca.DM(np.stack([self.stiffness[sel], self.damping[sel], self.rest_lengths[sel]]))

    @property
    def _implicit_springs(self) -> np.ndarray:
        """Indices of the springs whose Jacobian blocks enter the implicit system."""
        codes = [SPRING_FAMILIES.index(f) for f in self.implicit_families]
        return np.flatnonzero(np.isin(self.family, codes))

    @staticmethod
    def _spring_force(xa, xb, va, vb, p):
        k, c, L0 = p[0], p[1], p[2]
        d = xb - xa
        r = ca.sqrt(ca.sumsqr(d) + _EPS**2)
        dhat = d / r
        return (k * (r - _EPS - L0) + c * ca.dot(vb - va, dhat)) * dhat

    def spring_kernel(self) -> ca.Function:
        """SX kernel ``(x_a, x_b, v_a, v_b, p) -> f_a`` of one spring, p = [k, c, L₀]; each (3,) [N]."""
        xa, xb, va, vb = (ca.SX.sym(s, 3) for s in ("x_a", "x_b", "v_a", "v_b"))
        p = ca.SX.sym("p", 3)
        return ca.Function("cloth_spring", [xa, xb, va, vb, p], [self._spring_force(xa, xb, va, vb, p)],
                           ["x_a", "x_b", "v_a", "v_b", "p"], ["f_a"])

    def spring_linearization_kernel(self, symmetric: bool = False) -> ca.Function:
        """SX kernel ``(x_a, x_b, v_a, v_b, p) -> (f_a, G_x, G_v)`` of one spring.

        G_x = ∂f_a/∂x_b and G_v = ∂f_a/∂v_b, each flattened column-major (9,);
        the spring's blocks of ∂F/∂x are −G_x at (a, a) and (b, b), +G_x at
        (a, b) and (b, a) (likewise for ∂F/∂v). ``symmetric`` replaces G_x by ½(G_x + G_xᵀ).
        """
        xa, xb, va, vb = (ca.SX.sym(s, 3) for s in ("x_a", "x_b", "v_a", "v_b"))
        p = ca.SX.sym("p", 3)
        f = self._spring_force(xa, xb, va, vb, p)
        gx, gv = ca.jacobian(f, xb), ca.jacobian(f, vb)
        if symmetric:
            gx = 0.5 * (gx + gx.T)
        return ca.Function("cloth_spring_lin", [xa, xb, va, vb, p], [f, ca.vec(gx), ca.vec(gv)],
                           ["x_a", "x_b", "v_a", "v_b", "p"], ["f_a", "G_x", "G_v"])

    @property
    def _has_particle_forces(self) -> bool:
        return bool(self.obstacles) or self.drag > 0

    def particle_kernel(self, linearize: bool = False, symmetric: bool = False) -> ca.Function:
        """SX kernel of the per-particle forces (drag and obstacles, not gravity).

        ``(x, v) -> f`` or, with ``linearize``, ``(x, v) -> (f, J_x, J_v)`` with
        J_x = ∂f/∂x and J_v = ∂f/∂v flattened column-major (9,); x, v, f (3,).
        """
        x, v = ca.SX.sym("x", 3), ca.SX.sym("v", 3)
        f = -self.drag * v
        for ob in self.obstacles:
            f = f + ob.force(x, v)
        if not linearize:
            return ca.Function("cloth_particle", [x, v], [f], ["x", "v"], ["f"])
        jx, jv = ca.jacobian(f, x), ca.jacobian(f, v)
        if symmetric:
            jx = 0.5 * (jx + jx.T)
        return ca.Function("cloth_particle_lin", [x, v], [f, ca.vec(jx), ca.vec(jv)],
                           ["x", "v"], ["f", "J_x", "J_v"])

    def _gravity_force(self) -> ca.DM:
        return ca.DM((self.masses[:, None] * self._g[None, :]).ravel())

    def _force(self, x, v):
        """F(x, v) on MX flat vectors (n_particles*3,) [N]."""
        n = self.n_particles
        springs = lift_pairs(self.spring_kernel(), self.springs[:, 0], self.springs[:, 1], n, 3)
        F = self._gravity_force() + springs(x, v, self._spring_params())
        if self._has_particle_forces:
            mapped = self.particle_kernel().map(n)
            F = F + ca.reshape(mapped(ca.reshape(x, 3, n), ca.reshape(v, 3, n)), 3 * n, 1)
        return F

    def _assembly(self):
        """Sparsity of ∂F/∂x and the constant maps from kernel blocks to its nonzeros.

        Returns (sp, T_s, T_p): sp the (3n, 3n) pattern (the blocks of the
        implicit springs and the 3×3 diagonal blocks); T_s (nnz, 9·n_implicit)
        and T_p (nnz, 9·n) sparse DM such that nonzeros = T_s vec(G) + T_p vec(J)
        for blocks G (9, n_implicit) and J (9, n) laid out as the kernels return them.
        """
        if "assembly" in self._cache:
            return self._cache["assembly"]
        n = self.n_particles
        nd = 3 * n
        imp = self._implicit_springs
        ns = imp.size
        ia, ib = self.springs[imp, 0], self.springs[imp, 1]
        e = np.arange(9)
        r, c = e % 3, e // 3  # column-major entry e of a 3×3 block
        blk_row = np.stack([ia, ia, ib, ib], 1)[:, :, None]
        blk_col = np.stack([ia, ib, ia, ib], 1)[:, :, None]
        sign = np.array([-1.0, 1.0, 1.0, -1.0])[None, :, None]
        rows_s = (3 * blk_row + r).ravel()
        cols_s = (3 * blk_col + c).ravel()
        src_s = np.broadcast_to(9 * np.arange(ns)[:, None, None] + e, (ns, 4, 9)).ravel()
        val_s = np.broadcast_to(sign, (ns, 4, 9)).ravel()
        part = np.arange(n)[:, None]
        rows_p, cols_p = (3 * part + r).ravel(), (3 * part + c).ravel()
        src_p = (9 * part + e).ravel()
        keys = np.unique(np.concatenate([cols_s * nd + rows_s, cols_p * nd + rows_p]))
        col, row = np.divmod(keys, nd)
        colind = np.searchsorted(col, np.arange(nd + 1))
        sp = ca.Sparsity(nd, nd, colind.tolist(), row.tolist())
        nnz = keys.size
        nz_s = np.searchsorted(keys, cols_s * nd + rows_s)
        nz_p = np.searchsorted(keys, cols_p * nd + rows_p)
        T_s = ca.DM(sps.csc_matrix((val_s, (nz_s, src_s)), shape=(nnz, 9 * ns)))
        T_p = ca.DM(sps.csc_matrix((np.ones(nz_p.size), (nz_p, src_p)), shape=(nnz, 9 * n)))
        self._cache["assembly"] = (sp, T_s, T_p)
        return self._cache["assembly"]

    def _linearize(self, x, v):
        """(F, K, D) on MX: force (3n,) [N], sparse K = ∂F/∂x and D = ∂F/∂v (3n, 3n).

        Springs of ``implicit_families`` contribute 3×3 blocks (from the
        linearization kernel); the others contribute to F only.
        """
        n = self.n_particles
        symmetric = self.linear_solver == "ldl"
        sp, T_s, T_p = self._assembly()
        imp = self._implicit_springs
        exp = np.setdiff1d(np.arange(self.n_springs), imp)
        X, V = ca.reshape(x, 3, n), ca.reshape(v, 3, n)
        F = self._gravity_force()
        k_nz = d_nz = ca.DM.zeros(sp.nnz(), 1)
        if imp.size:
            ia, ib = self.springs[imp, 0], self.springs[imp, 1]
            lin = self.spring_linearization_kernel(symmetric).map(imp.size)
            Fs, Gx, Gv = lin(X[:, ia.tolist()], X[:, ib.tolist()], V[:, ia.tolist()], V[:, ib.tolist()],
                             self._spring_params(imp))
            F = F + ca.reshape(ca.mtimes(Fs, scatter_matrix(ia, ib, n)), 3 * n, 1)
            k_nz = ca.mtimes(T_s, ca.vec(Gx))
            d_nz = ca.mtimes(T_s, ca.vec(Gv))
        if exp.size:
            springs = lift_pairs(self.spring_kernel(), self.springs[exp, 0], self.springs[exp, 1], n, 3)
            F = F + springs(x, v, self._spring_params(exp))
        if self._has_particle_forces:
            plin = self.particle_kernel(linearize=True, symmetric=symmetric).map(n)
            Fp, Jx, Jv = plin(X, V)
            F = F + ca.reshape(Fp, 3 * n, 1)
            k_nz = k_nz + ca.mtimes(T_p, ca.vec(Jx))
            d_nz = d_nz + ca.mtimes(T_p, ca.vec(Jv))
        return F, ca.MX(sp, k_nz), ca.MX(sp, d_nz)

    # ------------------------------------------------------------------ numeric helpers
    def _numeric(self, name):
        if name not in self._cache:
            nd = 3 * self.n_particles
            x, v = ca.MX.sym("x", nd), ca.MX.sym("v", nd)
            if name == "force":
                fn = ca.Function("force", [x, v], [self._force(x, v)])
            else:
                F, K, D = self._linearize(x, v)
                fn = ca.Function("jacobians", [x, v], [K, D])
            self._cache[name] = fn
        return self._cache[name]

    def _flat(self, name, value):
        arr = np.asarray(value, dtype=float)
        if arr.size != 3 * self.n_particles:
            raise ValueError(f"{name} must have shape ({self.n_particles}, 3), got {arr.shape}")
        return arr.ravel()

    def force(self, x, v):
        """Total force F(x, v) [N] (springs, gravity, drag, obstacles; no control).

        With numeric x, v (n_particles, 3) [m], [m/s] it returns (n_particles, 3);
        with CasADi MX (or SX) flat vectors (n_particles*3,) it returns the expression.
        """
        if isinstance(x, (ca.MX, ca.SX)) or isinstance(v, (ca.MX, ca.SX)):
            return self._force(x, v)
        F = self._numeric("force")(self._flat("x", x), self._flat("v", v))
        return np.asarray(F).reshape(self.n_particles, 3)

    def jacobians(self, x, v) -> tuple[sps.csc_matrix, sps.csc_matrix]:
        """Sparse K = ∂F/∂x [N/m] and D = ∂F/∂v [N s/m], (3n, 3n), at numeric x, v (n, 3).

        These are the matrices the implicit step uses (with ``linear_solver="ldl"``,
        K is the symmetric part of ∂F/∂x).
        """
        K, D = self._numeric("jacobians")(self._flat("x", x), self._flat("v", v))
        return K.sparse(), D.sparse()

    def spring_lengths(self, x) -> np.ndarray:
        """(…, n_springs) lengths |x_b − x_a| [m] of positions x (…, n_particles, 3)."""
        x = np.asarray(x, dtype=float)
        return np.linalg.norm(x[..., self.springs[:, 1], :] - x[..., self.springs[:, 0], :], axis=-1)

    def energy(self, x, v) -> float:
        """Total energy [J] of numeric x, v (n_particles, 3).

        E = ½ Σ m_i |v_i|² + ½ Σ_s k_s (L_s − L₀_s)² − Σ m_i g·x_i + Σ ψ_obstacle(x_i):
        kinetic, spring, gravity and obstacle penalty potential (damping and drag dissipate).
        """
        x = self._flat("x", x).reshape(-1, 3)
        v = self._flat("v", v).reshape(-1, 3)
        kinetic = 0.5 * np.sum(self.masses * np.sum(v**2, axis=1))
        spring = 0.5 * np.sum(self.stiffness * (self.spring_lengths(x) - self.rest_lengths) ** 2)
        gravity = -np.sum(self.masses * (x @ self._g))
        penalty = 0.0
        if self.obstacles:
            if "obstacle_kernels" not in self._cache:
                self._cache["obstacle_kernels"] = [ob.kernel().map(self.n_particles) for ob in self.obstacles]
            for kernel in self._cache["obstacle_kernels"]:
                penalty += float(ca.sum2(kernel(x.T, v.T)[1]))
        return float(kinetic + spring + gravity + penalty)
