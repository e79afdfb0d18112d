"""Run an FMU in a child process, so a crash, a hang or a hostile act in its native code cannot take
the harness down, stall it or outlive it.

:class:`IsolatedPlant` has the interface of :class:`cosim.plant.FmuPlant`; every trial is one
request over a socket to a child process (:mod:`cosim.fmu.child`) that holds the real plant.  It is
the default for FMUs not built by this project (``[plant] isolate = "auto"``); the cost is a process
start per plant (about a second, importing numpy and fmpy) and a copy of the trial's arrays through
the socket (milliseconds).

What the parent guarantees, whatever the FMU does:

- **A watchdog.**  Every request has a wall-clock limit, and the parent waits for the answer in a
  loop of short ``poll``s, so it notices a dead child, Ctrl-C and SIGTERM at once.  The limit of a
  trial is ``[plant] timeout`` when the recipe gives one; otherwise :func:`trial_limit`: 60 s for
  the first trial, then ``max(10 s, 20 × the first trial's wall time)`` — a trial of a fixed-step
  plant costs about the same every time, so twenty times the first one is a hang, not a slow
  trial, and the 10 s floor absorbs a loaded machine's noise on short trials.  Opening the FMU
  (extracting, loading, instantiating) has the same limit as a trial (``timeout``, else 60 s); the
  child's own Python start (numpy, fmpy: before any FMU code runs) has :data:`STARTUP_LIMIT`.  A
  request past its limit ends the child and raises :class:`~cosim.errors.FmuFailure` naming the
  limit and the FMU's last log line.
- **No process left behind.**  The child is started in a session of its own, so its process group
  holds it and everything the FMU forks; on a timeout, a crash, Ctrl-C or close the parent sends
  SIGKILL to the whole group (which also ends a child that stopped itself with SIGSTOP).  When the
  parent dies, even by SIGKILL, the child's guardian (:func:`cosim.fmu.child._guardian`) sees the
  lifeline pipe close and kills the group, and the kernel kills the child itself
  (``PR_SET_PDEATHSIG``, armed only when the plant is opened from the main thread: the kernel's
  notice fires when the *thread* that started the child ends, and a Dask worker's task thread may
  end while its cached plant lives on — the guardian alone covers those).
- **One line.**  The child's stdout and stderr go to a pipe the parent drains (the last lines are
  kept in :attr:`IsolatedPlant.output`), never to the terminal: a traceback of the child, an FMU's
  printf or a closed descriptor cannot break the one-line rule.  Failures come back over the socket
  or as the child's exit status.
- **A bounded log.**  The child keeps the first and last 100 log lines of each trial
  (:mod:`cosim.fmu.log`), mirrored into a fixed-size memory-mapped file that the parent reads after a
  crash or hang.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings
from collections import deque
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from . import child as _child
from .. import scratch
from ..errors import FmuFailure, PlantError
from .log import read_ring
from ..watchdog import kill_group

#: the child's Python start, before any FMU code runs (importing numpy, scipy and fmpy; seconds on a
#: loaded machine, so a minute is a broken interpreter, not a slow one)
STARTUP_LIMIT = 60.0
#: the limit of opening the FMU and of the first trial when ``[plant] timeout`` is not given
FIRST_LIMIT = 60.0
#: a derived trial limit is never below this (see :func:`trial_limit`)
FLOOR = 10.0
#: a derived trial limit is this multiple of the first trial's wall time
FACTOR = 20.0
#: how long a closing child may take to free its FMU before its group is killed
CLOSE_GRACE = 2.0
#: lines of the child's stdout/stderr kept for messages
OUTPUT_LINES = 50

_BOOT = "from cosim.fmu.child import main; main()"


def trial_limit(timeout: float | None, first_trial: float | None) -> float:
    """The wall-clock limit of the next trial, in seconds.

    ``timeout`` (``[plant] timeout``) when given; else :data:`FIRST_LIMIT` until a first trial has
    been timed, then ``max(FLOOR, FACTOR * first_trial)``."""
    if timeout is not None:
        return float(timeout)
    if first_trial is None:
        return FIRST_LIMIT
    return max(FLOOR, FACTOR * first_trial)


class _Output:
    """Drains the child's stdout and stderr (one pipe) in a thread, keeping the last lines."""

    def __init__(self, stream):
        self.lines: deque = deque(maxlen=OUTPUT_LINES)
        self.count = 0
        self._stream = stream
        self._thread = threading.Thread(target=self._drain, name="cosim-isolated-output", daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        try:
            for raw in iter(lambda: self._stream.readline(65536), b""):   # bounded: a line without end
                self.count += 1
                self.lines.append(raw[:1000].decode("utf-8", "replace").rstrip())
        except (OSError, ValueError):
            pass

    def close(self) -> None:
        self._thread.join(timeout=1.0)
        try:
            self._stream.close()
        except OSError:
            pass


class IsolatedPlant:
    """An :class:`~cosim.plant.FmuPlant` living in a child process (same constructor arguments).

    Parameters
    ----------
    timeout : float, optional
        Wall-clock limit in seconds of opening the FMU and of each trial (``[plant] timeout``);
        default: derived, see :func:`trial_limit`.
    **kwargs
        Those of :class:`~cosim.plant.FmuPlant`.
    """

    def __init__(self, *, timeout: float | None = None, **kwargs):
        self._label = kwargs.get("label") or Path(str(kwargs.get("fmu"))).name
        self.timeout = None if timeout is None else float(timeout)
        self.first_trial_seconds: float | None = None
        self.log: list = []
        self._closed = False
        # The parent owns the child's temporary folder (its FMU extraction and log), so nothing is left
        # behind when the child dies without cleaning up.
        self._workdir = scratch.make("cosim-isolated-")
        self._ring_path = os.path.join(self._workdir, "fmu.log")
        ours, theirs = socket.socketpair()
        life_read, self._lifeline = os.pipe()
        package_parent = str(Path(__file__).resolve().parent.parent)
        env = {**os.environ, "TMPDIR": self._workdir,
               "PYTHONPATH": os.pathsep.join([package_parent, *filter(None, [os.environ.get("PYTHONPATH")])])}
        try:
            self._process = subprocess.Popen(
                [sys.executable, "-c", _BOOT, str(theirs.fileno()), str(life_read), str(os.getpid()),
                 "1" if threading.current_thread() is threading.main_thread() else "0"],
                pass_fds=(theirs.fileno(), life_read), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT, start_new_session=True, env=env, cwd=os.getcwd())
        except OSError as exc:
            os.close(self._lifeline)
            ours.close()
            scratch.remove(self._workdir)
            raise PlantError(f"{self._label}: cannot start the process to isolate the FMU in: {exc}") from None
        finally:
            theirs.close()
            os.close(life_read)
        self._conn = Connection(ours.detach())
        self.output = _Output(self._process.stdout)
        try:
            self._conn.send(("open", kwargs, self._ring_path))
            self._wait(STARTUP_LIMIT, "starting Python for it", "the child's start-up limit")
            limit = trial_limit(self.timeout, None)
            reply = self._wait(limit, "opening it (extracting, loading and instantiating the FMU)",
                               self._limit_source(limit))
        except BaseException:
            self._kill()
            raise
        if reply[0] == "error":
            self._kill()
            raise (FmuFailure if reply[2] == "FmuFailure" else PlantError)(reply[1])
        for name, value in reply[1].items():
            setattr(self, name, value)
        for text in getattr(self, "step_warnings", ()):   # warned in the child, whose stderr no one reads
            warnings.warn(text, stacklevel=3)
        self.native = True

    # -- what FmuPlant offers ----------------------------------------------------------------

    @property
    def n_inputs(self) -> int:
        return len(self.input_names)

    @property
    def pid(self) -> int:
        """The child's process id (also its process group's)."""
        return self._process.pid

    def time_vector(self, n_samples: int, t0: float | None = None) -> np.ndarray:
        t0 = self.start_time if t0 is None else t0
        return t0 + np.arange(n_samples) * self.step

    def set_parameters(self, values) -> None:
        limit = trial_limit(self.timeout, None)
        self.parameters = self._request(("parameters", dict(values)), limit, "setting parameters")

    def next_limit(self) -> float:
        """The wall-clock limit of the next trial (see :func:`trial_limit`)."""
        return trial_limit(self.timeout, self.first_trial_seconds)

    def run_trial(self, u, t0: float | None = None, feedback=None):
        if feedback is not None:
            raise PlantError(f"{self.label}: a learner that acts inside the trial cannot drive an FMU isolated in a "
                             "child process, sample by sample: set [plant] isolate = \"never\" for this FMU")
        limit = self.next_limit()
        started = time.monotonic()
        trial = self._request(("run", np.asarray(u, dtype=float), t0), limit, "the trial")
        if self.first_trial_seconds is None:
            self.first_trial_seconds = time.monotonic() - started
        return trial

    def close(self) -> None:
        if self._closed:
            return
        try:
            if self._process.poll() is None:
                try:
                    self._conn.send(("close",))
                    self._wait(CLOSE_GRACE, "closing", "the close limit", quiet=True)
                except (PlantError, OSError):
                    pass
                try:
                    self._process.wait(timeout=CLOSE_GRACE)
                except subprocess.TimeoutExpired:
                    pass
        finally:
            self._kill()

    def _kill(self) -> None:
        """SIGKILL the child's whole process group (the FMU's forks too), reap it, free everything."""
        if self._closed:
            return
        self._closed = True
        kill_group(self._process.pid)       # the group's id is the child's pid: it leads its own session
        try:
            self._process.wait(timeout=5)
        except subprocess.TimeoutExpired:   # a process in uninterruptible sleep: the kernel will reap it
            pass
        kill_group(self._process.pid)       # anything the group forked meanwhile
        try:
            os.close(self._lifeline)
        except OSError:
            pass
        self._conn.close()
        if not sys.is_finalizing():
            # at interpreter exit the drain thread may hold the pipe's lock: closing it then is a fatal error
            self.output.close()
        scratch.remove(self._workdir)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self._kill()
        except Exception:
            pass

    # -- the socket ----------------------------------------------------------------------------

    def _limit_source(self, limit: float) -> str:
        if self.timeout is not None:
            return f"[plant] timeout = {self.timeout:g}"
        if self.first_trial_seconds is None:
            return f"the default limit of a first trial, {FIRST_LIMIT:g} s; set [plant] timeout to change it"
        return (f"{FACTOR:g}x the first trial's {self.first_trial_seconds:.3g} s, at least {FLOOR:g} s; "
                "set [plant] timeout to change it")

    def _request(self, message, limit: float, what: str):
        if self._closed:
            raise FmuFailure(f"{self._label}: the FMU's process has ended; the plant cannot run anything more")
        try:
            self._conn.send(message)
        except OSError:
            raise self._died(f"before {what}") from None
        reply = self._wait(limit, what, self._limit_source(limit))
        if len(reply) > 2 and isinstance(reply[2], list):
            self.log = reply[2]
        if reply[0] == "error":
            raise (FmuFailure if reply[-1] == "FmuFailure" else PlantError)(reply[1])
        return reply[1]

    def _wait(self, limit: float, what: str, source: str, quiet: bool = False):
        """The child's next reply, within ``limit`` seconds.

        Polls in slices of 0.1 s: a reply is taken the moment it arrives, a dead child is noticed
        within a slice (the FMU's forks may hold the socket open, so end of file cannot be relied
        on), and Ctrl-C or SIGTERM interrupts the poll at once — the group is killed on the way out."""
        deadline = time.monotonic() + limit
        try:
            while True:
                if self._conn.poll(max(0.0, min(0.1, deadline - time.monotonic()))):
                    return self._conn.recv()
                if self._process.poll() is not None:
                    if self._conn.poll(0):
                        return self._conn.recv()
                    raise self._died(f"during {what}")
                if time.monotonic() >= deadline:
                    raise self._hung(limit, what, source)
        except (EOFError, OSError):
            raise self._died(f"during {what}") from None
        except PlantError:
            raise
        except BaseException:   # KeyboardInterrupt, Terminated: no FMU outlives the run
            self._kill()
            raise

    def _last_line(self) -> str:
        count, lines = read_ring(self._ring_path)
        if lines:
            text = lines[-1][1]
            more = f" (line {count:,} of the trial)".replace(",", " ") if count > len(lines) else ""
            return f"; its last log line: {text}{more}"
        if self.output.lines:
            return f"; its last output: {self.output.lines[-1]}"
        return ""

    def _hung(self, limit: float, what: str, source: str) -> FmuFailure:
        last = self._last_line()
        self._kill()
        return FmuFailure(f"{self._label}: the FMU did not finish {what} within {limit:g} s ({source}), so its "
                          f"process was killed{last}")

    def _died(self, when: str) -> FmuFailure:
        # the connection broke or the child ended: give it a moment to exit, to say how it ended
        try:
            self._process.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            pass
        code = self._process.poll()
        last = self._last_line()
        self._kill()
        if code is None or code == _child.EXIT_LOST:
            return FmuFailure(f"{self._label}: the FMU broke its process's connection to cosim {when} (did it close "
                              f"file descriptors it does not own?){last}; it ran isolated, so the harness and the "
                              "trials already done are intact")
        if code < 0:
            try:
                how = f"killed by {signal.Signals(-code).name}"
            except ValueError:
                how = f"killed by signal {-code}"
        else:
            how = f"exited with code {code}"
        return FmuFailure(f"{self._label}: the FMU's process {how} {when} — the FMU crashed in its native code"
                          f"{last}; it ran isolated, so the harness and the trials already done are intact")
