"""Run an FMU in a child process, so a crash in its native code cannot take the harness down.

:class:`IsolatedPlant` has the interface of :class:`cosim.plant.FmuPlant`; every trial is one
request over a pipe to a child process that holds the real plant.  A segmentation fault or abort
in the FMU ends the child, not the run: the next request finds the pipe closed and raises one
PlantError that names the FMU and the signal.  It is the default for FMUs not built by this
project (``[plant] isolate = "auto"``); the cost is a process start per plant (about a second,
importing numpy and fmpy) and a copy of the trial's arrays through the pipe (milliseconds).
"""

from __future__ import annotations

import multiprocessing
import os
import shutil
import signal
import tempfile
import traceback
from pathlib import Path

import numpy as np

from .errors import CosimError, PlantError

_ATTRIBUTES = ("path", "label", "fmi_version", "variables", "input_names", "measured_names", "controlled_names",
               "recorded_names", "parameters", "step", "start_time", "log")


def _serve(conn, kwargs, log_path: str) -> None:
    """The child: open the plant, then answer requests until told to stop or the pipe closes."""
    from .plant import FmuPlant

    try:
        plant = FmuPlant(**kwargs)
    except Exception as exc:  # noqa: BLE001 - every failure goes back as one line
        conn.send(("error", str(exc) if isinstance(exc, CosimError) else f"{type(exc).__name__}: {exc}"))
        return
    plant.log_sink = open(log_path, "a", buffering=1)      # survives a crash: the parent reads it
    conn.send(("ok", {name: getattr(plant, name) for name in _ATTRIBUTES}))
    try:
        while True:
            try:
                request, *args = conn.recv()
            except EOFError:
                return
            try:
                if request == "run":
                    result = plant.run_trial(*args)
                elif request == "parameters":
                    plant.set_parameters(*args)
                    result = dict(plant.parameters)
                elif request == "close":
                    conn.send(("ok", None))
                    return
                else:
                    raise ValueError(f"unknown request {request!r}")
                conn.send(("ok", result, plant.log[-20:]))
            except CosimError as exc:
                conn.send(("error", str(exc), plant.log[-20:]))
            except Exception as exc:  # noqa: BLE001
                conn.send(("error", f"{type(exc).__name__}: {exc}", traceback.format_exc(limit=3)))
    finally:
        plant.close()


class IsolatedPlant:
    """An :class:`~cosim.plant.FmuPlant` living in a child process (same constructor arguments)."""

    def __init__(self, **kwargs):
        context = multiprocessing.get_context("spawn")   # a fresh interpreter: no shared native state
        self._conn, child = context.Pipe()
        self._label = kwargs.get("label") or Path(str(kwargs.get("fmu"))).name
        # The parent owns the child's temporary folder (its FMU extraction and log), so nothing is left
        # behind when the child dies without cleaning up.
        self._workdir = tempfile.mkdtemp(prefix="cosim-isolated-")
        self._log_path = os.path.join(self._workdir, "fmu.log")
        self._process = context.Process(target=_serve, args=(child, kwargs, self._log_path), daemon=True,
                                        name=f"cosim-fmu-{self._label}")
        saved = os.environ.get("TMPDIR")
        os.environ["TMPDIR"] = self._workdir
        try:
            self._process.start()
        finally:
            if saved is None:
                os.environ.pop("TMPDIR", None)
            else:
                os.environ["TMPDIR"] = saved
        child.close()
        status, payload = self._receive("opening it")[:2]
        if status == "error":
            self._process.join(timeout=5)
            self._cleanup()
            raise PlantError(payload)
        for name, value in payload.items():
            setattr(self, name, value)
        self.native = True

    # -- what FmuPlant offers ----------------------------------------------------------------

    @property
    def n_inputs(self) -> int:
        return len(self.input_names)

    def time_vector(self, n_samples: int, t0: float | None = None) -> np.ndarray:
        t0 = self.start_time if t0 is None else t0
        return t0 + np.arange(n_samples) * self.step

    def set_parameters(self, values) -> None:
        self.parameters = self._request("parameters", dict(values))

    def run_trial(self, u, t0: float | None = None, feedback=None):
        if feedback is not None:
            raise PlantError(f"{self.label}: a learner that acts inside the trial cannot drive an FMU isolated in a "
                             "child process, sample by sample: set [plant] isolate = \"never\" for this FMU")
        return self._request("run", np.asarray(u, dtype=float), t0)

    def close(self) -> None:
        if self._process.is_alive():
            try:
                self._conn.send(("close",))
                self._conn.recv()
            except (EOFError, OSError, BrokenPipeError):
                pass
            self._process.join(timeout=5)
            if self._process.is_alive():
                self._process.kill()
        self._conn.close()
        self._cleanup()

    def _cleanup(self) -> None:
        shutil.rmtree(self._workdir, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the pipe ------------------------------------------------------------------------------

    def _request(self, *message):
        try:
            self._conn.send(message)
        except (BrokenPipeError, OSError):
            raise self._died("before the request") from None
        reply = self._receive("during the request")
        if len(reply) > 2:
            self.log = reply[2] if isinstance(reply[2], list) else self.log
        if reply[0] == "error":
            raise PlantError(reply[1])
        return reply[1]

    def _receive(self, when: str):
        try:
            return self._conn.recv()
        except (EOFError, OSError):
            raise self._died(when) from None

    def _died(self, when: str) -> PlantError:
        self._process.join(timeout=5)
        code = self._process.exitcode
        if code is not None and code < 0:
            try:
                how = f"killed by {signal.Signals(-code).name}"
            except ValueError:
                how = f"killed by signal {-code}"
        else:
            how = f"exited with code {code}"
        last = ""
        try:
            lines = Path(self._log_path).read_text().splitlines()
            last = f"; its last log line: {lines[-1].split(chr(9), 1)[-1]}" if lines else ""
        except OSError:
            pass
        self._cleanup()
        return PlantError(f"{self._label}: the FMU's process {how} {when} — the FMU crashed in its native code"
                          f"{last}; it ran isolated, so the harness and the trials already done are intact")
