from .commands import build_parser, main  # noqa: F401  (temporary skeleton)
