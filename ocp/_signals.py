"""Ctrl-C (SIGINT) handled inside a block: the one install-and-restore, for every module of :mod:`ocp`.

The solvers (IPOPT's run and its set-up) and the command line's session each
install their own handler for the length of a call and put the previous one back
afterwards, also when the block raises.
"""

from __future__ import annotations

import contextlib
import signal

__all__ = ["on_sigint"]


@contextlib.contextmanager
def on_sigint(handler, *, chain: bool = False):
    """Call ``handler(signum, frame)`` on Ctrl-C inside the block; restore the previous handler on leaving.

    chain : after ``handler``, pass the signal on to the previous handler if that is a
        Python callable (e.g. the command line's, which says that it stops and counts
        presses); a KeyboardInterrupt it raises (Python's default handler) is swallowed.

    Outside the main thread signals cannot be caught: nothing is installed and the
    block runs unguarded. A previous handler not installed from Python
    (``signal.signal`` returned None) cannot be put back and stays replaced.
    """
    previous = None
    installed = handler
    if chain:
        def installed(signum, frame):
            handler(signum, frame)
            if callable(previous):
                with contextlib.suppress(KeyboardInterrupt):
                    previous(signum, frame)
    try:
        previous = signal.signal(signal.SIGINT, installed)
    except ValueError:  # not the main thread (of the main interpreter)
        yield
        return
    try:
        yield
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
