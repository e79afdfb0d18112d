"""Temporary folders (an FMU's extraction, an ``.ssp``'s, a sweep's workers'), removed on every way out.

A folder made by :func:`make` is removed by :func:`remove` when its owner is done with it, and
otherwise when the process ends: at interpreter exit (``atexit``) and on the watchdog's hard exit
(``os._exit`` after a signal the main thread could not handle in time, e.g. Ctrl-C while an
``isolate = "never"`` FMU hangs in native code), which skips ``atexit``.  Only the process that made
a folder removes it: a forked child that inherits the list leaves its parent's folders alone.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import threading

_lock = threading.Lock()
_folders: dict[str, int] = {}     # folder -> the pid that made it
_registered_in: int | None = None


def make(prefix: str) -> str:
    """A new temporary folder (in TMPDIR), removed at the latest when this process ends."""
    global _registered_in
    folder = tempfile.mkdtemp(prefix=prefix)
    with _lock:
        _folders[folder] = os.getpid()
        if _registered_in != os.getpid():
            import atexit

            from .watchdog import at_hard_exit

            atexit.register(remove_all)
            at_hard_exit(remove_all)
            _registered_in = os.getpid()
    return folder


def remove(folder: str | os.PathLike) -> None:
    """Remove ``folder`` (made by :func:`make`) and everything in it, now."""
    folder = os.fspath(folder)
    with _lock:
        _folders.pop(folder, None)
    shutil.rmtree(folder, ignore_errors=True)


def remove_all() -> None:
    """Remove every folder this process made and has not removed yet."""
    me = os.getpid()
    with _lock:
        mine = [f for f, pid in _folders.items() if pid == me]
        for f in mine:
            del _folders[f]
    for folder in mine:
        shutil.rmtree(folder, ignore_errors=True)


def use_for_children(folder: str) -> None:
    """Make ``folder`` this process's TMPDIR (a sweep's worker: everything it extracts lands in a
    folder its parent removes, even when the worker is killed or exits without cleaning up)."""
    os.environ["TMPDIR"] = folder
    tempfile.tempdir = folder
