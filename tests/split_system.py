"""Step a system of co-simulation FMUs by hand with fmpy, Gauss-Seidel, for tests that check a split
plant against its monolithic original before (and independently of) cosim's own system master.

:func:`gauss_seidel` takes the external inputs as a callable of the sample index, so a caller can
compute them inside the loop (an ILC input, a test signal) or from an array.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave


class Component:
    """One co-simulation FMU (FMI 2.0 or 3.0) stepped through fmpy, its Real variables by name.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    name : str
        The instance name (the component's name in the system).
    parameters : mapping of str to float, optional
        Parameter values set at the start of every trial.
    """

    def __init__(self, path: str | Path, name: str, parameters: Mapping[str, float] | None = None):
        md = read_model_description(str(path))
        self.name = name
        self.fmi_version = 2 if md.fmiVersion == "2.0" else 3
        self.parameters = dict(parameters or {})
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.outputs = [v.name for v in md.modelVariables if v.causality == "output"]
        self.inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        self._unzipdir = extract(str(path))
        cls = FMU2Slave if self.fmi_version == 2 else FMU3Slave
        self.fmu = cls(guid=md.guid, unzipDirectory=self._unzipdir,
                       modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate()
        self._set = self.fmu.setReal if self.fmi_version == 2 else self.fmu.setFloat64
        self._get = self.fmu.getReal if self.fmi_version == 2 else self.fmu.getFloat64
        self._fresh = True

    def start(self, t0: float = 0.0) -> None:
        """Reset (after the first trial), set the parameters and leave initialization at ``t0``."""
        if not self._fresh:
            self.fmu.reset()
        self._fresh = False
        if self.fmi_version == 2:
            self.fmu.setupExperiment(startTime=t0)
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=t0)
        if self.parameters:
            self.set(self.parameters)
        self.fmu.exitInitializationMode()

    def set(self, values: Mapping[str, float]) -> None:
        self._set([self.vr[k] for k in values], [float(x) for x in values.values()])

    def get(self, names: Sequence[str]) -> list[float]:
        return list(self._get([self.vr[k] for k in names]))

    def do_step(self, t: float, h: float) -> None:
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    def close(self) -> None:
        try:
            self.fmu.terminate()
            self.fmu.freeInstance()
        finally:
            shutil.rmtree(self._unzipdir, ignore_errors=True)

    def __enter__(self) -> Component:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def gauss_seidel(components: Mapping[str, Component], connections: Sequence[tuple[str, str]],
                 external: Callable[[int], Mapping[str, float]], n_samples: int, h: float,
                 order: Sequence[str] | None = None, t0: float = 0.0) -> dict[str, np.ndarray]:
    """Run one trial of a system of FMUs, Gauss-Seidel, and return every component output per sample.

    At each sample n (time t0 + n h) the components are taken in ``order``; each gets its inputs
    (from ``external(n)`` and from its connections), its outputs are read, then it steps to n + 1.
    A connection from a component earlier in the order carries that component's output as read at
    sample n, after its inputs of sample n were set and before its step (its direct feedthrough
    resolved); one from a component later in the order carries that component's current output,
    which must not depend on its inputs of sample n (no direct feedthrough), or the order is wrong.
    The last sample is read, not stepped from, as in cosim's trials.

    Parameters
    ----------
    components : mapping of str to Component
        The system's components by name.
    connections : sequence of (str, str)
        ``("source.output", "destination.input")`` pairs.
    external : callable
        ``external(n)`` gives the inputs of sample n that no connection feeds, ``{"component.input": value}``.
    n_samples, h : int, float
        Samples per trial and the communication step.
    order : sequence of str, optional
        The order of the components within a step (default: that of ``components``).
    t0 : float
        Start time.

    Returns
    -------
    dict of str to ndarray
        ``"component.output"`` -> its value at each sample, shape (n_samples,).
    """
    order = list(order or components)
    feeds: dict[str, list[tuple[str, str, str]]] = {name: [] for name in order}
    for source, destination in connections:
        src, output = source.split(".", 1)
        dst, variable = destination.split(".", 1)
        feeds[dst].append((src, output, variable))
    out = {f"{name}.{v}": np.empty(n_samples) for name in order for v in components[name].outputs}
    for comp in components.values():
        comp.start(t0)
    for n in range(n_samples):
        t = t0 + n * h
        given = external(n)
        read: dict[str, dict[str, float]] = {}
        for name in order:
            comp = components[name]
            values = {key.split(".", 1)[1]: value for key, value in given.items() if key.split(".", 1)[0] == name}
            for src, output, variable in feeds[name]:
                values[variable] = read[src][output] if src in read else components[src].get([output])[0]
            if values:
                comp.set(values)
            read[name] = dict(zip(comp.outputs, comp.get(comp.outputs)))
            for v, value in read[name].items():
                out[f"{name}.{v}"][n] = value
            if n < n_samples - 1:
                comp.do_step(t, h)
    return out
