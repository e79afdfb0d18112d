"""cosim compare (issue #28): two real two_mass runs side by side — the chart read back by pixel
(as tests/test_chart.py reads sweep.png), the recording read back with rerun's reader, the table
and the differing recipe keys exact; Run.plot()'s figure holds the run's numbers."""

from __future__ import annotations

import io
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from PIL import Image

import cosim
from cosim.chart import Series, frame, point_color
from hostile import ROOT, assert_ok, assert_refused, cli


def _recipe(trials: int, kappa: float) -> dict:
    raw = tomllib.loads((ROOT / "recipes" / "two_mass_heuristic.toml").read_text())
    raw["run"]["trials"] = trials
    raw["learner"]["kappa"] = kappa
    return raw


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> list[Path]:
    base = tmp_path_factory.mktemp("compare")
    out = []
    for name, trials, kappa in (("fast", 3, 1.0), ("slow", 4, 0.5)):
        cosim.run(_recipe(trials, kappa), output=base / name, rerun=False)
        out.append(base / name)
    return out


def _metrics(run: Path) -> list[dict]:
    return json.loads((run / "summary.json").read_text())["metrics"]


def _pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def _near(pixel, color, tol=12) -> bool:
    return bool(np.all(np.abs(np.asarray(pixel) - np.asarray(color)) <= tol))


def test_the_table_and_the_differing_keys(runs, tmp_path):
    outcome = cli(["compare", *map(str, runs), "--output", str(tmp_path / "cmp")])
    assert_ok(outcome)
    fast, slow = (_metrics(r)[-1] for r in runs)
    verdicts = [json.loads((r / "summary.json").read_text()).get("verdict") for r in runs]
    shown = ["-" if v is None else cosim.compare.verdict_text(v) for v in verdicts]
    cells = [["fast", "completed", "3", f"{fast['e_rms']:.4g}", f"{fast['z_rms']:.4g}", shown[0]],
             ["slow", "completed", "4", f"{slow['e_rms']:.4g}", f"{slow['z_rms']:.4g}", shown[1]]]
    header = ["run", "status", "trials", "learning RMS", "controlled RMS", "verdict"]
    widths = [max(len(h), *(len(c[i]) for c in cells)) for i, h in enumerate(header)]

    def line(values):
        return "  ".join(v.rjust(w) if i in (2, 3, 4) else v.ljust(w)
                         for i, (v, w) in enumerate(zip(values, widths))).rstrip()

    assert outcome.out.splitlines() == [
        line(header), line(["-" * w for w in widths]), line(cells[0]), line(cells[1]), "",
        "recipe keys that differ (fast | slow):", "  learner.kappa: 1.0 | 0.5", "  run.trials: 3 | 4",
        f"convergence in {tmp_path / 'cmp' / 'compare.png'} and {tmp_path / 'cmp' / 'compare.rrd'}"]
    comparison = cosim.compare(*runs)
    assert comparison.differences == {"learner.kappa": [1.0, 0.5], "run.trials": [3, 4]}
    assert comparison.png is None and comparison.rrd is None       # no output asked for: nothing written
    assert [r["e_rms"] for r in comparison.rows] == [fast["e_rms"], slow["e_rms"]]


def test_the_chart_shows_every_iteration_of_both_runs_where_it_lies(runs, tmp_path):
    comparison = cosim.compare(runs, output=tmp_path)
    image = _pixels(comparison.png.read_bytes())
    assert image.shape == (420, 700, 3)
    series = []
    for i, run in enumerate(runs):     # the curves as this test computes them from summary.json
        m = _metrics(run)
        k = [row["trial"] for row in m]
        series.append(Series("e", k, [row["e_rms"] for row in m], tuple(point_color(i, 2))))
        series.append(Series("z", k, [row["z_rms"] for row in m], tuple(point_color(i, 2, light=True))))
    assert [len(s.x) for s in series] == [3, 3, 4, 4]
    wide = frame(series, 700, 420)
    # the legend stands in a free corner, or beside the plot (test_chart.py): the frame is one of these
    candidates = [wide] + [frame(series, 700, 420, right=r) for r in range(300, 690)]
    drawn = [(s, i, x, y) for i, s in enumerate(series) for x, y in zip(s.x, s.y)]

    def visible(f, s, i, x, y):
        # a marker is covered by one drawn later within its radius and the lines' width
        col, row = f.pixel(x, y)
        return not any(j > i and math.hypot(*np.subtract(f.pixel(x2, y2), (col, row))) < 7
                       for s2, j, x2, y2 in drawn)

    def all_at(f):
        return all(_near(image[round(f.pixel(x, y)[1]), round(f.pixel(x, y)[0])], s.color)
                   for s, i, x, y in drawn if visible(f, s, i, x, y))

    matching = [f for f in candidates if all_at(f)]
    assert matching, "every visible marker is where its run's value lies on the log axis"
    f = matching[0]
    checked = [(s.label, x) for s, i, x, y in drawn if visible(f, s, i, x, y)]
    assert len(checked) >= 10           # of 14: only coinciding trial-0 markers may hide one another
    # the two runs part: at trial 2 the slower learner's error is well above the faster's, in its own colour
    for i, run in enumerate(runs):
        y = _metrics(run)[2]["e_rms"]
        col, row = f.pixel(2, y)
        assert _near(image[round(row), round(col)], point_color(i, 2))


def test_the_recording_holds_the_curves_in_log10(runs, tmp_path):
    from rerun.chunk import RrdReader

    comparison = cosim.compare(*runs, output=tmp_path)
    chunks = {}
    for c in RrdReader(comparison.rrd).stream().to_chunks():
        if not c.is_static:
            chunks.setdefault(c.entity_path, []).append(c.to_record_batch())
    assert sorted(chunks) == ["/convergence/r0_fast/controlled", "/convergence/r0_fast/learning",
                              "/convergence/r1_slow/controlled", "/convergence/r1_slow/learning"]
    for i, (run, name) in enumerate(zip(runs, ("r0_fast", "r1_slow"))):
        m = _metrics(run)
        for part, key in (("learning", "e_rms"), ("controlled", "z_rms")):
            table = pa.Table.from_batches(chunks[f"/convergence/{name}/{part}"])
            assert table.column("iteration").to_pylist() == [row["trial"] for row in m]
            values = [v[0] for v in table.column("Scalars:scalars").to_pylist()]
            assert values == [math.log10(row[key]) for row in m]


def test_a_changed_or_missing_summary_is_one_line(runs, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(runs[1], copy)
    (copy / "summary.json").unlink()
    assert_refused(cli(["compare", str(runs[0]), str(copy), "--output", str(tmp_path / "out")]), 2,
                   r"summary\.json: missing, but cosim-manifest\.json lists it")
    assert not (tmp_path / "out").exists()
    assert_refused(cli(["compare", str(runs[0]), str(runs[0])]), 2, "given twice")
    assert_refused(cli(["compare", str(runs[0]), str(tmp_path / "nowhere")]), 2, "no such run folder")


def test_run_plot_is_a_figure_of_the_run_s_numbers(runs, tmp_path):
    run = cosim.Run(runs[1])
    figure = run.plot()
    m = _metrics(runs[1])
    learning, controlled = figure.axes[0].lines[:2]
    assert list(learning.get_xdata()) == [row["trial"] for row in m]
    assert list(learning.get_ydata()) == [row["e_rms"] for row in m]
    assert list(controlled.get_ydata()) == [row["z_rms"] for row in m]
    assert figure.axes[0].get_yscale() == "log"
    run.plot(tmp_path / "plots" / "slow.png")
    assert Image.open(tmp_path / "plots" / "slow.png").size == (640, 400)
    with pytest.raises(cosim.errors.ResultsError, match="inside a cosim run or sweep folder"):
        run.plot(runs[1] / "trials" / "mine.png")      # a run folder holds only what its manifest lists
    assert not (runs[1] / "trials" / "mine.png").exists()
