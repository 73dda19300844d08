from .ipopt import Ipopt  # noqa: F401  (temporary skeleton)
from .lbfgs import LBFGS  # noqa: F401
