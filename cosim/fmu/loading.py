"""Opening an FMU file for a plant: its description read and its interface accepted, its
communication step checked, its archive extracted and its binary checked, its adapter instantiated.

Every refusal is one :class:`~cosim.errors.PlantError` line naming the plant; the archive checks
themselves are :mod:`cosim.fmu.archive`'s.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from pathlib import Path

from .. import scratch
from .. import reader
from ..errors import PlantError
from ..paths import FMU_FOLDER_HINT, require_file
from .archive import check_binary, interface_refusal, read_description, safe_extract
from .fmi2 import Fmi2, Fmi2ME
from .fmi3 import Fmi3, Fmi3ME


def check_fmu_file(path, where: str | None = None) -> Path:
    """``path`` if it is a regular file, else one PlantError line saying what it is: missing, a
    folder (an extracted FMU is not run: an FMU is its zip archive), a named pipe, a device, or a
    path longer than the system allows."""
    return require_file(path, "FMU file", PlantError, where, folder_hint=FMU_FOLDER_HINT)


def read_checked_description(path: Path, label: str):
    """The FMU's modelDescription (as fmpy reads it), or a PlantError when it cannot be read or
    declares an interface cosim cannot run."""
    try:
        md = read_description(path, label)
    except PlantError:
        raise
    except Exception as exc:
        raise PlantError(f"{label}: cannot read modelDescription.xml: {exc}") from None
    refusal = interface_refusal(md, label)
    if refusal:
        raise PlantError(refusal)
    return md


def communication_step(md, step: float | None, label: str) -> tuple[float, float | None, float]:
    """The communication step (``step``, else the FMU's default), the FMU's default step (or None)
    and the start time of its default experiment (0 when it gives none)."""
    de = md.defaultExperiment
    default_step = float(de.stepSize) if de is not None and de.stepSize else None
    chosen = float(step) if step is not None else default_step
    if chosen is None or not chosen > 0:
        raise PlantError(f"{label}: the FMU declares no default step size; give the communication step "
                         f"as [plant] step (expected a number > 0 but was "
                         f"{'not given' if step is None else repr(step)})")
    start_time = float(de.startTime) if de is not None and de.startTime else 0.0
    return chosen, default_step, start_time


def check_step(md, step: float, default_step: float | None, label: str, accept: bool = False) -> list[str]:
    """The communication step must be one the FMU can take (a model-exchange FMU takes any).

    ``fixedInternalStepSize`` (FMI 3.0, <CoSimulation>) is information for the importer: the FMU
    steps internally at that size, and an importer *can* use it to place its communication points
    on the FMU's grid; the standard does not make a whole multiple a condition of fmi3DoStep (how
    an FMU treats another step is its own business, modelica/fmi-standard#2156).  So a step off
    that grid is run with a warning (also returned: the plant keeps them in ``step_warnings`` for an
    isolated plant to repeat), and ``accept`` silences it.  ``canHandleVariableCommunicationStepSize = false`` with a default
    step is the FMU's own statement that it takes no other: refused unless ``accept``."""
    found: list[str] = []
    cs = md.coSimulation
    if cs is None:
        return found
    fixed = getattr(cs, "fixedInternalStepSize", None)
    if fixed:
        fixed = float(fixed)
        ratio = step / fixed
        if (abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1) and not accept:
            text = (f"cosim: {label}: communication step {step:g} s is not a whole multiple of the "
                    f"FMU's fixed internal step {fixed:g} s; FMI 3.0 makes fixedInternalStepSize advice to the "
                    "importer, not a condition of doStep, so the FMU decides how it steps (check its outputs, "
                    "or set [plant] accept_step = true to run this step without this warning)")
            found.append(text)
            warnings.warn(text, stacklevel=3)
    if not getattr(cs, "canHandleVariableCommunicationStepSize", True) and default_step is not None \
            and abs(step - default_step) > 1e-12 * default_step and not accept:
        raise PlantError(f"{label}: the FMU cannot handle a variable communication step and declares "
                         f"{default_step:g} s, but the step asked for is {step:g} s (set [plant] "
                         "accept_step = true to run it anyway)")
    return found


def instantiate(md, path: Path, label: str, fmi_version: int, model_exchange: bool, instance_name: str,
                log: Callable, last_log: Callable[[], str]):
    """Extract the FMU into a new temporary folder, check its binary and instantiate its adapter.

    Returns
    -------
    (str, adapter)
        The folder (the caller removes it when it closes the adapter) and the instantiated
        :class:`~cosim.fmu.fmi2.Fmi2`, :class:`~cosim.fmu.fmi2.Fmi2ME`, :class:`~cosim.fmu.fmi3.Fmi3`
        or :class:`~cosim.fmu.fmi3.Fmi3ME`; ``log(status, category, message)`` receives the FMU's
        messages.  On failure the folder is removed and a PlantError (with the FMU's last message,
        ``last_log()``) is raised.
    """
    unzipdir = scratch.make("cosim-fmu-")   # removed at exit, also on the watchdog's hard exit
    try:
        safe_extract(path, unzipdir, label)
        reader.extracted(unzipdir, path)      # what the FMU reads of its own files came from the hashed archive
        check_binary(md, unzipdir, fmi_version, label)
        adapter = ((Fmi2ME if fmi_version == 2 else Fmi3ME) if model_exchange
                   else Fmi2 if fmi_version == 2 else Fmi3)
        return unzipdir, adapter(md, unzipdir, instance_name, log)
    except PlantError:
        scratch.remove(unzipdir)
        raise
    except Exception as exc:
        scratch.remove(unzipdir)
        raise PlantError(f"{label}: cannot instantiate: {exc}{last_log()}") from None
