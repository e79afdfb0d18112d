"""The child process of a hosted system (:class:`cosim.fmu.isolation.SystemHost`): several FMUs of one
system in one sandboxed process, stepped by the system's master here, so a whole trial is one request.

:func:`serve` is what :func:`cosim.fmu.child.main` runs in place of one FMU's server (the same
guardian, namespaces and exit codes).  Opening differs from one FMU's in one respect: every
component's archive is extracted and its binary checked first, then the sandbox is locked down
once (every extraction read-only, every log ring writable in place), and only then is any FMU's
library loaded — so no FMU code runs before the lock-down, and none can change another's files.

Requests: ``run``, ``system`` and ``parameters`` name their component (``{"component": k, "args":
...}``) and are answered as one FMU's child answers them; ``wire`` gives the system's master tables
(:func:`cosim.fmu.system.member_tables`) and ``trial`` steps a whole trial with them
(:class:`cosim.fmu.system.HostedCore`: the native system loop, else the Python master).  Only the
standard library is imported at module level: this module is imported before the child forks.
"""

from __future__ import annotations

#: seconds the child polls for the next request, after answering one, before it blocks (:func:`_await_request`)
SPIN = 0.002


def _prepare(components: list, plan: dict) -> dict:
    """Extract every component's archive and check its binary (cosim's own code, before any FMU's):
    the folders by FMU path, in component order (one path may serve several components)."""
    from pathlib import Path

    from .. import reader, scratch
    from . import loading

    prepared: dict = {}
    for c in components:
        kw = c["plant"]
        label = f"component '{c['name']}'"
        md = loading.read_checked_description(Path(kw["fmu"]), label)
        folder = scratch.make("cosim-fmu-")
        prepared.setdefault(kw["fmu"], []).append(folder)
        loading.safe_extract(kw["fmu"], folder, label)
        reader.extracted(folder, kw["fmu"])
        loading.check_binary(md, folder, 2 if md.fmiVersion == "2.0" else 3, label)
    return prepared


def _instantiate_prepared(prepared: dict):
    """:func:`cosim.fmu.loading.instantiate` over the folders :func:`_prepare` extracted and checked."""
    from .. import scratch
    from ..errors import PlantError
    from .fmi2 import Fmi2, Fmi2ME
    from .fmi3 import Fmi3, Fmi3ME

    def instantiate(md, path, label, fmi_version, model_exchange, instance_name, log, last_log):
        folder = prepared[str(path)].pop(0)
        adapter = ((Fmi2ME if fmi_version == 2 else Fmi3ME) if model_exchange
                   else Fmi2 if fmi_version == 2 else Fmi3)
        try:
            return folder, adapter(md, folder, instance_name, log)
        except PlantError:
            scratch.remove(folder)
            raise
        except Exception as exc:
            scratch.remove(folder)
            raise PlantError(f"{label}: cannot instantiate: {exc}{last_log()}") from None

    return instantiate


def _lock_down(conn, plan: dict, folders: list, rings: list) -> None:
    """The sandbox's lock-down, once for every component, and its report (before any FMU code runs)."""
    from .child import lock_down

    lock_down(conn, plan, folders, rings, "", "the FMUs were not loaded")


def _await_request(conn, seconds: float) -> None:
    """Poll the connection without sleeping for up to ``seconds`` (or until a request or its end is there):
    a blocked process takes a wake-up of the kernel's, ~0.2 ms on a virtual machine's idle core, which a
    trial of the system back to back with the last one need not pay."""
    import socket
    import time

    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            conn.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
            return
        except BlockingIOError:
            continue
        except OSError:
            return


def _error(exc, log=()) -> dict:
    from ..errors import CosimError

    if isinstance(exc, CosimError):
        return {"text": str(exc), "kind": type(exc).__name__, "log": list(log)}
    return {"text": f"{type(exc).__name__}: {exc}", "kind": "PlantError", "log": list(log)}


def serve(conn, plan: dict) -> None:
    """Open the system's components, then answer requests until told to stop or the connection closes."""
    import numpy as np

    from . import plant as plant_module
    from . import wire
    from .child import OPEN_ATTRIBUTES, _log, _receive, _send
    from .log import LogRing
    from .plant import FmuPlant

    _send(conn, wire.READY, None)
    request, opening = _receive(conn)
    if request != "open":
        return
    components = opening["components"]
    rings = [LogRing(c["ring"]) for c in components]   # made before the lock-down, which lets them be written only
    plants: list = []
    try:
        prepared = _prepare(components, plan)
        _lock_down(conn, plan, [f for folders in prepared.values() for f in folders], [c["ring"] for c in components])
        plant_module.instantiate = _instantiate_prepared(prepared)
        for c, ring in zip(components, rings):
            try:
                p = FmuPlant(**c["plant"])
            except Exception as exc:  # noqa: BLE001 - every failure goes back as one line, naming the component
                raise type(exc)(f"component '{c['name']}': {exc}") from None
            p.log.ring = ring     # survives a crash or a hang: the parent reads it
            plants.append(p)
    except Exception as exc:  # noqa: BLE001
        _send(conn, wire.ERROR, _error(exc))
        for p in plants:
            p.close()
        return
    _send(conn, wire.OK, {"result": None, "log": [], "components": [
        {"variables": {name: [v.vr, v.type, v.causality, v.unit, [list(d) for d in v.dims], v.start]
                       for name, v in p.variables.items()},
         **{name: getattr(p, name) for name in OPEN_ATTRIBUTES}} for p in plants]})
    by_name = {c["name"]: p for c, p in zip(components, plants)}
    sessions: list = [[] for _ in plants]   # each component's sample-by-sample stepping, made on first use
    core = None
    try:
        while True:
            if core is not None:
                _await_request(conn, SPIN)
            request, args = _receive(conn)
            if request is None:
                return
            plant = None
            try:
                if request in ("run", "system", "parameters"):
                    k = args["component"]
                    plant, args = plants[k], args["args"]
                if request == "run":
                    trial = plant.run_trial(args["u"], args["t0"])
                    names = plant.recorded_names
                    result = np.column_stack([trial.outputs[name] for name in names]) if names else \
                        np.empty((trial.n_samples, 0))
                elif request == "system":
                    from .component import serve as serve_component

                    result = serve_component(plant, sessions[k], args)
                elif request == "parameters":
                    plant.set_parameters(args)
                    result = dict(plant.parameters)
                elif request == "wire":
                    from .system import HostedCore

                    core = HostedCore(by_name, args["members"], args["step"])
                    result = None
                elif request == "trial":
                    if core is None:
                        raise ValueError("a trial before the system was wired")
                    y = core.run(args["u"], args["ref"], args["t0"], args["master"], args["blockwise"],
                                 args["native"])
                    result = {"y": y, "logs": [_log(p) for p in plants]}
                elif request == "close":
                    _send(conn, wire.OK, {"result": None, "log": []})
                    return
                else:
                    raise ValueError(f"unknown request {request!r}")
                _send(conn, wire.OK, {"result": result, "log": _log(plant) if plant is not None else []})
            except Exception as exc:  # noqa: BLE001
                _send(conn, wire.ERROR, _error(exc, _log(plant) if plant is not None else ()))
    finally:
        for p in plants:
            p.close()
