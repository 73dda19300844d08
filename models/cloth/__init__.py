"""A mass-spring cloth: stretch, shear and bend springs on a grid or a triangle mesh.

:class:`Cloth` is the model (:mod:`models.protocol`). The rest of the package is
how it is built: the mesh and its spring families (:mod:`models.cloth.mesh`), the
per-spring force and linearisation kernels (:mod:`models.cloth.springs`), the force
law F(x, v) lifted over the springs (:mod:`models.cloth.forces`), the blocks of the
linearized implicit step (:mod:`models.cloth.implicit`) and the argument checks
(:mod:`models.cloth.checks`).
"""

from .cloth import Cloth

__all__ = ["Cloth"]
