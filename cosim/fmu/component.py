"""One component of a system of FMUs, stepped sample by sample by the Python master: in this process
(:class:`LocalComponent`, over the FmuPlant's own FMI calls) or in its isolated child
(:class:`RemoteComponent`, the same calls queued and sent in one request per sample;
:func:`serve` carries them out on the child's side)."""

from __future__ import annotations

import ctypes

import numpy as np

from ..errors import PlantError


class LocalComponent:
    """Sample-by-sample stepping of an in-process :class:`~cosim.plant.FmuPlant`: the few FMI calls
    a master makes (set some inputs, read some outputs, step), through the plant's own adapter."""

    def __init__(self, plant):
        if getattr(getattr(plant, "layout", None), "arrays", False):
            raise PlantError(f"{plant.label}: a system steps its components sample by sample, which cosim does "
                             "not do yet for FMUs with FMI 3 array variables")
        if getattr(getattr(plant, "_transfers", None), "typed", False):
            raise PlantError(f"{plant.label}: a system connects its components' Float64 (Real) inputs and outputs; "
                             "this component's chosen inputs or outputs include a Float32 or an integer")
        self.plant = plant
        self._t = 0.0
        self._vrs = {}

    def _buffers(self, key, names_vr):
        got = self._vrs.get(key)
        if got is None:
            got = self._vrs[key] = ((ctypes.c_uint * len(names_vr))(*names_vr), (ctypes.c_double * len(names_vr))())
        return got

    def _call(self, fn, *args):
        try:
            return fn(*args)
        except PlantError:
            raise
        except Exception as exc:
            raise self.plant._fault(exc, self._t) from None

    def begin(self, t0: float) -> None:
        self._t = t0
        self.plant._begin(t0)

    def set(self, idx: tuple, values) -> None:
        plant = self.plant
        vrs, buf = self._buffers(("in", idx), [plant._transfers.vr_in[j] for j in idx])
        buf[:] = values
        self._call(plant._fmi.set_real, vrs, buf)

    def exit_init(self) -> None:
        self._call(self.plant._fmi.exit_init)

    def get(self, idx: tuple) -> np.ndarray:
        plant = self.plant
        vrs, buf = self._buffers(("out", idx), [plant._transfers.vr_out[i] for i in idx])
        self._call(plant._fmi.get_real, vrs, buf)
        return np.frombuffer(buf, dtype=float).copy()

    def step(self, t: float, h: float) -> None:
        self._t = t
        self._call(self.plant._fmi.do_step, t, h)

    def flush(self) -> None:
        pass


class RemoteComponent:
    """The same calls for an :class:`~cosim.fmu.isolation.IsolatedPlant`: queued, and sent in one request
    when a value must come back (one round trip per sample and component, Gauss–Seidel)."""

    def __init__(self, plant):
        self.plant = plant
        self._queue: list = []

    def begin(self, t0):
        self._queue.append(("begin", t0))

    def set(self, idx, values):
        self._queue.append(("set", list(idx), [float(v) for v in values]))

    def exit_init(self):
        self._queue.append(("exit_init",))

    def step(self, t, h):
        self._queue.append(("step", t, h))

    def get(self, idx):
        self._queue.append(("get", list(idx)))
        return self.flush()[-1]

    def flush(self):
        if not self._queue:
            return []
        ops, self._queue = self._queue, []
        plant = self.plant
        reply = plant._request("system", ops, plant.next_limit(), "a system step",
                               bound=64 * (1 + sum(len(op[1]) for op in ops if op[0] == "get")))
        return check_gets(ops, reply, plant.label)


#: the calls a system's master may ask of a component in its child
_OPS = ("begin", "set", "exit_init", "step", "get")


def serve(plant, session_box: list, ops: list) -> list:
    """Run ``ops`` (from :class:`RemoteComponent`) on an in-process plant (the child's side); the results of
    the ``get`` steps, in order."""
    if not session_box:
        session_box.append(LocalComponent(plant))
    s = session_box[0]
    out = []
    for op, *args in ops:
        if op not in _OPS:
            raise ValueError(f"unknown component call {op!r}")
        if op == "get":
            out.append(s.get(tuple(args[0])))
        elif op == "set":
            s.set(tuple(args[0]), args[1])
        else:
            getattr(s, op)(*args)
    return out


def check_gets(ops: list, reply, label: str) -> list:
    """The ``get`` results of ``ops`` from the child's ``reply``, checked (the parent's side): one float64
    array per ``get``, of as many values as it asked for; anything else is a ProtocolError."""
    from .wire import ProtocolError

    wanted = [len(op[1]) for op in ops if op[0] == "get"]
    if not isinstance(reply, list) or len(reply) != len(wanted):
        raise ProtocolError(f"{len(reply) if isinstance(reply, list) else type(reply).__name__} results for "
                            f"{len(wanted)} reads of outputs")
    out = []
    for n, got in zip(wanted, reply):
        if not (isinstance(got, np.ndarray) and got.shape == (n,)):
            raise ProtocolError(f"a read of {n} outputs answered with "
                                f"{got.shape if isinstance(got, np.ndarray) else type(got).__name__}")
        out.append(got)
    return out
