"""The child process of an isolated plant (:mod:`cosim.fmu.isolation`): ``python -c`` runs :func:`main`.

Arguments: the connection's file descriptor, the lifeline's read end, the parent's pid, and "1"
to arm PR_SET_PDEATHSIG (the parent started us from its main thread) or "0".  Only the
standard library is imported before the guardian is forked, so the fork happens in a process
without threads.  Nothing here prints: every failure goes back over the connection or is told by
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


def main() -> None:
    fd, lifeline, parent, pdeathsig = (int(x) for x in sys.argv[1:5])
    from ..watchdog import die_with_parent

    die_with_parent(parent, arm=bool(pdeathsig))
    _guardian(lifeline)
    os.close(lifeline)
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C is the parent's business; it kills the group
    from multiprocessing.connection import Connection

    conn = Connection(fd)
    try:
        _serve(conn)
    except BaseException:   # noqa: BLE001 - told by the exit code, never by a traceback
        os._exit(EXIT_CRASHED)
    os._exit(0)


def _send(conn, reply) -> None:
    try:
        conn.send(reply)
    except OSError:      # EBADF, EPIPE: an FMU closed our descriptors, or the parent went away
        os._exit(EXIT_LOST)


def _serve(conn) -> None:
    """Open the plant, then answer requests until told to stop or the connection closes."""
    from ..errors import CosimError
    from .log import LogRing
    from .plant import FmuPlant

    _send(conn, ("ready",))
    try:
        _, kwargs, ring_path = conn.recv()
    except (EOFError, OSError):
        return
    try:
        plant = FmuPlant(**kwargs)
    except Exception as exc:  # noqa: BLE001 - every failure goes back as one line
        _send(conn, ("error", str(exc) if isinstance(exc, CosimError) else f"{type(exc).__name__}: {exc}",
                     type(exc).__name__))
        return
    plant.log.ring = LogRing(ring_path)      # survives a crash or a hang: the parent reads it
    attributes = ("path", "label", "fmi_version", "variables", "input_names", "measured_names",
                  "controlled_names", "recorded_names", "parameters", "step", "start_time", "units",
                  "step_warnings")
    _send(conn, ("ok", {name: getattr(plant, name) for name in attributes}))
    session: list = []   # the sample-by-sample stepping of cosim.fmu.system, made on first use
    try:
        while True:
            try:
                request, *args = conn.recv()
            except (EOFError, OSError):
                return
            try:
                if request == "run":
                    result = plant.run_trial(*args)
                elif request == "system":   # a system's master steps this component sample by sample
                    from .component import serve

                    result = serve(plant, session, *args)
                elif request == "parameters":
                    plant.set_parameters(*args)
                    result = dict(plant.parameters)
                elif request == "close":
                    _send(conn, ("ok", None, []))
                    return
                else:
                    raise ValueError(f"unknown request {request!r}")
                _send(conn, ("ok", result, plant.log.lines()))
            except CosimError as exc:
                _send(conn, ("error", str(exc), plant.log.lines(), type(exc).__name__))
            except Exception as exc:  # noqa: BLE001
                _send(conn, ("error", f"{type(exc).__name__}: {exc}", plant.log.lines(), "PlantError"))
    finally:
        plant.close()
