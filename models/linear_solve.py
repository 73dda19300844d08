"""Sparse linear solves of the implicit step inside a CasADi graph: products as gathers and CG.

The implicit step solves A Δv = b with A (nd × nd, nd = n_particles·dim) given
by its nonzeros a (nnz,) in a fixed sparsity pattern. Two kinds of solve:

* **Preconditioned conjugate gradients** (:func:`cg_function`) for symmetric
  positive definite A: a fixed number of iterations unrolled in MX (a static
  graph, so it differentiates and generates C), x_0 = 0, with a Jacobi
  (diag(A)⁻¹) or block-Jacobi (the inverse of each particle's dim × dim
  diagonal block) preconditioner. Products A y are gathers over the nonzeros,
  ``R (a ∘ y[cols])`` with R the constant row-scatter matrix, O(nnz).
* **Direct** solves by CasADi's ``ldl`` or ``qr`` (:func:`direct_solve`).

The iteration count comes from a bound on the condition number κ of the
Jacobi-scaled system (:func:`condition_estimate`) and the requested relative
residual ‖b − A Δv‖ / ‖b‖ (:func:`cg_iterations`): CG reduces the A-norm of
the error at least by 2 ((√κ − 1)/(√κ + 1))^k in k iterations.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import casadi as ca
import numpy as np
import scipy.sparse as sps

__all__ = ["PRECONDITIONERS", "MAX_CG_ITERATIONS", "Operator", "Pattern", "cg_function", "cg_iterations",
           "condition_estimate", "direct_solve", "gather_operator"]

PRECONDITIONERS = ("jacobi", "block_jacobi")
#: Above this many CG iterations a direct solver may be cheaper: measured at 20×20 and
#: dt = 1/30 s, CG costs 0.23 s against ldl's 0.36 s at 121 iterations and 0.81 s against 0.42 s
#: at 392 (benchmarks/results.md). The crossover grows with the cloth, since a factorisation
#: grows faster than n_springs.
MAX_CG_ITERATIONS = 200


class Pattern(NamedTuple):
    """A fixed sparsity pattern with the constant maps the gathers need.

    sparsity : (nd, nd) pattern of A.  rows, cols : (nnz,) int row and column of each nonzero.
    scatter : (nd, nnz) constant DM R with R[rows[k], k] = 1, so A y = R (a ∘ y[cols]).
    diag : (nd,) int position of each diagonal entry among the nonzeros.
    dim : block size of the block-Jacobi preconditioner.
    """

    sparsity: ca.Sparsity
    rows: np.ndarray
    cols: np.ndarray
    scatter: ca.DM
    diag: np.ndarray
    dim: int

    @classmethod
    def of(cls, sparsity: ca.Sparsity, dim: int) -> Pattern:
        rows, cols = (np.asarray(a, dtype=int) for a in sparsity.get_triplet())
        nd, nnz = sparsity.size1(), sparsity.nnz()
        scatter = ca.DM(sps.csc_matrix((np.ones(nnz), (rows, np.arange(nnz))), shape=(nd, nnz)))
        pos = {(r, c): k for k, (r, c) in enumerate(zip(rows.tolist(), cols.tolist(), strict=True))}
        try:
            diag = np.array([pos[(i, i)] for i in range(nd)], dtype=int)
        except KeyError as exc:
            raise ValueError(f"the system's pattern has no diagonal entry {exc.args[0]}") from None
        return cls(sparsity, rows, cols, scatter, diag, dim)

    def matvec(self, a, y):
        """A y (nd, 1) for nonzeros a (nnz, 1) and y (nd, 1), as a gather: O(nnz) forward and reverse."""
        return ca.mtimes(self.scatter, a * y[self.cols.tolist()])

    def bilinear(self, a, lam, y):
        """λᵀ A y (scalar) as dot(a, λ[rows] ∘ y[cols]): its reverse needs no outer product."""
        return ca.dot(a, lam[self.rows.tolist()] * y[self.cols.tolist()])

    def block_positions(self) -> np.ndarray:
        """(dim², n_particles) nonzero positions of each particle's diagonal block, column-major."""
        pos = {(r, c): k for k, (r, c) in enumerate(zip(self.rows.tolist(), self.cols.tolist(), strict=True))}
        d, n = self.dim, self.sparsity.size1() // self.dim
        out = np.empty((d * d, n), dtype=int)
        for i in range(n):
            for e in range(d * d):
                r, c = e % d, e // d
                out[e, i] = pos[(d * i + r, d * i + c)]
        return out


class Operator(NamedTuple):
    """A symmetric linear operator y ↦ A y given by a data vector (nonzeros or blocks).

    matvec : Function ``(data, y (nd,)) -> A y (nd,)``.
    blocks : Function ``(data) -> (dim², n_particles)``: A's dim × dim diagonal
        blocks, column-major (for the preconditioners).
    """

    matvec: ca.Function
    blocks: ca.Function

    @property
    def nd(self) -> int:
        return self.matvec.nnz_in(1)


def gather_operator(pattern: Pattern) -> Operator:
    """The :class:`Operator` of A given by its nonzeros a (nnz,) in ``pattern`` (products as gathers)."""
    a, y = ca.MX.sym("a", pattern.sparsity.nnz()), ca.MX.sym("y", pattern.sparsity.size1())
    d = pattern.dim
    blocks = ca.reshape(a[pattern.block_positions().ravel(order="F").tolist()], d * d, pattern.sparsity.size1() // d)
    return Operator(ca.Function("gather_matvec", [a, y], [pattern.matvec(a, y)]),
                    ca.Function("gather_blocks", [a], [blocks]))


def _preconditioner(op: Operator, kind: str, dim: int) -> tuple[ca.Function, ca.Function]:
    """(setup, apply): ``setup(data) -> m`` the preconditioner's data, ``apply(m, r) -> M⁻¹ r``.

    "jacobi": m = 1 / diag(A) (nd,). "block_jacobi": m holds the inverse of every
    particle's dim × dim diagonal block (dim², n_particles), column-major.
    """
    nd, d = op.nd, dim
    n = nd // d
    data, r = ca.MX.sym("data", op.matvec.sparsity_in(0)), ca.MX.sym("r", nd)
    blocks = op.blocks(data)
    if kind == "jacobi":
        m = ca.MX.sym("m", nd)
        diag = ca.vec(blocks[[k * (d + 1) for k in range(d)], :])  # (dim·n,) in particle-major order
        return (ca.Function("jacobi_setup", [data], [1.0 / diag]), ca.Function("jacobi_apply", [m, r], [m * r]))
    B = ca.SX.sym("B", d * d)
    inverse = ca.Function("block_inverse", [B], [ca.vec(ca.inv(ca.reshape(B, d, d)))]).map(n)
    r_s, Bi = ca.SX.sym("r", d), ca.SX.sym("Bi", d * d)
    block_apply = ca.Function("block_apply", [Bi, r_s], [ca.mtimes(ca.reshape(Bi, d, d), r_s)]).map(n)
    m = ca.MX.sym("m", d * d, n)
    return (ca.Function("block_jacobi_setup", [data], [inverse(blocks)]),
            ca.Function("block_jacobi_apply", [m, r], [ca.reshape(block_apply(m, ca.reshape(r, d, n)), nd, 1)]))


def cg_function(op: Operator, iterations: int, preconditioner: str = "jacobi", dim: int = 3,
                name: str = "cg_solve") -> ca.Function:
    """``cg_solve(data, b (nd,)) -> x (nd,)``: ``iterations`` steps of preconditioned CG, x_0 = 0.

    A (symmetric positive definite) is only used through ``op``. One iteration
    is its own Function (``cg_iteration``), called ``iterations`` times, so the
    generated C holds its body once. A zero right-hand side gives x = 0 (the
    step sizes are guarded against 0/0).
    """
    if preconditioner not in PRECONDITIONERS:
        raise ValueError(f"preconditioner must be one of {PRECONDITIONERS}, got {preconditioner!r}")
    nd = op.nd
    setup, apply_m = _preconditioner(op, preconditioner, dim)
    # one iteration on the state (x, r, p, rz)
    data, m = ca.MX.sym("data", op.matvec.sparsity_in(0)), ca.MX.sym("m", setup.sparsity_out(0))
    x, r, p, rz = ca.MX.sym("x", nd), ca.MX.sym("r", nd), ca.MX.sym("p", nd), ca.MX.sym("rz")
    ap = op.matvec(data, p)
    pap = ca.dot(p, ap)
    alpha = rz / (pap + (pap == 0))
    r_next = r - alpha * ap
    z = apply_m(m, r_next)
    rz_next = ca.dot(r_next, z)
    p_next = z + (rz_next / (rz + (rz == 0))) * p
    step = ca.Function("cg_iteration", [data, m, x, r, p, rz], [x + alpha * p, r_next, p_next, rz_next])
    # the solve
    data, b = ca.MX.sym("data", op.matvec.sparsity_in(0)), ca.MX.sym("b", nd)
    m = setup(data)
    z = apply_m(m, b)
    state = [ca.MX.zeros(nd, 1), b, z, ca.dot(b, z)]
    for _ in range(iterations):
        state = step(data, m, *state)
    return ca.Function(name, [data, b], [state[0]], ["data", "b"], ["x"])


def direct_solve(pattern: Pattern, a, b, solver: str, transpose: bool = False):
    """A⁻¹ b (or A⁻ᵀ b) by CasADi's sparse ``solver`` ("ldl", "qr", "csparse") on MX."""
    A = ca.MX(pattern.sparsity, a)
    return ca.solve(A.T if transpose else A, b, solver)


def condition_estimate(masses: np.ndarray, stiffness_bound: np.ndarray, damping_bound: np.ndarray,
                       dt: float) -> float:
    """Estimate of κ(M⁻¹ A) for A = M − dt D − dt² K with symmetric K.

    masses : (n,) m_i [kg].  stiffness_bound, damping_bound : (n,) bounds k_i [N/m] and
    c_i [N s/m] of the largest eigenvalue of particle i's rows of −K and −D
    (Gershgorin: its diagonal block plus the norms of its off-diagonal blocks).
    The eigenvalues of A then lie in [m_min, max_i m_i + dt c_i + dt² k_i], so
    κ ≤ 1 + max_i (dt c_i + dt² k_i) / m_i (compressed springs, which can make
    the stiffness indefinite, are not counted).
    """
    load = (dt * np.asarray(damping_bound) + dt**2 * np.asarray(stiffness_bound)) / np.asarray(masses)
    return float(1.0 + np.max(load, initial=0.0))


def cg_iterations(kappa: float, rtol: float) -> int:
    """Iterations k with 2 √κ ((√κ − 1)/(√κ + 1))^k ≤ rtol (the residual bound), at least 1."""
    if not rtol > 0:
        raise ValueError(f"cg_tolerance must be > 0, got {rtol}")
    s = math.sqrt(max(kappa, 1.0))
    if s - 1.0 < 1e-12:
        return 1
    rate = math.log((s + 1.0) / (s - 1.0))
    return max(1, math.ceil(math.log(2.0 * s / rtol) / rate))
