"""`cosim run` end to end on real FMUs: convergence as the papers predict, and what lands on disk."""

import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import control as ct
import numpy as np
import pandas as pd
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

RECIPES = Path(__file__).resolve().parent.parent / "recipes"


def cosim(*args):
    return subprocess.run([sys.executable, "-m", "cosim", *args], capture_output=True, text=True)


def metrics_of(run_dir):
    return json.loads((Path(run_dir) / "summary.json").read_text())["metrics"]


@pytest.fixture(scope="module")
def two_mass_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("two_mass")
    result = cosim("run", str(RECIPES / "two_mass_heuristic.toml"), "--output", str(out), "-q")
    assert result.returncode == 0, result.stderr
    return out


def test_two_mass_case_a_learns_y_and_leaves_the_arm_error(two_mass_run):
    m = metrics_of(two_mass_run)
    e = np.array([row["e_rms"] for row in m])
    z = np.array([row["z_rms"] for row in m])
    assert len(m) == 10
    assert np.all(np.diff(e) < 0), e            # measured error falls monotonically
    assert e[-1] < 0.05 * e[0]
    assert abs(z[-1] - z[-2]) < 0.02 * z[-1]     # the arm error settles ...
    assert z[-1] > 5 * e[-1]                     # ... but not to zero

    # Case A leaves (1 - T_yz) r on the arm: T_yz(s) = (d s + k)/(J_a s^2 + d s + k) from eqs. (34).
    k_s, d, J_a, h = 500.0, 0.5, 0.1, 0.001
    T_yz = ct.c2d(ct.tf([d, k_s], [J_a, d, k_s]), h, "zoh")
    trials = pd.read_parquet(two_mass_run / "trials")
    last = trials[trials.trial == 9]
    r = last["r[0]"].to_numpy()
    predicted = r - ct.forced_response(T_yz, T=last.time.to_numpy(), U=r).outputs
    rms_predicted = np.sqrt(np.mean(predicted**2))
    assert abs(z[-1] - rms_predicted) < 0.1 * rms_predicted


def test_rrd_holds_every_trial_and_the_metrics_per_iteration(two_mass_run):
    chunks = RrdReader(two_mass_run / "run.rrd").stream().to_chunks()
    rows, timelines, values = defaultdict(int), defaultdict(set), defaultdict(list)
    for c in chunks:
        if c.is_static:
            continue
        rows[c.entity_path] += c.num_rows
        timelines[c.entity_path] |= set(c.timeline_names)
        values[c.entity_path].append(c.to_record_batch())
    # every trial's signals by the FMU's names, on the time timeline only (see tests/test_log.py)
    for signal, name in (("y", "motor_angle"), ("z", "arm_angle"), ("u", "r"), ("e", "motor_angle")):
        per_trial = overlay_trials(values, signal, name)
        assert sorted(per_trial) == list(range(10)), signal
        assert all(len(v) == 2001 for v in per_trial.values())
        assert all(timelines[p] == {"time"} for p in values if p.startswith(f"/overlay/{signal}/{name}/k"))
    # every metric, one series each of the entity /metrics, named as in summary.json
    assert rows["/metrics"] == 10 and timelines["/metrics"] == {"iteration"}
    static = [c.to_record_batch() for c in chunks if c.is_static and c.entity_path == "/metrics"]
    names = pa.Table.from_batches(static).column("SeriesLines:names").to_pylist()[-1]
    batch = pa.Table.from_batches(values["/metrics"]).sort_by("iteration")
    logged = np.array(batch.column("Scalars:scalars").to_pylist())
    for key in ("e_rms", "z_rms", "z_V2"):
        expected = [row[key] for row in metrics_of(two_mass_run)]
        assert np.allclose(logged[:, names.index(key)], expected, rtol=0, atol=1e-15), key
    # the y of trial 3 in the recording is the y of trial 3 in the Parquet files
    y3 = overlay_trials(values, "y", "motor_angle")[3]
    trials = pd.read_parquet(two_mass_run / "trials")
    assert np.array_equal(y3, trials[trials.trial == 3]["y[0]"].to_numpy())


def overlay_trials(values, signal, name):
    """Trial k's samples of one overlaid signal: an entity ``k<a>-<b>`` holds trials a..b, one series
    (scalar instance) per trial in each row of the time timeline."""
    out = {}
    for path, batches in values.items():
        prefix = f"/overlay/{signal}/{name}/k"
        if not path.startswith(prefix):
            continue
        span = path[len(prefix):].split("-")
        first, last = int(span[0]), int(span[-1])
        table = pa.Table.from_batches(batches).sort_by("time")
        rows = np.array(table.column("Scalars:scalars").to_pylist())
        for j, k in enumerate(range(first, last + 1)):
            out[k] = rows[:, j]
    return out


def test_parquet_round_trips_and_equals_the_summary(two_mass_run):
    table = pd.read_parquet(two_mass_run / "metrics.parquet")
    summary = metrics_of(two_mass_run)
    assert list(table.trial) == list(range(10))
    for column in ("e_rms", "z_rms", "e_V2", "z_Vinf", "e_rms[0]"):
        assert np.array_equal(table[column].to_numpy(), [row[column] for row in summary]), column
    trials = pd.read_parquet(two_mass_run / "trials")
    assert len(trials) == 10 * 2001
    assert {"time", "r[0]", "u[0]", "y[0]", "z[0]", "e[0]", "e_z[0]"} <= set(trials.columns)
    assert (two_mass_run / "errors.png").stat().st_size > 1000


def _variant(tmp_path, name, **changes):
    text = (RECIPES / name).read_text()
    for key, value in changes.items():
        lines = [f"{key} = {value}" if line.split("=")[0].strip() == key else line for line in text.splitlines()]
        text = "\n".join(lines)
    path = tmp_path / f"variant_{name}"
    path.write_text(text)
    return path


def test_norrlof_example1_kappa_1_converges_monotonically(tmp_path):
    result = cosim("run", str(RECIPES / "norrlof_example1.toml"), "--output", str(tmp_path), "-q")
    assert result.returncode == 0, result.stderr
    e = np.array([row["e_rms"] for row in metrics_of(tmp_path)])
    assert len(e) == 10 and np.all(np.diff(e) < 0)
    assert e[-1] < 0.01 * e[0]
    # V_k of eq. (22) is the 2-norm relative to trial 0's
    assert np.allclose([row["e_V2"] for row in metrics_of(tmp_path)], e / e[0])


def test_norrlof_example1_kappa_5_grows_and_is_stopped(tmp_path):
    """kappa = 5 < 21 satisfies Theorem 1 but not condition (11): |1 - 5 T_u(1)| = 4 at w = 0."""
    recipe = _variant(tmp_path, "norrlof_example1.toml", kappa="5.0")
    result = cosim("run", str(recipe), "--output", str(tmp_path / "out"), "-q", "--trials", "30")
    assert result.returncode == 3
    assert "the ILC diverges" in result.stderr and "Traceback" not in result.stderr
    e = [row["e_rms"] for row in metrics_of(tmp_path / "out")]
    assert e[1] > e[0] and len(e) < 30          # grew first, stopped early
    assert len(list((tmp_path / "out" / "trials").glob("*.parquet"))) == len(e)   # done trials kept


def test_norrlof_example1_without_the_delay_has_a_minimum_then_grows(tmp_path):
    """L = 1: rho(I - T_u) = 1, so no convergence for any kappa (Example 1)."""
    result = cosim("run", str(RECIPES / "norrlof_example1_no_delay.toml"), "--output", str(tmp_path), "-q")
    # every trial ran, and the run says that its learning is not converging (exit code 5)
    assert result.returncode == 5, result.stderr
    e = np.array([row["e_rms"] for row in metrics_of(tmp_path)])
    best = int(np.argmin(e))
    assert len(e) == 200 and 0 < best < 150
    assert e[-1] > 10 * e[best]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["verdict"] == "not converging" and summary["verdict_basis"]["best_iteration"] == best
    assert f"then rose to {e[-1]:.3e}" in result.stderr.splitlines()[-1]


def test_trials_and_output_overrides_and_progress(tmp_path):
    result = cosim("run", str(RECIPES / "norrlof_example1.toml"), "--output", str(tmp_path), "--trials", "3")
    assert result.returncode == 0
    assert "iteration 2 of 0..2" in result.stderr      # counted from 0, as everything else is
    assert json.loads((tmp_path / "summary.json").read_text())["trials_done"] == 3
