from .compile import *  # noqa: F401,F403  (temporary skeleton)
from .compile import __all__, _cache  # noqa: F401
