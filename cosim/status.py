"""One stderr line for a start phase that takes longer than a second (building an FMU, identifying
a model on the plant, forming a learner's lifted maps), so that a run is never silent for seconds
before its first trial.

Off unless the command line turns it on (``cosim run`` without ``--quiet``); the API is quiet.  A
phase that ends within :data:`DELAY` prints nothing, one that takes longer prints its line once,
as it passes the mark: ``cosim: forming the learner's lifted maps (N = 2001) ...``.
"""

from __future__ import annotations

import contextlib
import functools
import sys
import threading

#: whether phases are announced (set by the command line)
enabled = False
#: seconds a phase runs before its line is printed (0: at once, as the phase starts)
DELAY = 1.0


@contextlib.contextmanager
def phase(text: str):
    """Within it, ``text`` is printed on stderr once it has lasted :data:`DELAY` seconds."""
    if not enabled:
        yield
        return
    if DELAY <= 0:
        _say(text)
        yield
        return
    timer = threading.Timer(DELAY, _say, (text,))
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()


def timed(describe):
    """Decorate a slow function: each call is a :func:`phase` whose text is ``describe(*args, **kwargs)``."""
    def decorate(function):
        @functools.wraps(function)
        def wrapper(*args, **kwargs):
            if not enabled:
                return function(*args, **kwargs)
            with phase(describe(*args, **kwargs)):
                return function(*args, **kwargs)
        return wrapper
    return decorate


def _say(text: str) -> None:
    try:
        sys.stderr.write(f"cosim: {text} ...\n")
        sys.stderr.flush()
    except (OSError, ValueError):     # a closed stderr: nothing to say it on
        pass
