"""Iterations, not experiments: model_free runs three trials per iteration, and everything a user sees
(the last line, the verdict, errors.png, the recording's iteration views, the progress line) counts
its iterations from 0; its probe experiments stay in the trial files and on the recording's trial
timeline."""

import io
import json
from collections import defaultdict

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest
from PIL import Image

from cosim.results import convergence_figure, plot_png

from hostile import cli

RECIPE = """
[run]
trials = 9
[plant]
fmu = "lti"
ilc_enters = "input"
[reference]
samples = 101
kind = "point_to_point"
[learner]
kind = "model_free"
step_size = 0.5
perturbation = 0.01
[log]
plot = true
"""


@pytest.fixture(scope="module")
def model_free(tmp_path_factory):
    root = tmp_path_factory.mktemp("model_free")
    (root / "mf.toml").write_text(RECIPE)
    outcome = cli(["run", root / "mf.toml", "--output", root / "run"])     # with the progress line
    assert outcome.code == 0, outcome.err
    trials = pd.read_parquet(root / "run" / "trials")
    e = {k: g[[c for c in g.columns if c.startswith("e[")]].to_numpy() for k, g in trials.groupby("trial")}
    e_z = {k: g[[c for c in g.columns if c.startswith("e_z[")]].to_numpy() for k, g in trials.groupby("trial")}
    return root / "run", outcome, e, e_z


def rms(a):
    return float(np.sqrt(np.mean(a ** 2)))


def test_the_last_line_and_the_verdict_give_the_last_iterations_rms(model_free):
    run_dir, outcome, e, e_z = model_free
    assert sorted(e) == list(range(9))              # every probe experiment is a trial file
    line = outcome.out.strip().splitlines()[-1]
    assert line.startswith("mf: completed: 9 trials (3 iterations) completed; converging: "), line
    # iteration 2 is trial 6; trial 8, the last, is a probe
    assert f"controlled RMS {rms(e_z[6]):.4g} at iteration 2 (iteration 0: {rms(e_z[0]):.4g})" in line, line
    assert f"learning RMS {rms(e[6]):.4g} (iteration 0: {rms(e[0]):.4g})" in line
    assert f"{rms(e_z[8]):.4g}" not in line
    summary = json.loads((run_dir / "summary.json").read_text())
    basis = summary["verdict_basis"]
    assert summary["verdict"] == "converging" and basis["iterations"] == 3
    assert basis["last_rms"] == pytest.approx(rms(e[6]), rel=1e-13)
    assert "in 3 iterations" in summary["verdict_message"]


def test_the_progress_line_counts_iterations_from_0(model_free):
    _, outcome, e, e_z = model_free
    lines = [line for line in outcome.err_lines if line.startswith("iteration ")]
    assert [line.split()[1] for line in lines] == ["0", "0", "0", "1", "1", "1", "2", "2", "2"]
    assert all(" of 0..2 [" in line for line in lines)
    # a probe's line shows its iteration's RMS and names the experiment
    assert lines[4].endswith(f"rms e {rms(e[3]):.3e}  z {rms(e_z[3]):.3e} (mean experiment, trial 4)"), lines[4]


def test_errors_png_has_one_point_per_iteration(model_free):
    """errors.png is the PNG of convergence_figure of the run's metrics; that figure's two lines hold one
    point per iteration, at x = 0, 1, 2, with the RMS computed here from the trial files, and its x
    axis is ticked in whole iterations."""
    run_dir, _, e, e_z = model_free
    summary = json.loads((run_dir / "summary.json").read_text())
    # lti declares no unit: its errors are dimensionless, and errors.png says so
    unit = ((1.0, "dimensionless"), (1.0, "dimensionless"))
    assert (run_dir / "errors.png").read_bytes() == plot_png(summary["metrics"], "mf: converging", unit=unit)
    figure = convergence_figure(summary["metrics"], "mf: converging", unit)
    (ax,) = figure.axes
    assert ax.get_ylabel() == "RMS error [dimensionless]"
    learning, controlled = ax.get_lines()[:2]
    assert list(learning.get_xdata()) == [0, 1, 2] and list(controlled.get_xdata()) == [0, 1, 2]
    assert np.allclose(learning.get_ydata(), [rms(e[k]) for k in (0, 3, 6)], rtol=1e-13, atol=0)
    assert np.allclose(controlled.get_ydata(), [rms(e_z[k]) for k in (0, 3, 6)], rtol=1e-13, atol=0)
    ticks = [t for t in ax.get_xticks() if ax.get_xlim()[0] <= t <= ax.get_xlim()[1]]
    assert ticks and all(float(t).is_integer() for t in ticks) and max(ticks) <= 2, ticks
    assert ax.get_xlabel() == "iteration k"
    width, height = Image.open(io.BytesIO((run_dir / "errors.png").read_bytes())).size
    assert (width, height) == (640, 400)


def test_the_recordings_iteration_views_hold_the_current_input_trials_and_the_probes_are_scrubbable(model_free):
    from rerun.chunk import RrdReader

    run_dir, _, e, _ = model_free
    found = defaultdict(list)
    for c in RrdReader(run_dir / "run.rrd").stream().to_chunks():
        found[c.entity_path].append(c)
    tensor = found["/heatmap/abs_error"][-1].to_record_batch().column("Tensor:data").to_pylist()[-1][0]
    assert tensor["shape"] == [3, 101]
    values = np.asarray(tensor["buffer"][1] if isinstance(tensor["buffer"], tuple) else tensor["buffer"],
                        dtype=np.float32).reshape(3, 101)
    with np.errstate(divide="ignore"):
        expected = np.log10(np.max(np.abs(np.stack([e[k] for k in (0, 3, 6)])), axis=2))
    lo = float(found["/heatmap/abs_error"][-1].to_record_batch().column("Tensor:value_range").to_pylist()[-1][0][0])
    assert np.allclose(values, np.maximum(np.where(np.isfinite(expected), expected, lo), -np.inf), atol=1e-6)

    def sequence(path, timeline):
        table = pa.Table.from_batches([c.to_record_batch() for c in found[path] if not c.is_static])
        return sorted(table.column(timeline).to_pylist())

    assert sequence("/convergence/learning", "iteration") == [0, 1, 2]
    assert sequence("/current/y/error/data/trial", "iteration") == [0, 1, 2]
    # the faded k - 1 is the previous iteration, not the probe before it (drawn clipped to iteration
    # k's box: compared where it is inside)
    assert sequence("/current/y/error/data/previous", "iteration") == [1, 2]
    previous = pa.Table.from_batches([c.to_record_batch() for c in found["/current/y/error/data/previous"]
                                      if not c.is_static]).sort_by("iteration")
    drawn = np.asarray(previous.column("LineStrips2D:strips").to_pylist()[0][0], dtype=float)[:, 1]
    inside = np.abs(drawn) < np.max(np.abs(drawn))
    assert inside.sum() > 50
    assert np.allclose(drawn[inside], e[0][inside, 0].astype(np.float32), rtol=0, atol=1e-7)
    assert not np.allclose(drawn[inside], e[2][inside, 0].astype(np.float32), rtol=0, atol=1e-7)
    assert sequence("/experiments/y/error/data/trial", "trial") == list(range(9))
    assert sequence("/experiments/metrics", "trial") == list(range(9))
