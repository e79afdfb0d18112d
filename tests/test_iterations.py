"""Iterations, not experiments: model_free runs three trials per iteration, and everything a user sees
(the last line, the verdict, errors.png, the recording's iteration views, the progress line) counts
its iterations from 0; its probe experiments stay in the trial files and on the recording's trial
timeline."""

import io
import json
import math
from collections import defaultdict

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest
from PIL import Image

from cosim.chart import Series, frame
from cosim.results import CONTROLLED_COLOR, LEARNING_COLOR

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
    """The frame is the one cosim.chart gives series of the iterations' RMS computed here from the trial
    files at x = 0, 1, 2: each marker's centre is its series' colour; at the trial numbers 3 and 6 (the
    old axis) nothing is drawn past the last iteration's x."""
    run_dir, _, e, e_z = model_free
    image = np.asarray(Image.open(io.BytesIO((run_dir / "errors.png").read_bytes())).convert("RGB")).astype(int)
    learning = Series("l", [0, 1, 2], [rms(e[k]) for k in (0, 3, 6)], LEARNING_COLOR)
    controlled = Series("c", [0, 1, 2], [rms(e_z[k]) for k in (0, 3, 6)], CONTROLLED_COLOR)
    f = frame([learning, controlled], 700, 420)
    assert (f.x_min, f.x_max) == pytest.approx((-0.08, 2.08))
    for x, y in zip(learning.x, learning.y):
        col, row = f.pixel(x, y)
        # the controlled line is drawn last and covers the learning one (lti: z = y, the same errors)
        assert np.all(np.abs(image[round(row), round(col)] - CONTROLLED_COLOR) <= 12), (x, image[round(row), round(col)])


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
    assert sequence("/current/y/error/trial", "iteration") == [0, 1, 2]
    # the faded k - 1 is the previous iteration, not the probe before it
    assert sequence("/current/y/error/a_previous", "iteration") == [1, 2]
    previous = pa.Table.from_batches([c.to_record_batch() for c in found["/current/y/error/a_previous"]
                                      if not c.is_static]).sort_by("iteration")
    bars = previous.column("BarChart:values").to_pylist()
    first_bar = bars[0][0]
    shown = np.asarray(first_bar["buffer"][1] if isinstance(first_bar["buffer"], tuple) else first_bar["buffer"])
    assert np.allclose(shown / np.max(np.abs(shown)), e[0][:, 0] / np.max(np.abs(e[0][:, 0])), atol=1e-12)
    assert sequence("/experiments/y/error/trial", "trial") == list(range(9))
    assert sequence("/experiments/metrics", "trial") == list(range(9))
