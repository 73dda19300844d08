"""Particle dynamics: models that build the one-step CasADi Function q_{n+1} = f(q_n, u_n).

This package imports nothing from :mod:`ocp`. The protocol every model meets and
the state layout are documented in :mod:`models.protocol`.
"""

from .chain import Chain
from .cloth import Cloth
from .flock import Flock
from .free_particles import FreeParticles
from .integrators import linearized_implicit_euler, symplectic_euler
from .kernels import lift_pairs, safe_norm, smooth_bump, smooth_ramp
from .obstacles import Ground, Obstacle, Plane, Sphere, Torus
from .protocol import Capabilities, ParticleModel, capabilities, pack_state, unpack_state

__all__ = [
    "Capabilities",
    "Chain",
    "Cloth",
    "Flock",
    "FreeParticles",
    "Ground",
    "Obstacle",
    "ParticleModel",
    "Plane",
    "Sphere",
    "Torus",
    "capabilities",
    "lift_pairs",
    "linearized_implicit_euler",
    "pack_state",
    "safe_norm",
    "smooth_bump",
    "smooth_ramp",
    "symplectic_euler",
    "unpack_state",
]
