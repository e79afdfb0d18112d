"""The FMI 3.0 adapters: the only place that speaks fmpy's FMI 3.0 API.

:class:`Fmi3` drives a co-simulation FMU, :class:`Fmi3ME` a model-exchange one (integrated as
:class:`cosim.fmu.model_exchange.ModelExchange` says).  Beyond the FMI 2.0 adapters' calls they move
whole array variables (``set_array``, ``get_array``) and set structural parameters in configuration
mode (``configure``).
"""

from __future__ import annotations

import ctypes

import numpy as np

from .model_exchange import ModelExchange

#: the C type of each FMI 3 numeric type
_NUMERIC = {"Float64": ctypes.c_double, "Float32": ctypes.c_float, "Int8": ctypes.c_int8, "UInt8": ctypes.c_uint8,
            "Int16": ctypes.c_int16, "UInt16": ctypes.c_uint16, "Int32": ctypes.c_int32, "UInt32": ctypes.c_uint32,
            "Int64": ctypes.c_int64, "UInt64": ctypes.c_uint64}


class Fmi3:
    """An FMI 3.0 co-simulation FMU, instantiated with cosim's logger."""

    def __init__(self, md, unzipdir: str, instance_name: str, log):
        from fmpy.fmi3 import fmi3Boolean, fmi3Float64

        self.fmu = self._load(md, unzipdir, instance_name)
        self.fmu.instantiate(logMessage=lambda env, status, category, message: log(status, category, message))
        self.c = self.fmu.component
        self._flags = [fmi3Boolean() for _ in range(3)]
        self._last = fmi3Float64()

    def _load(self, md, unzipdir: str, instance_name: str):
        from fmpy.fmi3 import FMU3Slave

        return FMU3Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                         instanceName=instance_name)

    def start(self, t0: float) -> None:
        pass

    def enter_init(self, t0: float) -> None:
        self.fmu.enterInitializationMode(startTime=t0)

    def exit_init(self) -> None:
        self.fmu.exitInitializationMode()

    def set_real(self, vrs, values) -> None:   # an array variable's vr carries all its values
        self.fmu.fmi3SetFloat64(self.c, vrs, len(vrs), values, len(values))

    def get_real(self, vrs, out) -> None:
        self.fmu.fmi3GetFloat64(self.c, vrs, len(vrs), out, len(out))

    def set_typed(self, vtype: str, vrs, values) -> None:
        """Set variables of one FMI 3 numeric type from float64 ``values`` (all values of ``vrs``, row-major):
        a Float32 is rounded to the nearest float32."""
        ctype = _NUMERIC[vtype]
        converted = np.ascontiguousarray(values, dtype=np.ctypeslib.as_ctypes_type(ctype))
        getattr(self.fmu, "fmi3Set" + vtype)(self.c, vrs, len(vrs), converted.ctypes.data_as(ctypes.POINTER(ctype)),
                                            len(converted))

    def get_typed(self, vtype: str, vrs, count: int) -> np.ndarray:
        """The ``count`` values of variables of one FMI 3 numeric type, as float64."""
        ctype = _NUMERIC[vtype]
        out = np.empty(count, dtype=np.ctypeslib.as_ctypes_type(ctype))
        getattr(self.fmu, "fmi3Get" + vtype)(self.c, vrs, len(vrs), out.ctypes.data_as(ctypes.POINTER(ctype)), count)
        return out.astype(np.float64)

    def set_scalar(self, vtype: str, vr: int, value) -> None:
        setter = {"Float64": self.fmu.setFloat64, "Int32": self.fmu.setInt32, "Boolean": self.fmu.setBoolean,
                  "Int64": self.fmu.setInt64, "UInt32": self.fmu.setUInt32, "UInt64": self.fmu.setUInt64}
        setter[vtype]([vr], [value])

    def set_array(self, vr: int, values) -> None:
        """All values of the Float64 array variable ``vr``, row-major."""
        self.fmu.setFloat64([vr], list(values))

    def get_array(self, vr: int, count: int) -> list:
        return self.fmu.getFloat64([vr], count)

    def configure(self, structural) -> None:
        """Set structural parameters ``(type, vr, value)`` in configuration mode (from the instantiated state)."""
        self.fmu.enterConfigurationMode()
        for vtype, vr, value in structural:
            self.set_scalar(vtype, vr, value)
        self.fmu.exitConfigurationMode()

    def do_step(self, t: float, h: float) -> None:
        a, b, c = self._flags
        self.fmu.fmi3DoStep(self.c, t, h, True, ctypes.byref(a), ctypes.byref(b), ctypes.byref(c),
                            ctypes.byref(self._last))

    def reset(self) -> None:
        self.fmu.reset()

    def close(self) -> None:
        self.fmu.freeInstance()


class Fmi3ME(ModelExchange, Fmi3):
    """An FMI 3.0 model-exchange FMU, integrated as :class:`ModelExchange` says: the same held-input
    scheme as FMI 2.0, with fmi3UpdateDiscreteStates for the event iteration (after
    fmi3ExitInitializationMode the FMU is in event mode) and fmi3GetContinuousStateDerivatives."""

    _UPDATE = "fmi3UpdateDiscreteStates"

    def __init__(self, md, unzipdir: str, instance_name: str, log):
        from fmpy.fmi3 import FMU3Model

        self._init_me(md)
        self._make = lambda: FMU3Model(guid=md.guid, unzipDirectory=unzipdir,
                                       modelIdentifier=md.modelExchange.modelIdentifier,
                                       instanceName=instance_name)
        super().__init__(md, unzipdir, instance_name, log)

    def _load(self, md, unzipdir, instance_name):
        return self._make_checked()

    def _update(self):
        return self.fmu.updateDiscreteStates()

    def _derivatives(self):
        return self.fmu.getContinuousStateDerivatives

    def enter_init(self, t0: float) -> None:
        self.fmu.enterInitializationMode(tolerance=self.rtol, startTime=t0)

    def exit_init(self) -> None:
        self.fmu.exitInitializationMode()
        self._after_init()

    def close(self) -> None:
        self._solver = None
        super().close()
