"""The FMI 2.0 adapters: the only place that speaks fmpy's FMI 2.0 API.

:class:`Fmi2` drives a co-simulation FMU, :class:`Fmi2ME` a model-exchange one (integrated as
:class:`cosim.fmu.model_exchange.ModelExchange` says).  Both offer the calls the plant makes
(``start``, ``enter_init``, ``exit_init``, ``set_real``, ``get_real``, ``set_scalar``, ``do_step``,
``reset``, ``close``); fmpy's camelCase stays inside them.
"""

from __future__ import annotations

import ctypes

from .model_exchange import ModelExchange


class Fmi2:
    """An FMI 2.0 co-simulation FMU, instantiated with cosim's logger."""

    def __init__(self, md, unzipdir: str, instance_name: str, log):
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        import fmpy

        self.fmu = self._load(md, unzipdir, instance_name)
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(
            lambda env, name, status, category, message: log(status, category, message))
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
        try:
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(ctypes.byref(self._callbacks))  # formats the FMU's printf-style messages
        except Exception:  # no native proxy for this platform: messages arrive unformatted
            pass
        self.fmu.instantiate(callbacks=self._callbacks)
        self.c = self.fmu.component
        self._log_errors(md)

    def _log_errors(self, md) -> None:
        """Switch on debug logging of an FMU cosim did not build.

        An FMU may stay silent while debug logging is off: PythonFMU then drops the text of a Python
        exception in do_step (it logs it with an empty category, so no category filter lets it
        through), and a failure would read only "status 4 (fatal)".  cosim's log keeps the first and
        last lines of each trial only (cosim.fmu.log), so a chatty vendor FMU costs time, not memory;
        cosim's own FMUs log nothing per step and keep logging off."""
        if md.generationTool == "cosim":
            return
        try:
            self.fmu.setDebugLogging(True, [])
        except Exception:   # an FMU that refuses keeps its default logging; the run goes on
            pass

    def _load(self, md, unzipdir: str, instance_name: str):
        from fmpy.fmi2 import FMU2Slave

        return FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                         instanceName=instance_name)

    def start(self, t0: float) -> None:
        self.fmu.setupExperiment(startTime=t0)

    def enter_init(self, t0: float) -> None:
        self.fmu.enterInitializationMode()

    def exit_init(self) -> None:
        self.fmu.exitInitializationMode()

    def set_real(self, vrs, values) -> None:
        self.fmu.fmi2SetReal(self.c, vrs, len(vrs), values)

    def get_real(self, vrs, out) -> None:
        self.fmu.fmi2GetReal(self.c, vrs, len(vrs), out)

    def set_typed(self, vtype: str, vrs, values) -> None:
        """Set Real variables (an FMI 2.0 ILC input is a Real: cosim.fmu.variables.refusal)."""
        if vtype != "Real":
            raise ValueError(f"cosim sets no FMI 2.0 {vtype} input per sample")
        buf = (ctypes.c_double * len(values))(*values)
        self.fmu.fmi2SetReal(self.c, vrs, len(vrs), buf)

    def get_typed(self, vtype: str, vrs, count: int):
        """The values of Real or Integer variables, as float64."""
        if vtype == "Integer":
            buf = (ctypes.c_int * count)()
            self.fmu.fmi2GetInteger(self.c, vrs, len(vrs), buf)
        else:
            buf = (ctypes.c_double * count)()
            self.fmu.fmi2GetReal(self.c, vrs, len(vrs), buf)
        return [float(x) for x in buf]

    def set_scalar(self, vtype: str, vr: int, value) -> None:
        setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger, "Boolean": self.fmu.setBoolean}
        setter[vtype]([vr], [value])

    def do_step(self, t: float, h: float) -> None:
        self.fmu.fmi2DoStep(self.c, t, h, 1)

    def reset(self) -> None:
        self.fmu.reset()

    def close(self) -> None:
        self.fmu.freeInstance()


class Fmi2ME(ModelExchange, Fmi2):
    """An FMI 2.0 model-exchange FMU, integrated as :class:`ModelExchange` says."""

    def __init__(self, md, unzipdir: str, instance_name: str, log):
        from fmpy.fmi2 import FMU2Model

        self._init_me(md)
        self._make = lambda: FMU2Model(guid=md.guid, unzipDirectory=unzipdir,
                                       modelIdentifier=md.modelExchange.modelIdentifier,
                                       instanceName=instance_name)
        super().__init__(md, unzipdir, instance_name, log)

    def _load(self, md, unzipdir, instance_name):
        return self._make_checked()

    def start(self, t0: float) -> None:
        self.fmu.setupExperiment(tolerance=self.rtol, startTime=t0)

    def exit_init(self) -> None:
        self.fmu.exitInitializationMode()
        self._after_init()

    def close(self) -> None:
        self._solver = None
        super().close()
