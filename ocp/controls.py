"""Control maps: how the decision variables u become the forces C_n u on the particles.

The objective's effort term is ½ α Σ_{n=0}^{N−1} ‖C_n u‖². A control map turns the
flat decision vector (length ``n_controls``) into the per-step force matrix
(n_particles*dim, n_steps), column n being the force on every particle at
step n (layout of :mod:`models.protocol`), and computes Σ_n ‖C_n u‖².
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

__all__ = ["ControlMap", "PerParticleForces"]


class ControlMap:
    """Interface of a control map (see the module docstring)."""

    def shape(self, n_steps: int, n_particles: int, dim: int) -> tuple[int, ...]:
        """Shape of the control array u the user sees."""
        raise NotImplementedError

    def n_controls(self, n_steps: int, n_particles: int, dim: int) -> int:
        size = 1
        for s in self.shape(n_steps, n_particles, dim):
            size *= s
        return size

    def forces(self, u, n_steps: int, n_particles: int, dim: int):
        """Forces (n_particles*dim, n_steps) [N] from the flat MX u."""
        raise NotImplementedError

    def effort(self, u, n_steps: int, n_particles: int, dim: int):
        """Σ_n ‖C_n u‖² (MX scalar)."""
        return ca.sumsqr(self.forces(u, n_steps, n_particles, dim))


@dataclass(frozen=True)
class PerParticleForces(ControlMap):
    """One force per particle per step: u has shape (n_steps, n_particles, dim) and C_n u = u_n."""

    def shape(self, n_steps, n_particles, dim):
        return (n_steps, n_particles, dim)

    def forces(self, u, n_steps, n_particles, dim):
        # C-order (n_steps, n_particles, dim) ravel == column-major (n_particles*dim, n_steps)
        return ca.reshape(u, n_particles * dim, n_steps)

    def effort(self, u, n_steps, n_particles, dim):
        return ca.sumsqr(u)
