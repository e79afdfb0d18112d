"""The plant of a run: an FMU that runs whole trials (its code lives in :mod:`cosim.fmu`)."""

from .fmu.plant import FmuPlant, Trial, check_plant, open_plant  # noqa: F401

__all__ = ["FmuPlant", "Trial", "check_plant", "open_plant"]
