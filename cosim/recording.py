"""A run's rerun recording, written by a process of its own.

Importing rerun costs a third to half a second of CPU (its bindings are a 230 MB library), and
encoding a trial costs milliseconds; a ``two_mass`` trial costs less.  Done in the run's own process,
the recording was the largest part of a short run.  So :class:`RecordingProcess` hands the
trials to a child process (``python -m cosim.recording``) that imports rerun and writes the ``.rrd``
with :class:`cosim.log.RerunLog`, on another core.  :func:`prestart` starts that child as soon as
the recipe says a recording is wanted, before the run's own imports, so that rerun is loaded by the
time the first trial arrives.

The child outlives nothing: it reads pickled messages from its stdin until ``close`` or end of file
(the run's process died or was ended), then finishes the file with what it has and exits.  It
ignores SIGINT and SIGTERM, which a terminal or ``kill`` sends to the whole process group, so that a
run stopped by Ctrl-C still leaves a complete recording of its completed trials.  A failure in the
child reaches the run as ``RuntimeError("rerun logging failed: ...")`` at its next call, as it did
when the logging ran in a thread.
"""

from __future__ import annotations

import atexit
import os
import pickle
import collections
import signal
import subprocess
import sys
import threading
import typing

if typing.TYPE_CHECKING:
    import numpy as np


#: bytes of pickled trials the run may be ahead of the recording process: enough that a run of short
#: trials never waits for the child's import of rerun, bounded so that a run of long ones never holds
#: a backlog of them in memory (one message is always let through, however large)
_BACKLOG_BYTES = 64 << 20
_FINISH_TIMEOUT = 120.0      # s the run waits for the child to write the last trials and close the file
_spare: subprocess.Popen | None = None


def _spawn() -> subprocess.Popen:
    # -P: the run's working directory is not put on the child's module path (a stray rerun.py there
    # must not be imported); PYTHONPATH, and so an uninstalled checkout, is still honoured
    return subprocess.Popen([sys.executable, "-P", "-m", "cosim.recording"], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, close_fds=True)


def prestart() -> None:
    """Start the recording process now, so that it has imported rerun when the run needs it."""
    global _spare
    if _spare is None or _spare.poll() is not None:
        _spare = _spawn()


def wanted(recipe_path) -> bool:
    """Whether the recipe file asks for a recording (``[log] rerun``, true by default), read from
    the TOML alone: the recipe's full checks import half of scipy, and the recording process should
    start before that.  A file that does not parse says False here and its error later."""
    import stat
    import tomllib

    try:
        # only a regular file of recipe size is read here: a FIFO would block this open forever, and
        # load_recipe refuses such paths with the proper message anyway
        fd = os.open(recipe_path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with open(fd, "rb") as f:
            info = os.fstat(f.fileno())
            if not stat.S_ISREG(info.st_mode) or info.st_size > 1 << 20:
                return False
            log = tomllib.load(f).get("log", {})
    except (OSError, ValueError):
        return False
    return not isinstance(log, dict) or log.get("rerun", True) is not False


def _take() -> subprocess.Popen:
    global _spare
    proc, _spare = _spare, None
    if proc is None or proc.poll() is not None:
        proc = _spawn()
    return proc


@atexit.register
def _drop_spare() -> None:
    """A prestarted child that no run took (the recipe failed its checks) ends with the process."""
    global _spare
    if _spare is not None and _spare.poll() is None:
        _spare.kill()
        _spare.wait()
    _spare = None


class _ByteQueue:
    """A FIFO of messages (bytes, or None to end) bounded by the bytes it holds, not their count."""

    def __init__(self, limit: int):
        self._items: collections.deque = collections.deque()
        self._held, self._limit = 0, limit
        self._changed = threading.Condition()

    def put(self, item: bytes | None, timeout: float | None = None) -> None:
        size = len(item) if item is not None else 0
        with self._changed:
            if not self._changed.wait_for(lambda: not self._items or self._held + size <= self._limit, timeout):
                raise TimeoutError
            self._items.append(item)
            self._held += size
            self._changed.notify_all()

    def get(self) -> bytes | None:
        with self._changed:
            self._changed.wait_for(lambda: bool(self._items))
            item = self._items.popleft()
            self._held -= len(item) if item is not None else 0
            self._changed.notify_all()
            return item


class RecordingProcess:
    """:class:`cosim.log.RerunLog`'s calls, carried out by the recording process.

    Parameters are those of :class:`cosim.log.RerunLog`.  ``log_trial`` copies nothing and waits for
    nothing: the message is pickled at once (so the loop may reuse its arrays) and written to the
    child's pipe by a thread, so a child still importing rerun never stalls the trials.
    """

    def __init__(self, application: str, **options):
        self._proc = _take()
        # Bounded in bytes: a run whose trials come faster than the child can encode them waits for it
        # rather than holding every trial in memory (and a Ctrl-C then waits for at most 64 MiB of
        # them); short trials still never wait for the child's import of rerun.
        self._queue = _ByteQueue(_BACKLOG_BYTES)
        self._failure: str | None = None
        self._ended = False
        self._thread = threading.Thread(target=self._pump, name="cosim-recording", daemon=True)
        self._thread.start()
        self._send(("open", application, options))

    def log_reference_signal(self, time: np.ndarray, r: np.ndarray, z_desired: np.ndarray | None = None) -> None:
        self._send(("reference", time, r, z_desired))

    def log_trial(self, k: int, time: np.ndarray, signals: dict, metrics: dict, error_for_map: np.ndarray) -> None:
        self._raise_failure()
        import numpy as np

        arrays = {name: v for name, v in signals.items() if isinstance(v, np.ndarray)}
        self._send(("trial", k, time, arrays, dict(metrics), error_for_map))

    def end(self) -> None:
        """Tell the child to close the file once it has the trials still queued, without waiting for
        either: the run writes its summary and plot meanwhile (a child still importing rerun reads
        its pipe only then), then calls :meth:`close`."""
        if self._ended:
            return
        self._ended = True
        self._send(("close",))
        self._queue.put(None)

    def close(self) -> None:
        """:meth:`end`, then wait for the child to have everything and finish the file (at most two
        minutes)."""
        self.end()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        try:
            self._proc.wait(timeout=_FINISH_TIMEOUT)    # its reply is a few bytes: the pipe cannot fill
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
            raise RuntimeError(f"rerun logging failed: the recording process did not finish within "
                               f"{_FINISH_TIMEOUT:g} s") from None
        reply = _reply(self._proc.stdout.read())
        self._proc.stdout.close()
        if reply is not None and reply[0] == "error":
            self._failure = reply[1]
        elif self._failure is None and self._proc.returncode != 0:
            self._failure = f"the recording process ended with exit code {self._proc.returncode}"
        self._raise_failure()

    def abandon(self) -> None:
        """Give up on a failed recording: end the child if it still runs, and send nothing more."""
        self._failure = self._failure or "abandoned"
        if self._proc.poll() is None:
            self._proc.kill()
        self._proc.wait()
        self._queue.put(None)

    def _send(self, message: tuple) -> None:
        if self._failure is None:
            try:
                self._queue.put(pickle.dumps(message, protocol=5), timeout=_FINISH_TIMEOUT)
            except TimeoutError:    # the child stopped reading: a hung recording must not hang the run
                self._failure = f"the recording process read nothing for {_FINISH_TIMEOUT:g} s"
                self._proc.kill()

    def _pump(self) -> None:
        pipe = self._proc.stdin
        while (data := self._queue.get()) is not None:
            if self._failure is not None:
                continue
            try:
                pipe.write(data)
                pipe.flush()
            except (BrokenPipeError, OSError):
                # the child died: what it said is read when the run next calls (or at close)
                self._failure = self._why_gone()
        try:
            pipe.close()
        except OSError:
            pass

    def _why_gone(self) -> str:
        try:
            out = self._proc.stdout.read()
        except OSError:
            out = b""
        reply = _reply(out)
        code = self._proc.wait()
        return reply[1] if reply is not None and reply[0] == "error" else \
            f"the recording process ended with exit code {code}"

    def _raise_failure(self) -> None:
        if self._failure is not None:
            failure, self._failure = self._failure, None
            raise RuntimeError(f"rerun logging failed: {failure}")


class PointLabel(typing.NamedTuple):
    """What a sweep's recording shows of a point (cosim.sweep.Point holds its whole recipe)."""

    index: int
    label: str


class SweepOutputs:
    """A sweep's ``sweep.rrd`` (:func:`cosim.log.log_sweep`) and ``sweep.png``
    (:func:`cosim.results.sweep_png`), made by the recording process.  Started with the sweep, it
    imports rerun and Pillow while the runs run, so that the sweep's end waits only for the
    drawing itself."""

    def __init__(self):
        self._proc = _take()
        try:
            self._proc.stdin.write(pickle.dumps(("expect_sweep",), protocol=5))
            self._proc.stdin.flush()
        except OSError:
            pass        # a child that is gone says so in finish

    def finish(self, path, application: str, points, stats: list[dict], title: str) -> bytes:
        """Write ``path`` (the recording) and return the plot's PNG bytes.  Raises RuntimeError with
        the child's one-line reason if it fails."""
        proc = self._proc
        message = ("sweep", path, application, [PointLabel(p.index, p.label) for p in points], stats, title)
        try:
            # the reply holds the PNG, more than a pipe buffers: read it while waiting for the child
            out, _ = proc.communicate(pickle.dumps(message, protocol=5), timeout=_FINISH_TIMEOUT)
        except (OSError, ValueError, subprocess.TimeoutExpired):
            proc.kill()
            out, _ = proc.communicate()
        reply = _reply(out)
        if reply is None or reply[0] != "ok":
            why = reply[1] if reply is not None else f"the recording process ended with exit code {proc.returncode}"
            raise RuntimeError(f"rerun logging failed: {why}")
        return reply[1]

    def abandon(self) -> None:
        """The sweep ended without outputs (a failure, Ctrl-C): end the child."""
        if self._proc.poll() is None:
            self._proc.kill()
        self._proc.wait()


def _reply(out: bytes | None):
    try:
        return pickle.loads(out) if out else None
    except Exception:  # noqa: BLE001 - a child that died mid-reply said nothing usable
        return None


# --- the child ------------------------------------------------------------------------------------


def _serve(source, sink) -> int:
    """Read messages until ``close`` or end of file; write the recording; reply on ``sink``."""
    from .log import RerunLog

    log, reply = None, ("ok",)
    try:
        while True:
            try:
                message = pickle.load(source)
            except EOFError:
                break       # the run's process is gone: finish the file with what arrived
            kind, *args = message
            if kind == "open":
                application, options = args
                log = RerunLog(application, background=False, **options)
            elif kind == "reference":
                log.log_reference_signal(*args)
            elif kind == "trial":
                log.log_trial(*args)
            elif kind == "expect_sweep":    # loaded while the sweep's runs run, not after them
                from PIL import Image, ImageDraw, ImageFont  # noqa: F401

                from .log import log_sweep  # noqa: F401
                from .results import sweep_png  # noqa: F401
            elif kind == "sweep":       # a sweep's whole recording and plot in one message, and done
                from .log import log_sweep
                from .results import sweep_png

                path, application, points, stats, title = args
                log_sweep(path, application, points, stats)
                reply = ("ok", sweep_png(points, stats, title))
                break
            elif kind == "close":
                break
        if log is not None:
            log.close()
    except Exception as exc:  # noqa: BLE001 - said to the run in one line
        return _say(sink, ("error", f"{type(exc).__name__}: {exc}"), 1)
    return _say(sink, reply, 0)


def _say(sink, reply: tuple, code: int) -> int:
    try:
        pickle.dump(reply, sink)
        sink.flush()
    except OSError:     # the run's process is gone and no one reads the reply
        pass
    return code


class _WithoutPandas:
    """An import hook that says pandas is not installed.  pyarrow imports pandas (0.17 s of CPU, a
    third of this process's start) on its first conversion of a Python or NumPy value, only to ask
    whether the value is a pandas object; rerun's logging converts every value that way, and this
    process holds nothing but NumPy arrays and numbers.  Without pandas, pyarrow says "no"."""

    @staticmethod
    def find_spec(name, path=None, target=None):
        if name == "pandas" or name.startswith("pandas."):
            raise ModuleNotFoundError(f"No module named {name!r} (the recording process does without it)",
                                      name=name)
        return None


def _main() -> int:
    # Ctrl-C and kill reach the whole process group; the run decides when to stop, and closes the
    # pipe, after which this process writes what it has and exits
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    sys.meta_path.insert(0, _WithoutPandas())
    try:
        import rerun  # noqa: F401  - loaded before the first message, while the run starts up
    except Exception:  # noqa: BLE001 - RerunLog meets the same failure and says it to the run
        pass

    source, sink = sys.stdin.buffer, sys.stdout.buffer
    # nothing but the reply goes to stdout: a stray print (rerun's, or ours) would garble it
    sys.stdout = sys.stderr
    return _serve(source, sink)


def _exit(code: int) -> None:
    """End the process once its files are written and its reply sent: the exit handlers run (rerun's
    flushes its recordings), the interpreter's teardown does not.  Unloading rerun's modules took
    0.1 s, during which the run or sweep that waits for this process's end was kept waiting."""
    atexit._run_exitfuncs()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    _exit(_main())
