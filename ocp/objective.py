"""The objective φ and its parameters.

    φ(u, Q) = ½ Σ_{n=0}^{N} ‖W_n (q_n − q*_n)‖² + ½ α Σ_{n=0}^{N−1} ‖C_n u‖²
              + ½ β Σ_{n=0}^{N−2} ‖C_{n+1} u − C_n u‖²
            = ½ Σ_k w_k² c_k(q_{n_k}) + ½ α · effort(u) + ½ β · roughness(u)

with one term per keyframe k (see :mod:`ocp.keyframes`). The last term is the
smoothness of the control forces (β = ``smoothness``, in the units of α): it
penalises the change of every particle's control force from one step to the next,
so that the forces rise and fall gently instead of jerking the particles between
keyframes. A force that varies on a time scale T changes by about (dt/T)·|f| per
step, so β ≈ α·(T/dt)² weighs its changes as much as the force itself.

Everything that a user may change without changing the problem's structure is a
*parameter*, packed in one vector p (layout :class:`ParameterLayout`):

    p = [q_0 (n_state), α (1), β (1), w_1 … w_K (K), targets of keyframe 1, …, K]

so that the built (and compiled) Functions take (u, p) and never need rebuilding
when x0, v0, α, a weight or a target changes.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["ParameterLayout", "Parameters", "applied_forces", "control_forces", "control_roughness", "keyframe_costs",
           "objective", "objective_of_states"]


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

    #: Scalars between q_0 and the weights: α and β.
    N_SCALARS = 2

    @property
    def size(self) -> int:
        return self.n_state + self.N_SCALARS + self.n_keyframes + sum(self.target_sizes)

    @property
    def q0(self) -> slice:
        return slice(0, self.n_state)

    @property
    def alpha(self) -> int:
        return self.n_state

    @property
    def smoothness(self) -> int:
        """Index of β, the weight of the control forces' change between steps.

        Read by graphs of problems built with ``smoothness`` > 0; a graph built at β = 0
        has no such term (and a smaller work vector) and gives NaN for a p with β ≠ 0 here.
        """
        return self.n_state + 1

    @property
    def weights(self) -> slice:
        start = self.n_state + self.N_SCALARS
        return slice(start, start + self.n_keyframes)

    def target(self, k: int) -> slice:
        start = self.n_state + self.N_SCALARS + self.n_keyframes + sum(self.target_sizes[:k])
        return slice(start, start + self.target_sizes[k])

    def pack(self, q0, alpha, weights, targets, smoothness=0.0) -> np.ndarray:
        """p (size,) from q_0 (n_state,), α, the weights (K,), the targets and β (default 0)."""
        return np.concatenate([np.asarray(q0, float).ravel(), [float(alpha), float(smoothness)],
                               np.asarray(weights, float).ravel()]
                              + [np.asarray(t, float).ravel() for t in targets])


#: Keyframes of one structure (``Keyframe.pack_key``) at least this many become one mapped term.
PACK_MIN = 2


#: What ``keyframe_costs`` evaluates: the optimised mismatch, or the one whose RMS is reported.
COST_METHODS = ("cost", "error_cost")


def keyframe_costs(Q_all, p, layout: ParameterLayout, keyframes, model, method: str = "cost"):
    """MX vector (K,) of the squared mismatches c_k from states Q_all (n_state, N+1).

    method : "cost", the c_k of φ (:meth:`ocp.Keyframe.cost`), or "error_cost", the mismatch
        whose RMS is the reported keyframe error (:meth:`ocp.Keyframe.error_cost`: the same
        c_k except for a shape, whose margin and fill terms are left out).

    Keyframes with the same ``pack_key`` (e.g. every centre-of-mass keyframe) are packed: one
    cost Function c(q, t) of a single keyframe is mapped over their steps, its inputs gathered
    as data (the columns q_{n_k} of Q_all and the targets t_k from p, each one indexed read),
    so the generated C holds one loop instead of one block per keyframe (3,000 keyframes:
    benchmarks/keyframe_packing.py). Each c_k is the same arithmetic as unpacked.
    """
    if method not in COST_METHODS:
        raise ValueError(f"method must be one of {COST_METHODS}, got {method!r}")
    masses = np.asarray(model.masses, float)
    groups: dict = {}
    for k, kf in enumerate(keyframes):
        key = kf.pack_key(model)
        groups.setdefault(("single", k) if key is None else ("pack", key), []).append(k)
    parts, order = [], []
    for members in groups.values():
        if len(members) < PACK_MIN:
            for k in members:
                parts.append(_single_cost(Q_all[:, keyframes[k].step], p[layout.target(k)], keyframes[k],
                                          model, masses, method))
        else:
            parts.append(_packed_costs(Q_all, p, layout, [keyframes[k] for k in members], members, model,
                                       masses, method))
        order.extend(members)
    costs = ca.vertcat(*parts)
    if order == list(range(len(keyframes))):
        return costs
    where = np.empty(len(order), dtype=int)
    where[np.asarray(order)] = np.arange(len(order))
    return costs[where.tolist()]  # back to keyframe order: one indexed read


def _split_state(q, model):
    nd = model.n_particles * model.dim
    return (ca.reshape(q[:nd], model.dim, model.n_particles), ca.reshape(q[nd:], model.dim, model.n_particles))


def _single_cost(q, target, kf, model, masses, method="cost"):
    X, V = _split_state(q, model)
    return getattr(kf, method)(X, V, target, masses, kf.selection(model))


def _packed_costs(Q_all, p, layout: ParameterLayout, group, members, model, masses, method):
    """(len(group),) costs of keyframes sharing one pack_key: c(q, t) mapped over their columns."""
    first = group[0]
    size = layout.target_sizes[members[0]]
    q = ca.SX.sym("q", model.n_state)
    t = ca.SX.sym("t", size)
    cost = ca.Function("keyframe_cost", [q, t], [_single_cost(q, t, first, model, masses, method)])
    steps = [kf.step for kf in group]
    index = np.concatenate([np.arange(layout.target(k).start, layout.target(k).stop) for k in members])
    targets = ca.reshape(p[index.tolist()], size, len(group))
    columns = Q_all[:, steps]
    return ca.reshape(cost.map(len(group))(columns, targets), len(group), 1)


def objective(Q_all, effort, p, layout: ParameterLayout, keyframes, model, roughness=0.0):
    """φ = ½ Σ_k w_k² c_k + ½ α effort + ½ β roughness (MX scalar)."""
    w = p[layout.weights]
    c = keyframe_costs(Q_all, p, layout, keyframes, model)
    return (0.5 * ca.dot(w**2, c) + 0.5 * p[layout.alpha] * effort
            + 0.5 * p[layout.smoothness] * roughness)


#: The former name of :class:`ParameterLayout`.
Parameters = ParameterLayout


# ---------------------------------------------------------------------------- the one assembly
def control_forces(problem, u):
    """C_n u for every step: MX (n_particles*dim, n_steps) [N], column n acting at step n.

    ``problem`` is an :class:`ocp.KeyframeProblem`; ``u`` the flat MX controls (n_controls,).
    Build it once per graph and hand it to :func:`applied_forces` and :func:`objective_of_states`.
    """
    model = problem.model
    return problem.controls.forces(u, problem.n_steps, model.n_particles, model.dim)


def applied_forces(problem, u, forces=None):
    """C_n u + e_n for every step: MX (n_particles*dim, n_steps), column n acting at step n.

    e_n are the model's exogenous forces (``problem.exogenous``); ``forces`` the control
    forces C_n u of :func:`control_forces` if the caller built them (else built here).
    """
    forces = control_forces(problem, u) if forces is None else forces
    return forces if problem.exogenous is None else forces + ca.DM(problem.exogenous)


def control_roughness(forces):
    """Σ_{n=0}^{N−2} ‖f_{n+1} − f_n‖² [N²] of the control forces F = [C_0 u … C_{N−1} u] (rows, N).

    Zero for N = 1 (no change to penalise). Works on MX, SX or a numpy array.
    """
    if forces.shape[1] < 2:
        return 0.0 if isinstance(forces, np.ndarray) else ca.MX(0.0)
    change = forces[:, 1:] - forces[:, :-1]
    return float(np.sum(change**2)) if isinstance(forces, np.ndarray) else ca.sumsqr(change)


def objective_of_states(problem, Q_all, u, p, forces=None):
    """φ(u, Q) from the states Q_all = [q_0 … q_N] (n_state, N+1), the flat controls u and p (MX scalar).

    forces : the control forces C_n u of :func:`control_forces`, if the caller built them
        for its rollout (so that the graph holds them once); else built here.

    Single shooting passes the rollout's states, multiple shooting its state
    variables, the adjoint reference a symbol: the same φ in all three. The
    smoothness term reads the control forces C_n u only (not the model's
    exogenous forces e_n), so it needs no state and checkpointing is unaffected.
    It is in the graph only if ``problem.smoothness`` > 0: every β > 0 gives the
    same graph (β is read from p), and β = 0 a leaner one without the term.
    """
    model = problem.model
    effort = problem.controls.effort(u, problem.n_steps, model.n_particles, model.dim)
    if problem.smoothness > 0:
        roughness = control_roughness(control_forces(problem, u) if forces is None else forces)
        return objective(Q_all, effort, p, problem.layout, problem.keyframes, model, roughness)
    # β = 0: no term, so its three u-sized work-vector slots (1.5 T) are not in the graph. A p
    # with β ≠ 0 would be silently wrong here, so φ (and with it ∇φ) is NaN for one.
    phi = objective(Q_all, effort, p, problem.layout, problem.keyframes, model, 0.0)
    return phi * ca.if_else(p[problem.layout.smoothness] == 0, 1.0, np.nan)
