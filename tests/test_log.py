"""The rerun recording of a run, read back with rerun's own reader: what a control engineer sees.

Checked on real runs of the bundled recipes: the FMU's variable names and units are in the entity
paths and the views' titles; the blueprint stored in the .rrd opens on the ``iteration`` timeline
with the convergence plot, the current-trial panels, a heat map that fills its view and (robot,
gantry) a 3-D path; the convergence series has one row per trial on that timeline.  One test opens
a recording in the real viewer under Xvfb and checks the convergence panel is not blank.
"""

import os
import shutil
import socket
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun.blueprint.components as rrbc
from rerun.chunk import RrdReader

from cosim.log import PlantNames, RerunLog, display_scale

RECIPES = Path(__file__).resolve().parent.parent / "recipes"


def run(recipe: str, out: Path) -> Path:
    result = subprocess.run([sys.executable, "-m", "cosim", "run", str(RECIPES / f"{recipe}.toml"), "--output",
                             str(out), "-q"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return out / "run.rrd"


def recording(rrd: Path) -> dict:
    """Entity path -> {"static": [batches], "temporal": [batches], "timelines": set}."""
    out = defaultdict(lambda: {"static": [], "temporal": [], "timelines": set()})
    for c in RrdReader(rrd).stream().to_chunks():
        entry = out[c.entity_path]
        entry["static" if c.is_static else "temporal"].append(c.to_record_batch())
        entry["timelines"] |= set(c.timeline_names)
    return out


def blueprint(rrd: Path) -> dict:
    """The default blueprint stored in the .rrd: entity path -> {component column: first value}."""
    reader = RrdReader(rrd)
    stores = reader.blueprints()
    assert stores, "the recording carries no blueprint"
    out = defaultdict(dict)
    for c in reader.stream(store=stores[0]).to_chunks():
        batch = c.to_record_batch()
        for name in batch.schema.names:
            if ":" in name:
                values = batch.column(name).to_pylist()
                out[c.entity_path][name] = values[-1][0] if values and values[-1] else None
    return out


def views(bp: dict) -> list[dict]:
    """Every view: class, title, origin, and its properties (by archetype) stored beside it."""
    found = []
    for path, fields in bp.items():
        if path.startswith("/view/") and path.count("/") == 2 and "ViewBlueprint:class_identifier" in fields:
            props = {p[len(path) + 1:]: f for p, f in bp.items() if p.startswith(path + "/")}
            found.append({"class": fields["ViewBlueprint:class_identifier"],
                          "name": fields.get("ViewBlueprint:display_name") or "",
                          "origin": fields.get("ViewBlueprint:space_origin"), "props": props})
    return found


def archetypes(entry: dict) -> set[str]:
    return {name.split(":")[0] for b in entry["static"] + entry["temporal"] for name in b.schema.names if ":" in name}


@pytest.fixture(scope="module")
def two_mass(tmp_path_factory):
    return run("two_mass_heuristic", tmp_path_factory.mktemp("two_mass"))


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    return run("robot_joints_heuristic", tmp_path_factory.mktemp("robot"))


@pytest.fixture(scope="module")
def gantry(tmp_path_factory):
    return run("gantry_noilc", tmp_path_factory.mktemp("gantry"))


def test_blueprint_opens_on_the_iteration_timeline_with_the_ilc_views(two_mass):
    bp = blueprint(two_mass)
    assert bp["/time_panel"]["TimePanelBlueprint:timeline"] == "iteration"
    collapsed = rrbc.PanelState.Collapsed.value
    assert bp["/blueprint_panel"]["PanelBlueprint:state"] == collapsed
    assert bp["/selection_panel"]["PanelBlueprint:state"] == collapsed
    found = views(bp)
    by_origin = {v["origin"]: v for v in found}
    conv = by_origin["/convergence"]
    assert conv["class"] == "TimeSeries" and "log10 RMS" in conv["name"]
    heat = by_origin["/heatmap"]
    assert heat["class"] == "2D"
    assert "0 → 9" in heat["name"] and "5 ms each" in heat["name"] and "[rad]" in heat["name"]
    # the view frames the image (401 columns, 10 bands) with room for its ticks and colour bar only
    bounds = heat["props"]["VisualBounds2D"]["VisualBounds2D:range"]
    image = recording(two_mass)["/heatmap/image"]["static"][-1]
    width, height = image.column("Image:format").to_pylist()[-1][0]["width"], \
        image.column("Image:format").to_pylist()[-1][0]["height"]
    assert (width, height) == (401, 270)            # 10 bands of 27 rows: about 3:2, the panel's shape
    x0, x1 = bounds["x_range"]
    y0, y1 = bounds["y_range"]
    assert x0 < 0 and x1 > width and y0 < 0 and y1 > height
    assert width / (x1 - x0) > 0.7 and height / (y1 - y0) > 0.85    # the image fills most of the view
    # one current-trial pair per output, lines in a 2-D view: r vs y and its error, in one unit per channel
    assert by_origin["/current/motor_angle/signal"]["class"] == "2D"
    assert by_origin["/current/motor_angle/error"]["class"] == "2D"
    for name in ("motor_angle", "arm_angle"):
        assert "[rad]" in by_origin[f"/current/{name}/signal"]["name"]
        assert "[rad]" in by_origin[f"/current/{name}/error"]["name"]
    # the overlay of all trials stays, on its own tab, for the time timeline
    assert by_origin["/overlay/y/motor_angle"]["class"] == "TimeSeries"
    assert "PlotLegend" in by_origin["/overlay/y/motor_angle"]["props"]
    # the linear 12-series metrics plot and the hanging bars are gone
    assert not any(v["origin"] in ("/metrics", "/overview/log10_rms") for v in found)


def test_convergence_has_one_row_per_trial_on_the_iteration_timeline(two_mass):
    rec = recording(two_mass)
    summary = (two_mass.parent / "summary.json").read_text()
    import json

    metrics = json.loads(summary)["metrics"]
    for part, key in (("learning", "e_rms"), ("controlled", "z_rms")):
        entry = rec[f"/convergence/{part}"]
        assert entry["timelines"] == {"iteration"}
        table = pa.Table.from_batches(entry["temporal"]).sort_by("iteration")
        assert table.column("iteration").to_pylist() == list(range(10))
        logged = table.column("Scalars:scalars").combine_chunks().flatten().to_numpy()
        assert np.allclose(logged, np.log10([row[key] for row in metrics]), rtol=0, atol=1e-12)
    # the current-trial lines follow the iteration cursor: one row per trial
    lines = rec["/current/motor_angle/error/data/trial"]
    assert lines["timelines"] == {"iteration"}
    assert sum(b.num_rows for b in lines["temporal"]) == 10
    assert "LineStrips2D" in archetypes(lines)


def test_heat_map_range_ignores_exact_zeros(two_mass):
    rec = recording(two_mass)
    batch = rec["/heatmap/abs_error"]["static"][-1]
    lo, hi = batch.column("Tensor:value_range").to_pylist()[-1][0]
    tensor = batch.column("Tensor:data").to_pylist()[-1][0]
    assert tensor["shape"] == [10, 401]                 # 2001 samples, 5 ms columns
    assert hi > lo > -16 + 1                            # no 1e-16 floor stretching the colours
    assert hi - lo <= 4.0 + 1e-9
    assert tensor["names"] == ["trial", "t / 5 ms"]


def test_heat_map_image_colour_bar_and_ticks_in_seconds_and_trials(two_mass):
    """The picture: each trial a band of rows coloured by log10 |e| on Viridis, a colour bar whose
    labels are decades in the FMU's unit, and ticks in seconds and trial numbers."""
    from cosim.log import _LABEL_LIFT, _viridis

    rec = recording(two_mass)
    data = rec["/heatmap/abs_error"]["static"][-1]
    lo, hi = data.column("Tensor:value_range").to_pylist()[-1][0]
    tensor = data.column("Tensor:data").to_pylist()[-1][0]
    values = np.asarray(tensor["buffer"][1] if isinstance(tensor["buffer"], tuple) else tensor["buffer"],
                        dtype=np.float32).reshape(tensor["shape"])
    batch = rec["/heatmap/image"]["static"][-1]
    fmt = batch.column("Image:format").to_pylist()[-1][0]
    pixels = np.frombuffer(bytes(batch.column("Image:buffer").to_pylist()[-1][0]), dtype=np.uint8)
    pixels = pixels.reshape(fmt["height"], fmt["width"], 3)
    band = fmt["height"] // 10
    # every band repeats its trial's row, coloured independently from the values
    for k in (0, 4, 9):
        expected = _viridis((values[k] - lo) / (hi - lo))
        assert np.array_equal(pixels[k * band], expected) and np.array_equal(pixels[(k + 1) * band - 1], expected)
    # the first trial's errors are larger than the last's: brighter (Viridis grows in lightness)
    assert pixels[:band].mean() > pixels[-band:].mean() + 20

    def labels(path):
        b = rec[path]["static"][-1]
        return b.column("Points2D:labels").to_pylist()[-1], np.asarray(b.column("Points2D:positions").to_pylist()[-1])

    time_labels, time_at = labels("/heatmap/ticks/time")
    assert time_labels == ["0 s", "500 ms", "1 s", "1.5 s", "2 s"]
    assert np.allclose(time_at[:, 0], [0, 100, 200, 300, 400])        # 5 ms columns
    trial_labels, trial_at = labels("/heatmap/ticks/trial")
    assert trial_labels[0] == "k = 0" and all(label.startswith("k = ") for label in trial_labels)
    lift = _LABEL_LIFT * fmt["height"]
    assert np.allclose(trial_at[:, 1], [(int(label[4:]) + 0.5) * band - lift for label in trial_labels])
    colour_labels, colour_at = labels("/heatmap/ticks/colour")
    decades = [float(label[2:].split()[0]) for label in colour_labels]
    assert all(label.endswith(" rad") for label in colour_labels)
    assert all(lo <= d <= hi for d in decades) and decades == sorted(decades)
    # a decade sits where its colour is on the bar: top = hi, bottom = lo
    assert np.allclose(colour_at[:, 1], [(hi - d) / (hi - lo) * fmt["height"] - lift for d in decades])
    assert "Transform3D" in archetypes(rec["/heatmap/colour_bar"])


def test_robot_names_units_and_3d_tool_path(robot):
    rec = recording(robot)
    paths = set(rec)
    for name in ("tcp_x", "tcp_y", "tcp_z", r"q\[0\]", r"q\[2\]"):
        assert f"/current/{name}/error" in {p.rsplit("/", 1)[0] for p in paths}, name
    assert "LineStrips3D" in archetypes(rec["/path3d/desired"])
    trial = rec["/path3d/trial"]
    assert "LineStrips3D" in archetypes(trial) and trial["timelines"] == {"iteration"}
    assert sum(b.num_rows for b in trial["temporal"]) == 11
    found = {v["origin"]: v for v in views(blueprint(robot))}
    assert found["/path3d"]["class"] == "3D"
    assert "tcp_x, tcp_y, tcp_z" in found["/path3d"]["name"]
    # one unit per quantity: the tool point's coordinates, their errors alike, in one length unit
    # (not tcp_y in m beside tcp_x in mm), the joint angles in one angle unit
    def unit(title):     # the title's bracketed unit (q[0]'s index is no unit)
        import re

        return [u for u in re.findall(r"\[([^\[\]]*)\]", title) if not u.isdigit()][0]

    tcp = {unit(found[f"/current/{c}/{part}"]["name"]) for c in ("tcp_x", "tcp_y", "tcp_z") for part in ("signal", "error")}
    assert len(tcp) == 1 and tcp.pop() in ("mm", "m")
    joints = {unit(found[f"/current/{c}/{part}"]["name"]) for c in (r"q\[0\]", r"q\[2\]") for part in ("signal", "error")}
    assert len(joints) == 1 and joints.pop() in ("rad", "mrad")
    # x sits at 1.3 m and moves little: shown as its deviation from the start
    assert "tcp_x − 1.3 m" in found["/current/tcp_x/signal"]["name"]


def test_gantry_path_and_no_duplicate_panels_when_measured_is_controlled(gantry):
    rec = recording(gantry)
    assert "LineStrips3D" in archetypes(rec["/path3d/trial"])
    found = views(blueprint(gantry))
    panels = [v for v in found if v["origin"].startswith("/current/")]
    assert len(panels) == 6        # x, y, z: one signal and one error panel each, not twice
    assert {v["origin"] for v in panels} >= {"/current/position_x/signal", "/current/position_z/error"}


def test_vendor_style_names_reach_the_recording(tmp_path):
    """Dotted FMU names (a Modelica export's ``Axis1.carriagePosition``) and their units."""
    n, trials = 500, 3
    t = np.arange(n) * 0.002
    r = np.column_stack([0.1 * np.sin(np.pi * t)])
    names = PlantNames(inputs=["Axis1.positionReference"], measured=["Axis1.carriagePosition"],
                       controlled=["Axis1.carriagePosition"],
                       units={"Axis1.positionReference": "m", "Axis1.carriagePosition": "m"})
    log = RerunLog("vendor", path=tmp_path / "run.rrd", trials=trials, names=names)
    log.log_reference_signal(t, r, r)
    for k in range(trials):
        e = r * 0.3 ** (k + 1)
        y = r - e
        log.log_trial(k, t, {"r": r, "y": y, "z": y, "u": e, "e": e, "z_d": r, "e_z": e},
                      {"e_rms": float(np.sqrt(np.mean(e**2))), "z_rms": float(np.sqrt(np.mean(e**2)))}, e)
    log.close()
    rec = recording(tmp_path / "run.rrd")
    assert "/current/Axis1.carriagePosition/error/data/trial" in rec
    assert any(p.startswith("/overlay/y/Axis1.carriagePosition/k") for p in rec)
    titles = [v["name"] for v in views(blueprint(tmp_path / "run.rrd"))]
    assert any(t.startswith("Axis1.carriagePosition [m]: r (grey) vs y") for t in titles), titles
    assert any(t.startswith("Axis1.carriagePosition: r − y [m]") for t in titles), titles   # the panel's unit


def test_display_scale_picks_a_readable_prefix():
    assert display_scale("m", 2e-4) == (1e3, "mm")
    assert display_scale("m", 0.5) == (1.0, "m")
    assert display_scale("rad", 3e-6)[1] == "µrad"
    assert display_scale("N.m", 1e-5) == (1.0, "N.m")       # compound units stay as declared
    assert display_scale(None, 1.0) == (1.0, "")


# --- the real viewer --------------------------------------------------------------------------


def _viewer_missing() -> str | None:
    if shutil.which("Xvfb") is None:
        return "Xvfb is not installed (apt-get install xvfb mesa-vulkan-drivers)"
    if not any(Path(p).exists() for p in ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d")):
        return "no Vulkan driver (apt-get install mesa-vulkan-drivers)"
    if shutil.which("rerun", path=str(Path(sys.executable).parent)) is None:
        return "the rerun viewer binary is not installed beside this Python"
    return None


def _free_display() -> int:
    for number in range(90, 140):
        if not Path(f"/tmp/.X11-unix/X{number}").exists() and not Path(f"/tmp/.X{number}-lock").exists():
            return number
    raise RuntimeError("no free X display number")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def render(rrd: Path, png: Path, size: str = "1600x1000", timeout: float = 240) -> None:
    """Open ``rrd`` in the real rerun viewer under a private Xvfb and save a screenshot to ``png``.

    The Composite extension is off: with it on, the viewer's window stays black under Xvfb."""
    display = _free_display()
    xvfb = subprocess.Popen(["Xvfb", f":{display}", "-screen", "0", "1920x1080x24", "-extension", "Composite"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(1.0)
        # RUST_LOG=error: the viewer's warnings (a Docker container, a software rasterizer) would be toasts
        # over the right half of a small window, where the panels the tests read are
        env = {**os.environ, "DISPLAY": f":{display}", "RUST_LOG": "error"}
        viewer = str(Path(sys.executable).parent / "rerun")
        subprocess.run([viewer, str(rrd), "--screenshot-to", str(png), "--window-size", size,
                        "--port", str(_free_port())], env=env, timeout=timeout, capture_output=True, check=True)
    finally:
        xvfb.terminate()
        xvfb.wait(timeout=10)


@pytest.mark.skipif(_viewer_missing() is not None, reason=_viewer_missing() or "")
def test_the_real_viewer_draws_the_convergence_panel(two_mass, tmp_path):
    from PIL import Image

    png = tmp_path / "shot.png"
    render(two_mass, png, size="800x500")   # a software renderer's time goes with the pixels: 1600x1000 costs 3x
    image = np.asarray(Image.open(png).convert("L"), dtype=float)
    h, w = image.shape
    # the convergence plot sits in the upper left (2/5 of the width, under the tab bar)
    region = image[int(0.1 * h):int(0.5 * h), int(0.02 * w):int(0.38 * w)]
    assert region.std() > 8.0, f"the convergence panel looks blank (pixel std {region.std():.1f})"
    # and its two coloured curves are there: pixels far from grey
    rgb = np.asarray(Image.open(png).convert("RGB"), dtype=float)[int(0.1 * h):int(0.5 * h), int(0.02 * w):int(0.38 * w)]
    colourful = (rgb.max(axis=2) - rgb.min(axis=2)) > 80
    assert colourful.mean() > 0.002, "no coloured curve in the convergence panel"


def test_a_sweep_recording_has_a_spread_panel_per_point_in_its_colour(tmp_path):
    """sweep.rrd: the norm per point in one view, and per point its own mean ± σ panel, the band in a
    lighter shade of the point's colour."""
    recipe = tmp_path / "sweep.toml"
    recipe.write_text("""[run]
trials = 4
seed = 1
[plant]
fmu = "lti"
ilc_enters = "input"
[reference]
samples = 51
kind = "point_to_point"
[learner]
kind = "heuristic"
[disturbance]
measurement = { variance = 1e-4 }
[log]
rerun = false
plot = false
[sweep]
runs = 3
time = 2.0
cases = [
  { label = "kappa 0.5", learner = { kind = "heuristic", kappa = 0.5 } },
  { label = "kappa 1", learner = { kind = "heuristic", kappa = 1.0 } },
  { label = "kappa 1.5", learner = { kind = "heuristic", kappa = 1.5 } },
]
""")
    done = subprocess.run([sys.executable, "-m", "cosim", "sweep", str(recipe), "--output", str(tmp_path / "out"), "-q"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    rrd = tmp_path / "out" / "sweep.rrd"
    found = {v["origin"]: v for v in views(blueprint(rrd))}
    assert found["/norm2"]["class"] == "TimeSeries"
    for i, label in enumerate(("kappa 0.5", "kappa 1", "kappa 1.5")):
        panel = found[f"/spread/p{i:03d}"]
        assert panel["class"] == "TimeSeries" and panel["name"].startswith(f"{label}: ")
    rec = recording(rrd)

    def colour(path):
        return rec[path]["static"][-1].column("SeriesLines:colors").to_pylist()[-1][0]

    means = [colour(f"/spread/p{i:03d}/mean") for i in range(3)]
    assert len(set(means)) == 3                                         # one colour per point
    for i in range(3):
        assert colour(f"/spread/p{i:03d}/plus") == colour(f"/spread/p{i:03d}/minus")
        assert colour(f"/norm2/p{i:03d}") == means[i]                   # the same colour in both views

        def lightness(packed):
            return sum((packed >> s) & 255 for s in (24, 16, 8))
        assert lightness(colour(f"/spread/p{i:03d}/plus")) > lightness(means[i])    # the band is lighter


def test_model_free_convergence_is_drawn_over_its_current_input_trials(tmp_path):
    """Model-free ILC's perturbed experiments are trials of the run, but its convergence is over the
    current-input trials (every third): only those rows are on the convergence plot."""
    recipe = tmp_path / "model_free.toml"
    recipe.write_text('[run]\ntrials = 9\n[plant]\nfmu = "lti"\nilc_enters = "input"\n[reference]\nsamples = 101\n'
                      'kind = "point_to_point"\n[learner]\nkind = "model_free"\nstep_size = 0.5\nperturbation = 0.01\n')
    rrd = tmp_path / "out" / "run.rrd"
    done = subprocess.run([sys.executable, "-m", "cosim", "run", str(recipe), "--output", str(rrd.parent), "-q"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    table = pa.Table.from_batches(recording(rrd)["/convergence/learning"]["temporal"]).sort_by("iteration")
    assert table.column("iteration").to_pylist() == [0, 1, 2]       # iterations, numbered as iterations
    import json

    metrics = json.loads((rrd.parent / "summary.json").read_text())["metrics"]
    logged = table.column("Scalars:scalars").combine_chunks().flatten().to_numpy()
    assert np.allclose(logged, np.log10([metrics[k]["e_rms"] for k in (0, 3, 6)]), rtol=0, atol=1e-12)
    # the current-trial panels show the iterations; every experiment is still there to scrub, on the trial timeline
    panels = [e for p, e in recording(rrd).items() if p.startswith("/current/") and p.endswith("/error/data/trial")]
    assert panels and all(sum(b.num_rows for b in e["temporal"]) == 3 for e in panels)
    probes = [e for p, e in recording(rrd).items() if p.startswith("/experiments/") and p.endswith("/error/data/trial")]
    assert probes and all(sum(b.num_rows for b in e["temporal"]) == 9 and e["timelines"] == {"trial"} for e in probes)
