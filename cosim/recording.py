"""A run's rerun recording, written by a process of its own, watched like an isolated FMU.

Importing rerun costs a third to half a second of CPU (its bindings are a 230 MB library), and
encoding a trial costs milliseconds; a ``two_mass`` trial costs less.  Done in the run's own process,
the recording was the largest part of a short run.  So :class:`RecordingProcess` hands the
trials to a child process (``python -m cosim.recording``) that imports rerun and writes the ``.rrd``
with :class:`cosim.log.RerunLog`, on another core.  :func:`prestart` starts that child as soon as
the recipe says a recording is wanted, before the run's own imports, so that rerun is loaded by the
time the first trial arrives.

The recording is a view of the results, never a part of them, so the child can cost the run nothing
but the view, whatever it does (stops, hangs, dies, answers garbage):

- **The run never waits for it.**  A trial is pickled at once and queued; a feeder thread writes it to
  a non-blocking socket.  The queue holds at most :data:`BACKLOG_BYTES`; when it is full the run
  waits only while the child is seen reading (at most :data:`FULL_WAIT` s without a byte read) and
  never while a Ctrl-C or SIGTERM is pending (:func:`cosim.watchdog.stop_pending`).  A child that
  has had data waiting for :data:`STALL_LIMIT` s (:data:`STARTUP_LIMIT` before it has imported rerun)
  without reading any, or that falls behind by more than the queue holds, is killed, and the run goes
  on without it.  At the run's end the child has :data:`FINISH_BASE` s plus one second per
  :data:`FINISH_RATE` bytes still queued to finish its file; a run stopped by Ctrl-C or SIGTERM gives
  it :data:`STOP_FINISH` s, so the stop still ends the run within 2 s.  Past its deadline the child
  is killed.
- **It outlives nothing.**  It leads a session and process group of its own (a terminal's Ctrl-C does
  not reach it: the run decides when it closes); killing it is SIGKILL to that group, which ends a
  stopped child too.  When the run's process dies, even by ``kill -9``, the child's guardian
  (:func:`cosim.fmu.child._guardian`, the isolated FMU's) sees its lifeline pipe close and kills the
  group, and the kernel kills the child itself (``PR_SET_PDEATHSIG``, which also covers a child
  stopped before its guardian was forked).  The kernel's notice fires when the *thread* that started
  the child ends; that is armed all the same, unlike an isolated FMU's: a recording lives within the
  call that started it, and a spare whose thread ended is found dead and replaced by :func:`_take`.
- **The file keeps what was flushed.**  The child flushes the recording to disk after every batch of
  trials and whenever the run has sent nothing for :data:`IDLE_FLUSH` s, and tells the run how many
  trials the file holds; a killed child leaves a file without its footer, which rerun's reader
  (``rerun.chunk.RrdReader``, ``rerun rrd print``) reads up to its last complete message.
- **Nothing from it is unpickled.**  The run's messages to the child are pickled (the run is the
  trusted side, and the child is ours); the child's replies are frames of a fixed format
  (:func:`_frame`): a small JSON object, or a sweep's PNG, each with a size cap, checked before use.
  Anything else is a broken child, killed with the same one warning.  Its stdout and stderr go to a
  pipe the run drains (the last lines name a death), never to the terminal.
- **It opens no run-folder path by name** when given a descriptor: ``RecordingProcess(fd=...)`` and
  ``SweepOutputs.finish(fd=...)`` pass one (from :meth:`cosim.folders.Folder.open_for_child`) over the
  socket (``SCM_RIGHTS``: the child may have been started before the folder existed), and rerun
  writes through ``/proc/self/fd/N``, the same inode.  A sweep's PNG comes back as bytes, which the
  sweep writes itself.

A failure reaches the run as :class:`RecordingFailed` (a ``RuntimeError``) at its next call; the run
turns it into one warning line and goes on.

``COSIM_TEST_RECORDER`` (tests only; see :func:`_test_hook`) makes the child misbehave on purpose.
"""

from __future__ import annotations

import atexit
import collections
import json
import os
import pickle
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import typing

if typing.TYPE_CHECKING:
    import numpy as np


#: bytes of pickled trials the run may be ahead of the recording process: enough that a run of short
#: trials never waits for the child's import of rerun, bounded so that a run of long ones never holds
#: a backlog of them in memory (one message is always let through, however large)
BACKLOG_BYTES = 64 << 20
#: seconds the child may take to start and import rerun before it must read (a loaded machine's
#: import takes seconds; half a minute is a broken or stopped child)
STARTUP_LIMIT = 30.0
#: seconds a started child may leave data waiting without reading a byte: encoding a batch of trials
#: takes well under a second, so this is a stopped or hung child
STALL_LIMIT = 10.0
#: seconds the run waits, with its queue full, for a child that reads nothing before dropping it: a
#: child busy writing a batch reads nothing for a moment, one stopped for this long reads nothing at all
#: (it stopped before the queue filled, or this wait would not happen: the run waits once at most)
FULL_WAIT = 2.0
#: a closing child has FINISH_BASE s, plus a second per FINISH_RATE bytes still queued, to finish
FINISH_BASE = 5.0
FINISH_RATE = 16 << 20
#: seconds a run stopped by Ctrl-C or SIGTERM gives the child to finish (the stop ends within 2 s)
STOP_FINISH = 1.0
#: seconds without a message after which the child flushes the trials it holds to the file
IDLE_FLUSH = 1.0
#: caps of the child's replies: a JSON object, a sweep's PNG, a line of its output
JSON_LIMIT = 4096
PNG_LIMIT = 32 << 20
_LINE_LIMIT = 300

_MAGIC = b"CR"
_HEADER = struct.Struct(">2scI")        # magic, kind (b"j" JSON, b"p" PNG), payload length
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_REPLIES = {"ready", "flushed", "done", "error"}
_SEND_CHUNK = 1 << 18

_spare: _Child | None = None


class RecordingFailed(RuntimeError):
    """The recording process failed or was dropped; ``reason`` says why, in words for a warning."""

    def __init__(self, reason: str):
        super().__init__(f"rerun logging failed: {reason}")
        self.reason = reason


# --- the parent's side ----------------------------------------------------------------------------


class _Child:
    """A started recording process: its Popen, the socket to it, the lifeline its guardian watches."""

    def __init__(self):
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        life_read, self.lifeline = os.pipe()
        output_read, output_write = os.pipe()
        try:
            # -P: the run's working directory is not put on the child's module path (a stray rerun.py
            # there must not be imported); PYTHONPATH, and so an uninstalled checkout, is still honoured
            self.proc = subprocess.Popen(
                [sys.executable, "-P", "-m", "cosim.recording", str(theirs.fileno()), str(life_read),
                 str(os.getpid()), "1"],
                pass_fds=(theirs.fileno(), life_read), stdin=subprocess.DEVNULL, stdout=output_write,
                stderr=output_write, start_new_session=True, close_fds=True)
        except BaseException:
            ours.close()
            os.close(self.lifeline)
            os.close(output_read)
            raise
        finally:
            theirs.close()
            os.close(life_read)
            os.close(output_write)
        ours.setblocking(False)
        self.sock = ours
        self.output = output_read
        self.killed = False

    @property
    def pid(self) -> int:
        """The child's process id, also its process group's."""
        return self.proc.pid

    def kill(self) -> None:
        """SIGKILL the child's process group (its guardian too) and reap it; free the descriptors."""
        from .watchdog import kill_group

        if not self.killed:
            self.killed = True
            kill_group(self.proc.pid)   # the group's id is the child's pid: it leads its own session
        try:
            self.proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:   # uninterruptible sleep: the kernel reaps it later
            pass

    def release(self) -> None:
        """Close the parent's ends (the lifeline last: its guardian then ends itself)."""
        if self.lifeline < 0:
            return
        for close in (self.sock.close, lambda: os.close(self.output), lambda: os.close(self.lifeline)):
            try:
                close()
            except OSError:
                pass
        self.output = self.lifeline = -1


def prestart() -> None:
    """Start the recording process now, so that it has imported rerun when the run needs it."""
    global _spare
    if _spare is None or _spare.proc.poll() is not None:
        _spare = _Child()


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


def _take() -> _Child:
    global _spare
    child, _spare = _spare, None
    if child is None or child.proc.poll() is not None:
        if child is not None:
            child.kill()
            child.release()
        child = _Child()
    return child


@atexit.register
def _drop_spare() -> None:
    """A prestarted child that no run took (the recipe failed its checks) ends with the process."""
    global _spare
    if _spare is not None:
        _spare.kill()
        _spare.release()
    _spare = None


class _Channel:
    """The run's end of a recording process: a bounded queue of pickled messages and a feeder thread
    that writes them to the child's socket, and a reader thread that checks the child's reply frames
    and drains its output.  Nothing here blocks the caller beyond the limits in the module's
    docstring."""

    def __init__(self, child: _Child):
        self.child = child
        self._items: collections.deque = collections.deque()
        self._held = 0                   # bytes queued or being written
        self._changed = threading.Condition()
        self._busy = False               # the feeder holds a message it has not written whole
        self._progress = time.monotonic()
        self.ended = False               # no more messages (the sentinel is queued)
        self._stopping = threading.Event()
        self.failure: str | None = None
        self.ready = False
        self.flushed = 0                 # trials the child says the file holds
        self.png: bytes | None = None
        self.finished = threading.Event()   # a final reply ("done", "error"), a failure or the child's end
        self._lines: collections.deque = collections.deque(maxlen=5)
        self._feeder = threading.Thread(target=self._feed, name="cosim-recording-feeder", daemon=True)
        self._reader = threading.Thread(target=self._read, name="cosim-recording-reader", daemon=True)
        self._feeder.start()
        self._reader.start()

    # -- the caller's side -----------------------------------------------------------------------

    @property
    def held(self) -> int:
        return self._held

    def send(self, message: tuple, fd: int | None = None) -> None:
        """Queue a message (and a descriptor to pass with it, closed here once passed).  Never raises:
        a child that failed or cannot keep up is killed, and :meth:`check` says so."""
        from .watchdog import stop_pending

        data = None if self.failure is not None else pickle.dumps(message, protocol=5)
        behind = None
        with self._changed:
            while data is not None and self.failure is None and (self._items or self._busy) \
                    and self._held + len(data) + 8 > BACKLOG_BYTES and not stop_pending():
                # full: wait while the child reads; a stop ends the run now, and the close that
                # follows has a deadline of its own
                idle = time.monotonic() - self._progress
                if idle > (FULL_WAIT if self.ready else STARTUP_LIMIT):
                    behind = idle
                    break
                self._changed.wait(0.05)
            if data is not None and behind is None and self.failure is None:
                self._items.append((struct.pack(">Q", len(data)) + data, fd))
                self._held += len(data) + 8
                self._changed.notify_all()
                fd = None
        if fd is not None:
            os.close(fd)
        if behind is not None:
            self.fail(f"the recording process fell more than {BACKLOG_BYTES >> 20} MiB of trials behind the run "
                      f"and read nothing for {behind:.1f} s (stopped or hung?), so it was killed")

    def check(self) -> None:
        """Raise :class:`RecordingFailed` if the child failed, or has left data waiting unread past
        its limit (which kills it)."""
        if self.failure is None and self._busy:
            idle = time.monotonic() - self._progress
            limit = STALL_LIMIT if self.ready else STARTUP_LIMIT
            if idle > limit:
                what = "the recording process" if self.ready else "the recording process, still starting,"
                self.fail(f"{what} read nothing for {idle:.1f} s (stopped or hung?), so it was killed")
        if self.failure is not None:
            raise RecordingFailed(self.failure)

    def end(self) -> None:
        """No more messages: the feeder ends once it has written the queued ones."""
        with self._changed:
            if not self.ended:
                self.ended = True
                self._items.append((None, None))
                self._changed.notify_all()

    def wait(self, limit: float, what: str) -> None:
        """Wait up to ``limit`` s for the child's final reply and its exit; kill it past that (and on
        Ctrl-C or SIGTERM while waiting).  Raises :class:`RecordingFailed` if it did not finish."""
        deadline = time.monotonic() + limit
        try:
            while not self.finished.wait(min(0.05, max(0.0, deadline - time.monotonic()))):
                if time.monotonic() >= deadline:
                    self.fail(f"the recording process did not finish {what} within {limit:.2g} s, so it was "
                              "killed")
                    break
            if self.failure is None:
                try:
                    self.child.proc.wait(timeout=max(0.1, min(2.0, deadline - time.monotonic())))
                except subprocess.TimeoutExpired:
                    self.fail(f"the recording process did not exit after finishing {what}, so it was killed")
        except BaseException:       # Ctrl-C, SIGTERM: no recording outlives the run
            self.abandon("abandoned")
            raise
        self.close()
        if self.failure is not None:
            raise RecordingFailed(self.failure)

    def fail(self, why: str) -> None:
        """Record the first failure, and kill the child."""
        if self.failure is None:
            self.failure = why
        self.abandon(why)

    def abandon(self, why: str = "abandoned") -> None:
        """Kill the child (if it still runs) and stop both threads; close descriptors not yet passed."""
        if self.failure is None:
            self.failure = why
        self.child.kill()
        self.close()

    def close(self) -> None:
        """Stop both threads, and free the child's descriptors once they have stopped (a descriptor
        closed under a thread could be reused by another file and read by it).  From one of the
        threads themselves, only stop them: the run's next call frees the rest."""
        self._stopping.set()
        self.finished.set()
        with self._changed:
            for _, fd in self._items:
                if fd is not None:
                    os.close(fd)
            self._items.clear()
            self._held = 0
            self._changed.notify_all()
        if threading.current_thread() in (self._feeder, self._reader):
            return
        self._feeder.join(timeout=1.0)
        self._reader.join(timeout=1.0)
        if self.child.proc.poll() is None:
            self.child.kill()
        if not (self._feeder.is_alive() or self._reader.is_alive()):
            self.child.release()

    # -- the feeder thread ------------------------------------------------------------------------

    def _feed(self) -> None:
        sock = self.child.sock
        while True:
            with self._changed:
                while not self._items and not self._stopping.is_set():
                    self._changed.wait()
                if self._stopping.is_set():
                    return
                data, fd = self._items.popleft()
                self._busy = data is not None
                self._progress = time.monotonic()
            if data is None:
                try:
                    sock.shutdown(socket.SHUT_WR)       # end of file: the child finishes with what it has
                except OSError:
                    pass
                return
            view = memoryview(data)
            try:
                while view and not self._stopping.is_set():
                    try:
                        _, writable, _ = select.select([], [sock], [], 0.1)
                    except (OSError, ValueError):
                        return
                    if not writable:
                        continue
                    try:
                        if fd is not None:
                            sent = socket.send_fds(sock, [view[:_SEND_CHUNK]], [fd])
                            os.close(fd)
                            fd = None
                        else:
                            sent = sock.send(view[:_SEND_CHUNK])
                    except (BlockingIOError, InterruptedError):
                        continue
                    except OSError:
                        return      # the child is gone: the reader says why
                    view = view[sent:]
                    self._progress = time.monotonic()
            finally:
                if fd is not None:
                    os.close(fd)
                with self._changed:
                    self._held -= len(data)
                    self._busy = False
                    self._progress = time.monotonic()
                    self._changed.notify_all()

    # -- the reader thread ------------------------------------------------------------------------

    def _read(self) -> None:
        sock, output = self.child.sock, self.child.output
        buffer = bytearray()
        partial = b""
        watched = [sock, output]
        try:
            while watched and not self._stopping.is_set():
                try:
                    ready, _, _ = select.select(watched, [], [], 0.1)
                except (OSError, ValueError):
                    break
                if output in ready:
                    try:
                        chunk = os.read(output, 65536)
                    except OSError:
                        chunk = b""
                    if not chunk:
                        watched.remove(output)
                    else:
                        *lines, partial = (partial + chunk).split(b"\n")
                        partial = partial[-_LINE_LIMIT:]
                        for line in lines:
                            if line.strip():
                                self._lines.append(_printable(line.decode("utf-8", "replace"), _LINE_LIMIT))
                if sock in ready:
                    try:
                        chunk = sock.recv(1 << 20)
                    except (BlockingIOError, InterruptedError):
                        continue
                    except OSError:
                        chunk = b""
                    if not chunk:
                        watched.remove(sock)
                        self._gone()
                        continue
                    buffer += chunk
                    if not self._frames(buffer):
                        return
        finally:
            if not self.finished.is_set() and self._stopping.is_set():
                self.finished.set()

    def _frames(self, buffer: bytearray) -> bool:
        """Take the complete frames off ``buffer``; False (and the child killed) at one that is not
        in the format of :func:`_frame`."""
        while len(buffer) >= _HEADER.size:
            magic, kind, size = _HEADER.unpack_from(buffer)
            limit = {b"j": JSON_LIMIT, b"p": PNG_LIMIT}.get(kind)
            if magic != _MAGIC or limit is None:
                self.fail("the recording process sent a reply that is not in cosim's format (it is ignored), so "
                          "it was killed")
                return False
            if size > limit:
                self.fail(f"the recording process sent a reply of {size} bytes, over the {limit}-byte limit (it is "
                          "ignored), so it was killed")
                return False
            if len(buffer) < _HEADER.size + size:
                return True
            payload = bytes(buffer[_HEADER.size:_HEADER.size + size])
            del buffer[:_HEADER.size + size]
            why = self._take(kind, payload)
            if why is not None:
                self.fail(f"the recording process sent {why} (it is ignored), so it was killed")
                return False
        return True

    def _take(self, kind: bytes, payload: bytes) -> str | None:
        """Act on one frame; a string says what is wrong with it."""
        if kind == b"p":
            if not payload.startswith(_PNG_SIGNATURE):
                return "an image that is not a PNG"
            self.png = payload
            return None
        try:
            reply = json.loads(payload.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            return "a reply that is not JSON"
        if not isinstance(reply, dict) or reply.get("reply") not in _REPLIES:
            return "a reply of an unknown kind"
        what = reply["reply"]
        if what == "ready":
            self.ready = True
        elif what == "flushed":
            trials = reply.get("trials")
            if isinstance(trials, bool) or not isinstance(trials, int) or trials < 0:
                return "a flushed-trials count that is not a whole number"
            self.flushed = trials
        elif what == "error":
            message = reply.get("message")
            if not isinstance(message, str):
                return "an error without a message"
            self.failure = self.failure or _printable(message, 500)
            self.finished.set()
        else:
            self.finished.set()
        return None

    def _gone(self) -> None:
        """The child closed its socket: it has ended, or is about to."""
        if self.finished.is_set():
            return
        try:
            code = self.child.proc.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            code = None
        if self.failure is None:
            how = "closed its connection" if code is None else (
                f"was killed by signal {-code}" if code < 0 else f"exited with code {code}")
            last = f" (its last output: {self._lines[-1]})" if self._lines else ""
            self.failure = f"the recording process {how} before it finished{last}"
        self.finished.set()
        if code is None:
            self.abandon(self.failure)


def _printable(text: str, limit: int) -> str:
    """``text`` as one line of at most ``limit`` characters that a terminal shows as it is: the
    child's words end up in a warning, and an escape sequence there would be the child's to use."""
    return "".join(c if c.isprintable() else "?" for c in " ".join(text.split()))[:limit]


class RecordingProcess:
    """:class:`cosim.log.RerunLog`'s calls, carried out by the recording process.

    Parameters are those of :class:`cosim.log.RerunLog`, and ``fd``: a descriptor open for writing
    the ``.rrd`` (it replaces ``path``; it is passed to the child and closed here).  ``log_trial``
    copies nothing and waits for nothing: the message is pickled at once (so the loop may reuse its
    arrays) and written to the child's socket by a thread.
    """

    def __init__(self, application: str, fd: int | None = None, **options):
        self._channel = _Channel(_take())
        self._closed = False
        if fd is not None:
            options["path"] = None
        self._channel.send(("open", application, options, fd is not None), fd=fd)   # a failure: said at the next call

    @property
    def pid(self) -> int:
        """The recording process's id (its process group's too)."""
        return self._channel.child.pid

    @property
    def flushed(self) -> int:
        """Trials the recording process says its file holds (flushed to disk)."""
        return self._channel.flushed

    def log_reference_signal(self, time: np.ndarray, r: np.ndarray, z_desired: np.ndarray | None = None) -> None:
        self._channel.send(("reference", time, r, z_desired))

    def log_trial(self, k: int, time: np.ndarray, signals: dict, metrics: dict, error_for_map: np.ndarray) -> None:
        self._channel.check()
        import numpy as np

        arrays = {name: v for name, v in signals.items() if isinstance(v, np.ndarray)}
        self._channel.send(("trial", k, time, arrays, dict(metrics), error_for_map))
        self._channel.check()

    def log_verdict(self, verdict: str, message: str, basis: dict) -> None:
        """The run's verdict (cosim.verdict), after its last trial: the recording's text document."""
        self._channel.check()
        self._channel.send(("verdict", verdict, message, dict(basis)))

    def end(self, stopped: bool = False) -> None:
        """Tell the child to close the file once it has the trials still queued, without waiting for
        either: the run writes its summary and plot meanwhile, then calls :meth:`close`.  A run
        ``stopped`` by Ctrl-C or SIGTERM has its recording closed without the heat map (drawn again
        when the run is resumed), so that the child is done in time."""
        if not self._channel.ended:
            self._channel.send(("close", stopped))
            self._channel.end()

    def close(self, stopped: bool = False) -> None:
        """:meth:`end`, then wait for the child to finish the file: :data:`FINISH_BASE` s plus a second
        per :data:`FINISH_RATE` bytes still queued, or :data:`STOP_FINISH` s when the run was
        ``stopped`` by Ctrl-C or SIGTERM.  Raises :class:`RecordingFailed` if it did not."""
        if self._closed:
            return
        self._closed = True
        self.end(stopped)
        limit = STOP_FINISH if stopped else FINISH_BASE + self._channel.held / FINISH_RATE
        self._channel.wait(limit, "its file")

    def abandon(self) -> None:
        """Give up on a failed recording: kill the child, send nothing more."""
        self._closed = True
        self._channel.abandon()


class PointLabel(typing.NamedTuple):
    """What a sweep's recording shows of a point (cosim.sweep.Point holds its whole recipe)."""

    index: int
    label: str


#: seconds a sweep's recording process has to draw sweep.rrd and sweep.png, plus a second per this
#: many rows of statistics
SWEEP_BASE = 30.0
SWEEP_ROWS_PER_SECOND = 20_000


class SweepOutputs:
    """A sweep's ``sweep.rrd`` (:func:`cosim.log.log_sweep`) and ``sweep.png``
    (:func:`cosim.results.sweep_png`), made by the recording process.  Started with the sweep, it
    imports rerun and Pillow while the runs run, so that the sweep's end waits only for the
    drawing itself."""

    def __init__(self):
        self._channel = _Channel(_take())
        self._channel.send(("expect_sweep",))      # a failure: said in finish

    def finish(self, path, application: str, points, stats: list[dict], title: str, fd: int | None = None) -> bytes:
        """Write the recording to ``path`` (or to the descriptor ``fd``, passed to the child and closed
        here) and return the plot's PNG bytes.  Raises :class:`RecordingFailed` with a one-line reason
        if it fails."""
        message = ("sweep", None if fd is not None else str(path), application,
                   [PointLabel(p.index, p.label) for p in points], stats, title)
        self._channel.send(message, fd=fd)
        self._channel.check()
        self._channel.end()
        self._channel.wait(SWEEP_BASE + len(stats) / SWEEP_ROWS_PER_SECOND, "sweep.rrd and sweep.png")
        if self._channel.png is None:
            raise RecordingFailed("the recording process finished without sending sweep.png")
        return self._channel.png

    def abandon(self) -> None:
        """The sweep ended without outputs (a failure, Ctrl-C): end the child."""
        self._channel.abandon()


# --- the child ------------------------------------------------------------------------------------


def _frame(kind: bytes, payload: bytes) -> bytes:
    """A reply to the run: ``b"CR"``, the kind (``b"j"`` a JSON object, ``b"p"`` a PNG), the payload's
    length (4 bytes, big-endian), the payload."""
    return _HEADER.pack(_MAGIC, kind, len(payload)) + payload


class _Link:
    """The child's end of the socket: length-prefixed pickles in (with descriptors passed alongside),
    frames out."""

    def __init__(self, fd: int):
        self.sock = socket.socket(fileno=fd)
        self.sock.setblocking(True)
        self._buffer = bytearray()
        self.fds: collections.deque = collections.deque()
        self.closed = False

    def _fill(self) -> bool:
        data, fds, _, _ = socket.recv_fds(self.sock, 1 << 18, 4)
        self.fds.extend(fds)
        if not data:
            self.closed = True
            return False
        self._buffer += data
        return True

    def pending(self, timeout: float) -> bool:
        """Whether a message is here or arrives within ``timeout`` s (end of file counts)."""
        if len(self._buffer) >= 8 or self.closed:
            return True
        ready, _, _ = select.select([self.sock], [], [], timeout)
        return bool(ready)

    def receive(self):
        """The next message, or None at end of file."""
        while len(self._buffer) < 8:
            if self.closed or not self._fill():
                return None
        (size,) = struct.unpack_from(">Q", self._buffer)
        while len(self._buffer) < 8 + size:
            if self.closed or not self._fill():
                return None
        message = pickle.loads(bytes(self._buffer[8:8 + size]))
        del self._buffer[:8 + size]
        return message

    def descriptor(self) -> int:
        """The next descriptor passed with a message (it arrives with the message's first bytes)."""
        if not self.fds:
            raise RuntimeError("the run said it passed a file descriptor, and none arrived")
        return self.fds.popleft()

    def say(self, reply: dict) -> None:
        self.send(_frame(b"j", json.dumps(reply).encode()))

    def send(self, data: bytes) -> None:
        try:
            self.sock.sendall(data)
        except OSError:     # the run's process is gone and no one reads the reply
            pass


def _test_hook(point: str, link: _Link | None = None) -> None:
    """Misbehave as ``COSIM_TEST_RECORDER`` says, for the tests: ``ACTION@POINT`` with ACTION one of
    ``hang`` (an endless loop), ``stop`` (SIGSTOP itself), ``die`` (SIGKILL itself), ``exit`` (exit
    code 3), ``garbage``, ``oversize``, ``badpng`` or ``pickle:PATH`` (a reply of that sort), and
    POINT ``start`` (before rerun's import), ``ready``, ``trial:K`` or ``close`` (the default).
    Unset, it costs a comparison."""
    hook = _HOOK
    if hook is None or hook[1] != point:
        return
    action = hook[0]
    if action == "hang":
        while True:
            pass
    elif action == "stop":
        os.kill(os.getpid(), signal.SIGSTOP)
    elif action == "die":
        os.kill(os.getpid(), signal.SIGKILL)
    elif action == "exit":
        os._exit(3)
    elif link is not None and action == "garbage":
        link.send(b"this is not a frame\n" * 10)
    elif link is not None and action == "oversize":
        link.send(_HEADER.pack(_MAGIC, b"j", JSON_LIMIT + 1) + b"{" * (JSON_LIMIT + 1))
    elif link is not None and action == "badpng":
        link.send(_frame(b"p", b"GIF89a" + b"\0" * 100))
    elif link is not None and action.startswith("pickle:"):
        # the old reply format, and one that would create a file if the run unpickled it
        payload = pickle.dumps(_Planted(action[len("pickle:"):]), protocol=5)
        link.send(payload)
        link.send(_frame(b"j", payload))


class _Planted:
    """Unpickled, creates the file at ``path`` (what a hostile reply could do to a run that loads it)."""

    def __init__(self, path: str):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def _parse_hook(value: str | None):
    if not value:
        return None
    action, _, point = value.partition("@")
    return action, point or "close"


_HOOK = None


def _serve(link: _Link) -> int:
    """Read messages until ``close`` or end of file; write the recording; reply on ``link``."""
    from .log import RerunLog

    log, flushed, overviews = None, 0, True
    try:
        while True:
            if log is not None and log.holds_unflushed() and not link.pending(IDLE_FLUSH):
                log.flush()     # the run is between trials: the file gets what arrived so far
                flushed = log.trials_flushed
                link.say({"reply": "flushed", "trials": flushed})
            message = link.receive()
            if message is None:
                break       # the run's process is gone or has closed: finish the file with what arrived
            kind, *args = message
            if kind == "open":
                application, options, passed = args
                if passed:
                    options["path"] = f"/proc/self/fd/{link.descriptor()}"
                log = RerunLog(application, background=False, **options)
            elif kind == "reference":
                log.log_reference_signal(*args)
            elif kind == "trial":
                _test_hook(f"trial:{args[0]}", link)
                log.log_trial(*args)
            elif kind == "verdict":
                log.log_verdict(*args)
            elif kind == "expect_sweep":    # loaded while the sweep's runs run, not after them
                from PIL import Image, ImageDraw, ImageFont  # noqa: F401

                from .log import log_sweep  # noqa: F401
                from .results import sweep_png  # noqa: F401
            elif kind == "sweep":       # a sweep's whole recording and plot in one message, and done
                from .log import log_sweep
                from .results import sweep_png

                path, application, points, stats, title = args
                if path is None:
                    path = f"/proc/self/fd/{link.descriptor()}"
                log_sweep(path, application, points, stats)
                png = sweep_png(points, stats, title)
                _test_hook("close", link)
                link.send(_frame(b"p", png))
                link.say({"reply": "done"})
                return 0
            elif kind == "close":
                overviews = not args[0]
                break
            if log is not None and log.trials_flushed != flushed:
                flushed = log.trials_flushed
                link.say({"reply": "flushed", "trials": flushed})
        _test_hook("close", link)
        if log is not None:
            log.close(overviews=overviews)
            link.say({"reply": "flushed", "trials": log.trials_flushed})
    except Exception as exc:  # noqa: BLE001 - said to the run in one line
        link.say({"reply": "error", "message": f"{type(exc).__name__}: {exc}"[:1000]})
        return 1
    link.say({"reply": "done"})
    return 0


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


def _main(argv: list[str]) -> int:
    global _HOOK
    sock_fd, lifeline, parent, arm = (int(x) for x in argv)
    from .fmu.child import _guardian
    from .watchdog import die_with_parent

    die_with_parent(parent, arm=bool(arm))
    _guardian(lifeline)         # forked before rerun starts its threads
    os.close(lifeline)
    # the run decides when this process stops (its own group, so a terminal's signals do not reach
    # it; a kill of the group's leader alone, by hand, must not cost the recording either)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _HOOK = _parse_hook(os.environ.get("COSIM_TEST_RECORDER"))
    sys.meta_path.insert(0, _WithoutPandas())
    link = _Link(sock_fd)
    _test_hook("start", link)
    try:
        import rerun  # noqa: F401  - loaded before the first message, while the run starts up
    except Exception:  # noqa: BLE001 - RerunLog meets the same failure and says it to the run
        pass
    _test_hook("ready", link)
    link.say({"reply": "ready"})
    return _serve(link)


def _exit(code: int) -> None:
    """End the process once its files are written and its reply sent: the exit handlers run (rerun's
    flushes its recordings), the interpreter's teardown does not.  Unloading rerun's modules took
    0.1 s, during which the run or sweep that waits for this process's end was kept waiting."""
    atexit._run_exitfuncs()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    _exit(_main(sys.argv[1:]))
