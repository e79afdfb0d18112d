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
