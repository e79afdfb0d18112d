"""Line charts on a logarithmic y axis, drawn as PNG with Pillow (a sweep's ``sweep.png``).

matplotlib draws the same chart in 0.75 s of CPU (0.45 s of it its import), Pillow in 0.1 s.  A
sweep draws its chart while its workers still run on every core, so those 0.65 s are taken from
the runs: with two workers on two cores they cost the Butcher Table 1 sweep a tenth of its
speed-up.  The chart is drawn at twice its size and scaled down, which smooths its lines and text.

The colours are the sweep recording's (:func:`point_color`), so a point has the same colour in
``sweep.png`` and in ``sweep.rrd``.
"""

from __future__ import annotations

import colorsys
import io
import math
from dataclasses import dataclass

#: drawn at this many times the PNG's size, then scaled down (anti-aliasing)
SUPERSAMPLE = 2
#: the most series the legend lists (the others are counted in its last line)
LEGEND_ROWS = 12


_SCALED_UNITS = ("m", "rad", "V", "A", "N", "s")    # plain SI units that take a prefix
_PREFIXES = ((1.0, ""), (1e-3, "m"), (1e-6, "µ"), (1e-9, "n"))


def display_scale(unit: str | None, magnitude: float) -> tuple[float, str]:
    """The factor and unit label that show values of about ``magnitude`` as readable numbers.

    A plain SI unit takes the largest prefix (none, milli, micro, nano) under which the magnitude
    is at least 0.1: a 0.2 mm tracking error reads 0.2 mm, not 0.0002 m.  Other units (and none)
    are shown as they are.
    """
    if unit not in _SCALED_UNITS or not (magnitude > 0 and math.isfinite(magnitude)):
        return 1.0, unit or ""
    for factor, prefix in _PREFIXES:
        if magnitude / factor >= 0.1:
            return 1.0 / factor, prefix + unit
    return 1.0 / _PREFIXES[-1][0], _PREFIXES[-1][1] + unit


def shared_unit(units: list, spans: list[float], fallback: list[float] | None = None) -> list[tuple[float, str]]:
    """One display unit per quantity: per channel the factor and label of its unit, where the channels
    of one declared unit (tcp_x, tcp_y, tcp_z in m) share the unit their smallest motion (``spans``,
    the largest |value| of their reference; 0 for one that stands still) reads in, so tcp_y is not in
    m beside tcp_x in mm.  Where no channel of a unit moves, ``fallback`` (what the first trial
    shows) decides.  Every quantity of a channel (its signal, error, heat-map row, metrics,
    errors.png) is shown in it."""
    chosen = {}
    for unit in dict.fromkeys(units):
        for candidates in (spans, fallback or spans):
            moving = [s for u, s in zip(units, candidates) if u == unit and s > 0 and math.isfinite(s)]
            if moving:
                break
        chosen[unit] = display_scale(unit, min(moving) if moving else 0.0)
    return [chosen[u] for u in units]


def motion(values, offset: float = 0.0) -> float:
    """The largest |value - offset|, 0 for a signal that stands still (rounding's 1e-16 is no motion)."""
    import numpy as np

    values = np.asarray(values, dtype=float)
    span = float(np.max(np.abs(values - offset))) if values.size else 0.0
    level = float(np.max(np.abs(values))) if values.size else 0.0
    return span if span > 1e-9 * level else 0.0


def unit_text(label: str | None) -> str:
    """A unit as a title or an axis label shows it: a channel without one says it is dimensionless."""
    return label if label and label not in ("1", "-") else "dimensionless"


def error_unit(units: list, spans: list[float]) -> tuple[float, str]:
    """The factor and label of a pooled error (errors.png's RMS over the learned channels): their
    shared unit, or, where their declared units differ, each channel's own, said so."""
    found = set(shared_unit(units, spans))
    if len(found) == 1:
        scale, label = found.pop()
        return scale, unit_text(label)
    return 1.0, "each channel in its declared unit"


def point_color(i: int, n: int, light: bool = False) -> list[int]:
    """One hue per sweep point, evenly around the wheel; ``light`` for its ±σ band."""
    h = (i / max(1, n)) % 1.0
    r, g, b = colorsys.hls_to_rgb(h, 0.72 if light else 0.5, 0.65 if light else 0.8)
    return [int(255 * r), int(255 * g), int(255 * b)]


@dataclass(frozen=True)
class Series:
    """One line: its label, x values, y values (non-positive or non-finite ones are left out) and colour."""
    label: str
    x: list[float]
    y: list[float]
    color: tuple[int, int, int]


@dataclass(frozen=True)
class Frame:
    """Where the data lie in the PNG: the plot box (pixels, y down) and the data range it spans."""
    left: float
    top: float
    right: float
    bottom: float
    x_min: float
    x_max: float
    log_min: float      # log10 of the y value at the bottom edge
    log_max: float      # ... and at the top edge

    def pixel(self, x: float, y: float) -> tuple[float, float]:
        """The PNG pixel (column, row) of the data point (x, y), y > 0."""
        fx = (x - self.x_min) / (self.x_max - self.x_min)
        fy = (math.log10(y) - self.log_min) / (self.log_max - self.log_min)
        return self.left + fx * (self.right - self.left), self.bottom - fy * (self.bottom - self.top)


def frame(series: list[Series], width: int, height: int, right: float | None = None) -> Frame:
    """The frame a chart of ``series`` gets in a ``width`` x ``height`` PNG (its plot box ends at
    ``right``, when the legend goes beside it)."""
    xs = [x for s in series for x, y in zip(s.x, s.y) if _shown(y)]
    logs = [math.log10(y) for s in series for y in s.y if _shown(y)]
    x_min, x_max = (min(xs), max(xs)) if xs else (0.0, 1.0)
    if x_max == x_min:
        x_min, x_max = x_min - 0.5, x_max + 0.5
    pad = 0.04 * (x_max - x_min)
    lo, hi = (min(logs), max(logs)) if logs else (-1.0, 0.0)
    if hi - lo < 0.3:                   # a flat line: show a third of a decade around it
        lo, hi = (lo + hi) / 2 - 0.15, (lo + hi) / 2 + 0.15
    span = hi - lo
    return Frame(left=0.11 * width, top=0.09 * height, right=width - 0.025 * width if right is None else right,
                 bottom=height - 0.12 * height,
                 x_min=x_min - pad, x_max=x_max + pad, log_min=lo - 0.05 * span, log_max=hi + 0.05 * span)


def _shown(y) -> bool:
    return isinstance(y, (int, float)) and math.isfinite(y) and y > 0


def _x_ticks(lo: float, hi: float) -> list[float]:
    """Whole-number ticks 1, 2 or 5 times a power of ten apart, at most ten of them."""
    step = 1.0
    while (hi - lo) / step > 10:
        step = _next_step(step)
    first = math.ceil(lo / step) * step
    return [first + i * step for i in range(int((hi - first) / step) + 1)]


def _next_step(step: float) -> float:
    exponent = math.floor(math.log10(step))
    mantissa = round(step / 10 ** exponent)
    return {1: 2, 2: 5, 5: 10}[mantissa] * 10 ** exponent


def _y_ticks(log_min: float, log_max: float) -> tuple[list[float], list[float]]:
    """Labelled y values (decades; with 2 and 5 when the range is under two decades) and the
    unlabelled minor ones between them."""
    major, minor = [], []
    every = max(1, math.ceil((log_max - log_min) / 8))      # at most about eight labelled decades
    for decade in range(math.floor(log_min), math.ceil(log_max) + 1):
        for m in range(1, 10) if every == 1 else (1,):
            value = m * 10.0 ** decade
            if log_min <= math.log10(value) <= log_max:
                labelled = (m == 1 and decade % every == 0) or (log_max - log_min < 2 and m in (2, 5))
                (major if labelled else minor).append(value)
    return major, minor


def _label(value: float) -> str:
    exponent = math.floor(math.log10(value) + 1e-9)
    mantissa = round(value / 10 ** exponent)
    if -2 <= exponent <= 3:
        return f"{value:g}"
    return f"{mantissa}e{exponent}" if mantissa != 1 else f"1e{exponent}"


def _number(x: float) -> str:
    return f"{x:g}"


def _free_corner(series: list[Series], f: Frame, w: float, h: float) -> tuple[float, float] | None:
    """The top-left pixel of a ``w`` x ``h`` legend in a corner of the plot box that no line or
    marker crosses (upper right first), or None when each corner covers some."""
    pad = 6
    corners = [(f.right - pad - w, f.top + pad), (f.right - pad - w, f.bottom - pad - h),
               (f.left + pad, f.top + pad), (f.left + pad, f.bottom - pad - h)]
    import numpy as np

    paths = [np.zeros((0, 2))]
    for line in series:
        points = np.array([f.pixel(x, y) for x, y in zip(line.x, line.y) if _shown(y)]).reshape(-1, 2)
        for a, b in zip(points, points[1:]):
            steps = max(1, int(np.hypot(*(b - a)) / 2))
            paths.append(a + np.outer(np.linspace(0.0, 1.0, steps + 1), b - a))
        paths.append(points)
    c, r = np.concatenate(paths).T
    margin = 4      # a line's width and a marker's radius
    for x0, y0 in corners:
        if not np.any((c >= x0 - margin) & (c <= x0 + w + margin) & (r >= y0 - margin) & (r <= y0 + h + margin)):
            return x0, y0
    return None


def semilog_png(series: list[Series], title: str, x_label: str, y_label: str,
                width: int = 700, height: int = 420) -> bytes:
    """The PNG bytes of ``series`` on a log y axis, with grid, ticks, labels, title and legend."""
    from PIL import Image, ImageDraw, ImageFont

    s = SUPERSAMPLE
    image = Image.new("RGB", (width * s, height * s), "white")
    draw = ImageDraw.Draw(image)
    font = ImageFont.load_default(size=11 * s)
    small = ImageFont.load_default(size=9 * s)
    big = ImageFont.load_default(size=13 * s)
    rows = [(line.label, tuple(line.color)) for line in series[:LEGEND_ROWS]]
    if len(series) > LEGEND_ROWS:
        rows.append((f"... and {len(series) - LEGEND_ROWS} more", None))
    legend_w = (max((draw.textlength(text, font=small) for text, _ in rows), default=0) / s + 30)
    legend_h = 13 * len(rows) + 6
    f = frame(series, width, height)
    corner = _free_corner(series, f, legend_w, legend_h) if rows else None
    if rows and corner is None:     # every corner covers data: the legend goes beside the plot
        f = frame(series, width, height, right=width - legend_w - 14)
        corner = (f.right + 8, f.top)

    def px(x, y):
        c, r = f.pixel(x, y)
        return c * s, r * s

    box = [f.left * s, f.top * s, f.right * s, f.bottom * s]
    major, minor = _y_ticks(f.log_min, f.log_max)
    grid, faint, ink = (200, 200, 200), (232, 232, 232), (40, 40, 40)
    for value in minor:
        row = px(f.x_min, value)[1]
        draw.line([(box[0], row), (box[2], row)], fill=faint, width=s)
    for value in major:
        row = px(f.x_min, value)[1]
        draw.line([(box[0], row), (box[2], row)], fill=grid, width=s)
        draw.line([(box[0] - 4 * s, row), (box[0], row)], fill=ink, width=s)
        text = _label(value)
        draw.text((box[0] - 6 * s, row), text, font=font, fill=ink, anchor="rm")
    for x in _x_ticks(f.x_min, f.x_max):
        col = px(x, 10 ** f.log_min)[0]
        draw.line([(col, box[1]), (col, box[3])], fill=grid, width=s)
        draw.line([(col, box[3]), (col, box[3] + 4 * s)], fill=ink, width=s)
        draw.text((col, box[3] + 6 * s), _number(x), font=font, fill=ink, anchor="mt")
    draw.rectangle(box, outline=ink, width=s)

    for line in series:
        points = [px(x, y) for x, y in zip(line.x, line.y) if _shown(y)]
        color = tuple(line.color)
        if len(points) > 1:
            draw.line(points, fill=color, width=2 * s, joint="curve")
        for c, r in points:
            draw.ellipse([c - 3 * s, r - 3 * s, c + 3 * s, r + 3 * s], fill=color)

    draw.text(((box[0] + box[2]) / 2, box[1] / 2), title, font=big, fill=ink, anchor="mm")
    draw.text(((box[0] + box[2]) / 2, height * s - 4 * s), x_label, font=font, fill=ink, anchor="md")
    side = Image.new("RGB", (int(box[3] - box[1]), 16 * s), "white")
    ImageDraw.Draw(side).text((side.width / 2, side.height / 2), y_label, font=font, fill=ink, anchor="mm")
    side = side.rotate(90, expand=True)
    image.paste(side, (2 * s, int(box[1])))

    if rows:
        row_h = 13 * s
        x0, y0 = corner[0] * s, corner[1] * s
        draw.rectangle([x0, y0, x0 + legend_w * s, y0 + legend_h * s], fill="white", outline=grid, width=s)
        for i, (text, color) in enumerate(rows):
            row = y0 + 3 * s + row_h * (i + 0.5)
            if color is not None:
                draw.line([(x0 + 5 * s, row), (x0 + 21 * s, row)], fill=color, width=2 * s)
                draw.ellipse([x0 + 10 * s, row - 2.5 * s, x0 + 16 * s, row + 2.5 * s], fill=color)
            draw.text((x0 + 25 * s, row), text, font=small, fill=ink, anchor="lm")

    out = io.BytesIO()
    image.resize((width, height), Image.LANCZOS).save(out, format="PNG")
    return out.getvalue()
