"""Motion profiles: the shapes a move follows in time, shared by the references (point-to-point,
pick-and-place) and the robot's moveL programs (cosim.robot), which both build on them."""

from __future__ import annotations

import numpy as np


def minimum_jerk(s: np.ndarray) -> np.ndarray:
    """The quintic 10 s^3 - 15 s^4 + 6 s^5 on s in [0, 1]: rest to rest, continuous acceleration."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def minimum_jerk_ramp(s: np.ndarray) -> np.ndarray:
    """The integral of :func:`minimum_jerk` from 0 to s: 0 before 0, s^4 (2.5 - 3 s + s^2) on [0, 1],
    s - 1/2 after 1 -- the position of a rest-to-constant-speed start with continuous acceleration."""
    c = np.clip(s, 0.0, 1.0)
    return np.where(s > 1.0, s - 0.5, c**4 * (2.5 - 3.0 * c + c**2))
