"""A learner's bounds on the plant input, and what each trial did against them.

The constrained learner (and quadratic's clip) declare ``u_min``, ``u_max`` and ``du_max``. The
recording draws them in its input panels (cosim.log); the metrics of every trial (metrics.parquet,
summary.json) carry, per bounded input channel, the peak |plant input|, the margin to its bounds
and the peak step of the ILC signal, so that a script can see a design riding its limits without
opening the recording.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class InputBounds:
    """A learner's bounds on the plant input, per input channel (±inf where there is none).

    ``u_min <= p <= u_max`` bounds the plant input p (u, or r + u when the ILC signal enters the
    reference), ``|u(t+1) - u(t)| <= du_max`` the ILC signal's step (cosim.learners.constrained)."""

    u_min: list[float]
    u_max: list[float]
    du_max: list[float]
    enters: str = "input"

    @classmethod
    def of(cls, params, channels: int, enters: str = "input") -> InputBounds | None:
        """The bounds a learner's parameters set (``u_min``, ``u_max``, ``du_max``: a number or one per
        channel), or None for a learner without any."""
        def per_channel(value, default):
            if value is None:
                return [default] * channels
            values = list(value) if isinstance(value, (list, tuple)) else [value] * channels
            return [default if v is None else float(v) for v in values][:channels]

        given = {key: getattr(params, key, None) for key in ("u_min", "u_max", "du_max")}
        if all(v is None for v in given.values()):
            return None
        return cls(per_channel(given["u_min"], -math.inf), per_channel(given["u_max"], math.inf),
                   per_channel(given["du_max"], math.inf), enters)

    def limits(self, channel: int) -> tuple[float, float]:
        return self.u_min[channel], self.u_max[channel]

    def bounded(self, channel: int) -> bool:
        return any(math.isfinite(v) for v in (self.u_min[channel], self.u_max[channel], self.du_max[channel]))

    def plant_input(self, u: np.ndarray, r: np.ndarray) -> np.ndarray:
        """What ``u_min``/``u_max`` bound: u, or r + u when the ILC signal enters the reference."""
        return r + u if self.enters == "reference" and r.shape == u.shape else u

    def metrics(self, u: np.ndarray, r: np.ndarray) -> dict:
        """One trial's numbers against the bounds, per bounded channel c, in the FMU input's unit:

        - ``u_peak[c]``: max |p| over the trial (p the plant input, :meth:`plant_input`);
        - ``u_margin[c]``: min over the trial of the distance to the nearer bound, min(u_max − p,
          p − u_min): negative where a bound is broken, 0 at a bound (where u_min or u_max is set);
        - ``du_peak[c]``: max |u(t+1) − u(t)|, to read against du_max (where du_max is set).
        """
        p = self.plant_input(u, r)
        out = {}
        for c in range(min(p.shape[1], len(self.u_min))):
            if not self.bounded(c):
                continue
            lo, hi = self.limits(c)
            out[f"u_peak[{c}]"] = float(np.max(np.abs(p[:, c])))
            if math.isfinite(lo) or math.isfinite(hi):
                out[f"u_margin[{c}]"] = float(np.min(np.minimum(hi - p[:, c], p[:, c] - lo)))
            if math.isfinite(self.du_max[c]):
                out[f"du_peak[{c}]"] = float(np.max(np.abs(np.diff(u[:, c])))) if len(u) > 1 else 0.0
        return out
