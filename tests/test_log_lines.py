"""The recording's current-trial panels are lines, and a bounded learner's input is drawn against its
bounds: read back from a real run's ``run.rrd`` with rerun's own reader, and (where Xvfb and Vulkan
are there) seen in the real viewer.

One run serves every case: the lti plant learning with the constrained learner (OSQP), its ILC signal
entering the reference, so the bounded plant input is r + u; its rate limit du_max and its bound
u_max both become active within four trials.  The expected numbers come from the run's trial files.
"""

import json
import math
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_log import _viewer_missing, blueprint, render, views  # noqa: E402

U_MAX, DU_MAX, TRIALS, N = 1.2, 0.02, 4, 120

RECIPE = f"""
[run]
trials = {TRIALS}
[plant]
fmu = "lti"
ilc_enters = "reference"
[reference]
samples = {N}
kind = "point_to_point"
positions = [0.0, 1.0, 0.0]
start = 1.0
move_time = 3.0
dwell = 2.0
[model]
kind = "tf"
num = [0.09516]
den = [1.0, -0.9048]
[learner]
kind = "constrained"
q = 1.0
s = 0.01
du_max = {DU_MAX}
u_max = {U_MAX}
[log]
plot = false
"""


@pytest.fixture(scope="module")
def bounded(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bounded")
    (folder / "bounded.toml").write_text(RECIPE)
    done = subprocess.run([sys.executable, "-m", "cosim", "run", str(folder / "bounded.toml"), "--output",
                           str(folder / "out"), "-q"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    trials = pd.read_parquet(folder / "out" / "trials")
    rec = defaultdict(lambda: {"static": [], "temporal": []})
    for c in RrdReader(folder / "out" / "run.rrd").stream().to_chunks():
        rec[c.entity_path]["static" if c.is_static else "temporal"].append(c.to_record_batch())
    return folder / "out", trials, rec


def _rows(rec, path, column, timeline="iteration"):
    """``{k: value}`` of a temporal column (the last value logged at each k)."""
    table = pa.Table.from_batches(rec[path]["temporal"]).sort_by(timeline)
    return dict(zip(table.column(timeline).to_pylist(), table.column(column).to_pylist()))


def _strip(rec, path, k):
    strips = _rows(rec, path, "LineStrips2D:strips")[k]
    assert len(strips) == 1
    return np.asarray(strips[0], dtype=float)


def _static_strips(rec, path):
    return [np.asarray(s, dtype=float) for s in rec[path]["static"][-1].column("LineStrips2D:strips").to_pylist()[-1]]


def _box_height(rec, panel):
    box = _static_strips(rec, f"{panel}/axes/box")[0]
    return float(box[:, 1].max())


def _to_box(rec, panel, k, values):
    """Panel values at trial k mapped to the box's rows by the transform logged for k (a diagonal
    matrix and a translation: row = m11 * v + t_y)."""
    mat = np.asarray(_rows(rec, f"{panel}/data", "Transform3D:mat3x3")[k][0], dtype=float).reshape(-1)
    shift = np.asarray(_rows(rec, f"{panel}/data", "Transform3D:translation")[k][0], dtype=float)
    assert mat[1] == mat[2] == mat[3] == mat[5] == mat[6] == mat[7] == 0.0
    return mat[4] * np.asarray(values) + shift[1]


def _trial(trials, k, name):
    return trials[trials.trial == k].sort_values("sample")[name].to_numpy()


def f32(values):
    """What a line strip holds of ``values``: rerun stores its points as float32."""
    return np.asarray(values, dtype=np.float32).astype(float)


def test_every_current_trial_panel_is_lines_and_its_reference_is_r(bounded):
    out, trials, rec = bounded
    found = {v["origin"]: v for v in views(blueprint(out / "run.rrd"))}
    assert not any(v["class"] == "BarChart" for v in found.values())
    assert found["/current/y/signal"]["class"] == found["/current/y/error"]["class"] == "2D"
    t = _trial(trials, 0, "time")
    # the reference: one static strip over the trial's time, its values r (lti declares no unit: shown as is)
    reference = _static_strips(rec, "/current/y/signal/data/reference")
    assert len(reference) == 1
    assert np.array_equal(reference[0][:, 0], f32(t)) and np.array_equal(reference[0][:, 1], f32(_trial(trials, 0, "r[0]")))
    assert "[dimensionless]" in found["/current/y/signal"]["name"]
    height = _box_height(rec, "/current/y/error")
    for k in range(TRIALS):
        y, e = _trial(trials, k, "y[0]"), _trial(trials, k, "e[0]")
        signal = _strip(rec, "/current/y/signal/data/trial", k)
        assert np.array_equal(signal[:, 0], f32(t)) and np.array_equal(signal[:, 1], f32(y))
        error = _strip(rec, "/current/y/error/data/trial", k)
        assert np.array_equal(error[:, 1], f32(e))
        # the error panel is scaled to trial k: its largest |e| reaches 1/1.05 of the half height
        rows = _to_box(rec, "/current/y/error", k, e)
        assert rows.min() >= 0 and rows.max() <= height
        zero = _to_box(rec, "/current/y/error", k, [0.0])[0]
        assert zero == pytest.approx(height / 2, rel=1e-12)
        assert np.max(np.abs(rows - zero)) == pytest.approx(height / 2 / 1.05, rel=1e-6)
        # the signal panel spans r and y_k
        rows = _to_box(rec, "/current/y/signal", k, np.concatenate([y, reference[0][:, 1]]))
        assert rows.min() >= 0 and rows.max() <= _box_height(rec, "/current/y/signal")
        if k:
            # k - 1, clipped to the box trial k is drawn in
            for part, previous in (("signal", _trial(trials, k - 1, "y[0]")), ("error", _trial(trials, k - 1, "e[0]"))):
                drawn = _strip(rec, f"/current/y/{part}/data/previous", k)[:, 1]
                lo_hi = _to_box(rec, f"/current/y/{part}", k, [0.0, 1.0])
                sy = lo_hi[1] - lo_hi[0]
                lo, hi = (_box_height(rec, f"/current/y/{part}") - lo_hi[0]) / sy, -lo_hi[0] / sy
                assert np.allclose(drawn, f32(np.clip(previous, lo, hi)), rtol=0, atol=1e-6)
    assert 0 not in _rows(rec, "/current/y/error/data/previous", "LineStrips2D:strips")


def test_the_bounded_input_panel_holds_r_plus_u_and_the_recipes_bounds(bounded):
    out, trials, rec = bounded
    found = {v["origin"]: v for v in views(blueprint(out / "run.rrd"))}
    assert found["/input/u/u"]["class"] == found["/input/u/du"]["class"] == "2D"
    assert "bounds 1.2" in found["/input/u/u"]["name"] and "du_max = 0.02" in found["/input/u/du"]["name"]
    # the bound lines are the recipe's: u_max only (u_min is not set), and ±du_max
    t = _trial(trials, 0, "time")
    (upper,) = _static_strips(rec, "/input/u/u/data/bounds")
    assert upper.tolist() == f32([[t[0], U_MAX], [t[-1], U_MAX]]).tolist()
    rate = _static_strips(rec, "/input/u/du/data/bounds")
    assert sorted(s[0, 1] for s in rate) == f32([-DU_MAX, DU_MAX]).tolist() and all(s[0, 1] == s[1, 1] for s in rate)
    metrics = _rows(rec, "/metrics", "Scalars:scalars")
    names = rec["/metrics"]["static"][-1].column("SeriesLines:names").to_pylist()[-1]
    at_bound = 0
    for k in range(TRIALS):
        p = _trial(trials, k, "r[0]") + _trial(trials, k, "u[0]")
        drawn = _strip(rec, "/input/u/u/data/trial", k)
        assert np.array_equal(drawn[:, 0], f32(t)) and np.array_equal(drawn[:, 1], f32(p))
        step = _strip(rec, "/input/u/du/data/trial", k)
        assert np.array_equal(step[:, 0], f32(t[1:])) and np.array_equal(step[:, 1], f32(np.diff(_trial(trials, k, "u[0]"))))
        # the samples marked active are those within a millionth of 1.2 of the bound
        marked = np.asarray(_rows(rec, "/input/u/u/data/active", "Points2D:positions")[k], dtype=float).reshape(-1, 2)
        expected = np.flatnonzero(U_MAX - p <= 1e-6 * U_MAX)
        assert np.array_equal(marked[:, 0], f32(t[expected])) and np.array_equal(marked[:, 1], f32(p[expected]))
        at_bound += len(expected)
        row = dict(zip(names, metrics[k]))
        assert row["peak |u| [dimensionless]"] == np.max(np.abs(p))
        assert row["bound margin u [dimensionless]"] == pytest.approx(np.min(U_MAX - p), abs=1e-15)
    assert at_bound > 0, "the bound never became active: the case tests nothing"
    assert np.max(np.abs(np.diff(_trial(trials, TRIALS - 1, "u[0]")))) == pytest.approx(DU_MAX, rel=1e-5)


def test_the_recording_opens_paused_on_the_iteration_timeline(bounded):
    import rerun.blueprint.components as rrbc

    time_panel = blueprint(bounded[0] / "run.rrd")["/time_panel"]
    assert time_panel["TimePanelBlueprint:timeline"] == "iteration"
    assert time_panel["TimePanelBlueprint:play_state"] == rrbc.PlayState.Paused.value


def test_every_quantity_of_a_channel_carries_its_panels_unit(tmp_path):
    """tcp_x moving 30 mm and tcp_y moving 0.3 m (both declared in m) are shown in one unit, mm, as are
    their errors, the heat map and the recording's metrics; a channel without a unit says so."""
    from cosim.log import PlantNames, RerunLog

    n = 200
    t = np.arange(n) * 0.01
    r = np.column_stack([1.3 + 0.03 * np.sin(t), 0.3 * np.sin(t), 0.5 * np.sin(t)])
    names = PlantNames(inputs=["a", "b", "c"], measured=["tcp_x", "tcp_y", "gain"], controlled=["tcp_x", "tcp_y", "gain"],
                       units={"tcp_x": "m", "tcp_y": "m", "gain": None})
    log = RerunLog("units", path=tmp_path / "run.rrd", trials=2, names=names)
    log.log_reference_signal(t, r, r)
    for k in range(2):
        e = r * 1e-4 * 0.5 ** k
        log.log_trial(k, t, {"r": r, "y": r - e, "z": r - e, "u": e, "e": e, "z_d": r, "e_z": e},
                      {"e_rms": 1.0, "z_rms": 1.0}, e)
    log.close()
    found = {v["origin"]: v["name"] for v in views(blueprint(tmp_path / "run.rrd"))}
    for name in ("tcp_x", "tcp_y"):
        assert "[mm]" in found[f"/current/{name}/signal"] and "[mm]" in found[f"/current/{name}/error"]
    assert "[dimensionless]" in found["/current/gain/signal"] and "[dimensionless]" in found["/current/gain/error"]
    assert not any("[-]" in title for title in found.values())
    rec = defaultdict(list)
    for c in RrdReader(tmp_path / "run.rrd").stream().to_chunks():
        rec[c.entity_path].append(c.to_record_batch())
    reference = np.asarray(rec["/current/tcp_y/signal/data/reference"][-1].column("LineStrips2D:strips")
                           .to_pylist()[-1][0])
    assert np.array_equal(reference[:, 1], f32(1e3 * r[:, 1]))           # 300 mm, not 0.3 m
    names_logged = next(b for b in rec["/metrics"] if "SeriesLines:names" in b.schema.names) \
        .column("SeriesLines:names").to_pylist()[-1]
    assert "rms r − y tcp_y [mm]" in names_logged and "rms r − y gain [dimensionless]" in names_logged
    values = pa.Table.from_batches([b for b in rec["/metrics"] if "iteration" in b.schema.names]).sort_by("iteration") \
        .column("Scalars:scalars").to_pylist()[0]
    row = dict(zip(names_logged, values))
    assert row["rms r − y tcp_y [mm]"] == pytest.approx(1e3 * np.sqrt(np.mean((1e-4 * r[:, 1]) ** 2)), rel=1e-12)
    # the heat map is in mm too: its tensor holds log10 of the largest |e| in the panels' units
    assert "|e| [each channel in its panel's unit]" in found["/heatmap"]
    tensor = rec["/heatmap/abs_error"][-1].column("Tensor:data").to_pylist()[-1][0]
    shown = np.asarray(tensor["buffer"][1] if isinstance(tensor["buffer"], tuple) else tensor["buffer"],
                       dtype=np.float32).reshape(tensor["shape"])
    e0 = np.abs(r * 1e-4) * np.array([1e3, 1e3, 1.0])
    assert np.allclose(shown[0], np.log10(np.max(e0, axis=1)), atol=1e-6)


@pytest.mark.skipif(_viewer_missing() is not None, reason=_viewer_missing() or "")
def test_the_real_viewer_draws_the_bound_in_the_input_panel(bounded, tmp_path):
    """The u panel (lower left of the panel grid, the right 3/5 of the window) shows the red bound:
    a row of bound-coloured pixels across most of the panel's box."""
    from PIL import Image

    png = tmp_path / "shot.png"
    render(bounded[0] / "run.rrd", png, size="800x500")
    rgb = np.asarray(Image.open(png).convert("RGB"), dtype=int)
    h, w, _ = rgb.shape
    panel = rgb[int(0.52 * h):int(0.95 * h), int(0.42 * w):int(0.69 * w)]
    red = (panel[..., 0] > 170) & (panel[..., 1] < 110) & (panel[..., 2] < 110)
    assert red.sum(axis=1).max() > 0.6 * panel.shape[1], "no bound line across the input panel"
    # and not in the error panel beside it (red is the bound's colour only)
    beside = rgb[int(0.1 * h):int(0.48 * h), int(0.71 * w):int(0.99 * w)]
    red_beside = (beside[..., 0] > 170) & (beside[..., 1] < 110) & (beside[..., 2] < 110)
    assert red_beside.sum(axis=1).max() < 0.2 * beside.shape[1]


def test_errors_png_is_in_the_panels_units_and_never_labels_two_quantities_as_one():
    """A robot learns its joint angles (rad) for its tool point (m): errors.png gives each line its unit
    (mrad and mm here, the units their panels get) and scales each by its own factor."""
    from cosim.log import PlantNames
    from cosim.results import convergence_figure

    t = np.linspace(0.0, 1.0, 101)
    r = np.column_stack([0.05 * t, 0.02 * t])                         # joints: 50 and 20 mrad of motion
    z_d = np.column_stack([np.full_like(t, 1.3), 0.1 + 0.03 * t])     # tcp_x stands still, tcp_y moves 30 mm
    names = PlantNames(inputs=["a", "b"], measured=["q0", "q1"], controlled=["tcp_x", "tcp_y"],
                       units={"q0": "rad", "q1": "rad", "tcp_x": "m", "tcp_y": "m"})
    learning, controlled = names.error_units(r, z_d)
    assert learning == (1e3, "mrad") and controlled == (1e3, "mm")
    metrics = [{"trial": 0, "e_rms": 2e-3, "z_rms": 5e-4}, {"trial": 1, "e_rms": 1e-3, "z_rms": 2e-4}]
    (ax,) = convergence_figure(metrics, "robot", (learning, controlled)).axes
    assert ax.get_ylabel() == "RMS error [learning: mrad, controlled: mm]"
    e_line, z_line = ax.get_lines()[:2]
    assert np.allclose(e_line.get_ydata(), [2.0, 1.0], rtol=1e-15) and np.allclose(z_line.get_ydata(), [0.5, 0.2], rtol=1e-15)


@pytest.mark.parametrize("lo, hi", [(0.0, 1.0), (-3.2, 7.7), (1e-300, 3e-300), (0.0, 1e305), (-1e308, 1e308),
                                    (0.0, math.inf), (2.0, 2.0), (math.nan, 1.0)])
def test_ticks_and_panel_ranges_stay_finite_and_round_for_any_span(lo, hi):
    """A diverged trial (errors of 1e305, or inf) still gets a panel: its range is finite, its ticks
    finite, ascending, inside it and at most the number asked for, each labelled (the recording process
    once stopped on such a trial with StopIteration, then OverflowError)."""
    from cosim.log import _tick_text, _value_range, _value_ticks
    from cosim.log_style import round_ticks

    ticks = round_ticks(lo, hi, most=7)
    assert ticks and all(math.isfinite(v) for v in ticks) and len(ticks) <= 7
    assert ticks == sorted(set(ticks))
    if math.isfinite(hi - lo) and hi > lo:
        assert lo <= ticks[0] and ticks[-1] <= hi and len(ticks) >= 2
    for symmetric in (True, False):
        r_lo, r_hi = _value_range([np.array([lo, hi])], symmetric)
        assert math.isfinite(r_hi - r_lo) and r_hi > r_lo
        values, step = _value_ticks(r_lo, r_hi)
        assert all(isinstance(_tick_text(v, step), str) for v in values)
