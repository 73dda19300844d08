"""Evaluating a problem's functions on numpy arrays: the zero-copy callers, made once and reused.

:class:`Calls` holds one :class:`ocp._buffers.BufferedFunction` per function of
one :class:`ProblemFunctions` (with the direct C caller of compiled functions,
``compile_info.native``). Every problem owns its own: a copy or a view of a
problem (``with_functions``, ``scaled``) gets a fresh one for its functions.
:class:`Evaluation` is what a problem evaluates through them: the rollout, φ,
dφ/du and the keyframe errors.
"""

from __future__ import annotations

import numpy as np

from models import unpack_state

from .. import _checks
from .._buffers import BufferedFunction, all_finite
from ..errors import DivergenceError
from ..trajectory import Trajectory
from .divergence import divergence_error, surely_calm
from .functions import ProblemFunctions

__all__ = ["Calls", "Evaluation"]


class Calls:
    """The zero-copy callers of ``functions`` (:class:`ProblemFunctions`), each made at its first call.

    Safe to use from several threads (see :mod:`ocp._buffers`): two threads that
    make the same caller at once keep one. Pickled empty (a caller holds a lock
    and a work vector); its callers are made again at their first use.
    """

    def __init__(self, functions: ProblemFunctions):
        self.functions = functions
        self._made: dict[str, BufferedFunction] = {}

    def __call__(self, name: str) -> BufferedFunction:
        """The caller of ``functions.<name>``: the direct C call where compile_info.native has one."""
        call = self._made.get(name)
        if call is None:
            native = getattr(self.functions.compile_info, "native", None) or {}   # compiled: direct C calls
            call = self._made.setdefault(name, BufferedFunction(getattr(self.functions, name), native.get(name)))
        return call

    def __getstate__(self):
        return {"functions": self.functions, "_made": {}}


class Evaluation:
    """The evaluation methods of :class:`ocp.KeyframeProblem`, over its ``functions`` and ``parameters``.

    Needs ``n_controls``, ``u_shape``, ``n_steps``, ``dt``, ``model``,
    ``parameters`` and ``_calls`` (the :class:`Calls` of its ``functions``).
    """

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

    def _call(self, name: str) -> BufferedFunction:
        """The zero-copy caller of ``functions.<name>``, made once and reused (this problem's :class:`Calls`)."""
        return self._calls(name)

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
        error = (None if not check or surely_calm(Q, self.model, self.dt)
                 else divergence_error(Q, self.model, self.dt))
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
        return float(f[0]), (g.reshape(np.shape(u)) if np.ndim(u) > 1 else g)

    def keyframe_errors(self, u=None, trajectory: Trajectory | None = None) -> np.ndarray:
        """(K,) RMS error √(c_k / m_k) of each keyframe [m or m/s]."""
        Q = self._states(u) if trajectory is None else trajectory.q      # (N+1, n_state): Q column-major
        return self._call("keyframe_errors")(Q, self.parameters)[0]
