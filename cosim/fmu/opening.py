"""Opening a plant by name or path: a bundled plant built on first use or any ``.fmu``, in this
process (:class:`~cosim.fmu.plant.FmuPlant`) or in a child process
(:class:`~cosim.fmu.isolation.IsolatedPlant`).

This module sits above both kinds of plant, so neither imports the other: the isolated plant's
child process holds an :class:`~cosim.fmu.plant.FmuPlant`, and only :func:`open_plant` chooses.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from ..errors import PlantError
from ..paths import names_fmu_file
from .isolation import IsolatedPlant
from .loading import check_fmu_file
from .plant import FmuPlant


def open_plant(plant: str | Path, *, fmi_version: int | None = None, inputs: Sequence[str] | None = None,
               measured: Sequence[str] | None = None, controlled: Sequence[str] | None = None,
               parameters: Mapping[str, object] | None = None, step: float | None = None,
               units: Mapping[str, str] | None = None, isolate: str = "auto",
               timeout: float | None = None, accept_step: bool = False, sandbox=None,
               interface: str | None = None) -> FmuPlant:
    """Open a bundled plant by name (building its FMU on first use) or any ``.fmu`` by path.

    A bundled plant's inputs, measured and controlled outputs default to the ``[io]`` table of its
    ``variables.toml``; ``fmi_version`` (2 or 3, default 2) picks which of its two builds to run.
    ``isolate``: ``"auto"`` runs FMUs not built by this project in a child process
    (cosim.fmu.isolation), ``"always"`` every FMU, ``"never"`` none.  ``timeout``: the wall-clock limit in
    seconds of opening and of each trial of an isolated FMU (default: derived from the first trial,
    see :func:`cosim.fmu.isolation.trial_limit`); an FMU in this process cannot be stopped, so it has none.
    ``sandbox``: the :class:`cosim.fmu.sandbox.Policy` of an isolated FMU (``[plant] sandbox``, ``env``,
    ``allow_paths``; default ``auto``).  ``interface``: ``"co_simulation"`` or ``"model_exchange"``
    (``[plant] interface``; default co-simulation where the FMU offers it); a bundled plant runs as
    model exchange from its model-exchange build, where its table declares one.
    """
    from . import build as fmu_build
    from .. import reader

    text = str(plant)
    if names_fmu_file(text):
        if fmi_version is not None:
            raise PlantError(f"{text}: fmi_version is only for bundled plants; a .fmu file has its own")
        check_fmu_file(text)   # here, before a child process is started for it
        reader.hash_file(text, "FMU", error=PlantError)
        if isolate in ("auto", "always"):
            return IsolatedPlant(fmu=text, inputs=inputs, measured=measured, controlled=controlled,
                                 parameters=parameters, step=step, units=units, timeout=timeout,
                                 accept_step=accept_step, sandbox=sandbox, interface=interface)
        return FmuPlant(fmu=text, inputs=inputs, measured=measured, controlled=controlled, parameters=parameters,
                        step=step, units=units, accept_step=accept_step, interface=interface)
    fmu_build.check_plant_name(text)
    table = fmu_build.load_table(text)
    built = _bundled_build(text, fmi_version or 2, interface)
    reader.hash_file(built.path, "FMU", name=f"bundled plant '{text}' (FMI {built.fmi_version}.0)",
                     error=PlantError)
    kwargs = dict(fmu=built.path, inputs=inputs or table.io.get("ilc_input"),
                  measured=measured or table.io.get("measured"), controlled=controlled or table.io.get("controlled"),
                  parameters=parameters, step=step, label=f"plant '{text}' (FMI {built.fmi_version}.0)", units=units,
                  accept_step=accept_step, interface=interface)
    if isolate == "always":
        return IsolatedPlant(**kwargs, timeout=timeout, sandbox=sandbox)
    return FmuPlant(**kwargs)


def _bundled_build(name: str, fmi_version: int, interface: str | None):
    """The build of a bundled plant that offers ``interface``: its co-simulation build, or its
    model-exchange one (a separate FMU, for the plants whose table declares one)."""
    from . import build as fmu_build
    from .plant import INTERFACES
    from ..errors import BuildError, did_you_mean

    if interface not in (None, "auto", *INTERFACES):
        raise PlantError(f"plant '{name}': interface: expected one of {', '.join(map(repr, ['auto', *INTERFACES]))} but was "
                         f"{interface!r}{did_you_mean(str(interface), list(INTERFACES))}")
    if interface != "model_exchange":
        return fmu_build.build_fmu(name, fmi_version)
    table = fmu_build.load_table(name)
    if table.states is None:
        raise PlantError(f"plant '{name}': interface = \"model_exchange\" is not offered: the bundled plant is "
                         "built for co-simulation only (did you mean interface = \"co_simulation\"?)")
    try:
        return fmu_build.build_fmu(name, fmi_version, interface="me")
    except BuildError as exc:
        raise PlantError(f"plant '{name}': interface = \"model_exchange\": {exc}") from None
