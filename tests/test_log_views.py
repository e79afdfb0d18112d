"""The recording's views beyond the signal panels (cosim.log_views), read back from real .rrd files:
a system run shows its components, their FMUs and connections, with the connection the ILC signal
enters highlighted, and each component's outputs under its name; a sweep's layout has no empty
cells and its legend crosses no curve; a 3-D path is framed by the eye on open, in one unit, with
labelled axes and a legend.  One test opens a system run in the real viewer under Xvfb."""

from __future__ import annotations

import hashlib
import json
import math
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import rerun.blueprint.components as rrbc
from rerun.chunk import RrdReader
from scipy import signal

from cosim.log import PlantNames, RerunLog
from cosim.log_views import PathView, place_legend, spread_rows
from test_log import _viewer_missing, blueprint, recording, render, views

RECIPES = Path(__file__).resolve().parent.parent / "recipes"


def _temporal(entry) -> pa.Table:
    return pa.Table.from_batches(entry["temporal"])


@pytest.fixture(scope="module")
def system_run(tmp_path_factory):
    """recipes/lti_prefiltered_system.toml, four trials: a prefilter FMU and a plant FMU (both lti),
    the ILC signal added onto their connection pre.y -> plant.u."""
    out = tmp_path_factory.mktemp("system") / "run"
    done = subprocess.run([sys.executable, "-m", "cosim", "run", str(RECIPES / "lti_prefiltered_system.toml"),
                           "--trials", "4", "--output", str(out), "-q"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return out


def _contents(rrd: Path) -> dict:
    """Every container's children (entity paths of views and containers), in order."""
    reader = RrdReader(rrd)
    out = {}
    for c in reader.stream(store=reader.blueprints()[0]).to_chunks():
        batch = c.to_record_batch()
        if "ContainerBlueprint:contents" in batch.schema.names:
            values = batch.column("ContainerBlueprint:contents").to_pylist()
            out[c.entity_path] = list(values[-1] or [])
    return out


def _document(rrd: Path) -> str:
    batch = recording(rrd)["/system/document"]["static"][-1]
    return batch.column("TextDocument:text").to_pylist()[-1][0]


def test_the_system_document_names_each_fmu_and_the_connection_the_ilc_signal_enters(system_run):
    text = _document(system_run / "run.rrd")
    manifest = json.loads((system_run / "cosim-manifest.json").read_text())
    fmus = [entry for entry in manifest["inputs"] if entry["role"] == "FMU"]
    assert len(fmus) == 1           # one lti build, used by both components
    fmu = Path(fmus[0]["path"])
    # what the FMU itself says, read here from its archive, and its digest computed here
    description = zipfile.ZipFile(fmu).read("modelDescription.xml").decode()
    guid = description.split('guid="', 1)[1].split('"', 1)[0]
    digest = hashlib.sha256(fmu.read_bytes()).hexdigest()
    rows = [line for line in text.splitlines() if line.startswith("| **")]
    assert [row.split("|")[1].strip() for row in rows] == ["**pre**", "**plant**"]
    for row in rows:
        cells = [c.strip() for c in row.split("|")[1:-1]]
        assert cells[1:5] == ["lti", "lti", "2.0", "not declared"]
        assert cells[5] == f"`{guid}`" and cells[6] == f"`{digest[:16]}…`"
    assert "| pre.y | plant.u | **+ u (ILC) added here** |" in text
    assert "**added onto the connection pre.y → plant.u**" in text and "the reference r enters at pre.u" in text
    assert "- pre.u takes **r (reference)**" in text
    assert "- **plant**: y [dimensionless] — measured y, controlled z" in text
    assert '  - parameters set by the recipe: num[1] = 0.2, den[1] = -0.8' in text


def test_the_diagram_draws_the_ilc_signal_onto_its_connection_in_its_own_colour(system_run):
    rec = recording(system_run / "run.rrd")
    boxes = rec["/system/diagram/components"]["static"][-1]
    assert boxes.column("Boxes2D:labels").to_pylist()[-1] == ["pre: lti (FMI 2.0)", "plant: lti (FMI 2.0)"]
    arrows = {path: entry["static"][-1] for path, entry in rec.items()
              if path.startswith("/system/diagram/") and "Arrows2D:labels" in entry["static"][-1].schema.names}
    by_label = {b.column("Arrows2D:labels").to_pylist()[-1][0]: (path, b) for path, b in arrows.items()}
    orange = (235 << 24) | (130 << 16) | (40 << 8) | 255
    for label in ("y → u  + u (ILC)", "u (ILC)"):
        path, batch = by_label[label]
        assert batch.column("Arrows2D:colors").to_pylist()[-1] == [orange], label
    path, batch = by_label["r → pre.u"]
    assert batch.column("Arrows2D:colors").to_pylist()[-1] != [orange]
    assert set(by_label) == {"y → u  + u (ILC)", "u (ILC)", "r → pre.u", "y = z: plant.y"}


def test_each_component_s_outputs_are_grouped_under_its_name_and_equal_the_trials(system_run):
    from cosim.results import read_trial

    rec = recording(system_run / "run.rrd")
    grouped = sorted(p for p in rec if p.startswith("/components/"))
    assert grouped == ["/components/plant/y/k0-1", "/components/plant/y/k2-3",
                       "/components/pre/y/k0-1", "/components/pre/y/k2-3"]
    for k in range(4):
        trial = read_trial(system_run, k)
        entry = rec[f"/components/pre/y/k{2 * (k // 2)}-{2 * (k // 2) + 1}"]
        table = _temporal(entry)
        values = np.asarray(table.column("Scalars:scalars").to_pylist())[:, k % 2]
        # the prefilter 0.2 q^-1 / (1 - 0.8 q^-1) of the reference, computed here
        r = trial["r"][:, 0]
        expected = signal.dlsim(([0.2], [1.0, -0.8], 1.0), r)[1][:, 0]
        assert np.max(np.abs(values - expected)) <= 1e-12
        plant = np.asarray(_temporal(rec[f"/components/plant/y/k{2 * (k // 2)}-{2 * (k // 2) + 1}"])
                           .column("Scalars:scalars").to_pylist())[:, k % 2]
        assert np.array_equal(plant, trial["y"][:, 0])
    # the tab of the system: the document, then a column per component named after it
    found = views(blueprint(system_run / "run.rrd"))
    by_origin = {v["origin"]: v for v in found}
    assert by_origin["/components/pre/y"]["class"] == "TimeSeries"
    assert by_origin["/components/plant/y"]["name"].startswith("plant.y [dimensionless]")
    assert by_origin["/system/document"]["class"] == "TextDocument"
    assert by_origin["/system/diagram"]["class"] == "2D"


def test_a_sweep_layout_has_no_empty_cell_and_its_legend_crosses_no_curve(tmp_path):
    """Five points: rows of two and a last row of one, each panel as wide as its row; the norm view's
    legend is in a corner that, at the axis ranges the blueprint fixes, no curve enters."""
    cases = ", ".join(f'{{ label = "kappa {k}", learner = {{ kind = "heuristic", kappa = {k} }} }}'
                      for k in (0.25, 0.5, 1.0, 1.5, 1.75))
    recipe = tmp_path / "sweep.toml"
    recipe.write_text(f"""[run]\ntrials = 4\nseed = 1\n[plant]\nfmu = "lti"\nilc_enters = "input"
[reference]\nsamples = 51\nkind = "point_to_point"\n[learner]\nkind = "heuristic"
[disturbance]\nmeasurement = {{ variance = 1e-4 }}\n[log]\nrerun = false\nplot = false
[sweep]\nruns = 2\ntime = 2.0\ncases = [{cases}]\n""")
    done = subprocess.run([sys.executable, "-m", "cosim", "sweep", str(recipe), "--output", str(tmp_path / "out"), "-q"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    rrd = tmp_path / "out" / "sweep.rrd"
    bp = blueprint(rrd)
    containers = {path: fields for path, fields in bp.items() if "ContainerBlueprint:container_kind" in fields}
    kind = rrbc.ContainerKind
    contents = _contents(rrd)
    assert kind.Grid.value not in [f["ContainerBlueprint:container_kind"] for f in containers.values()]
    # the spread panels' rows: each a horizontal container of as many views as it holds
    view_ids = {path.rsplit("/", 1)[-1]: fields.get("ViewBlueprint:space_origin") for path, fields in bp.items()
                if path.startswith("/view/") and path.count("/") == 2}
    rows = []
    for path, fields in containers.items():
        children = [c.rsplit("/", 1)[-1] for c in contents[path]]
        origins = [view_ids.get(c) for c in children]
        if fields["ContainerBlueprint:container_kind"] == kind.Horizontal.value and \
                all(o and o.startswith("/spread/") for o in origins):
            rows.append(len(origins))
    assert sorted(rows) == [2, 2]       # and the fifth panel alone in the last row, as wide as the others together
    found = {v["origin"]: v for v in views(bp)}
    spread = [found[f"/spread/p{i:03d}"] for i in range(5)]
    assert [v["name"] for v in spread] == [f"kappa {k}: E{{eps_k}} (dark) ± one std (light) across runs"
                                           for k in (0.25, 0.5, 1.0, 1.5, 1.75)]
    assert spread_rows(5) == [2, 2, 1] and spread_rows(10) == [2] * 5
    norm = found["/norm2"]
    corner = norm["props"]["PlotLegend"]["PlotLegend:corner"]
    y_range = norm["props"]["ScalarAxis"]["ScalarAxis:range"]
    view_range = norm["props"]["TimeAxis"]["TimeAxis:view_range"]
    x0, x1 = view_range["start"], view_range["end"]
    y0, y1 = y_range
    assert x0 <= 0 and x1 >= 3 and y1 > y0
    # the legend's box at the size the layout assumes, in fractions of the plot, checked against every
    # segment of every curve (a segment crosses the box if any of 200 points along it is inside)
    from cosim.log_views import _NORM_HEIGHT, WINDOW, _legend_size

    w, h = _legend_size([f"kappa {k}" for k in (0.25, 0.5, 1.0, 1.5, 1.75)])
    plot = (WINDOW[0] - 60, _NORM_HEIGHT - 50)       # five points: the norm view above their panels
    fw, fh = (w + 12) / plot[0], (h + 12) / plot[1]
    c = rrbc.Corner2D
    box_x = (1 - fw, 1) if corner in (c.RightTop.value, c.RightBottom.value) else (0, fw)
    box_y = (1 - fh, 1) if corner in (c.RightTop.value, c.LeftTop.value) else (0, fh)
    rows = pq.read_table(tmp_path / "out" / "stats.parquet").to_pylist()
    for point in range(5):
        mine = sorted((r["trial"], math.log10(r["norm2"])) for r in rows if r["point"] == point)
        for (ka, va), (kb, vb) in zip(mine, mine[1:]):
            s = np.linspace(0, 1, 200)
            fx = (ka + s * (kb - ka) - x0) / (x1 - x0)
            fy = (va + s * (vb - va) - y0) / (y1 - y0)
            inside = (fx >= box_x[0]) & (fx <= box_x[1]) & (fy >= box_y[0]) & (fy <= box_y[1])
            assert not inside.any(), (point, ka)


def test_legend_placement_makes_room_along_the_cheaper_axis_when_every_corner_is_crossed():
    x = np.arange(10, dtype=float)
    # one curve along the top and one along the bottom: no corner is free
    curves = [(x, np.full(10, 1.0)), (x, np.full(10, 0.0)), (x, np.linspace(0.0, 1.0, 10))]
    placed = place_legend(curves, ["a", "b", "c"], (1000.0, 300.0))
    assert placed.widened and placed.corner == "RightTop"
    w = 6.5 * 1 + 40.0             # the legend of one-letter labels
    # the curves end left of the legend: at x = 9 the fraction is below 1 - legend width
    assert (9 - placed.x_range[0]) / (placed.x_range[1] - placed.x_range[0]) < 1 - (w + 12) / 1000.0
    assert placed.y_range == (-0.06, 1.06)
    # in a tall plot the legend takes less of the height: the y axis is raised, the curves pass under it
    tall = place_legend(curves, ["a", "b", "c"], (300.0, 1000.0))
    h = 20.0 * 3 + 12.0
    assert tall.widened and tall.x_range == (0.0, 9.0)
    assert (1.0 - tall.y_range[0]) / (tall.y_range[1] - tall.y_range[0]) < 1 - (h + 12) / 1000.0
    # a curve only in the lower left leaves the upper right free: nothing widened
    free = place_legend([(x, np.linspace(0.0, 1.0, 10) ** 8)], ["a"], (1000.0, 300.0))
    assert free.corner == "LeftTop"        # it ends in the upper right
    assert not free.widened and free.x_range == (0.0, 9.0)


def test_a_3d_path_is_framed_in_one_unit_with_labelled_axes_and_a_legend(tmp_path):
    """A gantry-like path in metres (centimetres of motion): drawn in mm; the eye set in the blueprint
    sees every corner of the box around it inside rerun's 55° field of view; each axis is named with
    its unit and the legend has an entry for the desired path and for trial k."""
    n, trials = 400, 2
    t = np.linspace(0.0, 2.0, n)
    desired = np.column_stack([0.027 * (1 - np.cos(np.pi * t / 2)) / 2, 0.05 * np.sin(np.pi * t / 2) ** 2,
                               -0.02 * np.sin(np.pi * t) ** 2])
    names = PlantNames(inputs=["u_x", "u_y", "u_z"], measured=["position_x", "position_y", "position_z"],
                       controlled=["position_x", "position_y", "position_z"],
                       units={**{f"position_{a}": "m" for a in "xyz"}, **{f"u_{a}": "V" for a in "xyz"}},
                       path3d=["position_x", "position_y", "position_z"])
    rrd = tmp_path / "run.rrd"
    log = RerunLog("path", path=rrd, trials=trials, names=names)
    log.log_reference_signal(t, desired, desired)
    for k in range(trials):
        y = desired * (1 - 0.5 ** (k + 1))
        e = desired - y
        log.log_trial(k, t, {"r": desired, "y": y, "z": y, "u": e, "e": e, "z_d": desired, "e_z": e},
                      {"e_rms": float(np.sqrt(np.mean(e ** 2))), "z_rms": float(np.sqrt(np.mean(e ** 2)))}, e)
    log.close()
    rec = recording(rrd)
    strip = rec["/path3d/desired"]["static"][-1].column("LineStrips3D:strips").to_pylist()[-1][0]
    assert np.allclose(np.asarray(strip), desired * 1e3, rtol=0, atol=1e-4)        # mm, float32
    trial = _temporal(rec["/path3d/trial"]).sort_by("iteration")
    last = np.asarray(trial.column("LineStrips3D:strips").to_pylist()[-1][0])
    assert np.allclose(last, desired * (1 - 0.25) * 1e3, rtol=0, atol=1e-4)

    def labels(path, archetype):
        return rec[path]["static"][-1].column(f"{archetype}:labels").to_pylist()[-1]

    assert [labels(f"/path3d/frame/axis_{a}", "Points3D") for a in "xyz"] == [[f"position_{a} [mm]"] for a in "xyz"]
    assert labels("/path3d/legend/desired", "LineStrips3D") == ["desired path"]
    assert labels("/path3d/legend/trial", "LineStrips3D") == ["trial k (at the cursor)"]
    view = next(v for v in views(blueprint(rrd)) if v["origin"] == "/path3d")
    assert view["class"] == "3D" and "[mm]" in view["name"]
    eye = view["props"]["EyeControls3D"]
    position, target = np.array(eye["EyeControls3D:position"]), np.array(eye["EyeControls3D:look_target"])
    box = rec["/path3d/frame/box"]["static"][-1]
    half = np.asarray(box.column("Boxes3D:half_sizes").to_pylist()[-1][0])
    centre = np.asarray(box.column("Boxes3D:centers").to_pylist()[-1][0])
    assert np.all(desired.min(axis=0) * 1e3 >= centre - half - 1e-6)
    assert np.all(desired.max(axis=0) * 1e3 <= centre + half + 1e-6)
    # every corner of the box within the 55° vertical (and as wide horizontal) field of view
    forward = (target - position) / np.linalg.norm(target - position)
    for corner in np.array(np.meshgrid(*[[-1, 1]] * 3)).T.reshape(-1, 3):
        v = centre + corner * half - position
        assert math.degrees(math.acos(np.dot(v, forward) / np.linalg.norm(v))) < 27.5, corner


def test_a_planar_path_s_thin_axis_gets_a_box_and_few_ticks():
    """The robot's tool point moves in a plane (x fixed at 1.3 m): the box keeps a depth of a tenth
    of the largest extent and that axis has at most two tick labels."""
    t = np.linspace(0.0, 1.0, 200)
    desired = np.column_stack([np.full(200, 1.3), 0.08 * t, 0.66 + 0.06 * np.sin(np.pi * t)])
    view = PathView(["tcp_x", "tcp_y", "tcp_z"], {"tcp_x": "m", "tcp_y": "m", "tcp_z": "m"}, desired)
    assert view.unit == "mm"
    assert (view.hi - view.lo)[0] >= 0.1 * 80 - 1e-9
    assert len(view.ticks[0]) <= 2 and len(view.ticks[1]) >= 3


@pytest.mark.skipif(_viewer_missing() is not None, reason=_viewer_missing() or "")
def test_the_real_viewer_draws_the_system_diagram_with_the_ilc_signal_in_orange(system_run, tmp_path):
    from PIL import Image

    png = tmp_path / "shot.png"
    render(system_run / "run.rrd", png, size="800x500")
    rgb = np.asarray(Image.open(png).convert("RGB"), dtype=float)
    h, w, _ = rgb.shape
    # the diagram is the lowest view of the left column (below the verdict): the ILC arrows' orange
    # is there, and only the convergence plot's controlled line (far above) is drawn in it elsewhere
    region = rgb[int(0.72 * h):int(0.95 * h), :int(0.4 * w)]
    orange = (np.abs(region[..., 0] - 235) < 40) & (np.abs(region[..., 1] - 130) < 40) & (np.abs(region[..., 2] - 40) < 50)
    assert orange.sum() > 30, f"no orange ILC arrow in the diagram ({orange.sum()} pixels)"
    grey = (region.max(axis=2) - region.min(axis=2) < 20) & (region.mean(axis=2) > 140)
    assert grey.sum() > 30, "no connection or label drawn in the diagram"
