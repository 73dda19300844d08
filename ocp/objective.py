"""The objective φ and its parameters.

    φ(u, Q) = ½ Σ_{n=0}^{N} ‖W_n (q_n − q*_n)‖² + ½ α Σ_{n=0}^{N−1} ‖C_n u‖²
            = ½ Σ_k w_k² c_k(q_{n_k}) + ½ α · effort(u)

with one term per keyframe k (see :mod:`ocp.keyframes`). Everything that a user
may change without changing the problem's structure is a *parameter*, packed in
one vector p (layout :class:`ParameterLayout`):

    p = [q_0 (n_state), α (1), w_1 … w_K (K), targets of keyframe 1, …, K]

so that the built (and compiled) Functions take (u, p) and never need rebuilding
when x0, v0, α, a weight or a target changes.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["ParameterLayout", "Parameters", "applied_forces", "keyframe_costs", "objective",
           "objective_of_states"]


@dataclass(frozen=True)
class ParameterLayout:
    """Where each parameter sits in p: slices into it (``problem.layout``).

    n_state : length of q_0.
    target_sizes : (K,) lengths of the keyframe targets q*_k.
    """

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


def keyframe_costs(Q_all, p, layout: ParameterLayout, keyframes, model):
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


def objective(Q_all, effort, p, layout: ParameterLayout, keyframes, model):
    """φ = ½ Σ_k w_k² c_k + ½ α effort (MX scalar)."""
    w = p[layout.weights]
    c = keyframe_costs(Q_all, p, layout, keyframes, model)
    return 0.5 * ca.dot(w**2, c) + 0.5 * p[layout.alpha] * effort


#: The former name of :class:`ParameterLayout`.
Parameters = ParameterLayout


# ---------------------------------------------------------------------------- the one assembly
def applied_forces(problem, u):
    """C_n u + e_n for every step: MX (n_particles*dim, n_steps), column n acting at step n.

    ``problem`` is an :class:`ocp.KeyframeProblem`; ``u`` the flat MX controls
    (n_controls,); e_n are the model's exogenous forces (``problem.exogenous``).
    """
    model = problem.model
    forces = problem.controls.forces(u, problem.n_steps, model.n_particles, model.dim)
    return forces if problem.exogenous is None else forces + ca.DM(problem.exogenous)


def objective_of_states(problem, Q_all, u, p):
    """φ(u, Q) from the states Q_all = [q_0 … q_N] (n_state, N+1), the flat controls u and p (MX scalar).

    Single shooting passes the rollout's states, multiple shooting its state
    variables, the adjoint reference a symbol: the same φ in all three.
    """
    model = problem.model
    effort = problem.controls.effort(u, problem.n_steps, model.n_particles, model.dim)
    return objective(Q_all, effort, p, problem.layout, problem.keyframes, model)
