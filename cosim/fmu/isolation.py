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
- **Nothing it sends can run code.**  Requests and replies are frames of :mod:`cosim.fmu.wire`
  (never pickles), and every reply is checked against what was asked before it is used: a trial's
  outputs are exactly ``N x len(recorded_names)`` float64 values (the time grid and the inputs are
  the parent's own), the opened plant's description is type- and size-checked field by field, text
  is one capped line.  A malformed, oversized or unexpected message kills the child: one
  FmuFailure line.
- **A sandbox.**  The child enters :mod:`cosim.fmu.sandbox` (namespaces, a filesystem view of its
  own, Landlock, seccomp, rlimits, a minimal environment) before any FMU code runs, and reports the
  level it got (:attr:`IsolatedPlant.sandbox`); ``[plant] sandbox = "require"`` refuses below full.
- **A bounded log.**  The child keeps the first and last 100 log lines of each trial
  (:mod:`cosim.fmu.log`), mirrored into a fixed-size memory-mapped file that the parent reads after a
  crash or hang.

:class:`SystemHost` gives the isolated components of a system of FMUs one such child between them
(:mod:`cosim.fmu.host_child`), with every guarantee above for the child as a whole: a crash or hang
of one component kills the group, the others with it, and ends the run; :class:`HostedPlant` is a
component's isolated-plant interface over the shared socket.
"""

from __future__ import annotations

import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings
from collections import deque
from pathlib import Path

import numpy as np

from . import child as _child
from .. import scratch
from . import sandbox as _sandbox
from . import wire
from ..errors import FmuFailure, PlantError
from .log import HEAD, TAIL, read_ring
from .stepping import TrialStepping
from .variables import Var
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
#: the bytes the opened plant's description (or a parameter table) may take in its reply
OPEN_BOUND = 64 << 20
#: variables an FMU may declare, for the checks of its opened description
MAX_VARIABLES = 1_000_000


def _child_environment(workdir: str) -> dict:
    """What the child needs of an environment, and nothing else of cosim's (no inherited secrets):
    ``[plant] env`` adds to it (:meth:`cosim.fmu.sandbox.Policy.child_environment`)."""
    from . import build as fmu_build

    package_parent = str(Path(__file__).resolve().parent.parent)
    env = {"PATH": os.environ.get("PATH", "/usr/local/bin:/usr/bin:/bin"), "LANG": "C.UTF-8",
           "HOME": os.path.join(workdir, "tmp"), "TMPDIR": workdir, "PYTHONNOUSERSITE": "1",
           "PYTHONDONTWRITEBYTECODE": "1", "COSIM_CACHE_DIR": str(fmu_build.cache_root()),
           "PYTHONPATH": os.pathsep.join([package_parent, *filter(None, [os.environ.get("PYTHONPATH")])])}
    for name in ("CC", "LD_LIBRARY_PATH", "VIRTUAL_ENV", "PYTHONHOME"):   # how this Python and compiler run
        if name in os.environ:
            env[name] = os.environ[name]
    return env


def _checked_sandbox(value, policy) -> dict:
    """The child's report of its sandbox (sent before any FMU code ran), checked and levelled."""
    if not isinstance(value, dict) or len(value) > 16 or not all(
            isinstance(k, str) and isinstance(v, str) and len(k) < 40 and len(v) < 1000 for k, v in value.items()):
        raise wire.ProtocolError("a sandbox report that is not a table of layers")
    layers = {wire.clean_text(k, 40): wire.clean_text(v, 1000) for k, v in value.items()}
    level, missing = _sandbox.level(layers)
    return {"level": level, "mode": policy.mode, "layers": layers, "missing": missing}


def _checked_log(value) -> list:
    """A reply's log lines, checked: at most the head, a marker and the tail of :mod:`cosim.fmu.log`, each
    ``(status, category, message)`` with its texts cleaned."""
    if not isinstance(value, list) or len(value) > HEAD + TAIL + 1:
        raise wire.ProtocolError(f"a log that is not a list of at most {HEAD + TAIL + 1} lines")
    lines = []
    for line in value:
        if not (isinstance(line, list) and len(line) == 3 and type(line[0]) is int and isinstance(line[1], str)
                and isinstance(line[2], str)):
            raise wire.ProtocolError("a log line that is not (status, category, message)")
        lines.append((line[0], wire.clean_text(line[1], 100), wire.clean_text(line[2])))
    return lines


class _Check:
    """Type and size checks of a value from the child; each failure a ProtocolError naming the field."""

    def __init__(self, value, what: str):
        if not isinstance(value, dict):
            raise wire.ProtocolError(f"{what} as a {type(value).__name__}, not a table")

    @staticmethod
    def text(value, field: str, cap: int = 4096) -> str:
        if not isinstance(value, str) or len(value) > cap:
            raise wire.ProtocolError(f"{field}: expected a text of at most {cap} characters")
        return value

    def strings(self, value, field: str, count: int) -> list:
        if not isinstance(value, list) or len(value) > count:
            raise wire.ProtocolError(f"{field}: expected a list of at most {count} texts")
        return [self.text(v, field) for v in value]

    def mapping(self, value, field: str, count: int) -> dict:
        if not isinstance(value, dict) or len(value) > count:
            raise wire.ProtocolError(f"{field}: expected a table of at most {count} entries")
        for key in value:
            self.text(key, f"a name in {field}")
        return value

    @staticmethod
    def integer(value, field: str, low: int, high: int) -> int:
        if type(value) is not int or not low <= value <= high:
            raise wire.ProtocolError(f"{field}: expected an integer in [{low}, {high}]")
        return value

    @staticmethod
    def number(value, field: str, positive: bool = False) -> float:
        if type(value) not in (int, float) or not math.isfinite(value) or (positive and not value > 0):
            raise wire.ProtocolError(f"{field}: expected a finite number{' > 0' if positive else ''}, "
                                     f"got {wire.clean_text(repr(value), 40)}")
        return float(value)

    def parameter_value(self, value, name: str, depth: int = 0) -> None:
        if isinstance(value, (bool, int, float)) or (isinstance(value, np.ndarray) and depth < 4):
            return
        if isinstance(value, str):
            self.text(value, "a parameter's value", wire.MAX_TEXT)
            return
        if isinstance(value, list) and depth < 4:
            for v in value:
                self.parameter_value(v, name, depth + 1)
            return
        raise wire.ProtocolError(f"parameter {wire.clean_text(name, 80)!r} has a value that no parameter can have")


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
        if self._thread.is_alive():
            # a process the FMU left behind holds the pipe open (a setsid daemon, unsandboxed): closing the
            # stream under the reading thread would wait for its lock for ever; the thread is a daemon
            return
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
    sandbox : cosim.fmu.sandbox.Policy, optional
        ``[plant] sandbox``, ``env`` and ``allow_paths`` (default: ``auto``, nothing more allowed).
        What the sandbox got is :attr:`sandbox` (``{"level", "layers", "missing"}``).
    **kwargs
        Those of :class:`~cosim.plant.FmuPlant`.
    """

    #: seconds a wait for the child polls without sleeping before it blocks (see SystemHost)
    _spin = 0.0

    def __init__(self, *, timeout: float | None = None, sandbox: _sandbox.Policy | None = None, **kwargs):
        self._label = kwargs.get("label") or Path(str(kwargs.get("fmu"))).name
        self.timeout = None if timeout is None else float(timeout)
        self.first_trial_seconds: float | None = None
        self.log: list = []
        self._closed = False
        self.sandbox = {"level": "none", "layers": {}, "missing": ["the FMU's library was never loaded"]}
        self._start_child([str(kwargs.get("fmu"))], sandbox or _sandbox.Policy(), _BOOT, "the FMU")
        self._ring_path = os.path.join(self._workdir, "fmu.log")
        self.path = Path(str(kwargs["fmu"]))
        self.label = self._label
        self._asked = kwargs
        opening = {"plant": {**kwargs, "fmu": os.path.abspath(str(kwargs["fmu"]))}, "ring": self._ring_path}
        self._handshake(opening, "opening it (extracting, loading and instantiating the FMU)", self._take_opened)
        policy = self._policy
        for text in self.step_warnings:   # warned in the child, whose stderr no one reads
            warnings.warn(text, stacklevel=3)
        if self.sandbox["level"] != "full" and policy.mode == "auto":
            warnings.warn(f"cosim: {self._label}: {_sandbox.describe(self.sandbox)}", stacklevel=3)
        self.native = True
        self._column_cache, self._times = None, {}

    def _handshake(self, opening: dict, what: str, take) -> None:
        """Wait for the child's start, send it ``opening``, take its sandbox report and its answer
        (``take(reply)`` checks an opened description); any failure kills the child and raises."""
        try:
            self._wait(STARTUP_LIMIT, "starting Python for it", "the child's start-up limit", kinds=(wire.READY,))
            self._send(wire.OPEN, opening, STARTUP_LIMIT, "starting Python for it")
            limit = trial_limit(self.timeout, None)
            kind, reply = self._wait(limit, what, self._limit_source(limit), bound=OPEN_BOUND,
                                     kinds=(wire.SANDBOX, wire.ERROR))
            if kind == wire.SANDBOX:      # sent before the FMU's library was loaded: none of its code ran yet
                self.sandbox = _checked_sandbox(reply, self._policy)
                kind, reply = self._wait(limit, what, self._limit_source(limit), bound=OPEN_BOUND)
            error = self._error(reply) if kind == wire.ERROR else None
            if error is None:
                take(reply)
        except wire.ProtocolError as exc:
            raise self._garbled("opening it", exc) from None
        except BaseException:
            self._kill()
            raise
        if error is not None:
            self._kill()
            raise error

    def _start_child(self, fmus: list, policy, boot: str, what: str) -> None:
        """Start the child (``boot``: its ``python -c`` program) in a session of its own, sandboxed by
        ``policy`` with the ``fmus`` readable, and set up the socket, the lifeline and the output drain."""
        # The parent owns the child's temporary folder (its FMU extraction and log), so nothing is left
        # behind when the child dies without cleaning up.
        self._workdir = scratch.make("cosim-isolated-")
        ours, theirs = socket.socketpair()
        life_read, self._lifeline = os.pipe()
        self._policy = policy
        env = policy.child_environment(_child_environment(self._workdir))
        plan = _sandbox.child_plan(os.path.abspath(fmus[0]), self._workdir, policy)
        for other in fmus[1:]:           # a hosted system's other components, read-only like the first
            real = os.path.realpath(other)
            if real not in plan["read"]:
                plan["read"].append(real)
        if policy.mode != "off":
            from . import native

            native.library()      # built here if need be: the sandboxed child may load it, not build it
        try:
            self._process = subprocess.Popen(
                [sys.executable, "-c", boot, str(theirs.fileno()), str(life_read), str(os.getpid()),
                 "1" if threading.current_thread() is threading.main_thread() else "0", json.dumps(plan)],
                pass_fds=(theirs.fileno(), life_read), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT, start_new_session=True, env=env, cwd=self._workdir)
        except OSError as exc:
            os.close(self._lifeline)
            ours.close()
            scratch.remove(self._workdir)
            raise PlantError(f"{self._label}: cannot start the process to isolate {what} in: {exc}") from None
        finally:
            theirs.close()
            os.close(life_read)
        ours.setblocking(False)
        self._sock = ours
        self._frames = wire.FrameReader()
        self._poller = select.poll()
        self._poller.register(ours.fileno(), select.POLLIN)
        self.output = _Output(self._process.stdout)

    def _take_opened(self, reply) -> None:
        """Take the opened plant's description from the child's reply, every field checked (ProtocolError)."""
        need = _Check(reply, "the opened plant")
        variables = {}
        for name, fields in need.mapping(reply.get("variables"), "variables", MAX_VARIABLES).items():
            if not (isinstance(fields, list) and len(fields) == 6):
                raise wire.ProtocolError(f"variable {wire.clean_text(name, 80)!r} is not described by 6 fields")
            vr, vtype, causality, unit, dims, start = fields
            need.integer(vr, "a variable's value reference", 0, 2**32 - 1)
            need.text(vtype, "a variable's type")
            need.text(causality, "a variable's causality")
            if unit is not None:
                need.text(unit, "a variable's unit")
            if start is not None:
                need.text(start, "a variable's start value", wire.MAX_TEXT)
            if not isinstance(dims, list) or len(dims) > 32 or not all(
                    isinstance(d, list) and len(d) == 2 and all(x is None or (type(x) is int and 0 <= x < 2**32)
                                                                for x in d) for d in dims):
                raise wire.ProtocolError(f"variable {wire.clean_text(name, 80)!r} has malformed dimensions")
            variables[name] = Var(name, vr, vtype, causality, unit, tuple(tuple(d) for d in dims), start)
        self.variables = variables
        version = reply.get("fmi_version")
        if type(version) is not int or version not in (2, 3):
            raise wire.ProtocolError(f"FMI version {wire.clean_text(repr(version), 40)}")
        self.fmi_version = version

        def names(key, asked=None):
            got = need.strings(reply.get(key), key, 4 * len(variables) + 16)
            for name in got:
                if name not in variables and name.split("[", 1)[0] not in variables:
                    raise wire.ProtocolError(f"{key} names {wire.clean_text(name, 80)!r}, not a variable of the FMU")
            if asked is not None and list(asked) != got:
                raise wire.ProtocolError(f"{key} other than those asked for")
            return got
        self.input_names = names("input_names", self._asked.get("inputs"))
        self.measured_names = names("measured_names", self._asked.get("measured"))
        self.controlled_names = names("controlled_names", self._asked.get("controlled"))
        self.recorded_names = names("recorded_names")
        if not set(self.measured_names) | set(self.controlled_names) <= set(self.recorded_names):
            raise wire.ProtocolError("recorded_names without some of the measured or controlled outputs")
        self.step = need.number(reply.get("step"), "step", positive=True)
        asked_step = self._asked.get("step")
        if asked_step is not None and self.step != float(asked_step):
            raise wire.ProtocolError(f"step {self.step!r} where {float(asked_step)!r} was asked for")
        self.start_time = need.number(reply.get("start_time"), "start_time")
        self.parameters = self._checked_parameters(reply.get("parameters"))
        asked_units = dict(self._asked.get("units") or {})
        units = need.mapping(reply.get("units"), "units", len(asked_units))
        if set(units) != set(asked_units):
            raise wire.ProtocolError("units of other variables than those the recipe names")
        for name, entry in units.items():    # the recipe's unit, and whether the FMU declares it
            if not (isinstance(entry, dict) and entry.get("unit") == asked_units[name]
                    and type(entry.get("declared_by_fmu")) is bool and set(entry) <= {"unit", "declared_by_fmu", "note"}
                    and isinstance(entry.get("note", ""), str) and len(entry.get("note", "")) < 200):
                raise wire.ProtocolError(f"the unit of {wire.clean_text(name, 80)!r} other than the recipe's")
        self.units = units
        self.step_warnings = [wire.clean_text(t) for t in need.strings(reply.get("step_warnings"), "step_warnings", 16)]
        self.interface = reply.get("interface")   # [plant] interface, as the child chose it
        if self.interface not in ("co_simulation", "model_exchange") or \
                self._asked.get("interface") not in (None, "auto", self.interface):
            raise wire.ProtocolError(f"interface {wire.clean_text(repr(self.interface), 40)} other than asked for")

    def _checked_parameters(self, value) -> dict:
        need = _Check(value, "the parameters")
        got = need.mapping(value, "parameters", 4 * len(self.variables) + 16)
        for name, v in got.items():
            if name not in self.variables and name.split("[", 1)[0] not in self.variables:
                raise wire.ProtocolError(f"a parameter {wire.clean_text(name, 80)!r} that is not a variable of the FMU")
            need.parameter_value(v, name)
        return got

    # -- what FmuPlant offers ----------------------------------------------------------------

    # the input's check and the trial's assembly are FmuPlant's own, so both kinds give the same Trial
    _as_input = TrialStepping._as_input
    _trial = TrialStepping._trial
    _columns = TrialStepping._columns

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
        got = self._request("parameters", dict(values), limit, "setting parameters", bound=OPEN_BOUND)
        try:
            self.parameters = self._checked_parameters(got)
        except wire.ProtocolError as exc:
            raise self._garbled("setting parameters", exc) from None

    def next_limit(self) -> float:
        """The wall-clock limit of the next trial (see :func:`trial_limit`)."""
        return trial_limit(self.timeout, self.first_trial_seconds)

    def run_trial(self, u, t0: float | None = None, feedback=None):
        if feedback is not None:
            raise PlantError(f"{self.label}: a learner that acts inside the trial cannot drive an FMU isolated in a "
                             "child process, sample by sample: set [plant] isolate = \"never\" for this FMU")
        u = self._as_input(u).copy()
        t0 = self.start_time if t0 is None else float(t0)
        limit = self.next_limit()
        started = time.monotonic()
        shape = (len(u), len(self.recorded_names))
        out = self._request("run", {"u": u, "t0": t0}, limit, "the trial", bound=8 * math.prod(shape) + 64)
        if not (isinstance(out, np.ndarray) and out.shape == shape):
            got = out.shape if isinstance(out, np.ndarray) else type(out).__name__
            raise self._garbled("the trial", wire.ProtocolError(f"outputs of shape {got} for the {shape} asked for"))
        if self.first_trial_seconds is None:
            self.first_trial_seconds = time.monotonic() - started
        # the time grid and the inputs are the parent's own: only the outputs come from the child
        return self._trial(u, t0, out)

    def close(self) -> None:
        if self._closed:
            return
        try:
            if self._process.poll() is None:
                try:
                    self._send(wire.CLOSE, None, CLOSE_GRACE, "closing")
                    self._wait(CLOSE_GRACE, "closing", "the close limit", quiet=True)
                except (PlantError, OSError, wire.ProtocolError):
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
        self._sock.close()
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

    def _request(self, request: str, value, limit: float, what: str, bound: int):
        """Send one request and return the result of its reply (an error reply raised as such).  ``bound``:
        the bytes the result may take (log lines and text come on top, :data:`wire.REPLY_SLACK`)."""
        if self._closed:
            raise FmuFailure(f"{self._label}: the FMU's process has ended; the plant cannot run anything more")
        kind = {"run": wire.RUN, "system": wire.SYSTEM, "parameters": wire.PARAMETERS, "wire": wire.WIRE,
                "trial": wire.TRIAL}[request]
        try:
            self._send(kind, value, limit, what)
            kind, reply = self._wait(limit, what, self._limit_source(limit), bound=bound + wire.REPLY_SLACK)
            if not isinstance(reply, dict):
                raise wire.ProtocolError(f"a reply that is a {type(reply).__name__}, not a table")
            self.log = _checked_log(reply.get("log"))
            if kind == wire.ERROR:
                raise self._error(reply)
            return reply.get("result")
        except wire.ProtocolError as exc:
            raise self._garbled(what, exc) from None

    def _error(self, reply) -> PlantError:
        """The error a child's error reply tells, its text cleaned (one line, capped, no control characters)."""
        if not isinstance(reply, dict) or not isinstance(reply.get("text"), str):
            raise wire.ProtocolError("an error reply without its text")
        return (FmuFailure if reply.get("kind") == "FmuFailure" else PlantError)(wire.clean_text(reply["text"]))

    def _garbled(self, what: str, exc: wire.ProtocolError) -> FmuFailure:
        self._kill()
        return FmuFailure(f"{self._label}: the FMU's process broke cosim's protocol during {what} (it sent "
                          f"{wire.clean_text(exc, 300)}), so it was killed; nothing it sent was used, and the trials "
                          "already done are intact")

    def _send(self, kind: int, value, limit: float, what: str) -> None:
        """Write one request, within ``limit`` seconds (a child that stops reading cannot block cosim)."""
        data = memoryview(wire.frame(kind, value))
        deadline = time.monotonic() + limit
        writer = select.poll()
        writer.register(self._sock.fileno(), select.POLLOUT)
        try:
            while data:
                try:
                    data = data[self._sock.send(data[:1 << 22]):]
                    continue
                except BlockingIOError:
                    pass
                writer.poll(100)
                if self._process.poll() is not None:
                    raise self._died(f"before {what}")
                if time.monotonic() >= deadline:
                    raise self._hung(limit, what, self._limit_source(limit))
        except OSError:
            raise self._died(f"before {what}") from None

    def _wait(self, limit: float, what: str, source: str, quiet: bool = False, kinds=(wire.OK, wire.ERROR),
              bound: int = 1 << 16):
        """The child's next message, ``(type, value)``, within ``limit`` seconds and ``bound`` bytes.

        Polls in slices of 0.1 s: a reply is taken the moment it is whole, a dead child is noticed
        within a slice (the FMU's forks may hold the socket open, so end of file cannot be relied
        on), and Ctrl-C or SIGTERM interrupts the poll at once — the group is killed on the way out.
        A message that cannot be one (wrong magic, unexpected type, longer than ``bound``) raises
        :class:`~cosim.fmu.wire.ProtocolError` as soon as its header shows it."""
        deadline = time.monotonic() + limit
        spin_until = time.monotonic() + self._spin
        try:
            while True:
                got = self._frames.next(bound)
                if got is not None:
                    if got[0] not in kinds:
                        raise wire.ProtocolError(f"a '{wire.REPLIES[got[0]]}' message where none was expected")
                    return got
                spinning = time.monotonic() < spin_until
                if self._poller.poll(0 if spinning else max(0, min(100, int(1000 * (deadline - time.monotonic()))))):
                    if not self._read_some():
                        raise self._died(f"during {what}")
                elif spinning:
                    continue
                elif self._process.poll() is not None:
                    while self._read_some() and self._frames.next(bound) is None and self._poller.poll(0):
                        pass
                    got = self._frames.next(bound)
                    if got is not None and got[0] in kinds:
                        return got
                    raise self._died(f"during {what}")
                if time.monotonic() >= deadline:
                    raise self._hung(limit, what, source)
        except OSError:
            raise self._died(f"during {what}") from None
        except (PlantError, wire.ProtocolError):
            raise
        except BaseException:   # KeyboardInterrupt, Terminated: no FMU outlives the run
            self._kill()
            raise

    def _read_some(self) -> bool:
        """Read what the socket holds into the frame buffer; False at end of file."""
        try:
            data = self._sock.recv(1 << 22)
        except BlockingIOError:
            return True
        if not data:
            return False
        self._frames.feed(data)
        return True

    def _last_line(self) -> str:
        count, lines = read_ring(self._ring_path)
        if lines:
            text = wire.clean_text(lines[-1][1])
            more = f" (line {count:,} of the trial)".replace(",", " ") if count > len(lines) else ""
            return f"; its last log line: {text}{more}"
        if self.output.lines:
            return f"; its last output: {wire.clean_text(self.output.lines[-1])}"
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


# -- a system's isolated components in one child --------------------------------------------------

_HOST_BOOT = "from cosim.fmu.child import main; from cosim.fmu.host_child import serve; main(serve)"
#: seconds a hosted system's wait for a trial polls without sleeping before it blocks: waking a blocked
#: process costs ~0.1-0.2 ms on a virtual machine's idle core, as much as a short trial; the child polls
#: as long for the next request (cosim.fmu.host_child.SPIN)
SPIN = 0.002


class SystemHost(IsolatedPlant):
    """The isolated components of a system of FMUs in ONE child process (:mod:`cosim.fmu.host_child`),
    sandboxed, watched and killed as an :class:`IsolatedPlant`'s: the isolation boundary is the system.

    :attr:`components` are :class:`HostedPlant` proxies, one per component, each with an isolated
    plant's interface (their trials, sample-by-sample calls and parameters go over this one socket).
    When the whole system is hosted, :meth:`run_system` steps a whole trial in the child with the
    native master loop (or the Python master where that cannot take the system): only the trial's
    inputs and outputs cross the pipe.

    Parameters
    ----------
    components : mapping of str to dict
        Each component's :class:`~cosim.plant.FmuPlant` arguments, by component name.
    timeout, sandbox
        As :class:`IsolatedPlant`'s (``[plant] timeout``, ``sandbox``, ``env``, ``allow_paths``).
    """

    def __init__(self, components: dict, *, timeout: float | None = None, sandbox: _sandbox.Policy | None = None):
        names = list(components)
        self._label = f"the isolated components {', '.join(names)} (one process)"
        self.label = self._label
        self.timeout = None if timeout is None else float(timeout)
        self.first_trial_seconds: float | None = None
        self.log: list = []
        self._closed = False
        self.sandbox = {"level": "none", "layers": {}, "missing": ["the FMUs' libraries were never loaded"]}
        self._start_child([str(kw["fmu"]) for kw in components.values()], sandbox or _sandbox.Policy(),
                          _HOST_BOOT, "the system's FMUs")
        self._rings = {name: os.path.join(self._workdir, f"fmu-{k}.log") for k, name in enumerate(names)}
        self._ring_path = None
        self.components = {name: HostedPlant(self, k, name, kw) for k, (name, kw) in enumerate(components.items())}
        self._width = None
        opening = {"components": [{"name": name, "plant": {**kw, "fmu": os.path.abspath(str(kw["fmu"]))},
                                   "ring": self._rings[name]} for name, kw in components.items()]}
        self._handshake(opening, "opening them (extracting, loading and instantiating the FMUs)", self._take_all)
        for plant in self.components.values():
            for text in plant.step_warnings:   # warned in the child, whose stderr no one reads
                warnings.warn(text, stacklevel=3)
        if self.sandbox["level"] != "full" and self._policy.mode == "auto":
            warnings.warn(f"cosim: {self._label}: {_sandbox.describe(self.sandbox)}", stacklevel=3)

    def _take_all(self, reply) -> None:
        if not (isinstance(reply, dict) and isinstance(reply.get("components"), list)
                and len(reply["components"]) == len(self.components)):
            raise wire.ProtocolError(f"an opening reply without the {len(self.components)} components' descriptions")
        for plant, described in zip(self.components.values(), reply["components"]):
            plant._take_opened(described)

    def _last_line(self) -> str:
        # not named by component: fmpy's FMI 2 logger proxy keeps one logger per process (the last instance's),
        # so an FMU's lines may land in another component's ring
        found = []
        for path in self._rings.values():
            count, lines = read_ring(path)
            if lines:
                more = f" (line {count:,} of the trial)".replace(",", " ") if count > len(lines) else ""
                found.append(f"{wire.clean_text(lines[-1][1], 500)}{more}")
        if found:
            return f"; its last log line{'s' if len(found) > 1 else ''}: {'; '.join(found)}"
        if self.output.lines:
            return f"; its last output: {wire.clean_text(self.output.lines[-1])}"
        return ""

    def wire_system(self, members: list, step: float) -> None:
        """Give the child the system's master tables (:func:`cosim.fmu.system.member_tables`) and its step,
        once, for :meth:`run_system`."""
        self._width = sum(len(m["outputs"]) for m in members)
        self._request("wire", {"members": members, "step": float(step)}, trial_limit(self.timeout, None),
                      "wiring the system", bound=64)
        self._spin = SPIN

    def run_system(self, u: np.ndarray, ref: np.ndarray, t0: float, options: dict) -> np.ndarray:
        """One whole trial of the hosted system: the (N, width) outputs of every component, in member order."""
        limit = self.next_limit()
        started = time.monotonic()
        shape = (len(u), self._width)
        logs_bound = len(self.components) * wire.REPLY_SLACK
        reply = self._request("trial", {"u": np.ascontiguousarray(u, dtype=float),
                                        "ref": np.ascontiguousarray(ref, dtype=float), "t0": float(t0), **options},
                              limit, "the trial", bound=8 * math.prod(shape) + 64 + logs_bound)
        try:
            if not isinstance(reply, dict):
                raise wire.ProtocolError(f"a trial's result that is a {type(reply).__name__}, not a table")
            out, logs = reply.get("y"), reply.get("logs")
            if not (isinstance(out, np.ndarray) and out.shape == shape):
                got = out.shape if isinstance(out, np.ndarray) else type(out).__name__
                raise wire.ProtocolError(f"outputs of shape {got} for the {shape} asked for")
            if not (isinstance(logs, list) and len(logs) == len(self.components)):
                raise wire.ProtocolError("a trial's logs that are not one per component")
            for plant, lines in zip(self.components.values(), logs):
                plant.log = _checked_log(lines)
        except wire.ProtocolError as exc:
            raise self._garbled("the trial", exc) from None
        if self.first_trial_seconds is None:
            self.first_trial_seconds = time.monotonic() - started
        return out


class HostedPlant(IsolatedPlant):
    """One component of a :class:`SystemHost`: an isolated plant whose requests name it and go through the
    host's process (closing or killing it ends the host, every component with it)."""

    def __init__(self, host: SystemHost, index: int, name: str, kwargs: dict):   # noqa: D107 - not IsolatedPlant's
        self._host, self._index, self.name = host, index, name
        self._label = kwargs.get("label") or Path(str(kwargs.get("fmu"))).name
        self.label = self._label
        self.path = Path(str(kwargs["fmu"]))
        self._asked = kwargs
        self.log: list = []
        self.native = True
        self._column_cache, self._times = None, {}

    timeout = property(lambda self: self._host.timeout)
    sandbox = property(lambda self: self._host.sandbox)
    _closed = property(lambda self: self._host._closed)

    @property
    def first_trial_seconds(self):
        return self._host.first_trial_seconds

    @first_trial_seconds.setter
    def first_trial_seconds(self, value):
        if self._host.first_trial_seconds is None:
            self._host.first_trial_seconds = value

    @property
    def pid(self) -> int:
        return self._host.pid

    def _request(self, request: str, value, limit: float, what: str, bound: int):
        got = self._host._request(request, {"component": self._index, "args": value}, limit, what, bound)
        self.log = self._host.log
        return got

    def _garbled(self, what: str, exc: wire.ProtocolError) -> FmuFailure:
        return self._host._garbled(what, exc)

    def close(self) -> None:
        self._host.close()

    def _kill(self) -> None:
        self._host._kill()

    def __del__(self):
        pass
