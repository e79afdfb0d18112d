"""Iteration-varying disturbances (Butcher et al. eqs. 1-2): a load disturbance d_k on the output
and measurement noise n_k on what is measured, each white or shaped by a Butterworth filter.

Every realization is drawn from its own random stream, seeded from (recipe seed, run, trial,
channel, which disturbance) — never from the learner — so every algorithm in a comparison sees
the same realizations (as the paper did), and a run is reproducible bit for bit on any executor.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from . import iir
from .errors import RecipeError

_STREAMS = {"load": 1, "measurement": 2, "repeating": 3}


@dataclass(frozen=True)
class NoiseSpec:
    """Gaussian white noise of ``variance``, optionally through a causal Butterworth filter (the
    variance is that of the white noise before the filter, as in Butcher et al. section 5.1)."""

    variance: float = field(default=0.0, metadata={"doc": "variance of the white noise", "ge": 0.0})
    filter: typing.Literal["none", "lowpass", "highpass"] = field(default="none", metadata={
        "doc": "shape it with a Butterworth low- or high-pass"})
    order: int = field(default=5, metadata={"doc": "order of the Butterworth filter", "ge": 1, "le": 12})
    cutoff_hz: float = field(default=1.0, metadata={"unit": "Hz", "doc": "cut-off of the filter", "gt": 0.0})

    def realize(self, rng: np.random.Generator, n: int, step: float) -> np.ndarray:
        x = rng.standard_normal(n) * np.sqrt(self.variance)
        if self.filter == "none" or self.variance == 0:
            return x
        nyquist = 0.5 / step
        if not self.cutoff_hz < nyquist:
            raise RecipeError(f"[disturbance] cutoff_hz must be below the Nyquist frequency {nyquist:g} Hz but was "
                              f"{self.cutoff_hz:g}")
        return iir.sosfilt(_butterworth(self.order, self.cutoff_hz / nyquist, self.filter[:-4]), x)


@lru_cache(maxsize=64)
def _butterworth(order: int, cutoff: float, btype: str) -> np.ndarray:
    """Designed once per shape: a sweep draws thousands of realizations through the same filter."""
    return iir.butter_sos(order, cutoff, btype)


@dataclass(frozen=True)
class DisturbanceSection:
    """``[disturbance]``: ``load`` d_k (on the controlled outputs, and on the measured ones when
    ``load_on_measured``), ``measurement`` n_k (on the measured outputs only) and ``repeating``, a
    load part drawn once per run and the same in every trial."""

    load: NoiseSpec | None = None
    measurement: NoiseSpec | None = None
    repeating: NoiseSpec | None = None
    load_on_measured: bool = True

    def realizations(self, seed: int, run: int, trial: int, n: int, channels: int, step: float):
        """(load on z, load on y, measurement noise on y), each (N, channels)."""
        load = self._draw("load", seed, run, trial, n, channels, step)
        repeating = self._draw("repeating", seed, run, 0, n, channels, step)
        noise = self._draw("measurement", seed, run, trial, n, channels, step)
        on_z = load + repeating
        return on_z, (on_z if self.load_on_measured else np.zeros_like(on_z)), noise

    def _draw(self, which: str, seed: int, run: int, trial: int, n: int, channels: int, step: float) -> np.ndarray:
        spec = getattr(self, which)
        out = np.zeros((n, channels))
        if spec is None or spec.variance == 0:
            return out
        for c in range(channels):
            rng = np.random.default_rng([seed, run, trial, c, _STREAMS[which]])
            out[:, c] = spec.realize(rng, n, step)
        return out
