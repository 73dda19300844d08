"""The objective φ and its parameters.

    φ(u, Q) = ½ Σ_{n=0}^{N} ‖W_n (q_n − q*_n)‖² + ½ α Σ_{n=0}^{N−1} ‖C_n u‖²
            = ½ Σ_k w_k² c_k(q_{n_k}) + ½ α · effort(u)

with one term per keyframe k (see :mod:`ocp.keyframes`). Everything that a user
may change without changing the problem's structure is a *parameter*, packed in
one vector p (layout :class:`Parameters`):

    p = [q_0 (n_state), α (1), w_1 … w_K (K), targets of keyframe 1, …, K]

so that the built (and compiled) Functions take (u, p) and never need rebuilding
when x0, v0, α, a weight or a target changes.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["Parameters", "keyframe_costs", "objective"]


@dataclass(frozen=True)
class Parameters:
    """Layout of the parameter vector p: slices into it."""

    n_state: int
    target_sizes: tuple[int, ...]

    @property
    def n_keyframes(self) -> int:
        return len(self.target_sizes)

    @property
    def size(self) -> int:
        return self.n_state + 1 + self.n_keyframes + sum(self.target_sizes)

    @property
    def q0(self) -> slice:
        return slice(0, self.n_state)

    @property
    def alpha(self) -> int:
        return self.n_state

    @property
    def weights(self) -> slice:
        return slice(self.n_state + 1, self.n_state + 1 + self.n_keyframes)

    def target(self, k: int) -> slice:
        start = self.n_state + 1 + self.n_keyframes + sum(self.target_sizes[:k])
        return slice(start, start + self.target_sizes[k])

    def pack(self, q0, alpha, weights, targets) -> np.ndarray:
        return np.concatenate([np.asarray(q0, float).ravel(), [float(alpha)],
                               np.asarray(weights, float).ravel()]
                              + [np.asarray(t, float).ravel() for t in targets])


def keyframe_costs(Q_all, p, layout: Parameters, keyframes, model):
    """MX vector (K,) of the squared mismatches c_k from states Q_all (n_state, N+1)."""
    nd = model.n_particles * model.dim
    costs = []
    for k, kf in enumerate(keyframes):
        q = Q_all[:, kf.step]
        X = ca.reshape(q[:nd], model.dim, model.n_particles)
        V = ca.reshape(q[nd:], model.dim, model.n_particles)
        costs.append(kf.cost(X, V, p[layout.target(k)], np.asarray(model.masses, float),
                             kf.selection(model)))
    return ca.vertcat(*costs)


def objective(Q_all, effort, p, layout: Parameters, keyframes, model):
    """φ = ½ Σ_k w_k² c_k + ½ α effort (MX scalar)."""
    w = p[layout.weights]
    c = keyframe_costs(Q_all, p, layout, keyframes, model)
    return 0.5 * ca.dot(w**2, c) + 0.5 * p[layout.alpha] * effort
