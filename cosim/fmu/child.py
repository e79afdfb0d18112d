"""The child process of an isolated plant (:mod:`cosim.fmu.isolation`): ``python -c`` runs :func:`main`.

Arguments: the connection's file descriptor, the lifeline's read end, the parent's pid, "1"
to arm PR_SET_PDEATHSIG (the parent started us from its main thread) or "0", and the sandbox's plan
(JSON, :func:`cosim.fmu.sandbox.child_plan`).  Only the standard library is imported before the
guardian and the sandbox's processes are forked, so the forks happen in a process without threads.
The sandbox is entered in two steps (:mod:`cosim.fmu.sandbox`): its namespaces and filesystem view
right after the guardian, its lock-down (Landlock, seccomp, rlimits) when the FMU's archive is
extracted and checked, just before its library is loaded — no FMU code runs before either.  Nothing here prints: every failure goes back over the connection or is told by
the exit code (the parent captures the child's stdout and stderr and never shows a traceback).
"""

from __future__ import annotations

import os
import signal
import sys

EXIT_LOST = 75       # the connection to the parent broke while the parent lives (an FMU closed it, say)
EXIT_CRASHED = 70    # an exception escaped the request loop


def _guardian(lifeline: int) -> None:
    """Fork a tiny process that SIGKILLs this whole process group when the parent dies.

    It blocks reading the lifeline, whose only write end the parent holds: end of file means the
    parent is gone (even after kill -9).  It works while the child is busy in native code or
    stopped (SIGSTOP), and it takes the FMU's own forked processes along, which are in the group
    too.  The child's PR_SET_PDEATHSIG alone would kill only the child."""
    if os.fork() != 0:
        return
    try:
        os.closerange(0, lifeline)
        os.closerange(lifeline + 1, 65536)
        while True:
            try:
                if not os.read(lifeline, 1):
                    break
            except InterruptedError:
                continue
            except OSError:
                break
        os.killpg(os.getpgrp(), signal.SIGKILL)
    finally:
        os._exit(0)


def main(serve=None) -> None:
    """The child's life: ``serve(conn, plan)`` (default :func:`_serve`, one FMU; a hosted system's is
    :func:`cosim.fmu.host_child.serve`) once the guardian runs and the namespaces are entered."""
    fd, lifeline, parent, pdeathsig = (int(x) for x in sys.argv[1:5])
    import json

    plan = json.loads(sys.argv[5])
    from ..watchdog import die_with_parent

    die_with_parent(parent, arm=bool(pdeathsig))
    _guardian(lifeline)
    os.close(lifeline)
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C is the parent's business; it kills the group
    if plan["mode"] != "off":
        from . import sandbox

        sandbox.enter_namespaces(plan, keep_fds=(fd,))      # returns in the sandbox's server process
    import socket

    conn = socket.socket(fileno=fd)
    conn.setblocking(True)
    try:
        (serve or _serve)(conn, plan)
    except BaseException:   # noqa: BLE001 - told by the exit code, never by a traceback
        if os.environ.get("COSIM_CHILD_TRACEBACK"):     # for cosim's developers: into the captured output
            import traceback

            traceback.print_exc()
            sys.stderr.flush()
        os._exit(EXIT_CRASHED)
    os._exit(0)


def lock_down(conn, plan: dict, folders, rings, where: str, unloaded: str) -> None:
    """The sandbox's lock-down (before any FMU code runs) and its report to the parent; under
    ``sandbox = "require"`` anything below full is refused, naming ``where`` and what was ``unloaded``."""
    from ..errors import PlantError
    from . import native, sandbox, wire

    if plan["mode"] == "off":
        report = {layer: "missing: [plant] sandbox = \"off\"" for layer in sandbox.LAYERS}
    else:
        native.library()          # loaded (never built: the parent did) while exec is allowed
        sandbox.lock_down(plan, folders, rings)
        report = sandbox.REPORT.as_dict()
    _send(conn, wire.SANDBOX, report)
    got, missing = sandbox.level(report)
    if plan["mode"] == "require" and got != "full":
        raise PlantError(f"{where}[plant] sandbox = \"require\", but the sandbox this machine gives is {got} "
                         f"(missing: {'; '.join(missing)}); {unloaded}")


def _send(conn, kind: int, value) -> None:
    from . import wire

    try:
        wire.send(conn, kind, value)
    except OSError:      # EBADF, EPIPE: an FMU closed our descriptors, or the parent went away
        os._exit(EXIT_LOST)


def _receive(conn):
    from . import wire

    try:
        kind, value = wire.receive(conn)
    except (EOFError, OSError):
        return None, None
    return wire.REQUESTS[kind], value


def _lock_down_before_loading(conn, plan: dict, ring_path: str) -> None:
    """Have the sandbox locked down between the FMU's extraction and the loading of its library: the last
    step of opening that is cosim's own code (cosim.fmu.loading's check of the binary) is followed by
    the lock-down and the report of what the sandbox got, sent before any FMU code runs — so an FMU
    cannot forge it.  Under ``sandbox = "require"`` below full, the FMU is not loaded at all."""
    from . import loading

    checked = loading.check_binary

    def check_then_lock(md, unzipdir, fmi_version, label):
        checked(md, unzipdir, fmi_version, label)
        lock_down(conn, plan, unzipdir, ring_path, f"{label}: ", "the FMU was not loaded")

    loading.check_binary = check_then_lock


def _serve(conn, plan: dict) -> None:
    """Open the plant, then answer requests until told to stop or the connection closes."""
    import numpy as np

    from ..errors import CosimError
    from . import wire
    from .log import LogRing
    from .plant import FmuPlant     # numpy, fmpy: the start-up's limit, not the opening's

    _send(conn, wire.READY, None)
    request, opening = _receive(conn)
    if request != "open":
        return
    kwargs, ring_path = opening["plant"], opening["ring"]
    ring = LogRing(ring_path)      # made before the lock-down, which lets the FMU's process only write it
    _lock_down_before_loading(conn, plan, ring_path)
    try:
        plant = FmuPlant(**kwargs)
    except Exception as exc:  # noqa: BLE001 - every failure goes back as one line
        _send(conn, wire.ERROR, {"text": str(exc) if isinstance(exc, CosimError) else f"{type(exc).__name__}: {exc}",
                                 "kind": type(exc).__name__, "log": []})
        return
    plant.log.ring = ring      # survives a crash or a hang: the parent reads it
    _send(conn, wire.OK, {"variables": {name: [v.vr, v.type, v.causality, v.unit, [list(d) for d in v.dims],
                                               v.start] for name, v in plant.variables.items()},
                          **{name: getattr(plant, name) for name in OPEN_ATTRIBUTES}})
    session: list = []   # the sample-by-sample stepping of cosim.fmu.system, made on first use
    try:
        while True:
            request, args = _receive(conn)
            if request is None:
                return
            try:
                if request == "run":
                    trial = plant.run_trial(args["u"], args["t0"])
                    names = plant.recorded_names
                    result = np.column_stack([trial.outputs[name] for name in names]) if names else \
                        np.empty((trial.n_samples, 0))
                elif request == "system":   # a system's master steps this component sample by sample
                    from .component import serve

                    result = serve(plant, session, args)
                elif request == "parameters":
                    plant.set_parameters(args)
                    result = dict(plant.parameters)
                elif request == "close":
                    _send(conn, wire.OK, {"result": None, "log": []})
                    return
                else:
                    raise ValueError(f"unknown request {request!r}")
                _send(conn, wire.OK, {"result": result, "log": _log(plant)})
            except CosimError as exc:
                _send(conn, wire.ERROR, {"text": str(exc), "kind": type(exc).__name__,
                                         "log": _log(plant)})
            except Exception as exc:  # noqa: BLE001
                _send(conn, wire.ERROR, {"text": f"{type(exc).__name__}: {exc}", "kind": "PlantError",
                                         "log": _log(plant)})
    finally:
        plant.close()


def _log(plant) -> list:
    """The plant's log lines as the parent takes them: each text capped (the reply's size is bounded)."""
    from .wire import LINE_CAP

    return [[int(status), str(category)[:100], str(message)[:LINE_CAP]] for status, category, message in plant.log.lines()]


#: what the parent takes of the opened plant besides its variables (each checked there)
OPEN_ATTRIBUTES = ("fmi_version", "input_names", "measured_names", "controlled_names", "recorded_names",
                   "parameters", "step", "start_time", "units", "step_warnings", "interface")
