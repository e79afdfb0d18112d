"""rerun logging of an ILC run — the only module that imports rerun.

The recording is laid out for a control engineer who opens it and reads it without clicking.  The
viewer opens on the ``iteration`` timeline (one step per trial), on a tab "ILC" that holds:

- ``convergence/learning`` and ``convergence/controlled``: log10 RMS of the learning error e and of
  the controlled error z_d - z per trial (a time-series view whose x axis is the trial);
- ``current/<output>/signal`` and ``.../error``: per FMU output, trial k as a line against the
  reference (drawn wide and grey beneath it, so it shows wherever y tracks it) and its error, with
  trial k − 1 faint behind; line strips in 2-D views that follow the iteration cursor, each with its
  own box, grid and ticks in seconds and in the channel's unit, the error's scale that of the trial
  shown (see "line panels" below for why not a time-series view);
- ``input/<input>/u`` and ``.../du``: for a learner with bounds (u_min, u_max, du_max: constrained,
  quadratic's clip), the plant input of trial k against its bounds (red lines), the samples at a
  bound marked, and its step per sample against ±du_max; the recording's ``metrics`` get, per trial,
  the peak |u| and the margin to the bounds;
- ``heatmap``: |e| over trial x time on a log colour scale (max over channels, pooled to at most
  512 columns of a round duration), drawn as an image with its axes ticked in trials and seconds
  and a colour bar labelled in the channels' display unit; the colours span the non-zero errors only (at
  most four decades).  The values themselves are kept as the tensor ``heatmap/abs_error``;
- ``path3d/desired`` and ``path3d/trial``: for plants with a spatial output (the robot's tool
  point, the gantry's axes, or three outputs named in ``[log] path3d``), the desired path and trial
  k's path as 3-D line strips.

- ``verdict``: the run's verdict (cosim.verdict) and the numbers that decided it, a text document
  written after the last trial.

A learner whose iterations run several experiments (model_free: ``is_current_input`` in the metrics)
has its current-input trials on the ``iteration`` timeline, at their iteration number: the heat map,
the convergence, the panels, their faded k − 1 and the overlay are of iterations, as its errors.png
is.  Every experiment, the probes included, is on the ``trial`` timeline as well
(``experiments/<output>/error`` and ``experiments/metrics``), a tab of its own, to scrub.

A second tab "all trials" overlays every trial's signals on the ``time`` timeline
(``overlay/<signal>/<output>/k<k>``), light to dark from the first trial to the last.  Every
per-trial scalar metric is also kept, one series each (named ``e_rms``, ``z_V2`` ...), in the entity
``metrics`` on the ``iteration`` timeline.

One unit per quantity: the channels of one declared unit share one display unit (mm, µm, mrad ...),
chosen once from their reference's motion (:func:`cosim.chart.shared_unit`), and every quantity of a
channel (its signal, error, heat-map row, metrics and errors.png) is in it; a channel without a unit
is called dimensionless.  The recording opens paused, on the ``iteration`` timeline's last iteration.

Cost: per batch of trials and output a handful of ``send_columns`` calls (one per overlaid signal,
about five per line panel: its lines, its transform and its value axis); styling, the boxes and the
reference are static and sent once; everything goes out in batches every few trials and at the end.
A run's recording is written by a process of its own (:mod:`cosim.recording`), beside the run.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .bounds import InputBounds
from .log_style import entity_part as _part, iteration_color as _iteration_color, round_ticks as _ticks
from .chart import display_scale, error_unit, motion, point_color, shared_unit, unit_text as _unit_text

_MAP_COLUMNS = 512          # the heat map keeps at most this many time columns (max-pooled)
_SIGNAL_TITLES = {"y": "measured output", "z": "controlled output", "u": "ILC input u", "e": "learning error e"}
_GREY, _FADED = [150, 150, 150], [150, 150, 160, 150]
_CURRENT, _CONTROLLED = [60, 140, 230], [235, 130, 40]


def _column_pooling(n: int, step: float) -> int:
    """Samples per heat-map column: 1, 2 or 5 times a power of ten, so a column is a round time."""
    if n <= _MAP_COLUMNS:
        return 1
    f = 1
    while math.ceil(n / f) > _MAP_COLUMNS:
        f = next(m * 10 ** e for e in range(12) for m in (1, 2, 5) if m * 10 ** e > f)
    return f


def _pool(row: np.ndarray, factor: int) -> np.ndarray:
    if factor == 1:
        return row
    return np.maximum.reduceat(row, np.arange(0, len(row), factor))


# Viridis at nine evenly spaced points: perceptually uniform and readable in grey, as in the tensor view
_VIRIDIS = np.array([[68, 1, 84], [71, 44, 122], [59, 81, 139], [44, 113, 142], [33, 144, 141],
                     [39, 173, 129], [92, 200, 99], [170, 220, 50], [253, 231, 37]], dtype=float)
_NO_DATA = (45, 45, 50)         # trials still to come
_LABEL_LIFT = 0.045             # of the map's height: rerun draws a point's label below it, so a tick
                                # label's point sits this far above the value it names


def _viridis(fraction: np.ndarray) -> np.ndarray:
    """RGB (uint8) of values in [0, 1] on the Viridis scale; NaN is drawn as no data (dark grey)."""
    f = np.asarray(fraction, dtype=float)
    x = np.clip(np.nan_to_num(f, nan=0.0), 0.0, 1.0) * (len(_VIRIDIS) - 1)
    lower = np.minimum(x.astype(int), len(_VIRIDIS) - 2)
    w = (x - lower)[..., None]
    rgb = (1 - w) * _VIRIDIS[lower] + w * _VIRIDIS[lower + 1]
    rgb[np.isnan(f)] = _NO_DATA
    return np.round(rgb).astype(np.uint8)


def _format_seconds(s: float) -> str:
    return f"{s * 1e3:g} ms" if s < 1 else f"{s:g} s"


# --- line panels ------------------------------------------------------------------------------------
#
# Why a 2-D view of line strips, not a time-series view: rerun 0.46's time-series views plot against
# the active timeline only (rerun-io/rerun#6828 and #8050, open: "all time series plots use the global
# time as the X axis"), and that is the ``iteration`` timeline here, so a trial's samples over its own
# time cannot be a SeriesLines plot that follows the iteration cursor.  BarChart can (the previous
# panels), but fills: wherever y tracks r the reference is hidden under the bars.  LineStrips2D logged
# on the iteration timeline follow the cursor as lines (latest-at), and a 2-D view shows them; it has
# no axes of its own (rerun-io/rerun#7346, #8323: "LineStrip2D lacks axes and grids"), so each panel
# draws its box, grid and tick labels itself, as the heat map does.  A panel's data are logged in their
# own coordinates (seconds, the panel's unit) under ``<panel>/data``; a Transform3D per trial maps
# them into a box of _BOX_W view units wide, as high as the panels' shape asks (y down), so an error panel's scale follows the trial
# shown and the reference, static, is sent once.

_BOX_W = 1000.0                     # a line panel's plot box is _BOX_W wide, in view units (x: time) ...
_REFERENCE_RADIUS = -3.5            # ui points: the reference is drawn wide, under the trial ...
_TRIAL_RADIUS = -1.0                # ... so that it shows as a grey band either side of a y that tracks it
_BOUND = [230, 60, 60]
_ACTIVE = [255, 200, 40]
_INK = [200, 200, 200]
_GRID = [90, 90, 95]


_LARGEST_SHOWN = 1e300


def _value_range(values, symmetric: bool) -> tuple[float, float]:
    """The value range a panel shows: the data's, padded by a twentieth, or about zero for an error."""
    finite = np.concatenate([np.ravel(v)[np.isfinite(np.ravel(v))] for v in values]) if values else np.zeros(1)
    if finite.size == 0:
        finite = np.zeros(1)
    # a diverged trial's 1e305 is drawn at the edge of a range that stays finite once padded
    finite = np.clip(finite, -_LARGEST_SHOWN, _LARGEST_SHOWN)
    lo, hi = float(np.min(finite)), float(np.max(finite))
    if symmetric:           # about zero, the largest |value| a twentieth inside the edge
        hi = max(abs(lo), abs(hi))
        return (-1.05 * hi, 1.05 * hi) if hi > 0 else (-1.0, 1.0)
    span = hi - lo
    if not span > 0:
        half = abs(hi) * 0.1 if hi else 1.0
        return lo - half, hi + half
    return lo - 0.05 * span, hi + 0.05 * span


def _tick_text(value: float, step: float) -> str:
    """A tick's number with the digits its step needs (0.0004, not 4e-04; 1.25, not 1.2500001)."""
    if value == 0:
        return "0"
    if not (math.isfinite(step) and step > 0):
        return f"{value:.3g}"
    digits = max(0, -math.floor(math.log10(step) + 1e-9))
    if abs(value) >= 1e5 or digits > 6:
        return f"{value:.3g}"
    return f"{value:.{digits}f}"


def _value_ticks(lo: float, hi: float) -> tuple[list[float], float]:
    ticks = _ticks(lo, hi, most=5)
    step = ticks[1] - ticks[0] if len(ticks) > 1 else (abs(ticks[0]) or 1.0)
    return ticks, step


def _box_row(value: float, lo: float, hi: float, height: float) -> float:
    return (hi - value) / (hi - lo) * height


def _reference_offset(reference: np.ndarray) -> float:
    """What a channel's panel subtracts: a channel that moves little about a large value (the tool
    point at x = 1.3 m moving 3 cm) is shown as its deviation from the start, so the motion and its
    error are not flat lines."""
    lo, hi = float(np.min(reference)), float(np.max(reference))
    start = float(reference[0])
    return start if abs(start) > 2 * (hi - lo) else 0.0


@dataclass
class PlantNames:
    """What the recording calls the channels: the FMU's own variable names and units.

    Attributes
    ----------
    inputs, measured, controlled : list of str
        FMU variable names of the ILC inputs, the measured (learned) and the controlled outputs.
    units : dict of str to str or None
        The declared unit of every name above (None where the FMU declares none).
    learn_from : str
        ``"measured"`` (e = r - y) or ``"controlled"`` (e = z_d - z).
    path3d : list of str or None
        Three outputs (x, y, z) drawn as a 3-D path, desired against trial k; None for no 3-D view.
    bounds : InputBounds or None
        The learner's bounds on the plant input (u_min, u_max, du_max), drawn in the input panels.
    """

    inputs: list[str]
    measured: list[str]
    controlled: list[str]
    units: dict = field(default_factory=dict)
    learn_from: str = "measured"
    path3d: list[str] | None = None
    bounds: InputBounds | None = None

    @classmethod
    def from_plant(cls, plant, learn_from: str = "measured", path3d=None, learner=None,
                   ilc_enters: str = "input") -> PlantNames:
        """Names and units from an open :class:`cosim.plant.FmuPlant`.

        ``path3d`` names three of its outputs; absent, three controlled (or measured) outputs whose
        names end in x, y and z (``tcp_x``, ``position_y`` ...) in a length unit are taken.
        ``learner`` (the recipe's learner parameters) gives the input bounds, if it has any."""
        def unit(name):
            v = plant.variables.get(name) or plant.variables.get(name.split("[", 1)[0])
            return v.unit if v is not None else None

        outputs = [*plant.measured_names, *plant.controlled_names]
        if path3d and any(p not in outputs for p in path3d):
            from .errors import RecipeError

            missing = [p for p in path3d if p not in outputs]
            raise RecipeError(f"[log] path3d: {', '.join(missing)} is not a measured or controlled output "
                              f"(those are {', '.join(dict.fromkeys(outputs))})")
        names = [*plant.input_names, *outputs]
        units = {n: unit(n) for n in names}
        if path3d is None:
            for group in (plant.controlled_names, plant.measured_names):
                if len(group) == 3 and all(re.search(f"{axis}\\]?$", n, re.IGNORECASE)
                                           for n, axis in zip(group, "xyz")) \
                        and all(units.get(n) in ("m", "mm") for n in group):
                    path3d = list(group)
                    break
        bounds = InputBounds.of(learner, len(plant.input_names), ilc_enters) if learner is not None else None
        return cls(list(plant.input_names), list(plant.measured_names), list(plant.controlled_names), units,
                   learn_from, list(path3d) if path3d else None, bounds)

    @classmethod
    def numbered(cls, channels: int) -> PlantNames:
        """Placeholder names ``y[0]`` ... for a logger that is not told the plant's."""
        return cls([f"u[{c}]" for c in range(channels)], [f"y[{c}]" for c in range(channels)],
                   [f"z[{c}]" for c in range(channels)])

    def error_units(self, reference: np.ndarray, z_desired: np.ndarray) -> tuple[tuple[float, str], tuple[float, str]]:
        """The factor and label of the learning error's and of the controlled error's pooled RMS
        (errors.png): the unit of the learned and of the controlled channels' panels, chosen by the
        motion of their reference as the recording chooses it."""
        def pooled(names, desired):
            desired = np.asarray(desired, dtype=float)
            spans = [motion(desired[:, c], _reference_offset(desired[:, c])) for c in range(min(len(names), desired.shape[1]))]
            return error_unit([self.units.get(n) for n in names[:len(spans)]], spans)

        learned = self.measured if self.learn_from == "measured" else self.controlled
        return pooled(learned, reference if self.learn_from == "measured" else z_desired), \
            pooled(self.controlled, z_desired)

    @property
    def same_outputs(self) -> bool:
        """Measured and controlled outputs are the same variables: one panel, not two."""
        return self.measured == self.controlled


@dataclass
class _Channel:
    """One output's current-trial panels: its reference and output, and its error, in one unit."""

    name: str                   # the FMU variable
    kind: str                   # "learned" (r vs y, e) or "controlled" (z_d vs z, z_d - z)
    column: int
    unit: str | None
    offset: float = 0.0
    scale: float = 1.0          # FMU unit -> the channel's display unit, for every quantity of it
    label: str = ""
    span: float = 0.0           # the largest |value - offset| of its reference (0: it stands still) ...
    shown: float = 0.0          # ... and of its first trial's output


@dataclass
class _Input:
    """One plant input's panels when the learner bounds it: p against its bounds, and Δu."""

    name: str
    column: int
    unit: str | None
    lo: float
    hi: float
    du_max: float
    scale: float = 1.0
    label: str = ""


class RerunLog:
    """Write one run to a rerun recording: a file, a spawned viewer or a running viewer.

    Parameters
    ----------
    application : str
        Application id shown in the viewer (the run's name).
    path : Path, optional
        Save to this ``.rrd`` file.
    spawn : bool
        Stream to a newly spawned viewer.
    connect : str, optional
        Stream to a running viewer at this gRPC URL (e.g. ``rerun+http://127.0.0.1:9876/proxy``).
    signals : sequence of str
        Which of r, y, z, u, e to log per trial.
    trials : int
        Number of planned trials.
    iterations : int, optional
        Number of planned iterations (for colours and the heat map): the trials of the learner's
        current input; default ``trials`` (a learner whose every trial is an iteration).
    error_map : bool
        Log the log10 |e| heat map.
    recording_id : str, optional
        The recording's id (a resumed run keeps its own).
    names : PlantNames, optional
        The FMU's variable names and units; default ``y[0]``, ``z[0]`` ... without units.
    background : bool
        Make the rerun calls in a thread of the logger's own (True), or in the caller's (False: the
        recording process of :mod:`cosim.recording`, which is itself beside the run).
    system : dict, optional
        A system plant's components and connections (:func:`cosim.log_views.describe_system`): the
        recording then draws its block diagram and each component's outputs.
    """

    def __init__(self, application: str, *, path: Path | None = None, spawn: bool = False,
                 connect: str | None = None, signals=("r", "y", "z", "u", "e"), trials: int = 1,
                 error_map: bool = True, recording_id: str | None = None, names: PlantNames | None = None,
                 background: bool = True, iterations: int | None = None, system: dict | None = None):
        import rerun as rr

        self._rr = rr
        self.signals = [s for s in signals if s != "r"]
        self.log_reference = "r" in signals
        self.trials = trials
        self.iterations = max(1, trials if iterations is None else iterations)
        #: whether the trials have roles (model_free's probe experiments): decided at the first trial
        self._roles: bool | None = None
        self._experiments: list = []        # (trial k, panels) of every trial, for the trial timeline
        self.error_map = error_map
        self.names = names
        self.rec = rr.RecordingStream(application, recording_id=recording_id)
        self._sink = (path, spawn, connect)
        self._started = False
        self._time = None
        self._reference = self._z_desired = None
        self._channels: list[_Channel] = []
        self._path_view = None         # the 3-D view (cosim.log_views.PathView), made at the first trial
        self._system = system
        self._system_view = None       # a system's views (cosim.log_views.SystemView)
        self._metrics: list[tuple[int, dict]] = []
        self._metrics_sent = 0
        self._conv: list[tuple[float, float]] = []
        self._map_rows: list[np.ndarray] = []
        self._map_logged = 0
        self._pending: list = []
        self._last_shown: dict = {}       # per panel, the last trial sent (the next one's k − 1)
        self._inputs: list[_Input] = []
        self._thread = None
        self._background = background
        self._failure: Exception | None = None
        # a file gets the trials in two batches (at most 25 trials held, to bound the memory), the
        # first sent by the logger's thread while the second half runs; a viewer gets each trial
        # as it lands
        self._batch = min(max((trials + 1) // 2, 1), 25) if path is not None else 1
        self._pooling = 1
        #: trials whose data went to the sink (to a file: written to disk, see :meth:`flush`)
        self.trials_flushed = 0

    # -- set-up --------------------------------------------------------------------------------

    def log_reference_signal(self, time: np.ndarray, r: np.ndarray, z_desired: np.ndarray | None = None) -> None:
        """Give the logger the trial's time grid, r and the desired controlled output z_d (the same in
        every trial); they are logged once, as static data, with the first trial."""
        self._time, self._reference, self._z_desired = time, r, z_desired

    def _start(self, time: np.ndarray, r: np.ndarray, z_desired: np.ndarray | None, first: dict) -> None:
        """Declare the blueprint and log the static data.  Done at the first trial: the panels' units
        (mm or µm?) follow from the reference and the first trial, and the titles carry them."""
        self._started = True
        self._time = np.asarray(time, dtype=float)
        r = np.asarray(r, dtype=float)
        z_desired = r if z_desired is None else np.asarray(z_desired, dtype=float)
        self._reference, self._z_desired = r, z_desired
        names = self.names or PlantNames.numbered(r.shape[1])
        self.names = names
        step = float(self._time[1] - self._time[0]) if len(self._time) > 1 else 1.0
        self._pooling = _column_pooling(len(self._time), step)
        self._step = step
        # The output panels: every learned channel (r vs y, e), then every controlled output that is
        # not also a learned one (z_d vs z, z_d - z).
        learned = names.measured if names.learn_from == "measured" else names.controlled
        for c, name in enumerate(learned):
            self._channels.append(self._channel(name, "learned", c, r[:, c]))
        if not names.same_outputs or names.learn_from == "controlled":
            for c, name in enumerate(names.controlled):
                if name not in learned:
                    self._channels.append(self._channel(name, "controlled", c, z_desired[:, c]))
        for ch in self._channels:
            ref = (r if ch.kind == "learned" else z_desired)[:, ch.column]
            out = self._output(first, ch)
            # the reference's motion decides (errors.png's unit follows the same rule, cosim.chart.shared_unit);
            # a reference that stands still (disturbance rejection) leaves it to the first trial's output
            ch.span, ch.shown = motion(ref, ch.offset), motion(out, ch.offset)
        self._choose_units()
        self._inputs = self._bounded_inputs(first)
        # ... and about as high as the panels are (two columns beside the left column, 3/5 of the
        # width), so that the box fills its view: a 1600 x 1000 window gives a panel 480 pixels wide
        # and 900 / rows high
        rows = math.ceil((2 * len(self._channels) + sum(1 + math.isfinite(i.du_max) for i in self._inputs)) / 2)
        self._box_h = _BOX_W * min(0.8, max(0.25, 1.7 / max(1, rows)))
        self._path_view = self._new_path_view(first)
        if self._system:
            from .log_views import SystemView

            self._system_view = SystemView(self._system, self.iterations)
        path, spawn, connect = self._sink
        blueprint = self._blueprint()
        if path is not None:
            self.rec.save(str(path), default_blueprint=blueprint)
        elif spawn:
            self.rec.spawn(default_blueprint=blueprint)
        elif connect:
            self.rec.connect_grpc(connect, default_blueprint=blueprint)
        else:
            raise ValueError("RerunLog needs a path, spawn=True or a connect URL")
        self.rec.set_log_time_enabled(False)
        self._log_static(r, z_desired)

    def _choose_units(self) -> None:
        """One display unit per quantity: the channels of one kind and one declared unit (tcp_x, tcp_y,
        tcp_z in m) share the unit their smallest motion reads in, and each channel's signal, error,
        heat-map row and metrics use it (a µm error on a mm panel reads 0.0004 mm, not another unit)."""
        for kind in ("learned", "controlled"):
            members = [ch for ch in self._channels if ch.kind == kind]
            for ch, (scale, label) in zip(members, shared_unit([ch.unit for ch in members], [ch.span for ch in members],
                                                               [ch.shown for ch in members])):
                ch.scale, ch.label = scale, label

    def _bounded_inputs(self, first: dict) -> list[_Input]:
        bounds = self.names.bounds
        if bounds is None:
            return []
        p = self._plant_input(first)
        found = []
        for c, name in enumerate(self.names.inputs):
            if c >= len(bounds.u_min) or not bounds.bounded(c) or c >= p.shape[1]:
                continue
            lo, hi = bounds.limits(c)
            magnitude = max([abs(v) for v in (lo, hi) if math.isfinite(v)] + [float(np.max(np.abs(p[:, c])))])
            unit = self.names.units.get(name)
            scale, label = display_scale(unit, magnitude)
            found.append(_Input(name, c, unit, lo, hi, bounds.du_max[c], scale, label))
        return found

    def _plant_input(self, signals: dict) -> np.ndarray:
        """What the bounds bound: the plant input u, or r + u when the ILC signal enters the reference."""
        u = np.asarray(signals["u"], dtype=float)
        if self.names.bounds is not None and self.names.bounds.enters == "reference" and \
                self._reference is not None and self._reference.shape == u.shape:
            return self._reference + u
        return u

    def _channel(self, name: str, kind: str, column: int, reference: np.ndarray) -> _Channel:
        return _Channel(name=name, kind=kind, column=column, unit=self.names.units.get(name),
                        offset=_reference_offset(reference))

    def _title(self, ch: _Channel) -> str:
        what = "r (grey) vs y" if ch.kind == "learned" else "z_d (grey) vs z"
        if ch.offset:
            base = f"{ch.name} − {ch.offset:.4g} {ch.unit or ''}".rstrip()
        else:
            base = ch.name
        return f"{base} [{_unit_text(ch.label)}]: {what}, trial k (faint: k − 1)"

    def _error_title(self, ch: _Channel) -> str:
        sign = "r − y" if ch.kind == "learned" else "z_d − z"
        return f"{ch.name}: {sign} [{_unit_text(ch.label)}], trial k (faint: k − 1, clipped)"

    def _input_title(self, inp: _Input) -> str:
        p = "r + u" if self.names.bounds.enters == "reference" else "u"
        bounds = " / ".join(f"{v * inp.scale:g}" for v in (inp.lo, inp.hi) if math.isfinite(v))
        return f"{inp.name} [{_unit_text(inp.label)}]: input {p}, red: bounds {bounds or 'none'}, yellow: at one"

    def _step_title(self, inp: _Input) -> str:
        return f"{inp.name}: Δu per sample [{_unit_text(inp.label)}], red: ±du_max = {inp.du_max:g}"

    def _panel_view(self, name: str, origin: str):
        import rerun.blueprint as rrb

        # the box, its tick labels (left and below) and a little air, and no more
        return rrb.Spatial2DView(name=name, origin=origin, visual_bounds=rrb.VisualBounds2D(
            x_range=[-0.13 * _BOX_W, 1.02 * _BOX_W], y_range=[-0.08 * self._box_h, 1.24 * self._box_h]))

    def _blueprint(self):
        import rerun.blueprint as rrb

        names = self.names
        conv = rrb.TimeSeriesView(
            name="convergence: log10 RMS of e (learning) and z_d − z (controlled) per trial",
            origin="/convergence", plot_legend=rrb.PlotLegend(corner="RightTop"))
        left = [conv]
        shares = [3]
        if self.error_map:
            self._map_unit = self._heatmap_unit()
            width, height = self._map_size()
            left.append(rrb.Spatial2DView(
                name=f"|e| [{self._map_unit}] per iteration (rows, 0 → {self.iterations - 1}) and time (columns, "
                     f"{_format_seconds(self._pooling * self._step)} each), log colour scale",
                origin="/heatmap",
                # the image, its time and trial ticks and the colour bar, and no more: it fills the view
                visual_bounds=rrb.VisualBounds2D(x_range=[-0.16 * width, 1.26 * width],
                                                 y_range=[-0.04 * height, 1.12 * height])))
            shares.append(3)
        # the run's verdict (cosim.verdict), written after its last trial
        left.append(rrb.TextDocumentView(name="verdict: did the learning work?", origin="/verdict"))
        shares.append(2)
        if self._path_view is not None:
            left.append(self._path_view.view())
            shares.append(4)
        if self._system_view is not None:
            left.append(self._system_view.diagram_view())
            shares.append(3)
        panels = []
        for ch in self._channels:
            key = _part(ch.name)
            # the titles say what each colour is: the legends would only repeat entity paths
            panels.append(self._panel_view(self._title(ch), f"/current/{key}/signal"))
            panels.append(self._panel_view(self._error_title(ch), f"/current/{key}/error"))
        for inp in self._inputs:
            key = _part(inp.name)
            panels.append(self._panel_view(self._input_title(inp), f"/input/{key}/u"))
            if math.isfinite(inp.du_max):
                panels.append(self._panel_view(self._step_title(inp), f"/input/{key}/du"))
        self._panel_views = panels
        ilc = rrb.Horizontal(rrb.Vertical(*left, row_shares=shares),
                             rrb.Grid(*panels, grid_columns=2),
                             column_shares=[2, 3], name="ILC (iteration timeline)")
        overlays = []
        for s in self.signals:
            for c, name in enumerate(self._signal_names(s)):
                overlays.append(rrb.TimeSeriesView(
                    name=f"{name}: {_SIGNAL_TITLES[s]} [{_unit_text(names.units.get(name))}], every trial "
                         f"(light: 0 → dark: {self.iterations - 1})",
                    origin=f"/overlay/{s}/{_part(name)}", plot_legend=rrb.PlotLegend(visible=False)))
        tabs = [ilc, rrb.Grid(*overlays, name="all trials (time timeline)")]
        if self._system_view is not None:
            tabs.append(self._system_view.tab())
        if self._roles:     # the probe experiments, every trial in order, to scrub on the trial timeline
            tabs.append(rrb.Grid(*[self._panel_view(
                f"{ch.name}: {'r − y' if ch.kind == 'learned' else 'z_d − z'} [{_unit_text(ch.label)}], every "
                "experiment, probes included (trial timeline)", f"/experiments/{_part(ch.name)}/error")
                for ch in self._channels], name="every experiment (trial timeline)", grid_columns=2))
        tabs = rrb.Tabs(*tabs, active_tab=0)
        return rrb.Blueprint(tabs, rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                             _time_panel())

    def _heatmap_unit(self) -> str:
        learned = [ch for ch in self._channels if ch.kind == "learned"]
        labels = {ch.label for ch in learned}
        if len(labels) == 1:
            return _unit_text(labels.pop())
        return "each channel in its panel's unit"

    def _signal_names(self, s: str) -> list[str]:
        n = self.names
        return {"y": n.measured, "z": n.controlled, "u": n.inputs,
                "e": n.measured if n.learn_from == "measured" else n.controlled}[s]

    def _panel_axes(self, path: str) -> None:
        """A line panel's static part: its box, the time ticks below it and their grid lines."""
        rr = self._rr
        t0, t1 = float(self._time[0]), float(self._time[-1])
        span = (t1 - t0) or 1.0
        box = [[0, 0], [_BOX_W, 0], [_BOX_W, self._box_h], [0, self._box_h], [0, 0]]
        seconds = _ticks(t0, t1, most=6)
        xs = [(s - t0) / span * _BOX_W for s in seconds]
        self.rec.log(f"{path}/axes/box", rr.LineStrips2D([box], colors=[_INK], radii=[-0.75], draw_order=1.0),
                     static=True)
        self.rec.log(f"{path}/axes/time_grid", rr.LineStrips2D([[[x, 0], [x, self._box_h]] for x in xs], colors=[_GRID],
                                                               radii=[-0.5], draw_order=0.5), static=True)
        self.rec.log(f"{path}/axes/time", rr.Points2D([[x, 1.01 * self._box_h] for x in xs], radii=[0.0],
                                                      labels=[_format_seconds(s) if s else "0 s" for s in seconds],
                                                      show_labels=True, colors=[_INK]), static=True)
        # the value axis is set per trial (see _send_panel); its style once
        self.rec.log(f"{path}/axes/value", rr.Points2D.from_fields(colors=[_INK], radii=[0.0], show_labels=True),
                     static=True)
        self.rec.log(f"{path}/axes/value_grid", rr.LineStrips2D.from_fields(colors=[_GRID], radii=[-0.5],
                                                                            draw_order=0.5), static=True)
        # the data are drawn in seconds: x = (t - t0) * W / span
        self._x_map = (_BOX_W / span, -t0 * _BOX_W / span)

    def _log_static(self, r: np.ndarray, z_desired: np.ndarray) -> None:
        rr = self._rr
        t = self._time
        learned = "r − y" if self.names.learn_from == "measured" else "z_d − z"
        self.rec.log("convergence/learning", rr.SeriesLines(colors=[_CURRENT], names=[f"learning e = {learned}"],
                                                            widths=[2.5]), static=True)
        self.rec.log("convergence/controlled", rr.SeriesLines(colors=[_CONTROLLED], names=["controlled z_d − z"],
                                                              widths=[2.5]), static=True)
        styles = {"trial": (_CURRENT, _TRIAL_RADIUS, 4.0), "previous": (_FADED, _TRIAL_RADIUS, 3.0)}
        for ch in self._channels:
            key = _part(ch.name)
            desired = (r if ch.kind == "learned" else z_desired)[:, ch.column]
            colour = _CURRENT if ch.kind == "learned" else _CONTROLLED
            for part in ("signal", "error"):
                path = f"current/{key}/{part}"
                self._panel_axes(path)
                for name, (c, radius, order) in styles.items():
                    self.rec.log(f"{path}/data/{name}", rr.LineStrips2D.from_fields(
                        colors=[colour if name == "trial" else c], radii=[radius], draw_order=order), static=True)
            self.rec.log(f"current/{key}/signal/data/reference",
                         rr.LineStrips2D([np.column_stack([t, (desired - ch.offset) * ch.scale])], colors=[_GREY],
                                         radii=[_REFERENCE_RADIUS], draw_order=2.0), static=True)
            self.rec.log(f"current/{key}/error/data/zero", rr.LineStrips2D([[[t[0], 0.0], [t[-1], 0.0]]],
                                                                           colors=[_GREY], radii=[-0.5], draw_order=2.0),
                         static=True)
            if self._roles:
                path = f"experiments/{key}/error"
                self._panel_axes(path)
                self.rec.log(f"{path}/data/trial", rr.LineStrips2D.from_fields(colors=[colour], radii=[_TRIAL_RADIUS]),
                             static=True)
        for inp in self._inputs:
            key = _part(inp.name)
            path = f"input/{key}/u"
            self._panel_axes(path)
            for name, (c, radius, order) in styles.items():
                self.rec.log(f"{path}/data/{name}", rr.LineStrips2D.from_fields(colors=[c], radii=[radius],
                                                                                  draw_order=order), static=True)
            lines = [[[t[0], v * inp.scale], [t[-1], v * inp.scale]] for v in (inp.lo, inp.hi) if math.isfinite(v)]
            self.rec.log(f"{path}/data/bounds", rr.LineStrips2D(lines, colors=[_BOUND], radii=[-1.5], draw_order=5.0),
                         static=True)
            self.rec.log(f"{path}/data/active", rr.Points2D.from_fields(colors=[_ACTIVE], radii=[-2.5],
                                                                        draw_order=6.0), static=True)
            if math.isfinite(inp.du_max):
                path = f"input/{key}/du"
                self._panel_axes(path)
                self.rec.log(f"{path}/data/trial", rr.LineStrips2D.from_fields(colors=[_CURRENT], radii=[_TRIAL_RADIUS],
                                                                                 draw_order=4.0), static=True)
                d = inp.du_max * inp.scale
                self.rec.log(f"{path}/data/bounds", rr.LineStrips2D([[[t[0], d], [t[-1], d]], [[t[0], -d], [t[-1], -d]]],
                                                                    colors=[_BOUND], radii=[-1.5], draw_order=5.0),
                             static=True)
        if self.log_reference:
            index = [rr.TimeColumn("time", duration=t)]
            for s, values, label in (("y", r, "r"), ("z", z_desired, "z_d")):
                if s not in self.signals:
                    continue
                for c, name in enumerate(self._signal_names(s)):
                    path = f"overlay/{s}/{_part(name)}/reference"
                    self.rec.send_columns(path, indexes=index, columns=rr.Scalars.columns(scalars=values[:, c]))
                    self.rec.log(path, rr.SeriesLines(colors=[[230, 80, 80]], names=[label], widths=[1.5]),
                                 static=True)
        if self._path_view is not None:
            self._path_view.log_static(self.rec)
        if self._system_view is not None:
            self._system_view.log_static(self.rec)

    def _send_panel(self, path: str, timeline: str, ks, rows: list[dict], symmetric: bool, keep=(),
                    t: np.ndarray | None = None) -> None:
        """Per trial of a batch (``ks`` on ``timeline``), a line panel's lines and its value axis.

        ``rows`` holds per trial its lines (``{"trial": values, "previous": values or None}``, in the
        panel's unit, over ``t``, default the trial's time); ``keep`` are values the range always spans
        (the reference, the bounds).  The range spans trial k and ``keep``; k − 1 is clipped to it, so
        the trial shown fills the panel."""
        rr = self._rr
        t = self._time if t is None else t
        sx, x0 = self._x_map
        translations, matrices, tick_at, tick_text, tick_n, grid = [], [], [], [], [], []
        strips: dict = {}
        for k, row in zip(ks, rows):
            lo, hi = _value_range([row["trial"], *keep], symmetric)
            sy = self._box_h / (hi - lo)
            translations.append([x0, hi * sy, 0.0])
            matrices.append([[sx, 0.0, 0.0], [0.0, -sy, 0.0], [0.0, 0.0, 1.0]])
            ticks, step = _value_ticks(lo, hi)
            tick_at += [[-0.065 * _BOX_W, _box_row(v, lo, hi, self._box_h) - 0.045 * self._box_h] for v in ticks]
            tick_text += [_tick_text(v, step) for v in ticks]
            grid += [[[0.0, _box_row(v, lo, hi, self._box_h)], [_BOX_W, _box_row(v, lo, hi, self._box_h)]] for v in ticks]
            tick_n.append(len(ticks))
            for name, values in row.items():
                if values is not None:
                    shown = np.clip(values, lo, hi)     # k − 1 (and a diverged k's inf) at the panel's edge
                    strips.setdefault(name, ([], []))
                    strips[name][0].append(k)
                    strips[name][1].append(np.column_stack([t, shown]))
        index = [rr.TimeColumn(timeline, sequence=np.asarray(ks, dtype=np.int64))]
        self.rec.send_columns(f"{path}/data", indexes=index, columns=rr.Transform3D.columns(
            translation=translations, mat3x3=matrices))
        self.rec.send_columns(f"{path}/axes/value", indexes=index, columns=rr.Points2D.columns(
            positions=tick_at, labels=tick_text).partition(tick_n))
        self.rec.send_columns(f"{path}/axes/value_grid", indexes=index, columns=rr.LineStrips2D.columns(
            strips=grid).partition(tick_n))
        for name, (at, lines) in strips.items():
            self.rec.send_columns(f"{path}/data/{name}",
                                  indexes=[rr.TimeColumn(timeline, sequence=np.asarray(at, dtype=np.int64))],
                                  columns=rr.LineStrips2D.columns(strips=[[line] for line in lines]))

    def _output(self, signals: dict, ch: _Channel) -> np.ndarray:
        """The output a panel shows: y (or z when learning from it) of a learned channel, else z."""
        learned_z = ch.kind == "controlled" or self.names.learn_from == "controlled"
        return (signals["z"] if learned_z else signals["y"])[:, ch.column]

    def _new_path_view(self, first: dict):
        """The 3-D view of the path outputs (:class:`cosim.log_views.PathView`), or None."""
        cols = self._path_columns() if self.names.path3d else None
        if cols is None:
            return None
        from .log_views import PathView

        source, idx = cols
        desired = (self._reference if source == "learned" else self._z_desired)[:, idx]
        return PathView(self.names.path3d, self.names.units, desired, self._trial_path(first))

    def _trial_path(self, signals: dict):
        """A trial's path outputs, ``(N, 3)``, or None without a 3-D view."""
        cols = self._path_columns() if self.names.path3d else None
        if cols is None:
            return None
        source, idx = cols
        learned_y = source == "learned" and self.names.learn_from == "measured"
        return np.array((signals["y"] if learned_y else signals["z"])[:, idx], dtype=float)

    def _path_columns(self):
        """Where the three path outputs are: ("learned" | "controlled", their column indices)."""
        n = self.names
        for source, group in (("controlled", n.controlled), ("learned", n.measured)):
            if all(p in group for p in n.path3d):
                return source, [group.index(p) for p in n.path3d]
        return None

    # -- per trial -----------------------------------------------------------------------------

    def log_trial(self, k: int, time: np.ndarray, signals: dict[str, np.ndarray], metrics: dict[str, float],
                  error_for_map: np.ndarray) -> None:
        """Log trial k: its signals (each ``(N, channels)``), its metrics, and the overviews.

        What a trial adds is kept and sent in batches (a few large ``send_columns`` calls): to a file
        at the end of the run, to a viewer after every trial so that it follows the run live.  The
        rerun calls run in a thread of the logger's own, beside the trial loop; the arrays are
        copied here, so the loop may reuse its own."""
        self._raise_failure()
        copied = {name: np.array(v, dtype=float) for name, v in signals.items() if isinstance(v, np.ndarray)}
        self._submit(self._log_trial, k, np.array(time, dtype=float), copied, dict(metrics),
                     np.array(error_for_map, dtype=float))

    def _submit(self, fn, *args) -> None:
        if not self._background:
            fn(*args)
            return
        if self._thread is None:
            import queue
            import threading

            self._queue = queue.Queue()
            self._thread = threading.Thread(target=self._work, name="cosim-rerun", daemon=True)
            self._thread.start()
        self._queue.put((fn, args))

    def _work(self) -> None:
        while True:
            fn, args = self._queue.get()
            if fn is None:
                return
            if self._failure is None:
                try:
                    fn(*args)
                except Exception as exc:  # noqa: BLE001 - handed to the loop at its next call
                    self._failure = exc

    def _raise_failure(self) -> None:
        if self._failure is not None:
            failure, self._failure = self._failure, None
            raise RuntimeError(f"rerun logging failed: {type(failure).__name__}: {failure}") from failure

    def _log_trial(self, k: int, time: np.ndarray, signals: dict[str, np.ndarray], metrics: dict[str, float],
                   error_for_map: np.ndarray) -> None:
        if self._roles is None:
            self._roles = "is_current_input" in metrics
        if not self._started:
            r = self._reference if self._reference is not None else signals.get("r")
            z_d = self._z_desired if self._z_desired is not None else signals.get("z_d")
            self._start(time, r if r is not None else np.zeros_like(signals["e"]), z_d, signals)
        kept = {s: np.array(signals[s], dtype=float) for s in self.signals}
        e = np.asarray(signals["e"], dtype=float)
        e_z = np.asarray(signals.get("e_z", e), dtype=float)
        panels = {}
        metrics = dict(metrics)
        extra = {}      # the recording's own metrics, in the panels' units
        for ch in self._channels:
            err = (e if ch.kind == "learned" else e_z)[:, ch.column]
            panels[ch.name] = ((self._output(signals, ch) - ch.offset) * ch.scale, err * ch.scale)
            sign = "r − y" if ch.kind == "learned" else "z_d − z"
            extra[f"rms {sign} {ch.name} [{_unit_text(ch.label)}]"] = float(np.sqrt(np.mean(err ** 2))) * ch.scale
        inputs = {}
        if self._inputs:
            plant_input = self._plant_input(signals)
            u = np.asarray(signals["u"], dtype=float)
            for inp in self._inputs:
                values = plant_input[:, inp.column]
                # a sample is at a bound when it is within a millionth of the bounds' scale of it
                # (OSQP's solutions sit at 4.99999995 V against 5 V)
                scale = max([abs(v) for v in (inp.lo, inp.hi) if math.isfinite(v)] or [1.0])
                active = np.flatnonzero((np.minimum(inp.hi - values, values - inp.lo) <= 1e-6 * scale))
                step = np.diff(u[:, inp.column]) * inp.scale if math.isfinite(inp.du_max) else None
                inputs[inp.name] = (values * inp.scale, step, active)
                # the run's own numbers (cosim.bounds, in metrics.parquet), in the panel's unit
                unit, c = _unit_text(inp.label), inp.column
                extra[f"peak |{inp.name}| [{unit}]"] = metrics.get(f"u_peak[{c}]", math.nan) * inp.scale
                extra[f"bound margin {inp.name} [{unit}]"] = metrics.get(f"u_margin[{c}]", math.nan) * inp.scale
                if step is not None:
                    extra[f"peak |Δ{inp.name}| [{unit}]"] = metrics.get(f"du_peak[{c}]", math.nan) * inp.scale
        path = self._trial_path(signals)
        if self._roles:
            # every experiment on the trial timeline; the iteration views get the current-input trials only,
            # numbered by their iteration (a probe's error is no result of the learning)
            self._experiments.append((k, {name: err for name, (_, err) in panels.items()}, dict(metrics)))
            if not metrics.get("is_current_input"):
                if len(self._pending) + len(self._experiments) >= 2 * self._batch:
                    self._flush_batches()
                    self._sync()
                return
            k = int(metrics.get("iteration", k))
        self._pending.append((k, kept, panels, path, inputs))
        if self._system_view is not None:
            self._system_view.keep(k, signals)
        self._metrics.append((k, {**metrics, **extra}))
        self._conv.append((float(metrics.get("e_rms", np.nan)), float(metrics.get("z_rms", np.nan))))
        if self.error_map:
            # each channel in its panel's unit (the colour bar says which)
            scales = np.array([ch.scale for ch in self._channels if ch.kind == "learned"][:error_for_map.shape[1]])
            scales = np.pad(scales, (0, error_for_map.shape[1] - len(scales)), constant_values=1.0)
            magnitude = _pool(np.max(np.abs(error_for_map) * scales, axis=1), self._pooling)
            with np.errstate(divide="ignore", invalid="ignore"):
                self._map_rows.append(np.log10(magnitude).astype(np.float32))
        if len(self._pending) >= self._batch:
            self._flush_batches()
            self._sync()

    def holds_unflushed(self) -> bool:
        """Whether trials are held for a batch that has not gone to the sink yet."""
        return bool(self._pending or self._experiments)

    def flush(self) -> None:
        """Send the trials held for the next batch now, and write them to the file: a recording
        process whose run is between trials keeps its file current (a kill then loses nothing)."""
        if self._started and (self._pending or self._experiments):
            self._flush_batches()
            self._sync()

    def _sync(self) -> None:
        # to a file, what was sent is on disk when this returns: a recording killed later keeps it
        if self._sink[0] is not None:
            self.rec.flush()

    def _flush_batches(self, final: bool = False) -> None:
        rr = self._rr
        pending, self._pending = self._pending, []
        if pending:
            ks = np.array([k for k, *_ in pending], dtype=np.int64)
            span = f"k{ks[0]}" if len(ks) == 1 else f"k{ks[0]}-{ks[-1]}"
            index = [rr.TimeColumn("iteration", sequence=ks)]
            # The overlay, on the time timeline only (on the iteration timeline 2001 samples at x = k
            # would be a vertical smear): one entity per batch of trials and channel, one series per
            # trial in it, so a whole run is one call per signal and channel.
            time_index = [rr.TimeColumn("time", duration=self._time)]
            colors = [_iteration_color(int(k), self.iterations) for k in ks]
            labels = [f"k = {k}" for k in ks]
            for s in self.signals:
                for c, name in enumerate(self._signal_names(s)):
                    values = np.column_stack([kept[s][:, c] for _, kept, *_ in pending])
                    where = f"overlay/{s}/{_part(name)}/{span}"
                    self.rec.send_columns(where, indexes=time_index, columns=rr.Scalars.columns(scalars=values))
                    self.rec.log(where, rr.SeriesLines(colors=colors, names=labels), static=True)
            # Trial k's panels, on the iteration timeline: they change with the cursor.
            for ch in self._channels:
                key = _part(ch.name)
                desired = (self._reference if ch.kind == "learned" else self._z_desired)[:, ch.column]
                reference = (desired - ch.offset) * ch.scale
                previous = self._last_shown.get(ch.name)
                signal_rows, error_rows = [], []
                for _, _, panels, _, _ in pending:
                    out, err = panels[ch.name]
                    signal_rows.append({"trial": out, "previous": previous[0] if previous else None})
                    error_rows.append({"trial": err, "previous": previous[1] if previous else None})
                    previous = (out, err)
                self._last_shown[ch.name] = previous
                self._send_panel(f"current/{key}/signal", "iteration", ks, signal_rows, False, keep=(reference,))
                self._send_panel(f"current/{key}/error", "iteration", ks, error_rows, True)
            for inp in self._inputs:
                key = _part(inp.name)
                bounds = [v * inp.scale for v in (inp.lo, inp.hi) if math.isfinite(v)]
                previous = self._last_shown.get(("input", inp.name))
                rows, steps, active_at, active_n = [], [], [], []
                for k, _, _, _, inputs in pending:
                    values, step, active = inputs[inp.name]
                    rows.append({"trial": values, "previous": previous})
                    previous = values
                    if step is not None:
                        steps.append({"trial": step})
                    active_at.append(np.column_stack([self._time[active], values[active]]))
                    active_n.append(len(active))
                self._last_shown[("input", inp.name)] = previous
                self._send_panel(f"input/{key}/u", "iteration", ks, rows, False, keep=(np.array(bounds),))
                self.rec.send_columns(f"input/{key}/u/data/active", indexes=index, columns=rr.Points2D.columns(
                    positions=np.concatenate(active_at)).partition(active_n))
                if steps:
                    d = inp.du_max * inp.scale
                    self._send_panel(f"input/{key}/du", "iteration", ks, steps, True, keep=(np.array([d]),),
                                     t=self._time[1:])
            paths = [p for *_, p, _ in pending if p is not None]
            if paths:
                self.rec.send_columns("path3d/trial", indexes=index, columns=self._path_view.strips(paths))
            if self._system_view is not None:
                self._system_view.send(self.rec, self._time)
            if not self._roles:
                self.trials_flushed += len(pending)
        if self._experiments:
            experiments, self._experiments = self._experiments, []
            ks = np.array([k for k, *_ in experiments], dtype=np.int64)
            index = [rr.TimeColumn("trial", sequence=ks)]
            for ch in self._channels:
                self._send_panel(f"experiments/{_part(ch.name)}/error", "trial", ks,
                                 [{"trial": errs[ch.name]} for _, errs, _ in experiments], True)
            keys = list(experiments[0][2])
            values = np.array([[float(m.get(name, np.nan)) for name in keys] for *_, m in experiments])
            self.rec.send_columns("experiments/metrics", indexes=index, columns=rr.Scalars.columns(scalars=values))
            self.rec.log("experiments/metrics", rr.SeriesLines(names=keys), static=True)
            self.trials_flushed += len(experiments)
        new = self._metrics[self._metrics_sent:]
        # the metrics and the convergence go with each batch (a file cut short keeps those of the
        # trials it holds); the heat map, an image of the whole run, once at the end
        if new:
            ks = np.array([k for k, _ in new], dtype=np.int64)
            index = [rr.TimeColumn("iteration", sequence=ks)]
            # every metric as one series of one entity: one call, however many metrics there are
            keys = list(new[0][1])
            values = np.array([[float(m.get(name, np.nan)) for name in keys] for _, m in new])
            self.rec.send_columns("metrics", indexes=index, columns=rr.Scalars.columns(scalars=values))
            if not self._metrics_sent:
                self.rec.log("metrics", rr.SeriesLines(names=keys), static=True)
            conv = np.array(self._conv[self._metrics_sent:])
            with np.errstate(divide="ignore", invalid="ignore"):
                # an exact zero has no logarithm: it is left out of the plot rather than drawn at -inf
                logs = np.where(conv > 0, np.log10(conv), np.nan)
            # a learner whose trials have roles (model-free ILC's perturbed experiments) converges over
            # its current-input trials: only those are on the convergence plot
            current = np.array([bool(m.get("is_current_input", 1)) for _, m in new])
            if current.any():
                conv_index = [rr.TimeColumn("iteration", sequence=ks[current])]
                for j, part in enumerate(("learning", "controlled")):
                    self.rec.send_columns(f"convergence/{part}", indexes=conv_index,
                                          columns=rr.Scalars.columns(scalars=logs[current, j]))
            self._metrics_sent = len(self._metrics)
        if self.error_map and (final or self._batch == 1) and len(self._map_rows) > self._map_logged:
            self._log_heatmap()

    def log_verdict(self, verdict: str, message: str, basis: dict) -> None:
        """The run's verdict (cosim.verdict) as the text document ``verdict``, after its last trial."""
        self._raise_failure()
        self._submit(self._log_verdict, verdict, message, dict(basis))

    def _log_verdict(self, verdict: str, message: str, basis: dict) -> None:
        if not self._started:
            return          # no trial, no recording to add it to
        rr = self._rr
        rows = "\n".join(f"| {key} | {value:.6g} |" if isinstance(value, float) else f"| {key} | {value} |"
                         for key, value in basis.items())
        # a small heading: the panel is short, and the sentence that says why is what must show in it
        text = f"### {verdict}\n\n{message}\n\n| number | value |\n|---|---|\n{rows}\n"
        self.rec.log("verdict", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)

    def _map_size(self) -> tuple[int, int]:
        """Width and height in pixels of the heat-map image: a column per pooled sample, each trial
        a band of rows, so that the image has about the shape of its panel (3:2)."""
        width = math.ceil(len(self._time) / self._pooling)
        band = max(1, round(width / 1.5 / max(1, self.iterations)))
        return width, band * max(1, self.iterations)

    def _log_heatmap(self) -> None:
        rr = self._rr
        rows = np.vstack(self._map_rows)
        finite = rows[np.isfinite(rows)]
        if finite.size:
            # The colours span the errors that are there: exact zeros (log10 = -inf) would otherwise
            # stretch the scale down to a floor; they are drawn at the bottom colour instead.
            # at most four decades below the largest error: samples at rest (errors of 1e-12) would
            # otherwise take most of the colours
            hi = float(np.max(finite))
            lo = max(float(np.percentile(finite, 1)), hi - 4.0)
            hi = hi if hi > lo else lo + 1.0
        else:
            lo, hi = -1.0, 0.0
        shown = np.where(np.isfinite(rows), rows, lo).astype(np.float32)
        pad = self.iterations - len(rows)
        if pad > 0:     # rows of trials still to come stay empty (NaN) so the map keeps its shape
            shown = np.vstack([shown, np.full((pad, shown.shape[1]), np.nan, dtype=np.float32)])
        dt = self._pooling * self._step
        # the values themselves, for reading back (and for a tensor view a user opens on them)
        self.rec.log("heatmap/abs_error", rr.Tensor(
            shown, dim_names=["trial", f"t / {_format_seconds(dt)}"], value_range=(lo, hi)), static=True)
        width, height = self._map_size()
        band = height // max(1, self.iterations)
        image = np.repeat(_viridis((shown - lo) / (hi - lo)), band, axis=0)
        self.rec.log("heatmap/image", rr.Image(image), static=True)
        # the colour bar: a strip right of the map, its decades labelled in the channel's unit
        bar_x, bar_w = 1.04 * width, max(4, round(0.035 * width))
        bar = np.repeat(_viridis(np.linspace(1.0, 0.0, height))[:, None, :], bar_w, axis=1)
        self.rec.log("heatmap/colour_bar", rr.Image(bar), rr.Transform3D(translation=[bar_x, 0.0, 0.0]),
                     static=True)
        decades = _ticks(lo, hi)
        unit = f" {self._map_unit}" if getattr(self, "_map_unit", "dimensionless") != "dimensionless" else ""
        lift = _LABEL_LIFT * height
        self._labels("heatmap/ticks/colour", [(bar_x + bar_w + 0.09 * width, (hi - d) / (hi - lo) * height - lift)
                                              for d in decades],
                     [f"1e{d:g}{unit}" if float(d).is_integer() else f"{10 ** d:.1e}{unit}" for d in decades])
        duration = self._time[-1] - self._time[0] if len(self._time) > 1 else dt
        seconds = _ticks(0.0, duration)
        self._labels("heatmap/ticks/time", [(s / dt, height + 0.04 * height) for s in seconds],
                     [_format_seconds(s) if s else "0 s" for s in seconds])
        every = max(1, math.ceil(self.iterations / 6))
        trials = list(range(0, self.iterations, every))
        if self.iterations - 1 - trials[-1] >= max(1.0, 0.75 * every):     # the last trial, where it has room
            trials.append(self.iterations - 1)
        self._labels("heatmap/ticks/trial", [(-0.08 * width, (k + 0.5) * band - lift) for k in trials],
                     [f"k = {k}" for k in trials])
        self._map_logged = len(self._map_rows)

    def _labels(self, path: str, positions, labels) -> None:
        rr = self._rr
        self.rec.log(path, rr.Points2D(positions, labels=labels, show_labels=True, radii=[0.5],
                                       colors=[[200, 200, 200]]), static=True)

    def close(self, overviews: bool = True) -> None:
        """Send what is still batched (a run that stopped early shows all it did) and close the file.
        ``overviews=False`` leaves out the heat map (an image of the whole run, which takes a while for
        a long one): a run stopped by Ctrl-C must end within 2 s, and its resumption draws it."""
        if self._thread is not None:
            self._submit(self._finish, overviews)
            self._queue.put((None, ()))
            self._thread.join()
            self._thread = None
        else:
            self._finish(overviews)
        self._raise_failure()

    def _finish(self, overviews: bool = True) -> None:
        if self._started:
            self._flush_batches(final=overviews)
            self.rec.flush()
        self.rec.disconnect()


_SPREAD_PANELS = 12         # a sweep of up to this many points gets a spread panel per point


def log_sweep(path: Path, application: str, points, stats: list[dict]) -> None:
    """A sweep's recording, on the ``iteration`` timeline: per point, the 2-norm (31) of the
    controlled error in log10, and E{eps_k(t)} with a lighter ±σ band across runs, one colour per
    point in both views.  The layout is :func:`cosim.log_views.sweep_blueprint`'s."""
    import rerun as rr

    from .log_views import sweep_blueprint

    rec = rr.RecordingStream(f"{application}-sweep")
    blueprint = sweep_blueprint(points, stats, spread_panels=_SPREAD_PANELS)
    rec.save(str(path), default_blueprint=blueprint)
    rec.set_log_time_enabled(False)
    n = len(points)
    for i, p in enumerate(points):
        rows = [row for row in stats if row["point"] == p.index]
        if not rows:
            continue
        name = f"p{p.index:03d}"
        k = np.array([row["trial"] for row in rows], dtype=np.int64)
        mean = np.array([row["mean_eps"] for row in rows])
        std = np.sqrt(np.array([row["var_eps"] for row in rows]))
        index = [rr.TimeColumn("iteration", sequence=k)]
        norm2 = np.array([row["norm2"] for row in rows])
        with np.errstate(divide="ignore", invalid="ignore"):
            rec.send_columns(f"norm2/{name}", indexes=index,
                             columns=rr.Scalars.columns(scalars=np.where(norm2 > 0, np.log10(norm2), np.nan)))
        dark, light = point_color(i, n), point_color(i, n, light=True)
        rec.log(f"norm2/{name}", rr.SeriesLines(names=[p.label], colors=[dark], widths=[2.0]), static=True)
        for part, values, color, width in (("plus", mean + std, light, 1.0), ("minus", mean - std, light, 1.0),
                                           ("mean", mean, dark, 2.5)):
            rec.send_columns(f"spread/{name}/{part}", indexes=index, columns=rr.Scalars.columns(scalars=values))
            rec.log(f"spread/{name}/{part}", rr.SeriesLines(names=[f"{p.label} {part}"], colors=[color],
                                                            widths=[width]), static=True)
    rec.flush()
    rec.disconnect()


def _time_panel():
    """The time panel: collapsed, on the iteration timeline, paused (a finished run is read, not
    played; the viewer knows ``TimePanelBlueprint:play_state``, rerun 0.46's Python API does not set it)."""
    import rerun as rr
    import rerun.blueprint as rrb
    import rerun.blueprint.components as rrbc

    class _PausedTimePanel(rrb.TimePanel):
        def _log_to_stream(self, stream) -> None:
            super()._log_to_stream(stream)
            descriptor = rr.ComponentDescriptor("TimePanelBlueprint:play_state",
                                                archetype="rerun.blueprint.archetypes.TimePanelBlueprint",
                                                component_type="rerun.blueprint.components.PlayState")
            stream.log(self.blueprint_path(), [rrbc.PlayStateBatch(rrbc.PlayState.Paused).described(descriptor)])

    return _PausedTimePanel(timeline="iteration", state="collapsed")
