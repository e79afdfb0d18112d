"""A whole system trial in one C call (``cosim_system_run`` in ``cosim/_native/stepper.c``): the
master of :mod:`cosim.fmu.master` (Gauss–Seidel order, Jacobi exchange, multirate hold) over every
component's own FMI function pointers and a connection table, with no Python per sample.

It runs systems whose components are all in this process (co-simulation FMUs without FMI 3
arrays); anything else, or no C compiler, uses the Python master (same values: the C loop makes
the same FMI calls in the same order with the same arguments).
"""

from __future__ import annotations

import ctypes

import numpy as np

from ..errors import PlantError

_VP = ctypes.c_void_p
_I64 = ctypes.c_int64
_CALL_NAMES = ("set", "exitInit", "get", "doStep")


def _declare(lib) -> None:
    fn = lib.cosim_system_run
    if getattr(fn, "_cosim_declared", False):
        return
    fn.argtypes = [_I64, _VP, _VP, _VP, _VP, _VP, _VP, _VP,        # components
                   _VP, _I64, _VP, _I64, ctypes.c_int,              # op tables, jacobi
                   _VP, _VP, _VP, _VP, _VP, _VP, _VP,               # set entries
                   _VP, _VP, _VP, _I64, _VP, _VP,                   # get entries, values, work
                   _VP, _I64, _VP, _I64, _VP, _I64, ctypes.c_double, ctypes.c_double, _I64, _I64,
                   _VP, _VP, _VP]
    fn.restype = ctypes.c_int
    fn._cosim_declared = True


#: the reference of a system that takes none (its column count, 0, is the C loop's row stride)
_NO_REFERENCE = np.zeros((1, 0))


def _array(ctype, values):
    return (ctype * max(1, len(values)))(*values)


class NativeSystem:
    """The tables of one :class:`~cosim.fmu.system.SystemPlant` for ``cosim_system_run``.

    Build with :meth:`make`, which returns None when the system cannot run natively."""

    @classmethod
    def make(cls, system):
        from . import native
        from .plant import FmuPlant

        plants = [system.components[m.name] for m in system.members]
        if any(type(p) is not FmuPlant or p.model_exchange or p.layout.arrays or p._transfers.typed for p in plants):
            return None
        lib = native.library()
        if lib is None:
            return None
        return cls(system, lib)

    def __init__(self, system, lib):
        from . import native

        _declare(lib)
        self.lib, self.system = lib, system
        members = system.members
        self.plants = plants = [system.components[m.name] for m in members]
        spans, self.width = system._columns()
        calls = [[native.address(getattr(p._fmi.fmu.dll, name)) for name in native.FMI_CALLS[p.fmi_version]]
                 for p in plants]   # set, exitInit, get, doStep
        self._names = [native.FMI_CALLS[p.fmi_version] for p in plants]
        n = len(members)
        self.n_comp = n
        self.fmi = _array(_I64, [p.fmi_version for p in plants])
        self.set_fn = _array(_VP, [c[0] for c in calls])
        self.exit_fn = _array(_VP, [c[1] for c in calls])
        self.get_fn = _array(_VP, [c[2] for c in calls])
        self.step_fn = _array(_VP, [c[3] for c in calls])
        self.inst = _array(_VP, [ctypes.cast(p._fmi.c, _VP).value if not isinstance(p._fmi.c, int) else p._fmi.c
                                 for p in plants])
        self.factor = _array(_I64, [m.factor for m in members])
        e_vr, e_kind, e_a, e_const, e_add0, e_addn, add_cols, g_vr, g_slot = ([] for _ in range(9))
        kinds = {"const": 0, "out": 1, "ilc": 2, "ref": 3}

        def set_entries(c, idx):
            first = len(e_vr)
            m, p = members[c], plants[c]
            for j in idx:
                route = m.routes[j]
                e_vr.append(p._transfers.vr_in[j])
                e_kind.append(kinds[route[0]])
                e_a.append(spans[route[1]].start + route[2] if route[0] == "out" else
                           route[1] if route[0] in ("ilc", "ref") else 0)
                e_const.append(float(route[1]) if route[0] == "const" else 0.0)
                e_add0.append(len(add_cols))
                e_addn.append(len(m.added[j]))
                add_cols.extend(m.added[j])
            return first

        def get_entries(c, idx):
            first = len(g_vr)
            for i in idx:
                g_vr.append(plants[c]._transfers.vr_out[i])
                g_slot.append(spans[c].start + i)
            return first

        last_set = {}
        for k, (kind, c, _) in enumerate(system._schedule):
            if kind == "set":
                last_set[c] = k
        self.exit_first = [c for c in range(n) if c not in last_set]
        gs = []
        for k, (kind, c, idx) in enumerate(system._schedule):
            first = set_entries(c, idx) if kind == "set" else get_entries(c, idx)
            gs += [0 if kind == "set" else 1, c, first, len(idx), 1 if last_set.get(c) == k else 0]
        jac = []
        for c, m in enumerate(members):
            jac += [0, c, set_entries(c, range(len(m.inputs))), len(m.inputs), 0]
            jac += [1, c, get_entries(c, range(len(m.outputs))), len(m.outputs), 0]
        self.gs, self.n_gs = _array(_I64, gs), len(gs) // 5
        self.jac, self.n_jac = _array(_I64, jac), len(jac) // 5
        self.e_vr = _array(ctypes.c_uint32, e_vr)
        self.e_kind, self.e_a = _array(_I64, e_kind), _array(_I64, e_a)
        self.e_const = _array(ctypes.c_double, e_const)
        self.e_add0, self.e_addn, self.add_cols = _array(_I64, e_add0), _array(_I64, e_addn), _array(_I64, add_cols)
        self.g_vr, self.g_slot = _array(ctypes.c_uint32, g_vr), _array(_I64, g_slot)
        size = max(self.width, max((len(m.inputs) for m in members), default=1), 1)
        self.frozen = (ctypes.c_double * size)()
        self.buf = (ctypes.c_double * size)()
        self.fail = (_I64(), _I64(), ctypes.c_int())

    def run(self, u: np.ndarray, ref: np.ndarray, t0: float, jacobi: bool) -> np.ndarray:
        """One trial: ``u`` (N, n_inputs) and ``ref`` (N, n_reference) C-contiguous float64."""
        from . import native

        system, plants = self.system, self.plants
        n = len(u)
        u = np.ascontiguousarray(u, dtype=np.float64)
        ref = np.ascontiguousarray(ref, dtype=np.float64)
        if ref.shape[1] == 0:
            ref = _NO_REFERENCE     # row n at ref + n * 0: one element serves every sample
        y = np.empty((n, self.width))
        values = np.zeros(max(1, self.width))
        for c, p in enumerate(plants):
            try:
                p._begin(t0)
                if c in self.exit_first:
                    p._fmi.exit_init()
            except PlantError:
                raise
            except Exception as exc:
                raise p._fault(exc, t0) from None
        fc, fs, fcall = self.fail
        for begin in range(0, n, native.CHUNK):
            status = self.lib.cosim_system_run(
                self.n_comp, ctypes.addressof(self.fmi), ctypes.addressof(self.set_fn), ctypes.addressof(self.get_fn),
                ctypes.addressof(self.step_fn), ctypes.addressof(self.exit_fn), ctypes.addressof(self.inst),
                ctypes.addressof(self.factor), ctypes.addressof(self.gs), self.n_gs, ctypes.addressof(self.jac),
                self.n_jac, 1 if jacobi else 0, ctypes.addressof(self.e_vr), ctypes.addressof(self.e_kind),
                ctypes.addressof(self.e_a), ctypes.addressof(self.e_const), ctypes.addressof(self.e_add0),
                ctypes.addressof(self.e_addn), ctypes.addressof(self.add_cols), ctypes.addressof(self.g_vr),
                ctypes.addressof(self.g_slot), values.ctypes.data, self.width, ctypes.addressof(self.frozen),
                ctypes.addressof(self.buf), u.ctypes.data, u.shape[1], ref.ctypes.data, ref.shape[1],
                y.ctypes.data, n, t0, system.step, begin, min(n, begin + native.CHUNK),
                ctypes.byref(fc), ctypes.byref(fs), ctypes.byref(fcall))
            if status:
                from fmpy.fmi1 import FMICallException

                p = plants[fc.value]
                exc = FMICallException(function=self._names[fc.value][fcall.value], status=status)
                at = fs.value
                raise p._fault(exc, t0 + at * system.step, u[at] if 0 <= at < n else None) from None
        return y
