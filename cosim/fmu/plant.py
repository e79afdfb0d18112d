"""FMU plants: open a bundled plant or any co-simulation ``.fmu`` and run whole trials on it.

An FMU that offers only model exchange (FMI 2.0 or 3.0) runs the same way: :class:`_ModelExchange`
holds the inputs over each communication step and integrates the states with fmpy's CVode, handling
time and state events as the standard says (no native path).

An :class:`FmuPlant` extracts and instantiates its FMU once; each :meth:`FmuPlant.run_trial`
resets it, applies the parameters, initializes at ``t0`` and steps it sample by sample, with the
time of sample ``n`` computed as ``t0 + n*h`` (never accumulated).  FMI 2.0 and FMI 3.0 are two
small adapters behind one interface; fmpy's camelCase stays inside them.  A trial that needs no
per-sample Python (no ``feedback``) runs in one call into compiled code (:mod:`cosim.fmu.native`) over
the FMU's own function pointers, with bit-identical results; without a C compiler it falls back to
the Python loop after one warning.  ``plant.native = False`` forces the Python loop.

FMI 3 array variables are named by element (``u[2]``, ``A[1,2]``: zero-based, one index per
dimension, row-major): the whole array moves over each FMI call (one value reference, all its
values) and the chosen elements are scattered and gathered in Python (such plants always use the
Python loop).  Structural parameters (FMI 3, e.g. an array's size) are set in configuration mode at
the start of every trial, before the other parameters; array parameters are set whole (flat or
nested) or by element.

Sample convention: ``inputs[n]`` is applied at ``time[n]`` and held until ``time[n+1]``;
``outputs[n]`` are the FMU's outputs at ``time[n]`` after ``inputs[n]`` is set.  A trial of N
samples therefore makes N - 1 communication steps.  With this convention the ``lti`` plant
``0.09516 q^-1 / (1 - 0.9048 q^-1)`` answers an impulse at n = 0 with ``y[0] = 0``, ``y[1] = 0.09516``.
"""

from __future__ import annotations

import ctypes
import functools
import shutil
import tempfile
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FmuFailure, PlantError, did_you_mean
from .log import FmuLog


@dataclass(frozen=True)
class Trial:
    """One trial's signals; every array has one row per sample.

    Attributes
    ----------
    time : ndarray, shape (N,)
        ``t0 + n*h``.
    inputs : ndarray, shape (N, n_inputs)
        What was sent to the FMU's ILC inputs (for a reference input: r + u_k).
    measured : ndarray, shape (N, n_measured)
        The outputs the learner may use (y).
    controlled : ndarray, shape (N, n_controlled)
        The outputs the task is judged on (z).
    outputs : mapping of str to ndarray, shape (N,)
        Every recorded FMU output by its own name.
    """

    time: np.ndarray
    inputs: np.ndarray
    measured: np.ndarray
    controlled: np.ndarray
    outputs: Mapping[str, np.ndarray] = field(default_factory=dict)

    @property
    def n_samples(self) -> int:
        return len(self.time)


# --- FMI adapters: the only place that speaks fmpy ----------------------------------------------


class _Fmi2:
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

    def set_scalar(self, vtype: str, vr: int, value) -> None:
        setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger, "Boolean": self.fmu.setBoolean}
        setter[vtype]([vr], [value])

    def do_step(self, t: float, h: float) -> None:
        self.fmu.fmi2DoStep(self.c, t, h, 1)

    def reset(self) -> None:
        self.fmu.reset()

    def close(self) -> None:
        self.fmu.freeInstance()


class _StepFailed(RuntimeError):
    """Integrating a model-exchange FMU over one communication step failed (named like a DoStep)."""


class _ModelExchange:
    """A model-exchange FMU driven like a co-simulation one (FMI 2.0 and 3.0 share this scheme).

    Per communication step the inputs are held (zero-order hold, as a co-simulation FMU holds them)
    and the continuous states are integrated from t to t + h by fmpy's CVode (SUNDIALS, BDF with a
    dense Newton solver) with relative tolerance ``rtol`` and absolute tolerance ``rtol`` times each
    state's nominal value.  CVode is restarted at every communication point, because the held input
    jumps there (a multistep method must not step across the discontinuity), and after every event.

    Events as the standards have them: event iteration (fmi2NewDiscreteStates / fmi3UpdateDiscreteStates
    until no new discrete states are needed) runs at the end of initialization and in event mode at
    every time event (the FMU's nextEventTime, stepped to exactly), state event (CVode's root finding
    on the event indicators) or step event (fmi2/3CompletedIntegratorStep asking for event mode);
    each event ends with enterContinuousTimeMode and a re-initialized solver (the states may have
    jumped)."""

    rtol = 1e-10
    max_solver_steps = 100_000   # CVode's internal steps per call (fmpy's default 500 is too few at rtol)
    _MAX_EVENT_ITERATIONS = 1000
    _UPDATE = "fmi2NewDiscreteStates"

    def _init_me(self, md) -> None:
        self.md = md
        self.nx = int(md.numberOfContinuousStates or 0)
        self.nz = int(md.numberOfEventIndicators or 0)
        self._solver = None
        self._next_event = None

    def _update(self):
        """One event-iteration round: (needed, terminate, nominals changed, values changed,
        next event time defined, next event time)."""
        return self.fmu.newDiscreteStates()

    def _derivatives(self):
        return self.fmu.getDerivatives

    def _make_checked(self):
        try:
            return self._make()
        except AttributeError as exc:   # fmpy looks each function up in the library
            missing = str(exc).rsplit(":", 1)[-1].strip()
            raise RuntimeError(f"the binary does not export {missing}, which its <ModelExchange> interface "
                               "needs") from None

    def _after_init(self) -> None:
        """Initialization has left the FMU in event mode: iterate, then continuous-time mode."""
        self._events()
        self.fmu.enterContinuousTimeMode()

    def _events(self) -> None:
        """Event iteration: new discrete states until the FMU needs no more."""
        for _ in range(self._MAX_EVENT_ITERATIONS):
            needed, terminate, _, _, defined, next_time = self._update()
            if terminate:
                raise _StepFailed(f"the FMU asked to terminate the simulation ({self._UPDATE})")
            if not needed:
                self._next_event = next_time if defined else None
                return
        raise _StepFailed(f"event iteration did not settle in {self._MAX_EVENT_ITERATIONS} rounds")

    def _event(self) -> None:
        self.fmu.enterEventMode()
        self._events()
        self.fmu.enterContinuousTimeMode()

    def _restart(self, t: float) -> None:
        from fmpy.sundials import CVodeSolver

        if self._solver is None:
            fmu = self.fmu
            self._solver = CVodeSolver(
                nx=self.nx, nz=self.nz, get_x=fmu.getContinuousStates, set_x=fmu.setContinuousStates,
                get_dx=self._derivatives(), get_z=fmu.getEventIndicators,
                get_nominals=fmu.getNominalsOfContinuousStates, set_time=fmu.setTime, input=_HeldInput(),
                startTime=t, relativeTolerance=self.rtol, maxNumSteps=self.max_solver_steps)
        else:
            self._solver.reset(t)

    @staticmethod
    def _same_time(a: float, b: float) -> bool:
        return abs(a - b) <= 1e-12 * max(1.0, abs(b))

    def do_step(self, t: float, h: float) -> None:
        end = t + h
        try:
            self.fmu.setTime(t)
            if self._next_event is not None and (self._next_event <= t or self._same_time(self._next_event, t)):
                self._event()   # a time event at this communication point (t0 + n*h rounds either way)
            self._restart(t)   # the input set at t starts a new smooth piece
            now = t
            while now < end:
                target = end
                if self._next_event is not None and now < self._next_event < end \
                        and not self._same_time(self._next_event, end):
                    target = self._next_event
                state_event, _, now = self._solver.step(now, target)
                if not state_event and self._same_time(now, target):
                    now = target
                self.fmu.setTime(now)
                step_event, terminate = self.fmu.completedIntegratorStep()
                if terminate:
                    raise _StepFailed(f"the FMU asked to terminate the simulation at t = {now:.9g} s")
                time_event = self._next_event is not None and (now >= self._next_event
                                                               or self._same_time(now, self._next_event))
                if state_event or step_event or time_event:
                    self._event()
                    if now < end:
                        self._restart(now)
        except _StepFailed:
            raise
        except Exception as exc:
            raise _StepFailed(f"integrating the model-exchange FMU with CVode failed: {str(exc).rstrip('.')}") from None


class _Fmi2ME(_ModelExchange, _Fmi2):
    """An FMI 2.0 model-exchange FMU, integrated as :class:`_ModelExchange` says."""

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


class _HeldInput:
    """What fmpy's CVodeSolver calls to apply inputs at time t: nothing, they are held (ZOH)."""

    def apply(self, t) -> None:
        pass


class _Fmi3:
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


class _Fmi3ME(_ModelExchange, _Fmi3):
    """An FMI 3.0 model-exchange FMU, integrated as :class:`_ModelExchange` says: the same held-input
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


# --- the plant ------------------------------------------------------------------------------------

_REAL_TYPES = ("Real", "Float64")


@dataclass(frozen=True)
class _Var:
    name: str
    vr: int
    type: str
    causality: str
    unit: str | None
    dims: tuple = ()     # FMI 3 array: per dimension (fixed size or None, vr of the structural parameter or None)
    start: str | None = None


class FmuPlant:
    """A co-simulation FMU that runs trials.

    Parameters
    ----------
    fmu : str or Path
        Path to a ``.fmu`` file.
    inputs : sequence of str, optional
        FMU inputs that receive the trial input, in column order. Default: every Real input.
    measured, controlled : sequence of str, optional
        FMU outputs that are measured (learned from) and controlled (evaluated). Default: every
        Real output, for both.
    parameters : mapping of str to value, optional
        Parameter values by FMU variable name, applied at the start of every trial.
    step : float, optional
        Communication step h in seconds. Default: the FMU's default experiment step size.
    label : str, optional
        How messages name this plant (default: the file name).
    units : mapping of str to str, optional
        The unit the caller expects of a variable, by name; a different declared unit is an error (a
        unit mismatch is never silently scaled), a variable without one takes the caller's.
    accept_step : bool, optional
        Run at ``step`` even where the FMU's description advises against it (no warning for a step
        off its fixed internal step, no refusal of a step other than its only one).
    """

    def __init__(self, fmu: str | Path, *, inputs: Sequence[str] | None = None,
                 measured: Sequence[str] | None = None, controlled: Sequence[str] | None = None,
                 parameters: Mapping[str, object] | None = None, step: float | None = None,
                 label: str | None = None, instance_name: str = "cosim", units: Mapping[str, str] | None = None,
                 accept_step: bool = False):
        from .archive import check_binary, interface_refusal, read_description, safe_extract

        self.path = Path(fmu)
        self.label = label or self.path.name
        if not self.path.is_file():
            raise PlantError(f"{self.path}: no such FMU file")
        self.log = FmuLog()      # bounded: the first and last lines of each trial (cosim.fmu.log)
        try:
            md = read_description(self.path, self.label)
        except PlantError:
            raise
        except Exception as exc:
            raise PlantError(f"{self.label}: cannot read modelDescription.xml: {exc}") from None
        refusal = interface_refusal(md, self.label)
        if refusal:
            raise PlantError(refusal)
        self.model_description = md
        self.fmi_version = 2 if md.fmiVersion == "2.0" else 3
        self.model_exchange = md.coSimulation is None   # integrated by _Fmi2ME / _Fmi3ME
        self.variables = {v.name: _Var(v.name, v.valueReference, v.type, v.causality,
                                       v.unit or (v.declaredType.unit if v.declaredType is not None else None),
                                       tuple((int(d.start) if d.start is not None else None,
                                              d.valueReference if d.start is None else None)
                                             for d in getattr(v, "dimensions", None) or ()),
                                       v.start if isinstance(v.start, str) else None)
                          for v in md.modelVariables}
        self._by_vr = {v.vr: v for v in self.variables.values()}
        self._arrays = any(v.dims for v in self.variables.values())
        self.parameters: dict[str, object] = {}
        self.set_parameters(parameters or {})   # first: a structural parameter sizes the arrays
        self.input_names = self._pick(inputs, self._names(_REAL_TYPES, ("input",)), "input", ("input",))
        outs = self._names(_REAL_TYPES, ("output",))
        self.measured_names = self._pick(measured, outs, "measured output", ("output", "local"))
        self.controlled_names = self._pick(controlled, outs, "controlled output", ("output", "local"))
        self.recorded_names = list(dict.fromkeys([*self.measured_names, *self.controlled_names, *outs]))
        self._layout, self._times = None, {}
        de = md.defaultExperiment
        default_step = float(de.stepSize) if de is not None and de.stepSize else None
        self.step = float(step) if step is not None else default_step
        if self.step is None or not self.step > 0:
            raise PlantError(f"{self.label}: the FMU declares no default step size; give the communication step "
                             f"as [plant] step (expected a number > 0 but was "
                             f"{'not given' if step is None else repr(step)})")
        self.start_time = float(de.startTime) if de is not None and de.startTime else 0.0
        self._check_step(md, default_step, accept_step)
        self._check_units(units or {})

        self._plan_transfers()
        self._unzipdir = tempfile.mkdtemp(prefix="cosim-fmu-")
        try:
            safe_extract(self.path, self._unzipdir, self.label)
            check_binary(md, self._unzipdir, self.fmi_version, self.label)
            adapter = ((_Fmi2ME if self.fmi_version == 2 else _Fmi3ME) if self.model_exchange
                       else _Fmi2 if self.fmi_version == 2 else _Fmi3)
            self._fmi = adapter(md, self._unzipdir, instance_name, self._record_log)
        except PlantError:
            shutil.rmtree(self._unzipdir, ignore_errors=True)
            raise
        except Exception as exc:
            shutil.rmtree(self._unzipdir, ignore_errors=True)
            raise PlantError(f"{self.label}: cannot instantiate: {exc}{self._last_log()}") from None
        self._fresh = True
        self.native = True       # step trials without feedback natively when cosim.fmu.native is available
        self._stepper = None

    # -- configuration -----------------------------------------------------------------------

    def _check_step(self, md, default_step: float | None, accept: bool = False) -> None:
        """The communication step must be one the FMU can take (a model-exchange FMU takes any).

        ``fixedInternalStepSize`` (FMI 3.0, <CoSimulation>) is information for the importer: the FMU
        steps internally at that size, and an importer *can* use it to place its communication points
        on the FMU's grid; the standard does not make a whole multiple a condition of fmi3DoStep (how
        an FMU treats another step is its own business, modelica/fmi-standard#2156).  So a step off
        that grid is run with a warning (kept in ``step_warnings`` for an isolated plant to repeat),
        and ``accept`` silences it.  ``canHandleVariableCommunicationStepSize = false`` with a default
        step is the FMU's own statement that it takes no other: refused unless ``accept``."""
        self.step_warnings: list[str] = []
        cs = md.coSimulation
        if cs is None:
            return
        fixed = getattr(cs, "fixedInternalStepSize", None)
        if fixed:
            fixed = float(fixed)
            ratio = self.step / fixed
            if (abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1) and not accept:
                text = (f"cosim: {self.label}: communication step {self.step:g} s is not a whole multiple of the "
                        f"FMU's fixed internal step {fixed:g} s; FMI 3.0 makes fixedInternalStepSize advice to the "
                        "importer, not a condition of doStep, so the FMU decides how it steps (check its outputs, "
                        "or set [plant] accept_step = true to run this step without this warning)")
                self.step_warnings.append(text)
                warnings.warn(text, stacklevel=3)
        if not getattr(cs, "canHandleVariableCommunicationStepSize", True) and default_step is not None \
                and abs(self.step - default_step) > 1e-12 * default_step and not accept:
            raise PlantError(f"{self.label}: the FMU cannot handle a variable communication step and declares "
                             f"{default_step:g} s, but the step asked for is {self.step:g} s (set [plant] "
                             "accept_step = true to run it anyway)")

    def _check_units(self, units: Mapping[str, str]) -> None:
        """Check the recipe's ``units`` against the FMU's and keep them in ``self.units`` (for summary.json).

        A variable the FMU gives no unit cannot contradict the recipe: the recipe's unit is taken as
        the user's statement and recorded as such (``declared_by_fmu`` false), rather than refusing a
        vendor FMU that simply leaves units out."""
        self.units = {}
        for name, expected in units.items():
            v = self.variables.get(name) or self._element(name)[0]
            if v is None:
                raise PlantError(f"{self.label}: units: no variable '{name}'{did_you_mean(name, self.variables)}")
            if v.unit is None:
                self.units[name] = {"unit": expected, "declared_by_fmu": False,
                                    "note": "the FMU declares no unit for this variable; the unit is the recipe's"}
                continue
            self.units[name] = {"unit": expected, "declared_by_fmu": True}
            if v.unit != expected:
                raise PlantError(f"{self.label}: variable '{name}' has unit '{v.unit}' but '{expected}' is "
                                 "expected (cosim never rescales silently)")

    def _pick(self, names, default, what, causalities) -> list[str]:
        chosen = list(default if names is None else names)
        if not chosen:
            raise PlantError(f"{self.label}: expected at least one {what} but the FMU has none of causality "
                             f"{'/'.join(causalities)}")
        for name in chosen:
            self._check_variable(name, what, causalities)
        return chosen

    # -- FMI 3 array variables: a recipe names one element as ``name[i]`` or ``name[i,j]`` ------
    #
    # Element names are cosim's (FMI 3.0 names only whole arrays): zero-based indices, one per
    # dimension, comma-separated, e.g. ``A[1,2]`` is row 1, column 2 of a matrix A.  The flat
    # position of an element is its row-major (last index fastest) place, which is the order in
    # which FMI 3.0 serializes an array's values over fmi3Get/SetFloat64 and in its start attribute
    # (and NumPy's default C order, as fmpy flattens arrays).

    def _shape(self, v: _Var) -> tuple[int, ...]:
        """The current shape of an FMI 3 array ``v`` (() for a scalar), with the structural parameters set."""
        shape = []
        for size, vr in v.dims:
            if size is None:
                dim = self._by_vr.get(vr)
                size = self.parameters.get(dim.name, int(dim.start or 0)) if dim is not None else 0
            shape.append(int(size))
        return tuple(shape)

    def _count(self, v: _Var) -> int:
        """The number of values of variable ``v`` (1 for a scalar), with the structural parameters set."""
        return int(np.prod(self._shape(v), dtype=np.int64)) if v.dims else 1

    def _shape_text(self, v: _Var) -> str:
        """``4 x 4 (n x n, n = 4)``: the shape and, where a structural parameter gives a dimension, its name."""
        shape = self._shape(v)
        names = [self._by_vr[vr].name if size is None and vr in self._by_vr else str(n)
                 for (size, vr), n in zip(v.dims, shape)]
        text = " x ".join(map(str, shape))
        if any(not x.isdigit() for x in names):
            given = ", ".join(dict.fromkeys(f"{x} = {n}" for x, n in zip(names, shape) if not x.isdigit()))
            text += f" ({' x '.join(names)}, {given})"
        return text

    @staticmethod
    def _element_name(base: str, index: Sequence[int]) -> str:
        return f"{base}[{','.join(map(str, index))}]"

    def _element(self, name: str) -> tuple[_Var | None, int | None]:
        """``u[2]`` of an FMI 3 array variable ``u``: (u, 2); ``A[1,2]`` of a 3 x 3 ``A``: (A, 5); else (None, None)."""
        base, bracket, rest = name.partition("[")
        v = self.variables.get(base)
        if not bracket or v is None or not v.dims or not rest.endswith("]"):
            return None, None
        parts = [x.strip() for x in rest[:-1].split(",")]
        if not all(x.isdigit() for x in parts):
            return None, None
        index = [int(x) for x in parts]
        shape = self._shape(v)
        if len(shape) == 1 and len(index) == 1:
            count = shape[0]
            if index[0] >= count:
                raise PlantError(f"{self.label}: variable '{base}' has {count} elements, index {index[0]} is out of "
                                 f"range (use {base}[0] .. {base}[{count - 1}])" if count else
                                 f"{self.label}: variable '{base}' has 0 elements, index {index[0]} is out of range")
            return v, index[0]
        if len(index) != len(shape):
            first = self._element_name(base, [0] * len(shape))
            raise PlantError(f"{self.label}: variable '{base}' is an array of shape {self._shape_text(v)}: name an "
                             f"element by {len(shape)} zero-based indices, e.g. '{first}', but '{name}' has {len(index)}")
        if any(i >= n for i, n in zip(index, shape)):
            last = self._element_name(base, [n - 1 for n in shape]) if all(shape) else None
            raise PlantError(f"{self.label}: variable '{base}' has shape {self._shape_text(v)}, index "
                             f"[{','.join(map(str, index))}] is out of range"
                             + (f" (use {self._element_name(base, [0] * len(shape))} .. {last})" if last else ""))
        return v, int(np.ravel_multi_index(index, shape))

    def _element_names(self, v: _Var, limit: int | None = None) -> list[str]:
        """Every element of array ``v`` by name, row-major (at most ``limit`` of them)."""
        import itertools

        shape = self._shape(v)
        indices = itertools.product(*(range(n) for n in shape))
        if len(shape) == 1:
            return [f"{v.name}[{i}]" for i in range(shape[0])][:limit]
        return [self._element_name(v.name, i) for i in itertools.islice(indices, limit)]

    def _resolve(self, name: str) -> tuple[_Var, int | None]:
        v = self.variables.get(name)
        return (v, None) if v is not None and not v.dims else self._element(name)

    def _names(self, types, causalities) -> list[str]:
        """Every variable of these types and causalities by name, FMI 3 arrays by element."""
        names = []
        for v in self.variables.values():
            if v.type in types and v.causality in causalities:
                names += self._element_names(v, None if v.causality in ("input", "output") else 1000) \
                    if v.dims else [v.name]
        return names

    def _plan_transfers(self) -> None:
        """Value references and buffers that move the inputs and recorded outputs over the FMI calls.

        Without arrays there is one value per value reference, in column order.  An FMI 3 array moves
        whole (all its values behind one value reference); ``_pos_in``/``_pos_out`` then place each
        column among the values, and undriven input elements keep their start values."""
        def plan(names):
            vrs, offsets, positions, total = [], {}, [], 0
            for name in names:
                v, index = self._resolve(name)
                if v.vr not in offsets:
                    offsets[v.vr] = total
                    vrs.append(v)
                    total += self._count(v)
                positions.append(offsets[v.vr] + (index or 0))
            return vrs, total, np.array(positions, dtype=np.intp)

        ins, n_in, self._pos_in = plan(self.input_names)
        outs, n_out, self._pos_out = plan(self.recorded_names)
        self._vr_in = (ctypes.c_uint * len(ins))(*[v.vr for v in ins])
        self._vr_out = (ctypes.c_uint * len(outs))(*[v.vr for v in outs])
        self._buf_in = (ctypes.c_double * n_in)()
        self._buf_out = (ctypes.c_double * n_out)()
        if not self._arrays:
            self._pos_in = self._pos_out = None
            return
        at = 0
        for v in ins:   # the start values of the elements no column drives
            count = self._count(v)
            try:
                starts = [float(x) for x in (v.start or "").split()] if v.dims else []
            except ValueError:
                starts = []
            starts = (starts + [starts[-1] if starts else 0.0] * count)[:count]
            self._buf_in[at:at + count] = starts
            at += count
        self._view_in = np.frombuffer(self._buf_in, dtype=float)
        self._view_out = np.frombuffer(self._buf_out, dtype=float)

    def _check_variable(self, name: str, what: str, causalities: Sequence[str]) -> _Var:
        v = self.variables.get(name)
        if v is not None and v.dims and what != "parameter":
            raise PlantError(f"{self.label}: variable '{name}' is an array of {self._count(v)} elements: name one "
                             f"element as the {what}, e.g. '{name}[0]'")
        if v is None:
            v = self._element(name)[0]
        if v is None:
            candidates = self._names(set(x.type for x in self.variables.values()), causalities)
            listed = candidates
            if what == "parameter":   # arrays are set whole or by element: suggest both, list them whole
                arrays = [x.name for x in self.variables.values() if x.dims and x.causality in causalities]
                listed = [c for c in candidates if c.partition("[")[0] not in arrays] + arrays
                candidates = [*arrays, *candidates]
            raise PlantError(f"{self.label}: no variable '{name}' to use as {what}{did_you_mean(name, candidates)}"
                             f"; {'/'.join(causalities)} variables are: {', '.join(listed) or '(none)'}")
        if v.causality not in causalities:
            raise PlantError(f"{self.label}: variable '{name}' cannot be the {what}: expected causality "
                             f"{' or '.join(causalities)} but it is {v.causality}")
        if what != "parameter" and v.type not in _REAL_TYPES:
            raise PlantError(f"{self.label}: variable '{name}' cannot be the {what}: expected a Real but it is {v.type}")
        return v

    def set_parameters(self, values: Mapping[str, object]) -> None:
        """Set parameters by FMU variable name; they take effect from the next trial on.

        Structural parameters (FMI 3) are taken first, whatever the order of ``values``: they size
        the arrays, which are then checked against the new dimensions.  An FMI 3 array parameter is
        set whole, as a flat list in row-major order or as a nested list of its shape (``A = [[0.0,
        1.0], [-4.0, -2.0]]``), or element by element with zero-based indices (``"A[1,0]" = -4.0``);
        elements named beside a whole array override it, elements alone change only themselves."""
        def structural(name):
            v = self.variables.get(name)
            return v is not None and v.causality == "structuralParameter"

        ordered = sorted(values.items(), key=lambda item: not structural(item[0]))
        resized = False
        for name, value in ordered:
            v, index = self._element(name)
            if v is not None:   # one element of an array parameter
                self._check_variable(v.name, "parameter", ("parameter", "structuralParameter"))
                self._array_type(v, name)
                shape = self._shape(v)
                key = self._element_name(v.name, np.unravel_index(index, shape)) if len(shape) > 1 else \
                    f"{v.name}[{index}]"
                self.parameters[key] = _coerce(self.label, name, v.type, value)
                continue
            v = self._check_variable(name, "parameter", ("parameter", "structuralParameter"))
            if v.dims:
                self._array_type(v, name)
                self.parameters[name] = self._array_value(v, name, value)
                continue
            old = self.parameters.get(name)
            self.parameters[name] = _coerce(self.label, name, v.type, value,
                                            _declared_range(self.model_description, name, self.path))
            resized |= v.causality == "structuralParameter" and old != self.parameters[name]
        if resized:   # arrays set before (or beside) a new size must fit it
            for name, value in list(self.parameters.items()):
                v = self.variables.get(name)
                if v is not None and v.dims and len(value) != self._count(v):
                    raise PlantError(f"{self.label}: parameter '{name}' has shape {self._shape_text(v)} but the value "
                                     f"set has {len(value)} elements; set it again for the new size")
                if v is None:
                    self._element(name)
        if self._arrays and hasattr(self, "recorded_names"):   # a new array size: check the elements again
            for name in [*self.input_names, *self.recorded_names]:
                self._resolve(name)
            self._plan_transfers()

    def _array_type(self, v: _Var, name: str) -> None:
        if v.type != "Float64":
            raise PlantError(f"{self.label}: parameter '{name}' is an array of {v.type}, which cosim cannot set yet "
                             "(it sets Float64 arrays)")

    def _array_value(self, v: _Var, name: str, value) -> tuple:
        """``value`` (flat row-major, or nested of the array's shape) as the tuple of its values in row-major order."""
        def shape_of(x):
            if isinstance(x, (list, tuple, np.ndarray)):
                inner = {shape_of(e) for e in x}
                if None in inner or len(inner) > 1:
                    return None
                return (len(x), *(inner.pop() if inner else ()))
            return ()

        shape, given = self._shape(v), shape_of(value)
        count = self._count(v)
        if given is None:
            raise PlantError(f"{self.label}: parameter '{name}' has shape {self._shape_text(v)} but the value is a "
                             f"ragged nested list (rows of different lengths)")
        if given != shape and given != (count,):
            found = "is a single number" if given == () else f"has shape {' x '.join(map(str, given))}"
            raise PlantError(f"{self.label}: parameter '{name}' has shape {self._shape_text(v)} but the value "
                             f"{found} (give {count} numbers row-major, or a nested list of shape "
                             f"{' x '.join(map(str, shape))})")
        flat = np.asarray(value, dtype=object).reshape(-1) if count else []
        names = self._element_names(v)
        return tuple(_coerce(self.label, element, v.type, x) for element, x in zip(names, flat))

    # -- trials ------------------------------------------------------------------------------

    @property
    def n_inputs(self) -> int:
        return len(self.input_names)

    def time_vector(self, n_samples: int, t0: float | None = None) -> np.ndarray:
        """``t0 + n*h`` for n = 0 .. n_samples - 1."""
        t0 = self.start_time if t0 is None else t0
        return t0 + np.arange(n_samples) * self.step

    def _as_input(self, u) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if u.ndim == 1:
            u = u[:, None]
        if u.ndim != 2 or u.shape[1] != self.n_inputs or u.shape[0] < 1:
            raise PlantError(f"{self.label}: trial input has shape {u.shape} but the plant has {self.n_inputs} "
                             f"input(s) ({', '.join(self.input_names)}): expected (N, {self.n_inputs}) with N >= 1")
        return u

    def _samples(self, u: np.ndarray, t0: float, feedback=None) -> Iterator[np.ndarray]:
        """Run one trial, yielding the recorded outputs of each sample as soon as they are known.

        With ``feedback``, row n of ``u`` is replaced by ``feedback.input(n)`` before it is set, and
        ``feedback.observe(n, measured)`` gets the measured outputs of sample n once they are read."""
        fmi, h = self._fmi, self.step
        n_samples = len(u)
        try:
            self._begin(t0)
            n_measured = len(self.measured_names)
            for n in range(n_samples):
                if feedback is not None:
                    u[n] = feedback.input(n)
                if self._pos_in is None:
                    self._buf_in[:] = u[n]
                else:
                    self._view_in[self._pos_in] = u[n]
                fmi.set_real(self._vr_in, self._buf_in)
                if n == 0:
                    fmi.exit_init()
                fmi.get_real(self._vr_out, self._buf_out)
                if self._pos_out is None:
                    row = np.frombuffer(self._buf_out, dtype=float).copy()
                else:
                    row = self._view_out[self._pos_out]
                if feedback is not None:
                    feedback.observe(n, row[:n_measured])
                yield row
                if n < n_samples - 1:
                    fmi.do_step(t0 + n * h, h)
        except PlantError:
            raise
        except Exception as exc:
            n = locals().get("n")
            raise self._fault(exc, t0 + n * h if n is not None else t0, u[n] if n is not None else None) from None

    def _begin(self, t0: float) -> None:
        """Reset (after the first trial), set the parameters and enter initialization mode at ``t0``."""
        fmi = self._fmi
        self.log.new_trial()
        if not self._fresh:
            fmi.reset()
        self._fresh = False
        fmi.start(t0)
        structural = [(v.type, v.vr, value) for v, value in
                      ((self.variables.get(name), value) for name, value in self.parameters.items())
                      if v is not None and v.causality == "structuralParameter"]
        if structural:   # FMI 3: array sizes are set in configuration mode, before everything else
            fmi.configure(structural)
        arrays: dict[str, list] = {}     # array parameters set whole (elements patched in below)
        elements: dict[str, list] = {}   # array parameters set by element: {array: [(position, value)]}
        for name, value in self.parameters.items():
            v = self.variables.get(name)
            if v is None:   # an element of an array parameter
                v, index = self._element(name)
                elements.setdefault(v.name, []).append((index, value))
            elif v.dims:
                arrays[name] = list(value)
            elif v.causality != "structuralParameter":
                self._set_parameter(name, value, lambda: fmi.set_scalar(v.type, v.vr, value))
        for name, values in arrays.items():
            for index, value in elements.pop(name, []):
                values[index] = value
            self._set_parameter(name, values, lambda: fmi.set_array(self.variables[name].vr, values))
        fmi.enter_init(t0)
        for name, changes in elements.items():   # the FMU's own values, read in initialization mode, patched
            v = self.variables[name]
            values = list(fmi.get_array(v.vr, self._count(v)))
            for index, value in changes:
                values[index] = value
            self._set_parameter(name, values, lambda: fmi.set_array(v.vr, values))

    def _set_parameter(self, name: str, value, call) -> None:
        try:
            call()
        except Exception as exc:   # the recipe's value, refused: a user error, not the FMU failing
            shown = f"{value!r}" if not isinstance(value, list) or len(value) <= 16 else f"[{len(value)} values]"
            raise PlantError(f"{self.label}: parameter '{name}' = {shown} was refused: "
                             f"{str(exc).rstrip('.')}{self._last_log()}") from None

    def _native_stepper(self):
        """The compiled whole-trial loop for this instance (cosim.fmu.native), or None to use Python
        (always for a model-exchange FMU: its steps are integrated in Python, see _Fmi2ME)."""
        if self.model_exchange or self._arrays:   # the native loop moves one value per value reference
            return None
        if self._stepper is None:
            from . import native

            lib = native.library()
            if lib is None:
                return None
            self._stepper = native.Stepper(lib, self.fmi_version, self._fmi.fmu.dll, self._fmi.c,
                                           self._vr_in, self._vr_out)
        return self._stepper

    def _native_plan(self, feedback, u: np.ndarray):
        """The native description of an in-trial ``feedback`` policy (its ``native_plan()``, e.g.
        cosim.fmu.native.FnoilcPlan) when this plant can run it natively, else None (the Python loop)."""
        describe = getattr(feedback, "native_plan", None)
        if describe is None or not self.native or self._native_stepper() is None:
            return None
        plan = describe()
        if plan is None or plan.u.shape != u.shape or plan.n_channels > len(self.measured_names):
            return None
        return plan

    def _run_native(self, stepper, u: np.ndarray, t0: float, out: np.ndarray, plan=None) -> None:
        """One trial in one native call; the same sample convention, results and errors as _samples.
        With ``plan`` (an in-trial policy, see _native_plan) ``u`` receives the inputs applied."""
        n = None
        try:
            self._begin(t0)
            if plan is None:
                status, n, call = stepper.run(u, out, t0, self.step)
            else:
                status, n, call = stepper.run_fnoilc(plan, u, out, t0, self.step)
            if status:
                from fmpy.fmi1 import FMICallException

                raise FMICallException(function=call, status=status)
        except PlantError:
            raise
        except Exception as exc:
            raise self._fault(exc, t0 + n * self.step if n is not None else t0,
                              u[n] if n is not None and 0 <= n < len(u) else None) from None

    def _fault(self, exc: Exception, t: float, u_row=None) -> PlantError:
        """One line for a failed FMI call at trial time t: the call, when, and what the FMU said.

        A call that fails while the trial runs is the FMU failing (:class:`FmuFailure`, exit code 4) —
        unless the input of that sample (``u_row``) is not finite: an FMU that refuses inf or nan is
        right to, and the fault is the learner's (a :class:`PlantError`, exit code 2)."""
        text = str(exc).rstrip(".")
        when = (f"in the step from t = {t:.6g} s to {t + self.step:.6g} s" if "DoStep" in text or isinstance(exc, _StepFailed)
                else f"at trial time t = {t:.6g} s")
        cls = PlantError if u_row is not None and not np.isfinite(u_row).all() else FmuFailure
        return cls(f"{self.label}: {text} ({when}){self._last_log()}")

    def run_trial(self, u, t0: float | None = None, feedback=None) -> Trial:
        """Run one trial from the input array ``u`` (shape (N,) or (N, n_inputs)).

        ``feedback`` (optional) computes the input inside the trial, sample by sample: an object
        with ``input(n) -> row`` and ``observe(n, measured_row)``; ``u`` then only gives the shape and
        the trial's ``inputs`` are what was applied.  A policy that also offers ``native_plan()``
        (F-NOILC's, cosim.fmu.native.FnoilcPlan) runs inside the native loop, when it is available."""
        u = self._as_input(u).copy()
        t0 = self.start_time if t0 is None else float(t0)
        out = np.empty((len(u), len(self.recorded_names)))
        stepper = self._native_stepper() if feedback is None and self.native else None
        if stepper is not None:   # no per-sample Python needed: the whole trial in one native call
            self._run_native(stepper, u, t0, out)
            return self._trial(u, t0, out)
        plan = self._native_plan(feedback, u)
        if plan is not None:      # a policy the native loop runs itself (F-NOILC's state feedback)
            self._run_native(self._stepper, u, t0, out, plan)
            return self._trial(u, t0, out)
        for n, row in enumerate(self._samples(u, t0, feedback)):
            out[n] = row
        return self._trial(u, t0, out)

    def _trial(self, u: np.ndarray, t0: float, out: np.ndarray) -> Trial:
        layout = getattr(self, "_layout", None)
        if layout is None or layout[0] != self.recorded_names:
            layout = self._layout = (list(self.recorded_names), *self._columns())
        _, col, measured, controlled = layout
        # The time grid is the same every trial: one read-only array, not a new one per trial.
        key = (len(u), t0)
        time = getattr(self, "_times", {}).get(key)
        if time is None:
            time = self.time_vector(len(u), t0)
            time.flags.writeable = False
            self._times = {key: time}
        return Trial(time=time, inputs=u, measured=out[:, measured], controlled=out[:, controlled],
                     outputs={name: out[:, i] for name, i in col.items()})

    def _columns(self):
        """Where the measured and controlled outputs sit among the recorded ones: a slice (a view of
        the trial's array, no copy) when they are side by side, as they are unless a name repeats."""
        col = {name: i for i, name in enumerate(self.recorded_names)}

        def index(names):
            at = [col[n] for n in names]
            if at and at == list(range(at[0], at[0] + len(at))):
                return slice(at[0], at[0] + len(at))
            return at
        return col, index(self.measured_names), index(self.controlled_names)

    # -- logging and life cycle --------------------------------------------------------------

    def _record_log(self, status, category, message) -> None:
        self.log.append(status, category, message)

    def _last_log(self) -> str:
        error = self.log.last_error()
        # one line: an exporter's message may span several (PythonFMU's call, then the exception)
        return f"; the FMU says: {' '.join(part.strip() for part in error.splitlines())}" if error else ""

    def close(self) -> None:
        fmi = getattr(self, "_fmi", None)
        if fmi is not None:
            try:
                fmi.close()
            finally:
                self._fmi = None
                shutil.rmtree(self._unzipdir, ignore_errors=True)

    def __enter__(self) -> FmuPlant:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


#: The range of every FMI integer type: FMI 2's Integer is a 32-bit int (fmi2Integer), FMI 3 names its width.
_INT_RANGES = {"Integer": (-(2**31), 2**31 - 1), "Int8": (-(2**7), 2**7 - 1), "Int16": (-(2**15), 2**15 - 1),
               "Int32": (-(2**31), 2**31 - 1), "Int64": (-(2**63), 2**63 - 1), "UInt8": (0, 2**8 - 1),
               "UInt16": (0, 2**16 - 1), "UInt32": (0, 2**32 - 1), "UInt64": (0, 2**64 - 1)}
_FLOAT32_MAX = 3.4028234663852886e38


def _declared_range(md, name: str, fmu: Path | None = None) -> tuple[float | None, float | None]:
    """The min and max the modelDescription declares for variable ``name`` (None where it declares none).

    fmpy reads them for FMI 2 variables and FMI 3 floats; an FMI 3 integer's come from the XML itself."""
    def number(text):
        try:
            return float(text) if text not in (None, "") else None
        except (TypeError, ValueError):
            return None

    for v in md.modelVariables:
        if v.name == name:
            low, high = number(getattr(v, "min", None)), number(getattr(v, "max", None))
            if low is None and high is None and md.fmiVersion.startswith("3") and fmu is not None:
                low, high = _fmi3_xml_range(str(fmu)).get(name, (None, None))
                low, high = number(low), number(high)
            return low, high
    return None, None


@functools.lru_cache(maxsize=16)
def _fmi3_xml_range(fmu: str) -> dict:
    """{name: (min, max)} of an FMI 3 modelDescription.xml's variables, as written."""
    import xml.etree.ElementTree as ET
    import zipfile

    try:
        with zipfile.ZipFile(fmu) as z:
            root = ET.fromstring(z.read("modelDescription.xml"))
    except Exception:   # the archive was checked when the plant opened; no range is no check
        return {}
    variables = root.find("ModelVariables")
    return {} if variables is None else {e.get("name"): (e.get("min"), e.get("max")) for e in variables}


def _coerce(label: str, name: str, vtype: str, value, declared: tuple = (None, None)):
    """``value`` as the FMI type ``vtype`` takes it, or a PlantError saying why it cannot be.

    Nothing is converted silently: an integer must fit its type (4294967297 into a 32-bit Integer
    would arrive as 1), a Real must be finite (NaN is no parameter value; the bundled FMUs refuse inf
    too) and fit a Float32 when that is its type, a Boolean must be true or false, and any value must
    lie within the min and max the FMU declares (``declared``)."""
    def text(v):
        if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 10**16:
            return f"{float(v):.6g}" if abs(v) < 10**300 else f"a whole number of {len(str(v)[:400])}+ digits"
        return repr(v)

    if vtype in ("Boolean",):
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        raise PlantError(f"{label}: parameter '{name}' is a Boolean: expected true or false but was {text(value)}")
    if vtype in _INT_RANGES:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
            raise PlantError(f"{label}: parameter '{name}' is an Integer: expected a whole number but was {text(value)}")
        low, high = _INT_RANGES[vtype]
        width = "FMI 2 Integer, 32-bit" if vtype == "Integer" else vtype
        if not low <= int(value) <= high:
            raise PlantError(f"{label}: parameter '{name}' is an Integer ({width}): expected a whole number in "
                             f"[{low}, {high}] but was {text(int(value))}")
        value = int(value)
    elif vtype in _REAL_TYPES or vtype == "Float32":
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.floating, np.integer)):
            raise PlantError(f"{label}: parameter '{name}' is a Real: expected a number but was {text(value)}")
        try:
            value = float(value)
        except OverflowError:
            raise PlantError(f"{label}: parameter '{name}' is a Real: expected a finite number but was "
                             f"{text(value)}") from None
        if not np.isfinite(value):
            raise PlantError(f"{label}: parameter '{name}' is a Real: expected a finite number but was {value}")
        if vtype == "Float32" and abs(value) > _FLOAT32_MAX:
            raise PlantError(f"{label}: parameter '{name}' is a Float32: expected a number of magnitude at most "
                             f"{_FLOAT32_MAX:.8g} but was {value:g}")
    else:
        raise PlantError(f"{label}: parameter '{name}' has type {vtype}, which cosim cannot set yet")
    low, high = declared
    if (low is not None and value < low) or (high is not None and value > high):
        wanted = (f"in [{low:g}, {high:g}]" if low is not None and high is not None
                  else f">= {low:g}" if low is not None else f"<= {high:g}")
        raise PlantError(f"{label}: parameter '{name}': expected a value {wanted} (the FMU's declared min/max) but "
                         f"was {value:g}")
    return value


def open_plant(plant: str | Path, *, fmi_version: int | None = None, inputs: Sequence[str] | None = None,
               measured: Sequence[str] | None = None, controlled: Sequence[str] | None = None,
               parameters: Mapping[str, object] | None = None, step: float | None = None,
               units: Mapping[str, str] | None = None, isolate: str = "auto",
               timeout: float | None = None, accept_step: bool = False) -> FmuPlant:
    """Open a bundled plant by name (building its FMU on first use) or any ``.fmu`` by path.

    A bundled plant's inputs, measured and controlled outputs default to the ``[io]`` table of its
    ``variables.toml``; ``fmi_version`` (2 or 3, default 2) picks which of its two builds to run.
    ``isolate``: ``"auto"`` runs FMUs not built by this project in a child process
    (cosim.fmu.isolation), ``"always"`` every FMU, ``"never"`` none.  ``timeout``: the wall-clock limit in
    seconds of opening and of each trial of an isolated FMU (default: derived from the first trial,
    see :func:`cosim.fmu.isolation.trial_limit`); an FMU in this process cannot be stopped, so it has none.
    """
    from . import build as fmu_build

    text = str(plant)
    if text.endswith(".fmu") or Path(text).is_file():
        if fmi_version is not None:
            raise PlantError(f"{text}: fmi_version is only for bundled plants; a .fmu file has its own")
        if isolate in ("auto", "always"):
            from .isolation import IsolatedPlant

            return IsolatedPlant(fmu=text, inputs=inputs, measured=measured, controlled=controlled,
                                 parameters=parameters, step=step, units=units, timeout=timeout,
                                 accept_step=accept_step)
        return FmuPlant(fmu=text, inputs=inputs, measured=measured, controlled=controlled, parameters=parameters,
                        step=step, units=units, accept_step=accept_step)
    fmu_build.check_plant_name(text)
    table = fmu_build.load_table(text)
    built = fmu_build.build_fmu(text, fmi_version or 2)
    kwargs = dict(fmu=built.path, inputs=inputs or table.io.get("ilc_input"),
                  measured=measured or table.io.get("measured"), controlled=controlled or table.io.get("controlled"),
                  parameters=parameters, step=step, label=f"plant '{text}' (FMI {built.fmi_version}.0)", units=units,
                  accept_step=accept_step)
    if isolate == "always":
        from .isolation import IsolatedPlant

        return IsolatedPlant(**kwargs, timeout=timeout)
    return FmuPlant(**kwargs)


def check_plant(plant: FmuPlant, n_samples: int = 200, seed: int = 0) -> None:
    """Check what the trial loop relies on; raise AssertionError naming the first broken promise.

    1. The same input twice gives bit-identical outputs.
    2. Reset leaves no state: a trial after a different trial equals the first one.
    3. Two instances of the same FMU in one process are independent, stepped interleaved.
    """
    rng = np.random.default_rng(seed)
    # Smooth inputs of the size of one unit, so every plant moves but none saturates.
    base = np.cumsum(rng.standard_normal((n_samples, plant.n_inputs)), axis=0) / np.sqrt(n_samples)
    other = np.sin(np.linspace(0, 3 * np.pi, n_samples))[:, None] * np.ones(plant.n_inputs)
    first = plant.run_trial(base)
    again = plant.run_trial(base)
    if not all(np.array_equal(first.outputs[k], again.outputs[k]) for k in first.outputs):
        raise AssertionError(f"{plant.label}: the same input twice gave different outputs")
    plant.run_trial(other)
    after = plant.run_trial(base)
    if not all(np.array_equal(first.outputs[k], after.outputs[k]) for k in first.outputs):
        raise AssertionError(f"{plant.label}: reset left state behind (a trial after another one differs)")
    twin = FmuPlant(plant.path, inputs=plant.input_names, measured=plant.measured_names,
                    controlled=plant.controlled_names, parameters=plant.parameters, step=plant.step,
                    label=plant.label + " (second instance)")
    try:
        solo = twin.run_trial(other)
        mine = plant._samples(plant._as_input(base), plant.start_time)
        theirs = twin._samples(twin._as_input(other), twin.start_time)
        pairs = list(zip(mine, theirs))
    finally:
        twin.close()
    together = (np.array([a for a, _ in pairs]), np.array([b for _, b in pairs]))
    alone = tuple(np.column_stack([t.outputs[k] for k in plant.recorded_names]) for t in (first, solo))
    if not all(np.array_equal(x, y) for x, y in zip(together, alone)):
        raise AssertionError(f"{plant.label}: two instances stepped together disturb each other")
