"""Reference generators: r(t) for one channel, sampled on a trial's time vector.

Each generator is a frozen dataclass whose fields are its recipe keys (with units in the field
metadata) and whose ``__call__(t, base)`` returns r at the times ``t`` (seconds from the start of
the trial), shape ``(N,)`` for one channel or ``(N, c)`` for a generator that makes several
channels at once; ``base`` is the recipe's folder, for generators that read files.  ``REFERENCES`` maps
the recipe's ``kind`` to the class.
"""

from __future__ import annotations

import io
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import iir
from .errors import RecipeError
from .filters import MAX_FILTER_ORDER, checked_butterworth
from .motion import minimum_jerk, minimum_jerk_ramp
from .robot import MoveL


def _doc(unit: str, text: str, **checks) -> dict:
    return {"unit": unit, "doc": text, **checks}


@dataclass(frozen=True)
class OneMinusCosine:
    """Butcher et al. eq. (55): ``amplitude (1 - cos(2 pi t / period))`` up to ``end``, then 0.

    The defaults are the paper's: 1 - cos(0.1 pi t) for 0 <= t <= 20 s, zero after.
    """

    amplitude: float = field(default=1.0, metadata=_doc("", "peak is 2 x amplitude"))
    period: float = field(default=20.0, metadata=_doc("s", "period of the cosine", gt=0.0))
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
    cutoff_hz: float = field(default=5.0, metadata=_doc("Hz", "cut-off of the low-pass", gt=0.0))
    order: int = field(default=2, metadata=_doc("", "order of the Butterworth low-pass", ge=1, le=MAX_FILTER_ORDER))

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
        try:
            sos = checked_butterworth(self.order, self.cutoff_hz / nyquist, "low")
        except ValueError as exc:
            raise RecipeError(f"filtered_steps: cutoff_hz = {self.cutoff_hz:g} Hz with order = {self.order}: {exc}") \
                from None
        return iir.sosfilt(sos, raw)


@dataclass(frozen=True)
class PointToPoint:
    """Rest-to-rest minimum-jerk moves through ``positions``, each taking ``move_time``.

    Starts at ``positions[0]``, waits ``start``, then moves to each next position, dwelling
    ``dwell`` seconds after every move.
    """

    positions: tuple[float, ...] = field(default=(0.0, 1.0, 0.0), metadata=_doc("", "points visited in order"))
    move_time: float = field(default=0.5, metadata=_doc("s", "duration of each move", gt=0.0))
    dwell: float = field(default=0.25, metadata=_doc("s", "rest after each move", ge=0.0))
    start: float = field(default=0.1, metadata=_doc("s", "rest before the first move", ge=0.0))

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


#: A CSV reference larger than this is refused before it is read (10^8 samples of one column is ~1 GiB).
MAX_CSV_BYTES = 2**30
_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")
_NON_FINITE = re.compile(r"[+-]?(nan|inf|infinity)", re.IGNORECASE)


@dataclass(frozen=True)
class CsvReference:
    """One column of a CSV file, one row per sample.

    Read strictly: the first row is a header if and only if one of its cells is text (not empty and
    not a number; nan and inf count as numbers there, and are then refused as data); every other row must have as
    many cells as the first, each a finite decimal number; a UTF-8 byte-order mark is ignored, as are
    blank lines at the end.  Any other cell (empty, text, nan, inf, a number beyond ~1.8e308) is an
    error naming the file, its line and its column."""

    file: str = field(default="", metadata=_doc("", "path, relative to the recipe"))
    column: int = field(default=0, metadata=_doc("", "0-based column index", ge=0))

    def __call__(self, t: np.ndarray, base: Path) -> np.ndarray:
        if not self.file:
            raise RecipeError("csv reference: file: expected the path of a CSV file but was empty")
        path = (base / self.file) if not Path(self.file).is_absolute() else Path(self.file)
        values = read_csv_column(path, self.column)
        if len(values) < len(t):
            raise RecipeError(f"csv reference: {path} has {len(values)} rows but the trial has {len(t)} samples")
        return values[: len(t)]


def read_csv_column(path: Path, column: int) -> np.ndarray:
    """Column ``column`` of the CSV file ``path`` as floats, parsed as :class:`CsvReference` says."""
    import csv

    from . import reader

    data = reader.read(path, "CSV reference", what="CSV file", where="csv reference", limit=MAX_CSV_BYTES)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise RecipeError(f"csv reference: {path} line {line}: expected UTF-8 text but found the byte "
                          f"0x{data[exc.start]:02x} (byte {exc.start})") from None
    if "\x00" in text:
        line = text[: text.index("\x00")].count("\n") + 1
        raise RecipeError(f"csv reference: {path} line {line}: expected text but found a NUL byte (a binary file?)")
    text = text.removeprefix("\ufeff")
    rows, lines = [], []
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        for cells in reader:
            rows.append([c.strip() for c in cells])
            lines.append(reader.line_num)
    except csv.Error as exc:
        raise RecipeError(f"csv reference: {path} line {reader.line_num}: {exc}") from None
    while rows and not rows[-1]:
        rows.pop()                       # blank lines at the end of the file
    if not rows:
        raise RecipeError(f"csv reference: {path} is empty: expected one number per row")
    header = any(c and not (_NUMBER.fullmatch(c) or _NON_FINITE.fullmatch(c)) for c in rows[0])   # text
    width = len(rows[0])
    if column >= width:
        raise RecipeError(f"csv reference: {path} has {width} column(s) but column = {column}")
    first = 1 if header else 0
    if first >= len(rows):
        raise RecipeError(f"csv reference: {path} has a header (line 1: {','.join(rows[0])[:60]!r}) but no data rows")
    values = np.empty(len(rows) - first)
    for i, cells in enumerate(rows[first:], start=first):
        line = lines[i]
        if len(cells) != width:
            raise RecipeError(f"csv reference: {path} line {line} has {len(cells)} cell(s) but line {lines[0]} has "
                              f"{width}: "
                              "expected the same number in every row")
        for c, cell in enumerate(cells):
            if not _NUMBER.fullmatch(cell):
                found = "an empty cell" if not cell else f"{cell[:40]!r}"
                raise RecipeError(f"csv reference: {path} line {line}, column {c}: expected a finite number but "
                                  f"found {found}")
            number = float(cell)
            if not math.isfinite(number):
                raise RecipeError(f"csv reference: {path} line {line}, column {c}: expected a finite number but "
                                  f"found {cell[:40]!r} (beyond the largest double, ~1.8e308)")
            if c == column:
                values[i - first] = number
    return values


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
    pick_time: float = field(default=0.1, metadata=_doc("s", "when Z starts lowering at the dispenser", ge=0.0))
    sync_start: float = field(default=0.9, metadata=_doc(
        "s", "when X reaches the conveyor speed and Z starts lowering onto the conveyor"))
    sync_time: float = field(default=0.4, metadata=_doc("s", "how long X follows the conveyor", gt=0.0))
    ramp_time: float = field(default=0.3, metadata=_doc(
        "s", "X speeding up to and slowing down from the conveyor speed", gt=0.0))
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
        x = (self.conveyor_speed * T * (minimum_jerk_ramp((t - accel) / T) - minimum_jerk_ramp((t - sync_end) / T))
             - travel * minimum_jerk((t - back) / (self.end - back)))
        return np.column_stack([x, y, z])


REFERENCES: dict[str, type] = {
    "one_minus_cosine": OneMinusCosine,
    "filtered_steps": FilteredSteps,
    "point_to_point": PointToPoint,
    "csv": CsvReference,
    "pick_and_place": PickAndPlace,
    "movel": MoveL,           # the robot's program, with its kinematics (cosim.robot)
}
