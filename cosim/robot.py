"""The robot_joints arm in Python: kinematics and moveL programs turned into joint references.

The geometry (``d1``, ``a1``, ``a2``, ``a3``) is read from the plant's variable table, the same
numbers the FMU starts with, so the path planned here is the path the FMU's forward kinematics
reports.  Joint conventions (see fmus/robot_joints/README.md): q1 turns the arm about the vertical
base axis; q2 = 0 holds the upper arm vertical, positive tilting it forward; q2 + q3 = 0 holds
the forearm horizontal, positive tilting it down.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from .errors import RecipeError
from .motion import minimum_jerk_ramp


@dataclass(frozen=True)
class ArmGeometry:
    d1: float
    a1: float
    a2: float
    a3: float

    def forward(self, q: np.ndarray) -> np.ndarray:
        """Tool centre point (x, y, z) for joint angles q, shape (..., 3)."""
        q = np.asarray(q, dtype=float)
        q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
        rho = self.a1 + self.a2 * np.sin(q2) + self.a3 * np.cos(q2 + q3)
        height = self.d1 + self.a2 * np.cos(q2) - self.a3 * np.sin(q2 + q3)
        return np.stack([rho * np.cos(q1), rho * np.sin(q1), height], axis=-1)

    def inverse(self, p: np.ndarray) -> np.ndarray:
        """Joint angles for tool positions p, shape (..., 3): front reach, elbow up."""
        p = np.asarray(p, dtype=float)
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        q1 = np.arctan2(y, x)
        rho = np.hypot(x, y) - self.a1
        height = z - self.d1
        with np.errstate(over="ignore", invalid="ignore"):   # a point 1e300 m away is out of reach, not a warning
            cos_elbow = (rho**2 + height**2 - self.a2**2 - self.a3**2) / (2 * self.a2 * self.a3)
        if not np.all(np.abs(cos_elbow) <= 1):   # NaN too
            raise RecipeError("a path point lies outside the arm's reach "
                              f"(|cos elbow| up to {np.max(np.abs(cos_elbow)):.3g} > 1)")
        bend = -np.arccos(cos_elbow)              # forearm angle minus upper-arm angle, elbow up
        upper = np.arctan2(height, rho) - np.arctan2(self.a3 * np.sin(bend), self.a2 + self.a3 * np.cos(bend))
        fore = upper + bend                        # angles from the horizontal
        q2 = np.pi / 2 - upper
        q3 = -fore - q2
        return np.stack([q1, q2, q3], axis=-1)


@lru_cache(maxsize=1)
def default_geometry() -> ArmGeometry:
    from .fmu_build import load_table

    table = load_table("robot_joints")
    start = {v.name: v.start for v in table.variables}
    return ArmGeometry(d1=start["d1"], a1=start["a1"], a2=start["a2"], a3=start["a3"])


def blended_path(points: np.ndarray, zone: float, samples_per_metre: float = 2e5) -> np.ndarray:
    """A dense polyline through ``points`` whose interior corners are cut by quadratic blends.

    Each interior corner is replaced by a quadratic Bezier curve from the point ``zone`` before it
    to the point ``zone`` after it (shorter segments shrink the blend), so the path passes the
    corner within ``zone`` (the ``z1`` of ``moveL p, v100, z1``) and its tangent is continuous.
    """
    points = np.asarray(points, dtype=float)
    pieces = [points[:1]]
    start = points[0]
    for i in range(1, len(points)):
        corner = points[i]
        if i == len(points) - 1:
            pieces.append(_line(start, corner, samples_per_metre))
            break
        before, after = corner - points[i - 1], points[i + 1] - corner
        r = min(zone, 0.45 * np.linalg.norm(before), 0.45 * np.linalg.norm(after))
        enter = corner - r * before / np.linalg.norm(before)
        leave = corner + r * after / np.linalg.norm(after)
        pieces.append(_line(start, enter, samples_per_metre))
        s = np.linspace(0, 1, max(8, int(4 * r * samples_per_metre)))[1:, None]
        pieces.append((1 - s) ** 2 * enter + 2 * s * (1 - s) * corner + s**2 * leave)
        start = leave
    return np.vstack(pieces)


def _line(a, b, samples_per_metre):
    n = max(2, int(np.linalg.norm(b - a) * samples_per_metre))
    s = np.linspace(0, 1, n)[1:, None]
    return a + s * (b - a)


def path_along_time(path: np.ndarray, t: np.ndarray, speed: float, accel_time: float, start: float) -> np.ndarray:
    """Positions on ``path`` at times ``t``: rest until ``start``, a smooth ramp to ``speed`` over
    ``accel_time``, constant speed, a mirrored ramp down to rest at the end of the path."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    length = arc[-1]
    ramp_distance = 0.5 * speed * accel_time     # a rest-to-speed minimum-jerk speed ramp covers v T / 2
    if 2 * ramp_distance > length:
        raise RecipeError(f"movel: the path is {length * 1e3:.3g} mm long, too short to reach {speed * 1e3:g} mm/s "
                          f"with accel_time {accel_time:g} s")
    cruise = (length - 2 * ramp_distance) / speed
    total = 2 * accel_time + cruise

    def distance(tau):
        # integral of the speed profile v(tau) = speed * (mj(tau/T) - mj((tau - T - cruise)/T))
        return speed * accel_time * (minimum_jerk_ramp(tau / accel_time)
                                     - minimum_jerk_ramp((tau - accel_time - cruise) / accel_time))

    tau = np.clip(t - start, 0.0, total)
    s = np.clip(distance(tau), 0.0, length)
    return np.column_stack([np.interp(s, arc, path[:, i]) for i in range(path.shape[1])])


@dataclass(frozen=True)
class MoveL:
    """A moveL program (Norrlöf & Gunnarsson Fig. 2) as joint references of robot_joints.

    Straight tool-centre-point lines from ``start`` through ``points`` (each relative to
    ``start``) and back to ``start`` (``fine``), at ``speed``, interior corners blended within
    ``zone``; the joint references follow by the arm's inverse kinematics.  Gives three channels
    (q1, q2, q3); the task is judged on the tool position itself (:meth:`controlled`).
    """

    start_point: tuple[float, ...] = field(default=(1.2, 0.1, 0.66), metadata={
        "unit": "m", "doc": "p1: where the program starts and ends, base frame (x, y, z)"})
    points: tuple[tuple[float, ...], ...] = field(default=(), metadata={
        "unit": "m", "doc": "p2, p3, ...: the zone points, relative to p1"})
    speed: float = field(default=0.1, metadata={"unit": "m/s", "doc": "programmed speed (v100 = 0.1)", "gt": 0.0})
    zone: float = field(default=0.001, metadata={"unit": "m", "doc": "zone radius at interior points (z1 = 0.001)",
                                                 "ge": 0.0})
    accel_time: float = field(default=0.1, metadata={"unit": "s", "doc": "time to reach the speed from rest",
                                                     "gt": 0.0})
    start: float = field(default=0.2, metadata={"unit": "s", "doc": "rest before the motion", "ge": 0.0})

    def tool_path(self, t: np.ndarray) -> np.ndarray:
        p1 = np.asarray(self.start_point, dtype=float)
        if p1.shape != (3,) or any(len(p) != 3 for p in self.points) or not self.points:
            raise RecipeError("movel: start_point and every entry of points must be [x, y, z], and points "
                              "must not be empty")
        corners = np.vstack([p1, p1 + np.asarray(self.points, dtype=float), p1])
        # every corner within reach before the path is sampled (5 um apart): a point kilometres away
        # would otherwise be sampled into billions of positions before the inverse kinematics refused it
        default_geometry().inverse(corners)
        return path_along_time(blended_path(corners, self.zone), t, self.speed, self.accel_time, self.start)

    def __call__(self, t: np.ndarray, base: Path | None = None) -> np.ndarray:
        return default_geometry().inverse(self.tool_path(t))

    def controlled(self, t: np.ndarray, base: Path | None = None) -> np.ndarray:
        return self.tool_path(t)
