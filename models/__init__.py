"""Particle dynamics: models that build the one-step CasADi Function q_{n+1} = f(q_n, u_n).

This package imports nothing from :mod:`ocp`. The protocol every model meets and
the state layout are documented in :mod:`models.protocol`.
"""

from .flock import Flock
from .free_particles import FreeParticles
from .integrators import symplectic_euler
from .kernels import lift_pairs, safe_norm, smooth_bump
from .protocol import ParticleModel, pack_state, unpack_state

__all__ = [
    "Flock",
    "FreeParticles",
    "ParticleModel",
    "lift_pairs",
    "pack_state",
    "safe_norm",
    "smooth_bump",
    "symplectic_euler",
    "unpack_state",
]
