"""Processes and signals: what keeps a run stoppable and leaves no process behind.

- :class:`Terminated` is what SIGTERM raises in the main thread (a :class:`KeyboardInterrupt`, so
  every ``except KeyboardInterrupt`` that keeps completed trials treats both alike); the CLI answers
  it with exit code 143 instead of 130.
- :func:`die_with_parent` makes the calling process receive SIGKILL when its parent dies
  (Linux ``PR_SET_PDEATHSIG``; elsewhere a no-op), and exits at once if the parent is already gone
  (it may have died between the fork and this call, when nothing would signal it).
- :func:`stop_signals` is the CLI's context: SIGINT and SIGTERM raise in the main thread, and a
  watchdog thread woken through :func:`signal.set_wakeup_fd` ends the process with one line when
  the main thread does not get back to Python within :data:`GRACE` seconds of the signal — an
  in-process FMU stuck inside one FMI call (a ``doStep`` that never returns) cannot be unwound, and
  the C-level signal handler still writes the signal's number to the wakeup pipe while the main
  thread is stuck.  Completed trials are on disk already (each is written when it ends), so
  ``os._exit`` loses nothing of them.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import select
import signal
import sys
import threading
import time

#: seconds the main thread has to reach Python after SIGINT/SIGTERM before the watchdog exits for it
#: (a chunk of a native trial takes milliseconds; an in-process FMU call that takes longer is stuck).
GRACE = 1.5

_PR_SET_PDEATHSIG = 1


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C's KeyboardInterrupt."""


def die_with_parent(parent_pid: int | None = None, sig: int = signal.SIGKILL, arm: bool = True) -> None:
    """Have the kernel send ``sig`` to this process when its parent dies (Linux), and exit now if the
    parent (``parent_pid``, when given) is already gone.

    The kernel's notice is tied to the *thread* that forked this process: it fires when that thread
    ends, so start such children from a thread that lives as long as they should (the main thread,
    or the thread that runs the trials).  ``arm=False`` only checks that the parent is still there."""
    if arm and sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)   # orphaned before the notice was armed: nobody would ever stop us


def kill_group(pgid: int) -> None:
    """SIGKILL every process of the group ``pgid`` (a stopped one too); nothing if it is empty."""
    try:
        os.killpg(pgid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def _raise_terminated(signum, frame):
    raise Terminated()


_hard_exit_hooks: list = []


def at_hard_exit(hook) -> None:
    """Call ``hook()`` (from the watchdog thread) just before the watchdog ends the process with
    ``os._exit``: what must reach the disk first (a run's manifest).  A failing hook is ignored."""
    _hard_exit_hooks.append(hook)


def forget_hard_exit(hook) -> None:
    if hook in _hard_exit_hooks:
        _hard_exit_hooks.remove(hook)


#: what the watchdog prints when it has to end the process: ``describe(signum) -> one line``; the
#: CLI's ``run`` sets it to name the run folder and its completed trials.
describe = None


def _default_line(signum: int) -> str:
    return "cosim: terminated" if signum == signal.SIGTERM else "cosim: interrupted"


def exit_code(signum: int) -> int:
    return 143 if signum == signal.SIGTERM else 130


_deferring = 0
_deferred: type | None = None


def _stop(kind: type) -> None:
    global _deferred
    if _deferring:
        _deferred = _deferred or kind       # raised when the section ends
        return
    raise kind()


def stop_pending() -> bool:
    """Whether a Ctrl-C or SIGTERM is being held by :func:`deferred` (a wait inside such a section
    must end at once, or the stop waits for it)."""
    return _deferred is not None


@contextlib.contextmanager
def deferred():
    """Hold Ctrl-C and SIGTERM for a short section that must happen whole (a trial's file and its
    recording: both or neither), then raise them as :func:`stop_signals` would."""
    global _deferring, _deferred
    _deferring += 1
    try:
        yield
    finally:
        _deferring -= 1
        if not _deferring and _deferred is not None:
            kind, _deferred = _deferred, None
            raise kind()


@contextlib.contextmanager
def stop_signals():
    """SIGINT raises KeyboardInterrupt, SIGTERM raises :class:`Terminated`, and a watchdog thread
    ends the process (one line on stderr, exit 130 or 143) if the main thread stays in native code
    for more than :data:`GRACE` s after one of them.  Outside the main thread: does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    global describe
    handled = threading.Event()
    original_int = signal.getsignal(signal.SIGINT)
    original_term = signal.getsignal(signal.SIGTERM)

    def on_int(signum, frame):
        handled.set()
        _stop(KeyboardInterrupt)

    def on_term(signum, frame):
        handled.set()
        _stop(Terminated)

    read_fd, write_fd = os.pipe()
    os.set_blocking(read_fd, False)
    os.set_blocking(write_fd, False)
    stop_read, stop_write = os.pipe()
    watcher = threading.Thread(target=_watch, args=(read_fd, stop_read, handled), name="cosim-signal-watchdog",
                               daemon=True)
    previous_fd = signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    signal.signal(signal.SIGINT, on_int)
    signal.signal(signal.SIGTERM, on_term)
    watcher.start()
    saved_describe = describe
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, original_int)
        signal.signal(signal.SIGTERM, original_term)
        signal.set_wakeup_fd(previous_fd)
        os.write(stop_write, b"x")
        watcher.join(timeout=1.0)
        describe = saved_describe
        for fd in (read_fd, write_fd, stop_read, stop_write):
            os.close(fd)


def _watch(read_fd: int, stop_fd: int, handled: threading.Event) -> None:
    """The watchdog thread: wait for a signal's byte; give the main thread GRACE s to handle it."""
    while True:
        ready, _, _ = select.select([read_fd, stop_fd], [], [])
        if stop_fd in ready:
            return
        try:
            data = os.read(read_fd, 64)
        except BlockingIOError:
            continue
        numbers = [b for b in data if b in (signal.SIGINT, signal.SIGTERM)]
        if not numbers:
            continue
        # The main thread's handler may have run before this thread read the byte: the event is only
        # cleared once a signal is accounted for, never before.
        deadline = time.monotonic() + GRACE
        while not handled.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                signum = numbers[-1]
                for hook in list(_hard_exit_hooks):
                    try:
                        hook()
                    except Exception:   # noqa: BLE001 - the exit must happen whatever a hook does
                        pass
                try:
                    line = describe(signum) if describe is not None else _default_line(signum)
                except Exception:   # noqa: BLE001 - the line must come out whatever went wrong
                    line = _default_line(signum)
                os.write(2, (line.rstrip("\n") + " (the FMU did not return from native code; stopped hard)\n")
                         .encode("utf-8", "replace"))
                os._exit(exit_code(signum))
            ready, _, _ = select.select([stop_fd], [], [], min(left, 0.05))
            if ready:
                return
        handled.clear()
