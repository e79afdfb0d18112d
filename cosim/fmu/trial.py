"""What one trial returns: its time grid, the inputs applied and the outputs, one row per sample."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np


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


class TrialClock:
    """What a plant says of its trials' shape, from its ``input_names``, ``start_time`` and ``step``
    (FmuPlant's stepping and SystemPlant share it)."""

    @property
    def n_inputs(self) -> int:
        """The number of ILC input columns."""
        return len(self.input_names)

    def time_vector(self, n_samples: int, t0: float | None = None) -> np.ndarray:
        """``t0 + n*h`` for n = 0 .. n_samples - 1."""
        t0 = self.start_time if t0 is None else t0
        return t0 + np.arange(n_samples) * self.step

