"""The FMU plant: one FMU, extracted and instantiated once, that runs whole trials.

An :class:`FmuPlant` extracts and instantiates its FMU once; each :meth:`FmuPlant.run_trial`
resets it, applies the parameters, initializes at ``t0`` and steps it sample by sample, with the
time of sample ``n`` computed as ``t0 + n*h`` (never accumulated).  FMI 2.0 and FMI 3.0 are small
adapters behind one interface (:mod:`cosim.fmu.fmi2`, :mod:`cosim.fmu.fmi3`); fmpy's camelCase stays
inside them.  An FMU that offers only model exchange (FMI 2.0 or 3.0) runs the same way:
:class:`cosim.fmu.model_exchange.ModelExchange` holds the inputs over each communication step and
integrates the states with fmpy's CVode, handling time and state events as the standard says (no
native path).  A trial that needs no per-sample Python (no ``feedback``) runs in one call into
compiled code (:mod:`cosim.fmu.native`) over the FMU's own function pointers, with bit-identical
results; without a C compiler it falls back to the Python loop after one warning.
``plant.native = False`` forces the Python loop.

The plant is assembled from parts with one job each:

- :mod:`cosim.fmu.loading`: the description read and accepted, the step checked, the archive
  extracted and the adapter instantiated;
- :class:`cosim.fmu.variables.VariableLayout`: the variable table, FMI 3 array shapes and element
  names, the checks of the chosen inputs and outputs; :class:`~cosim.fmu.variables.Transfers`: the
  value references and buffers of one FMI call;
- :class:`cosim.fmu.parameters.ParameterTable`: the parameter values, checked when set and applied
  at the start of every trial;
- :class:`cosim.fmu.stepping.TrialStepping`: the trial itself, natively or sample by sample.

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

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .. import scratch
from ..errors import PlantError
from .loading import check_fmu_file, check_step, communication_step, instantiate, read_checked_description
from .log import FmuLog
from .parameters import ParameterTable
from .stepping import TrialStepping
from .inspect import warn_schema
from .variables import REAL_TYPES, Transfers, VariableLayout, variable_table


class FmuPlant(TrialStepping):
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
    interface : {"auto", "co_simulation", "model_exchange"}, optional
        Which of the FMU's interfaces to run (``[plant] interface``). Default (``"auto"`` or None):
        co-simulation when the FMU offers it, else model exchange.
    """

    def __init__(self, fmu: str | Path, *, inputs: Sequence[str] | None = None,
                 measured: Sequence[str] | None = None, controlled: Sequence[str] | None = None,
                 parameters: Mapping[str, object] | None = None, step: float | None = None,
                 label: str | None = None, instance_name: str = "cosim", units: Mapping[str, str] | None = None,
                 accept_step: bool = False, interface: str | None = None):
        self.path = Path(fmu)
        self.label = label or self.path.name
        check_fmu_file(self.path)
        self.log = FmuLog()      # bounded: the first and last lines of each trial (cosim.fmu.log)
        md = read_checked_description(self.path, self.label)
        self.model_description = md
        self.fmi_version = 2 if md.fmiVersion == "2.0" else 3
        self.interface = choose_interface(md, interface, self.label)
        self.model_exchange = self.interface == "model_exchange"   # integrated by Fmi2ME / Fmi3ME
        self.parameters: dict[str, object] = {}
        self.layout = VariableLayout(variable_table(md), self.label, self.parameters)
        self.variables = self.layout.variables
        self._parameter_table = ParameterTable(self.layout, md, self.path, self._last_log)
        self.set_parameters(parameters or {})   # first: a structural parameter sizes the arrays
        names = self.layout.names
        self.input_names = self.layout.pick(inputs, names(REAL_TYPES, ("input",)), "input", ("input",))
        outs = names(REAL_TYPES, ("output",))
        self.measured_names = self.layout.pick(measured, outs, "measured output", ("output", "local"))
        self.controlled_names = self.layout.pick(controlled, outs, "controlled output", ("output", "local"))
        self.recorded_names = list(dict.fromkeys([*self.measured_names, *self.controlled_names, *outs]))
        self._column_cache, self._times = None, {}
        self.step, default_step, self.start_time = communication_step(md, step, self.label)
        # a model-exchange FMU takes any step: <CoSimulation>'s step advice is for its own interface
        self.step_warnings = [] if self.model_exchange else check_step(md, self.step, default_step, self.label,
                                                                       accept_step)
        self.step_warnings += warn_schema(self.path, md, self.label)   # repeated by an isolated plant's parent
        self.units = self.layout.check_units(units or {})

        self._transfers = Transfers(self.layout, self.input_names, self.recorded_names)
        self._unzipdir, self._fmi = instantiate(md, self.path, self.label, self.fmi_version, self.model_exchange,
                                                instance_name, self._record_log, self._last_log)
        self._fresh = True
        self.native = True       # step trials without feedback natively when cosim.fmu.native is available
        self._stepper = None

    def set_parameters(self, values: Mapping[str, object]) -> None:
        """Set parameters by FMU variable name; they take effect from the next trial on.

        Structural parameters (FMI 3) are taken first, whatever the order of ``values``: they size
        the arrays, which are then checked against the new dimensions.  An FMI 3 array parameter is
        set whole, as a flat list in row-major order or as a nested list of its shape (``A = [[0.0,
        1.0], [-4.0, -2.0]]``), or element by element with zero-based indices (``"A[1,0]" = -4.0``);
        elements named beside a whole array override it, elements alone change only themselves."""
        arrays = self._parameter_table.set(values)
        if arrays and hasattr(self, "recorded_names"):   # a new array size: check the elements again
            for name in [*self.input_names, *self.recorded_names]:
                self.layout.resolve(name)
            self._transfers = Transfers(self.layout, self.input_names, self.recorded_names)

    # -- logging and life cycle --------------------------------------------------------------

    def _record_log(self, status, category, message) -> None:
        """The FMU's logger callback: one message into the bounded log."""
        self.log.append(status, category, message)

    def _last_log(self) -> str:
        """``; the FMU says: ...``: the FMU's last error message as a suffix, or ''."""
        error = self.log.last_error()
        # one line: an exporter's message may span several (PythonFMU's call, then the exception)
        return f"; the FMU says: {' '.join(part.strip() for part in error.splitlines())}" if error else ""

    def close(self) -> None:
        """Free the FMU instance and remove its extracted files (again: nothing)."""
        fmi = getattr(self, "_fmi", None)
        if fmi is not None:
            try:
                fmi.close()
            finally:
                self._fmi = None
                scratch.remove(self._unzipdir)

    def __enter__(self) -> FmuPlant:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass



INTERFACES = {"co_simulation": "coSimulation", "model_exchange": "modelExchange"}   # [plant] interface


def offered_interfaces(md) -> list[str]:
    """The interfaces the FMU offers that cosim runs, as ``[plant] interface`` names them."""
    return [name for name, attr in INTERFACES.items() if getattr(md, attr, None) is not None]


def choose_interface(md, asked: str | None, label: str) -> str:
    """The interface to run: ``asked`` when the FMU offers it, by default co-simulation when offered
    (FMI's primary interface for an importer that steps, and cosim's native path), else model exchange."""
    offered = offered_interfaces(md)
    if asked in (None, "auto"):
        return offered[0]   # read_checked_description has refused an FMU that offers neither
    if asked not in INTERFACES:
        from ..errors import did_you_mean

        raise PlantError(f"{label}: interface: expected one of {', '.join(map(repr, ['auto', *INTERFACES]))} but was "
                         f"{asked!r}{did_you_mean(str(asked), list(INTERFACES))}")
    if asked not in offered:
        raise PlantError(f"{label}: interface = \"{asked}\" is not offered: the FMU offers only "
                         f"\"{offered[0]}\" (did you mean interface = \"{offered[0]}\"?)")
    return asked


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
                    label=plant.label + " (second instance)", interface=plant.interface)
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
