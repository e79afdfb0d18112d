"""Reference generators: r(t) for one channel, sampled on a trial's time vector.

Each generator is a frozen dataclass whose fields are its recipe keys (with units in the field
metadata) and whose ``__call__(t, base)`` returns r at the times ``t`` (seconds from the start of
the trial), shape ``(N,)`` for one channel or ``(N, c)`` for a generator that makes several
channels at once; ``base`` is the recipe's folder, for generators that read files.  ``REFERENCES`` maps
the recipe's ``kind`` to the class.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import signal

from .errors import RecipeError


def _doc(unit: str, text: str) -> dict:
    return {"unit": unit, "doc": text}


def minimum_jerk(s: np.ndarray) -> np.ndarray:
    """The quintic 10 s^3 - 15 s^4 + 6 s^5 on s in [0, 1]: rest to rest, continuous acceleration."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


@dataclass(frozen=True)
class OneMinusCosine:
    """Butcher et al. eq. (55): ``amplitude (1 - cos(2 pi t / period))`` up to ``end``, then 0.

    The defaults are the paper's: 1 - cos(0.1 pi t) for 0 <= t <= 20 s, zero after.
    """

    amplitude: float = field(default=1.0, metadata=_doc("", "peak is 2 x amplitude"))
    period: float = field(default=20.0, metadata=_doc("s", "period of the cosine (> 0)"))
    end: float = field(default=20.0, metadata=_doc("s", "time after which r = 0"))

    def __call__(self, t: np.ndarray, base: Path) -> np.ndarray:
        r = self.amplitude * (1.0 - np.cos(2.0 * np.pi * t / self.period))
        return np.where(t <= self.end + 1e-12, r, 0.0)


@dataclass(frozen=True)
class FilteredSteps:
    """A series of steps through a causal Butterworth low-pass (Butcher et al. Fig. 3).

    ``times[i]`` is when step i starts and ``heights[i]`` its size (steps add up).
    """

    times: tuple[float, ...] = field(default=(0.5,), metadata=_doc("s", "start of each step"))
    heights: tuple[float, ...] = field(default=(1.0,), metadata=_doc("", "size of each step, in output units"))
    cutoff_hz: float = field(default=5.0, metadata=_doc("Hz", "cut-off of the low-pass"))
    order: int = field(default=2, metadata=_doc("", "order of the Butterworth low-pass"))

    def __call__(self, t: np.ndarray, base: Path) -> np.ndarray:
        if len(self.times) != len(self.heights):
            raise RecipeError(f"filtered_steps: times has {len(self.times)} entries but heights has "
                             f"{len(self.heights)}: expected one height per step time")
        raw = np.zeros_like(t)
        for start, height in zip(self.times, self.heights):
            raw += np.where(t >= start - 1e-12, height, 0.0)
        h = t[1] - t[0] if len(t) > 1 else 1.0
        nyquist = 0.5 / h
        if not 0 < self.cutoff_hz < nyquist:
            raise RecipeError(f"filtered_steps: cutoff_hz must lie in (0, {nyquist:g}) (the Nyquist frequency at "
                             f"h = {h:g} s) but was {self.cutoff_hz}")
        sos = signal.butter(self.order, self.cutoff_hz / nyquist, output="sos")
        return signal.sosfilt(sos, raw)


@dataclass(frozen=True)
class PointToPoint:
    """Rest-to-rest minimum-jerk moves through ``positions``, each taking ``move_time``.

    Starts at ``positions[0]``, waits ``start``, then moves to each next position, dwelling
    ``dwell`` seconds after every move.
    """

    positions: tuple[float, ...] = field(default=(0.0, 1.0, 0.0), metadata=_doc("", "points visited in order"))
    move_time: float = field(default=0.5, metadata=_doc("s", "duration of each move (> 0)"))
    dwell: float = field(default=0.25, metadata=_doc("s", "rest after each move"))
    start: float = field(default=0.1, metadata=_doc("s", "rest before the first move"))

    def __call__(self, t: np.ndarray, base: Path) -> np.ndarray:
        if len(self.positions) < 1:
            raise RecipeError("point_to_point: positions must hold at least one point")
        if self.move_time <= 0:
            raise RecipeError(f"point_to_point: move_time must be > 0 but was {self.move_time}")
        r = np.full_like(t, float(self.positions[0]))
        begin = self.start
        for a, b in zip(self.positions[:-1], self.positions[1:]):
            r += (b - a) * minimum_jerk((t - begin) / self.move_time)
            begin += self.move_time + self.dwell
        return r


@dataclass(frozen=True)
class CsvReference:
    """One column of a CSV file, one row per sample (a header row is skipped if not numeric)."""

    file: str = field(default="", metadata=_doc("", "path, relative to the recipe"))
    column: int = field(default=0, metadata=_doc("", "0-based column index"))

    def __call__(self, t: np.ndarray, base: Path) -> np.ndarray:
        path = (base / self.file) if not Path(self.file).is_absolute() else Path(self.file)
        if not path.is_file():
            raise RecipeError(f"csv reference: file {path} does not exist")
        try:
            data = np.genfromtxt(path, delimiter=",", skip_header=0)
            if data.ndim == 1:
                data = data[:, None] if np.isfinite(data).all() else data[1:, None]
            elif not np.isfinite(data[0]).all():
                data = data[1:]
        except ValueError as exc:
            raise RecipeError(f"csv reference: {path}: cannot read numbers: {exc}") from None
        if self.column >= data.shape[1]:
            raise RecipeError(f"csv reference: {path} has {data.shape[1]} column(s) but column = {self.column}")
        values = data[:, self.column]
        if len(values) < len(t):
            raise RecipeError(f"csv reference: {path} has {len(values)} rows but the trial has {len(t)} samples")
        if not np.isfinite(values[: len(t)]).all():
            raise RecipeError(f"csv reference: {path} column {self.column} holds a value that is not a number")
        return values[: len(t)].astype(float)


def _smooth_ramp(s: np.ndarray) -> np.ndarray:
    """The integral of :func:`minimum_jerk` from 0 to s: 0 before 0, s^4 (2.5 - 3 s + s^2) on [0, 1],
    s - 1/2 after 1 -- the position of a rest-to-constant-speed start with continuous acceleration."""
    c = np.clip(s, 0.0, 1.0)
    return np.where(s > 1.0, s - 0.5, c**4 * (2.5 - 3.0 * c + c**2))


@dataclass(frozen=True)
class PickAndPlace:
    """Ratcliffe et al.'s synchronising pick and place on the gantry (Fig. 2, missing from the text: our design).

    Three channels (x, y, z) in metres, from rest at the origin back to rest there at ``end``. Z lowers
    by ``lower`` and lifts at the dispenser from ``pick_time`` (each half taking ``sync_time``/2); Y
    crosses to ``cross`` above the conveyor until ``sync_start``; X speeds up to ``conveyor_speed``
    over ``ramp_time`` and follows the conveyor for ``sync_time`` from ``sync_start`` while Z lowers
    and lifts again to place the payload; then X slows down over ``ramp_time`` and X and Y return to
    the origin by ``end``. Every piece is minimum jerk: positions, velocities and accelerations are
    continuous. The defaults fit the 2 s, 2000-sample cycle of the paper.
    """

    cross: float = field(default=0.05, metadata=_doc("m", "Y travel from the dispenser to above the conveyor"))
    lower: float = field(default=0.02, metadata=_doc("m", "how far Z lowers at the pick and at the place (z = -lower)"))
    conveyor_speed: float = field(default=0.04, metadata=_doc("m/s", "X speed while it follows the conveyor"))
    pick_time: float = field(default=0.1, metadata=_doc("s", "when Z starts lowering at the dispenser (>= 0)"))
    sync_start: float = field(default=0.9, metadata=_doc(
        "s", "when X reaches the conveyor speed and Z starts lowering onto the conveyor"))
    sync_time: float = field(default=0.4, metadata=_doc("s", "how long X follows the conveyor (> 0)"))
    ramp_time: float = field(default=0.3, metadata=_doc(
        "s", "X speeding up to and slowing down from the conveyor speed (> 0)"))
    end: float = field(default=1.9, metadata=_doc("s", "when every axis is back at rest at the origin"))

    def __call__(self, t: np.ndarray, base: Path) -> np.ndarray:
        sync_end = self.sync_start + self.sync_time
        checks = (
            (self.sync_time > 0, f"sync_time must be > 0 but was {self.sync_time}"),
            (self.ramp_time > 0, f"ramp_time must be > 0 but was {self.ramp_time}"),
            (self.pick_time >= 0, f"pick_time must be >= 0 but was {self.pick_time}"),
            (self.sync_start - self.ramp_time >= 0,
             f"sync_start - ramp_time must be >= 0 but was {self.sync_start - self.ramp_time:g} s"),
            (self.pick_time + self.sync_time < self.sync_start,
             f"pick_time + sync_time must be < sync_start (Y crosses in between) but was "
             f"{self.pick_time + self.sync_time:g} s >= {self.sync_start:g} s"),
            (sync_end + self.ramp_time < self.end,
             f"sync_start + sync_time + ramp_time must be < end (X returns in between) but was "
             f"{sync_end + self.ramp_time:g} s >= {self.end:g} s"),
            (len(t) == 0 or self.end <= t[-1] + 1e-12,
             f"end must be <= the trial's last time {t[-1] if len(t) else 0:g} s but was {self.end:g} s"),
        )
        for ok, message in checks:
            if not ok:
                raise RecipeError(f"pick_and_place: {message}")
        half = 0.5 * self.sync_time

        def dip(start: float) -> np.ndarray:   # down and up again, half each
            return -self.lower * (minimum_jerk((t - start) / half) - minimum_jerk((t - start - half) / half))

        z = dip(self.pick_time) + dip(self.sync_start)
        out_start = self.pick_time + self.sync_time
        y = self.cross * (minimum_jerk((t - out_start) / (self.sync_start - out_start))
                          - minimum_jerk((t - sync_end) / (self.end - sync_end)))
        T, accel = self.ramp_time, self.sync_start - self.ramp_time
        travel = self.conveyor_speed * (self.ramp_time + self.sync_time)
        back = sync_end + self.ramp_time
        x = (self.conveyor_speed * T * (_smooth_ramp((t - accel) / T) - _smooth_ramp((t - sync_end) / T))
             - travel * minimum_jerk((t - back) / (self.end - back)))
        return np.column_stack([x, y, z])


REFERENCES: dict[str, type] = {
    "one_minus_cosine": OneMinusCosine,
    "filtered_steps": FilteredSteps,
    "point_to_point": PointToPoint,
    "csv": CsvReference,
    "pick_and_place": PickAndPlace,
}

from .robot import MoveL  # noqa: E402  (the robot's program needs its kinematics)

REFERENCES["movel"] = MoveL
