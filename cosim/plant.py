"""The plant of a run: an FMU that runs whole trials, opened by name or path.

This is the public face of :mod:`cosim.fmu`, which holds the code: :func:`open_plant` opens a
bundled plant (building its FMU on first use) or any ``.fmu``, in this process or isolated in a
child process; :class:`FmuPlant` is the in-process plant, :class:`Trial` what a trial returns,
and :func:`check_plant` checks what the trial loop relies on (repeatability, reset, independence
of two instances).  Sample convention: ``inputs[n]`` is applied at ``time[n]`` and held until
``time[n+1]``; ``outputs[n]`` are the FMU's outputs at ``time[n]`` after ``inputs[n]`` is set.
"""

from .fmu.opening import open_plant
from .fmu.plant import FmuPlant, check_plant
from .fmu.trial import Trial

__all__ = ["FmuPlant", "Trial", "check_plant", "open_plant"]
