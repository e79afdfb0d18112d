"""Views of a recording that are more than a signal panel: a sweep's layout, a framed 3-D path, and a
system's components and connections.  :mod:`cosim.log` logs the runs; this module decides how the
parts named here look, and imports rerun only inside its functions (as cosim.log does).

Choices, with the evidence for them (rerun 0.46.1):

- **Legends.**  A time-series view places its legend in one of four corners or hides it, nothing else
  (rerun issue #2049).  So the sweep's norm view fixes its axes' ranges in the blueprint
  (``ScalarAxis(range=...)``, ``TimeAxis(view_range=...)``), finds a corner that no curve crosses at
  the size the legend takes, as :func:`cosim.chart._free_corner` does for PNGs, and when every corner
  is crossed makes room along the axis where the legend takes less of the plot: the iteration axis
  widened until the curves end left of it, or the y axis raised until they pass under it.
- **Tick labels.**  A time-series view on a sequence timeline labels its x axis in steps of 1, 10,
  100 ..., and a step only where it is wide enough on screen: in a third of a 1600-pixel window ten
  trials get the label ``#0`` alone; and a panel 90 points tall labels one y value.  The spread
  panels are therefore laid out in rows of at most :data:`SPREAD_COLUMNS`, so a panel is half the
  window wide and keeps a label per trial, each row as many panels as it holds (no empty grid cells);
  when those rows and the norm view do not fit one screen at :data:`WINDOW` with rows tall enough for
  a few y labels, the norm view and the spread panels get a tab each.
- **3-D.**  A 3-D view draws no axes, ticks or units (rerun issue #1111, open) and picks its eye from
  the scene's bounding box heuristically (issue #8265); ``EyeControls3D``, the blueprint's eye, sets
  it (rerun's "control the 3D camera" how-to).  The path is drawn in a unit of its own size (mm for a
  gantry's centimetres), inside a box with tick labels on three edges and each axis named with its
  unit, a legend of two labelled line samples, and an eye whose distance fits the box's bounding
  sphere in the view's 55° vertical field of view (rerun's ``DEFAULT_FOV_Y``), turned towards a thin
  axis so that a planar path is seen across its plane.  The grid lies on the box's floor, spaced as
  its ticks (``LineGrid3D``).
- **Systems.**  A graph view (``GraphNodes``/``GraphEdges``) colours nodes but not edges, so the
  connection the ILC signal enters could not be highlighted there; the system is drawn as a block
  diagram in a 2-D view instead (``Boxes2D`` per component, ``Arrows2D`` per connection, both with
  labels and colours), beside a markdown document that lists each component's FMU, version, GUID
  and digest and every connection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: the window the layouts are sized for (the README's screenshots, a laptop's screen): a smaller
#: window shrinks every panel, and a legend fitted here may then touch a curve
WINDOW = (1600, 1000)
#: the most spread panels side by side in a sweep's recording (see the module's notes on ticks)
SPREAD_COLUMNS = 2
_ILC = [235, 130, 40]           # the ILC signal, as the controlled error's orange in cosim.log
_BLOCK, _WIRE, _INK = [70, 90, 120], [170, 170, 180], [220, 220, 220]


# --- a sweep --------------------------------------------------------------------------------------


def _legend_size(labels: list[str]) -> tuple[float, float]:
    """Width and height in screen points of rerun's plot legend listing ``labels`` (measured on its
    screenshots: 20 points a row, about 6.5 a character, a colour dot and padding)."""
    return 6.5 * max((len(s) for s in labels), default=0) + 40.0, 20.0 * len(labels) + 12.0


@dataclass
class LegendPlacement:
    """Where a time-series view's legend goes and the axis ranges that keep it off the curves."""

    corner: str                 # one of rerun's Corner2D names: RightTop, LeftTop, RightBottom, LeftBottom
    x_range: tuple[float, float]
    y_range: tuple[float, float]
    widened: bool               # the x axis was widened to make room


def place_legend(curves: list[tuple[np.ndarray, np.ndarray]], labels: list[str],
                 plot_size: tuple[float, float]) -> LegendPlacement:
    """A corner for the legend of ``curves`` (x, y arrays; NaN left out) in a plot of ``plot_size``
    screen points that no curve crosses; failing that, the x range widened so the curves end left of
    the legend in the upper right corner (or the y range raised so they pass under it, when the
    legend takes less of the plot's height than of its width)."""
    xs = np.concatenate([x[np.isfinite(y)] for x, y in curves]) if curves else np.zeros(0)
    ys = np.concatenate([y[np.isfinite(y)] for _, y in curves]) if curves else np.zeros(0)
    x0, x1 = (float(xs.min()), float(xs.max())) if xs.size else (0.0, 1.0)
    y0, y1 = (float(ys.min()), float(ys.max())) if ys.size else (0.0, 1.0)
    if x1 <= x0:
        x0, x1 = x0 - 0.5, x1 + 0.5
    if y1 <= y0:
        y0, y1 = y0 - 0.5, y1 + 0.5
    # whole iterations at the ends: a sequence timeline's view range is in integers
    y_pad = 0.06 * (y1 - y0)
    x_range, y_range = (float(math.floor(x0)), float(math.ceil(x1))), (y0 - y_pad, y1 + y_pad)
    w, h = _legend_size(labels)
    fw, fh = min(1.0, (w + 12) / plot_size[0]), min(1.0, (h + 12) / plot_size[1])

    def crossed(fx: tuple[float, float], fy: tuple[float, float], xr) -> bool:
        for x, y in curves:
            keep = np.isfinite(y)
            x, y = x[keep], y[keep]
            if not len(x):
                continue
            # the curve sampled densely enough that no segment jumps over the legend's box
            t = np.linspace(0.0, 1.0, 400 * max(1, len(x) - 1) + 1)
            px = np.interp(t * (len(x) - 1), np.arange(len(x)), (x - xr[0]) / (xr[1] - xr[0]))
            py = np.interp(t * (len(y) - 1), np.arange(len(y)), (y - y_range[0]) / (y_range[1] - y_range[0]))
            if np.any((px >= fx[0]) & (px <= fx[1]) & (py >= fy[0]) & (py <= fy[1])):
                return True
        return False

    for corner, fx, fy in (("RightTop", (1 - fw, 1), (1 - fh, 1)), ("LeftTop", (0, fw), (1 - fh, 1)),
                           ("RightBottom", (1 - fw, 1), (0, fh)), ("LeftBottom", (0, fw), (0, fh))):
        if not crossed(fx, fy, x_range):
            return LegendPlacement(corner, x_range, y_range, False)
    # every corner is crossed: room is made along the axis where the legend takes less of the plot,
    # above the curves (the y axis raised) or right of them (the iteration axis widened)
    if fh <= fw:
        end = max(0.3, 1.0 - fh - 0.03)
        tall = (y_range[0], y_range[0] + (y_range[1] - y_range[0]) / end)
        return LegendPlacement("RightTop", x_range, tall, True)
    end = max(0.3, 1.0 - fw - 0.03)
    wide = (x_range[0], float(math.ceil(x_range[0] + (x_range[1] - x_range[0]) / end)))
    return LegendPlacement("RightTop", wide, y_range, True)


#: screen points the norm view needs for a legend of ten points and a few y ticks, and that a row of
#: spread panels needs for three or four y tick labels
_NORM_HEIGHT, _ROW_HEIGHT = 330.0, 150.0


def _spread_title(label: str, what: str, panel_width: float) -> str:
    """A spread panel's title, shortened to what fits its width (6.5 points a character, ~90 for the
    view's buttons) rather than cut off by the viewer."""
    for title in (f"{label}: {what}", f"{label}: E{{eps_k}} ± one std", label):
        if 6.5 * len(title) + 90 <= panel_width:
            return title
    return label


def spread_rows(n: int, columns: int = SPREAD_COLUMNS) -> list[int]:
    """How many spread panels each row holds: rows of ``columns`` and a last row of the rest, each
    panel as wide as its row allows (no empty cells)."""
    rows = [columns] * (n // columns)
    if n % columns:
        rows.append(n % columns)
    return rows


def sweep_blueprint(points, stats: list[dict], *, spread_panels: int = 12):
    """The blueprint of a sweep's recording: the norm per point on top, its legend off the curves,
    and per point its spread panel (E{eps_k} and ±σ against iteration k), in full rows.

    ``points`` carry ``index`` and ``label``; ``stats`` are the sweep's rows (``point``, ``trial``,
    ``norm2`` ...).  A sweep of more than ``spread_panels`` points gets one spread view of them all."""
    import rerun.blueprint as rrb

    curves, labels = [], []
    for p in points:
        rows = [row for row in stats if row["point"] == p.index and row.get("trial") is not None]
        if not rows:
            continue
        norm = np.array([row["norm2"] for row in rows], dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            curves.append((np.array([row["trial"] for row in rows], dtype=float),
                           np.where(norm > 0, np.log10(norm), np.nan)))
        labels.append(p.label)
    width, height = WINDOW
    content = height - 110.0        # less the top bar, the tab bar and the time panel
    rows = spread_rows(len(points)) if len(points) <= spread_panels else [1]
    # one screen when the spread panels' rows stay tall enough for a few y tick labels each (a
    # panel 90 points tall labels one value); more points get a tab for the norm and one for them
    one_screen = _NORM_HEIGHT + _ROW_HEIGHT * len(rows) <= content
    norm_height = _NORM_HEIGHT if one_screen else content
    # the norm view's plot area: less its title and x axis (~50 points), the y axis' labels (~60)
    placement = place_legend(curves, labels, (width - 60.0, norm_height - 50.0))
    norm = rrb.TimeSeriesView(
        name="log10 ||eps_k||_2 (eq. 31) per point, over iteration k", origin="/norm2",
        plot_legend=rrb.PlotLegend(corner=placement.corner),
        axis_y=rrb.ScalarAxis(range=placement.y_range),
        axis_x=rrb.TimeAxis(view_range=rrb.TimeRange(
            start=rrb.TimeRangeBoundary.absolute(seq=int(placement.x_range[0])),
            end=rrb.TimeRangeBoundary.absolute(seq=int(placement.x_range[1])))))
    what = "E{eps_k} (dark) ± one std (light) across runs"
    if len(points) <= spread_panels:
        panel_width = width / max(rows)
        panels = [rrb.TimeSeriesView(name=_spread_title(p.label, what, panel_width),
                                     origin=f"/spread/p{p.index:03d}", plot_legend=rrb.PlotLegend(visible=False))
                  for p in points]
        lines, at = [], 0
        for count in rows:
            lines.append(rrb.Horizontal(*panels[at:at + count]) if count > 1 else panels[at])
            at += count
        spread = rrb.Vertical(*lines, name=f"{what}, per point") if len(lines) > 1 else lines[0]
    else:
        spread = rrb.TimeSeriesView(name=f"every point's {what}", origin="/spread",
                                    plot_legend=rrb.PlotLegend(visible=False))
    if one_screen:
        layout = rrb.Vertical(norm, spread, row_shares=[norm_height, content - norm_height])
    else:
        layout = rrb.Tabs(rrb.Vertical(norm, name="||eps_k||_2 per point"),
                          rrb.Vertical(spread, name=f"{what}, per point"), active_tab=0)
    return rrb.Blueprint(
        layout,
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="iteration", state="collapsed"))


# --- a 3-D path -----------------------------------------------------------------------------------

_TO_METRES = {"m": 1.0, "mm": 1e-3, "µm": 1e-6, "um": 1e-6, "cm": 1e-2, "km": 1e3}
_FOV_Y = math.radians(55.0)     # rerun's DEFAULT_FOV_Y of a 3-D view's eye
_DESIRED, _TRIAL, _BOX = [150, 150, 150], [60, 140, 230], [110, 110, 120]


class PathView:
    """The 3-D view of a spatial output: the desired path against trial k's, framed on open.

    Parameters
    ----------
    names : list of str
        The three outputs (x, y, z).
    units : dict
        Their declared units (by name).
    desired : ndarray, shape (N, 3)
        The desired path in the outputs' units.
    first : ndarray, shape (N, 3), optional
        The first trial's path: the frame holds it too (an early trial can be far off the desired).
    """

    def __init__(self, names: list[str], units: dict, desired: np.ndarray, first: np.ndarray | None = None):
        from .chart import display_scale

        self.names = list(names)
        declared = [units.get(n) for n in names]
        lengths = all(u in _TO_METRES for u in declared)
        shown = np.vstack([desired] + ([first] if first is not None else []))
        shown = shown[np.all(np.isfinite(shown), axis=1)]
        to_m = np.array([_TO_METRES[u] for u in declared]) if lengths else np.ones(3)
        span = float(np.max(np.ptp(shown * to_m, axis=0))) if len(shown) else 1.0
        if lengths:
            factor, self.unit = display_scale("m", span)
            # one unit for the three axes: a path in mm is drawn to scale
            self.scale = to_m * factor
        else:
            self.scale, self.unit = np.ones(3), declared[0] or ""
        self.desired = np.asarray(desired, dtype=float) * self.scale
        pts = shown * self.scale if len(shown) else np.zeros((1, 3))
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        # a flat axis (a planar path) gets a tenth of the largest extent, so the box stays a box
        extent = np.maximum(hi - lo, 0.1 * max(float(np.max(hi - lo)), 1e-9))
        middle = (lo + hi) / 2
        self.lo, self.hi = middle - extent / 2, middle + extent / 2
        self.ticks = [self._ticks(a) for a in range(3)]
        # the frame: the box on the ticks' round values, which hold the path
        self.lo = np.array([min(self.lo[a], t[0]) for a, t in enumerate(self.ticks)])
        self.hi = np.array([max(self.hi[a], t[-1]) for a, t in enumerate(self.ticks)])

    def _ticks(self, axis: int) -> list[float]:
        from .log_style import round_ticks as _ticks

        lo, hi = float(self.lo[axis]), float(self.hi[axis])
        # a short axis gets fewer labels: seen at an angle, its labels would run into each other
        share = (hi - lo) / max(float(np.max(self.hi - self.lo)), 1e-300)
        inner = _ticks(lo, hi, most=max(1, round(4 * share)))
        step = inner[1] - inner[0] if len(inner) > 1 else (hi - lo or 1.0)
        # round ends just outside the path, so the box's corners are labelled values
        first, last = math.floor(lo / step + 1e-9) * step, math.ceil(hi / step - 1e-9) * step
        count = int(round((last - first) / step)) + 1
        return [round(first + i * step, 12) for i in range(count)]

    def label(self, axis: int) -> str:
        return f"{self.names[axis]} [{self.unit}]" if self.unit else self.names[axis]

    def eye(self) -> tuple[np.ndarray, np.ndarray]:
        """The eye's position and look target: the box's centre seen from the front right, above,
        at the distance where the box's bounding sphere (and its labels) fills the field of view."""
        ext = self.hi - self.lo
        # the box and the labels around it (below it the x axis' name, above it the legend)
        centre = (self.lo + self.hi) / 2 + np.array([0.0, 0.0, 0.04 * float(ext.max())])
        radius = 0.5 * float(np.linalg.norm(ext)) * 1.4
        # from the front right, above; turned towards a thin axis (a planar path is seen across its plane)
        direction = np.array([1.0, -1.6, 1.1]) * (1.0 + 0.8 * (1.0 - ext / float(ext.max())))
        direction /= np.linalg.norm(direction)
        return centre + direction * radius / math.sin(_FOV_Y / 2), centre

    def view(self):
        """The blueprint's 3-D view, its eye set on the frame and its grid on the box's floor."""
        import rerun as rr
        import rerun.blueprint as rrb

        position, target = self.eye()
        step = self.ticks[0][1] - self.ticks[0][0] if len(self.ticks[0]) > 1 else 1.0
        return rrb.Spatial3DView(
            name=f"3-D path {', '.join(self.names)}{f' [{self.unit}]' if self.unit else ''}: desired (grey) "
                 "vs trial k (blue)",
            origin="/path3d",
            eye_controls=rrb.EyeControls3D(position=position.tolist(), look_target=target.tolist(),
                                           eye_up=[0.0, 0.0, 1.0]),
            line_grid=rrb.LineGrid3D(visible=True, spacing=float(step),
                                     plane=rr.components.Plane3D([0.0, 0.0, 1.0], float(self.lo[2])),
                                     color=[90, 90, 100, 90]))

    def log_static(self, rec) -> None:
        """The desired path, trial k's style, the box with its ticks and axis names, and the legend."""
        import rerun as rr

        lo, hi = self.lo, self.hi
        ext = hi - lo
        rec.log("path3d", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log("path3d/desired", rr.LineStrips3D([self.desired], colors=[_DESIRED], radii=[-3.0]), static=True)
        rec.log("path3d/trial", rr.LineStrips3D.from_fields(colors=[_TRIAL], radii=[-1.5]), static=True)
        rec.log("path3d/frame/box", rr.Boxes3D(mins=[lo.tolist()], sizes=[ext.tolist()], colors=[_BOX],
                                               radii=[-0.75]), static=True)
        # ticks on three edges that meet at no corner the eye hides: x along the front bottom edge,
        # y along the right bottom edge, z up the front left edge
        edges = {0: lambda v: [v, lo[1], lo[2]], 1: lambda v: [hi[0], v, lo[2]], 2: lambda v: [lo[0], lo[1], v]}
        outward = {0: np.array([0.0, -0.06, 0.0]) * ext.max(), 1: np.array([0.06, 0.0, 0.0]) * ext.max(),
                   2: np.array([-0.04, -0.04, 0.0]) * ext.max()}
        for axis in range(3):
            ticks = self.ticks[axis]
            at = np.array([edges[axis](v) for v in ticks]) + outward[axis]
            rec.log(f"path3d/frame/ticks_{'xyz'[axis]}",
                    rr.Points3D(at, labels=[f"{v:g}" for v in ticks], show_labels=True, radii=[-2.0],
                                colors=[_BOX]), static=True)
            middle = np.array(edges[axis]((lo[axis] + hi[axis]) / 2)) + 2.6 * outward[axis]
            rec.log(f"path3d/frame/axis_{'xyz'[axis]}",
                    rr.Points3D([middle], labels=[self.label(axis)], show_labels=True, radii=[-0.1],
                                colors=[[230, 230, 230]]), static=True)
        # the legend: a sample of each line above the box's back left corner, labelled
        top = hi[2] + 0.18 * ext.max()
        for row, (part, color, radius, text) in enumerate((("desired", _DESIRED, -3.0, "desired path"),
                                                           ("trial", _TRIAL, -1.5, "trial k (at the cursor)"))):
            z = top + (1 - row) * 0.22 * ext.max()      # the desired path's sample above, its label clear of the other
            start = [lo[0], hi[1], z]
            end = [lo[0] + 0.2 * ext.max(), hi[1], z]
            rec.log(f"path3d/legend/{part}", rr.LineStrips3D([[start, end]], colors=[color], radii=[radius],
                                                             labels=[text], show_labels=True), static=True)

    def strips(self, paths: list[np.ndarray]):
        """Trial paths (each ``(N, 3)`` in the outputs' units) as ``LineStrips3D`` columns, scaled."""
        import rerun as rr

        return rr.LineStrips3D.columns(strips=[[np.asarray(p, dtype=float) * self.scale] for p in paths])


# --- a system of FMUs -----------------------------------------------------------------------------


def describe_system(plant, ledger=None) -> dict | None:
    """What the recording shows of a system plant (:class:`cosim.fmu.system.SystemPlant`): its
    components (FMU, file, model name, FMI version, version, GUID, digest, inputs, outputs and units,
    the recipe's parameters), its connections, its inputs, where the ILC signal enters, and which
    outputs are measured and controlled.  Plain data (it crosses to the recording process); None for
    a plant that is one FMU.  ``ledger`` (cosim.reader.Ledger) gives each FMU's SHA-256 as it was read."""
    spec = getattr(plant, "spec", None)
    if spec is None or not getattr(plant, "components", None):
        return None
    from pathlib import Path

    digests = {}
    if ledger is not None:
        digests = {entry.path: entry.sha256 for entry in ledger.entries.values()}
    components = []
    for c in spec.components:
        p = plant.components[c.name]
        md = getattr(p, "_system_md", None)
        path = str(Path(p.path).resolve()) if getattr(p, "path", None) else None
        components.append({
            "name": c.name, "fmu": str(c.fmu), "file": path, "sha256": digests.get(path),
            "model": getattr(md, "modelName", None), "fmi": getattr(md, "fmiVersion", None),
            "version": getattr(md, "version", None),
            "guid": getattr(md, "guid", None) or getattr(md, "instantiationToken", None),
            "tool": getattr(md, "generationTool", None),
            "inputs": list(p.input_names), "outputs": list(p.recorded_names),
            "units": {v: getattr(getattr(p, "variables", {}).get(v), "unit", None)
                      for v in [*p.input_names, *p.recorded_names]},
            "parameters": {k: v for k, v in dict(c.parameters).items()}})
    connections = [(f"{a[0]}.{a[1]}", f"{b[0]}.{b[1]}") for a, b in spec.connections]
    ilc = []
    for name in plant.input_names:
        if plant.ilc_enters == "connection":
            carried = [link for link in connections if name in link]
            ilc.append({"input": name, "connections": carried})
        else:
            ilc.append({"input": name, "connections": []})
    return {"master": spec.master, "components": components, "connections": connections,
            "inputs": list(spec.inputs), "reference_inputs": list(getattr(plant, "reference_names", []) or []),
            "ilc_enters": plant.ilc_enters, "ilc": ilc, "measured": list(plant.measured_names),
            "controlled": list(plant.controlled_names)}


def component_outputs(system: dict) -> list[str]:
    """Every component output (``component.output``), in the order the recording holds them."""
    return [f"{c['name']}.{o}" for c in system["components"] for o in c["outputs"]]


def _enters_text(system: dict) -> str:
    mode = system["ilc_enters"]
    lines = []
    for entry in system["ilc"]:
        if mode == "connection":
            links = ", ".join(f"{a} → {b}" for a, b in entry["connections"]) or entry["input"]
            lines.append(f"the ILC signal u is **added onto the connection {links}** "
                         f"(ilc_input {entry['input']}); the reference r enters at "
                         f"{', '.join(system['reference_inputs']) or 'no system input'}")
        elif mode == "reference":
            lines.append(f"the ILC signal u is **added to the reference: {entry['input']} takes r + u**")
        else:
            lines.append(f"the ILC signal u is **the input {entry['input']}**")
    return "; ".join(lines)


def system_markdown(system: dict) -> str:
    """The system as a markdown document: components, connections, where u enters, outputs."""
    def cell(value):
        return "—" if value in (None, "") else str(value).replace("|", "\\|")

    roles = {}
    for name in system["measured"]:
        roles.setdefault(name, []).append("measured y")
    for name in system["controlled"]:
        roles.setdefault(name, []).append("controlled z")
    n = len(system["components"])
    out = [f"# A system of {n} FMUs ({system['master']})", "",
           f"Where the ILC signal enters: {_enters_text(system)}.", "",
           "## Components", "",
           "| component | FMU | model | FMI | version | GUID | SHA-256 |", "|---|---|---|---|---|---|---|"]
    for c in system["components"]:
        digest = f"`{c['sha256'][:16]}…`" if c.get("sha256") else "—"
        out.append(f"| **{cell(c['name'])}** | {cell(c['fmu'])} | {cell(c['model'])} | {cell(c['fmi'])} | "
                   f"{cell(c['version'] or 'not declared')} | `{cell(c['guid'])}` | {digest} |")
    out += ["", "## Connections", "", "| from | to | |", "|---|---|---|"]
    ilc_links = {tuple(link) for entry in system["ilc"] for link in entry["connections"]}
    for a, b in system["connections"]:
        note = "**+ u (ILC) added here**" if (a, b) in ilc_links else ""
        out.append(f"| {cell(a)} | {cell(b)} | {note} |")
    if not system["connections"]:
        out.append("| — | — | |")
    inputs = [(name, "r (reference)") for name in system["reference_inputs"]]
    if system["ilc_enters"] != "connection":
        word = "r + u (ILC)" if system["ilc_enters"] == "reference" else "u (ILC)"
        inputs += [(entry["input"], word) for entry in system["ilc"]]
    out += ["", "## Inputs", ""] + [f"- {cell(name)} takes **{what}**" for name, what in inputs]
    # a view plots against the timeline the time panel has chosen, never one of its own (rerun issue #6828)
    out += ["", "## Outputs per component", "",
            "Plotted beside this document, every trial over t: choose the **time** timeline at the bottom "
            "(the recording opens on **iteration**).", ""]
    for c in system["components"]:
        parts = []
        for o in c["outputs"]:
            full = f"{c['name']}.{o}"
            unit = c["units"].get(o)
            role = f" — {', '.join(roles[full])}" if full in roles else ""
            parts.append(f"{o} [{unit or 'dimensionless'}]{role}")
        out.append(f"- **{cell(c['name'])}**: {'; '.join(parts) or 'no outputs'}")
        if c.get("parameters"):
            out.append(f"  - parameters set by the recipe: "
                       f"{', '.join(f'{k} = {v}' for k, v in c['parameters'].items())}")
        if c.get("file"):
            out.append(f"  - file: `{c['file']}`")
    return "\n".join(out) + "\n"


@dataclass
class _Diagram:
    """A block diagram's parts in 2-D view coordinates (x right, y down)."""

    boxes: list = field(default_factory=list)       # (name, mins, sizes, label)
    wires: list = field(default_factory=list)       # (polyline points, label, is_ilc); the last segment an arrow
    bounds: tuple = (0.0, 1.0, 0.0, 1.0)            # x0, x1, y0, y1


def block_diagram(system: dict) -> _Diagram:
    """Lay the system out left to right in its components' order: a box per component, its inputs
    on its left edge and its outputs on its right, forward connections straight, feedback ones
    routed under the boxes, the system's inputs coming in from the left, and the ILC signal in its
    own colour where it enters."""
    d = _Diagram()
    place, ports = {}, {}
    width, gap = 2.6, 2.2
    height = max(1.4, 0.55 * max([max(len(c["inputs"]), len(c["outputs"])) for c in system["components"]] + [1]) + 0.5)
    for i, c in enumerate(system["components"]):
        x0 = i * (width + gap)
        place[c["name"]] = (x0, 0.0)
        for j, name in enumerate(c["inputs"]):
            ports[(c["name"], name, "in")] = (x0, height * (j + 1) / (len(c["inputs"]) + 1))
        for j, name in enumerate(c["outputs"]):
            ports[(c["name"], name, "out")] = (x0 + width, height * (j + 1) / (len(c["outputs"]) + 1))
        what = c["model"] or c["fmu"]
        d.boxes.append((c["name"], [x0, 0.0], [width, height], f"{c['name']}: {what} (FMI {c['fmi'] or '?'})"))
    ilc_links = {tuple(link) for entry in system["ilc"] for link in entry["connections"]}
    lane = height + 1.3         # feedback runs under the boxes, clear of their names
    for a, b in system["connections"]:
        ca, va = a.split(".", 1)
        cb, vb = b.split(".", 1)
        start, end = ports.get((ca, va, "out")), ports.get((cb, vb, "in"))
        if start is None or end is None:
            continue
        is_ilc = (a, b) in ilc_links
        # the variables alone (the document names the components): the diagram's labels stay short
        label = (va if va == vb else f"{va} → {vb}") + ("  + u (ILC)" if is_ilc else "")
        if end[0] > start[0]:
            d.wires.append(([start, end], label, is_ilc))
        else:       # feedback: under the boxes, back to the destination's left edge
            x_out, x_in = start[0] + 0.5, end[0] - 0.5
            d.wires.append(([start, (x_out, start[1]), (x_out, lane), (x_in, lane), (x_in, end[1]), end], label, is_ilc))
            lane += 0.7
        if is_ilc:      # the ILC signal drops onto the connection it is added to
            mid = ((start[0] + end[0]) / 2, (start[1] + end[1]) / 2) if end[0] > start[0] else \
                ((start[0] + end[0]) / 2, lane - 0.7)
            d.wires.append(([(mid[0], mid[1] - 1.4), mid], "u (ILC)", True))
    taken = {tuple(b.split(".", 1)) for _, b in system["connections"]}
    for name in system["reference_inputs"]:
        comp, var = name.split(".", 1)
        end = ports.get((comp, var, "in"))
        if end is not None:
            d.wires.append(([(end[0] - 1.6, end[1]), end], f"r → {name}", False))
    if system["ilc_enters"] != "connection":
        text = "r + u (ILC)" if system["ilc_enters"] == "reference" else "u (ILC)"
        for entry in system["ilc"]:
            comp, var = entry["input"].split(".", 1)
            end = ports.get((comp, var, "in"))
            if end is not None and (comp, var) not in taken:
                d.wires.append(([(end[0] - 1.6, end[1]), end], f"{text} → {entry['input']}", True))
    for what, names in (("y", system["measured"]), ("z", system["controlled"])):
        for name in names:
            comp, var = name.split(".", 1)
            start = ports.get((comp, var, "out"))
            if start is None:
                continue
            both = name in system["measured"] and name in system["controlled"]
            if both and what == "z":
                continue
            d.wires.append(([start, (start[0] + 1.5, start[1])], f"{'y = z' if both else what}: {name}", False))
    xs = [p[0] for w in d.wires for p in w[0]] + [b[1][0] for b in d.boxes] + [b[1][0] + b[2][0] for b in d.boxes]
    ys = [p[1] for w in d.wires for p in w[0]] + [0.0, height]
    d.bounds = (min(xs) - 1.0, max(xs) + 1.6, min(ys) - 0.8, max(ys) + 0.8)
    return d


class SystemView:
    """A system run's views: its block diagram (with the ILC input highlighted), its document, and
    every component's outputs grouped under ``components/<component>/`` (trial by trial on the
    ``time`` timeline, light to dark from the first trial to the last, as the overlay).

    Parameters
    ----------
    system : dict
        :func:`describe_system`'s description.
    iterations : int
        Planned iterations (the colours' range).
    """

    def __init__(self, system: dict, iterations: int):
        self.system = system
        self.iterations = iterations
        self.names = component_outputs(system)
        self._pending: list = []

    def diagram_view(self):
        import rerun.blueprint as rrb

        x0, x1, y0, y1 = block_diagram(self.system).bounds
        return rrb.Spatial2DView(name="the system: components and connections (orange: where the ILC signal enters)",
                                 origin="/system/diagram",
                                 visual_bounds=rrb.VisualBounds2D(x_range=[x0, x1], y_range=[y0, y1]))

    def tab(self):
        """The tab "system": the document beside the outputs of each component, a column each."""
        import rerun.blueprint as rrb

        columns = []
        for c in self.system["components"]:
            views = [rrb.TimeSeriesView(
                name=f"{c['name']}.{o} [{c['units'].get(o) or 'dimensionless'}], every trial (light → dark)",
                origin=f"/components/{_part(c['name'])}/{_part(o)}", plot_legend=rrb.PlotLegend(visible=False))
                for o in c["outputs"]]
            if views:
                columns.append(rrb.Vertical(*views, name=c["name"]))
        doc = rrb.TextDocumentView(name="the system's components, connections and outputs", origin="/system/document")
        return rrb.Horizontal(doc, *columns, column_shares=[2] + [2] * len(columns),
                              name="system: components (time timeline)")

    def log_static(self, rec) -> None:
        import rerun as rr

        rec.log("system/document", rr.TextDocument(system_markdown(self.system), media_type=rr.MediaType.MARKDOWN),
                static=True)
        d = block_diagram(self.system)
        # the boxes' labels would be drawn under them; the names go inside, as a point's label
        rec.log("system/diagram/components", rr.Boxes2D(
            mins=[b[1] for b in d.boxes], sizes=[b[2] for b in d.boxes], labels=[b[3] for b in d.boxes],
            show_labels=False, colors=[_BLOCK], radii=[-1.5]), static=True)
        rec.log("system/diagram/names", rr.Points2D(
            [[b[1][0] + b[2][0] / 2, b[1][1] + 0.12 * b[2][1]] for b in d.boxes], radii=[0.0],
            labels=[b[3].replace(": ", "\n", 1) for b in d.boxes], show_labels=True, colors=[_INK]), static=True)
        for i, (points, label, is_ilc) in enumerate(d.wires):
            color, radius = (_ILC, -2.5) if is_ilc else (_WIRE, -1.25)
            where = f"system/diagram/{'ilc' if is_ilc else 'wire'}_{i:02d}"
            (ax, ay), (bx, by) = points[-2], points[-1]
            if len(points) > 2:     # a routed connection is labelled on its lane under the boxes
                rec.log(f"{where}/route", rr.LineStrips2D([points[:-1]], colors=[color], radii=[radius]), static=True)
                rec.log(where, rr.Arrows2D(origins=[[ax, ay]], vectors=[[bx - ax, by - ay]], colors=[color],
                                           radii=[radius]), static=True)
                (lx, ly), (rx, _) = points[2], points[3]
                rec.log(f"{where}/label", rr.Points2D([[(lx + rx) / 2, ly]], radii=[0.0], labels=[label],
                                                      show_labels=True, colors=[color]), static=True)
                continue
            rec.log(where, rr.Arrows2D(origins=[[ax, ay]], vectors=[[bx - ax, by - ay]], colors=[color],
                                       radii=[radius], labels=[label], show_labels=True), static=True)

    def keep(self, k: int, signals: dict) -> None:
        """Hold trial k's component outputs (``signals["component_outputs"]``, a column per name) for the next batch."""
        values = signals.get("component_outputs")
        if isinstance(values, np.ndarray) and values.ndim == 2 and values.shape[1] == len(self.names):
            self._pending.append((k, np.array(values, dtype=float)))

    def send(self, rec, time: np.ndarray) -> None:
        """The held trials, one entity per component output and batch, one series per trial in it."""
        import rerun as rr
        from .log_style import iteration_color as _iteration_color

        pending, self._pending = self._pending, []
        if not pending:
            return
        ks = [k for k, _ in pending]
        span = f"k{ks[0]}" if len(ks) == 1 else f"k{ks[0]}-{ks[-1]}"
        index = [rr.TimeColumn("time", duration=time)]
        colors = [_iteration_color(int(k), self.iterations) for k in ks]
        labels = [f"k = {k}" for k in ks]
        for c, name in enumerate(self.names):
            comp, out = name.split(".", 1)
            where = f"components/{_part(comp)}/{_part(out)}/{span}"
            rec.send_columns(where, indexes=index,
                             columns=rr.Scalars.columns(scalars=np.column_stack([v[:, c] for _, v in pending])))
            rec.log(where, rr.SeriesLines(colors=colors, names=labels), static=True)


def _part(name: str) -> str:
    from .log_style import entity_part

    return entity_part(name)
