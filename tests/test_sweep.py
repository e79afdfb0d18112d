"""Disturbances, Monte-Carlo sweeps on local processes and a real Dask cluster, and Butcher's Table 1."""

import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cosim.disturbance import DisturbanceSection, NoiseSpec
from cosim.papers import BUTCHER_TABLE_1
from cosim.recipe import load_recipe, parse_recipe
from cosim.sweep import run_sweep

RECIPES = Path(__file__).resolve().parent.parent / "recipes"

TABLE_1 = BUTCHER_TABLE_1


def test_disturbances_are_seeded_by_run_trial_and_channel_only():
    spec = DisturbanceSection(load=NoiseSpec(variance=0.0025),
                              measurement=NoiseSpec(variance=0.0025, filter="highpass", order=5, cutoff_hz=2.0))
    a = spec.realizations(7, run=3, trial=2, n=301, channels=2, step=0.1)
    b = spec.realizations(7, run=3, trial=2, n=301, channels=2, step=0.1)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    other_run = spec.realizations(7, run=4, trial=2, n=301, channels=2, step=0.1)
    assert not np.allclose(a[0], other_run[0]) and not np.allclose(a[0][:, 0], a[0][:, 1])
    # Butcher et al.: the high-passed measurement noise "had a measured variance of 0.0015"
    noise = np.concatenate([spec.realizations(1, run, 0, 301, 1, 0.1)[2][50:, 0] for run in range(200)])
    assert np.var(noise) == pytest.approx(0.0015, rel=0.05)
    assert np.var(np.concatenate([spec.realizations(1, r, 0, 301, 1, 0.1)[0][:, 0] for r in range(200)])) == \
        pytest.approx(0.0025, rel=0.03)


SMALL = """
[run]
trials = 4
seed = 11
[plant]
fmu = "lti"
ilc_enters = "input"
step = 0.1
parameters = { discrete = false, order = 2, "num[2]" = 20.0, "den[0]" = 1.0, "den[1]" = 21.0, "den[2]" = 20.0 }
[reference]
samples = 101
kind = "one_minus_cosine"
end = 8.0
period = 8.0
[model]
kind = "tf"
num = [1.0]
den = [1.0, 1.0]
domain = "s"
[learner]
kind = "forgetting"
alpha = 0.0
[disturbance]
load = { variance = 0.0025 }
measurement = { variance = 0.0025, filter = "highpass", order = 5, cutoff_hz = 2.0 }
[log]
rerun = false
plot = false
[sweep]
runs = 6
time = 5.0
cases = [
  { label = "standard" },
  { label = "decreasing", learner = { kind = "decreasing_gain" } },
]
"""


def small_recipe(tmp_path, text=SMALL):
    path = tmp_path / "small.toml"
    path.write_text(text)
    return path


@pytest.mark.slow     # over 8 s on two cores; run with -m slow
def test_dask_local_cluster_gives_exactly_the_local_statistics(tmp_path):
    from distributed import LocalCluster

    recipe = parse_recipe(SMALL, small_recipe(tmp_path))
    local = run_sweep(recipe, output=tmp_path / "local", chunk=2)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        distributed = run_sweep(recipe, output=tmp_path / "dask", scheduler=cluster.scheduler_address, chunk=2)
    assert local.stats == distributed.stats and not local.failures
    assert len(local.stats) == 2 * 4
    # the same disturbance realizations for every algorithm and on every executor
    import pandas as pd

    for folder in ("local", "dask"):
        jobs = pd.read_parquet(tmp_path / folder / "jobs")
        per_run = jobs.groupby(["run", "point"]).checksum.first().unstack()
        assert np.array_equal(per_run[0].to_numpy(), per_run[1].to_numpy())
        assert per_run[0].nunique() == 6
    a, b = (pd.read_parquet(tmp_path / f / "jobs").sort_values(["point", "run", "trial"]) for f in ("local", "dask"))
    assert np.array_equal(a.checksum.to_numpy(), b.checksum.to_numpy())


#: Table 1 entries that miss the paper by more than 3 combined standard errors, each with the reason
#: docs/reproductions.md computes; the test checks every reason, and fails on any miss not listed here.
EXPLAINED = {
    # the printed means of the forgetting rows fit the expected error at t = 14.9 s (sample 149, a
    # 1-based index 150 = 15/h), not at 15.0 s where y_d falls by 0.031 per sample
    ("forgetting 0.1, L = L'/(1-a)", "mean"): "time", ("forgetting 0.1, L = L'", "mean"): "time",
    ("forgetting 0.5, L = L'/(1-a)", "mean"): "time", ("forgetting 0.5, L = L'", "mean"): "time",
    ("forgetting 0.9, L = L'/(1-a)", "mean"): "time", ("forgetting 0.9, L = L'", "mean"): "time",
    # the low-pass norm depends on the zero-phase filter's edges: the even-padded row fits the paper
    ("low-pass filter 0.3 Hz", "norm"): "edges",
    # Not exempt: the standard algorithm's norm.  At 200 runs it misses the paper by more than 3 combined
    # standard errors; docs/reproductions.md ("every reading of ||eps_10||_2") computes its exact
    # expectation under the recipe's reading and finds the paper's value and our 200-run draw each within
    # 3 of their own standard errors of it, on opposite sides.  Here it is held to 3 like every row.
}
EVEN = "low-pass filter 0.3 Hz, even edges"


def expected_error(recipe, label: str) -> np.ndarray:
    """The exact expectation E{eps} of the last trial: the learners and plant are linear and the
    disturbances zero-mean, so it is the error of the same trials without them."""
    import copy

    from cosim.loop import run_recipe
    from cosim.recipe import recipe_from_dict

    raw = copy.deepcopy(recipe.raw)
    raw.pop("disturbance")
    raw["learner"] = next(c["learner"] for c in raw.pop("sweep")["cases"] if c["label"] == label)
    errors = {}
    run_recipe(recipe_from_dict(raw, recipe.path), store=False,
               on_trial=lambda k, s: errors.__setitem__(k, s["e_z"][:, 0].copy()))
    return errors[max(errors)]


def test_butcher_table1_at_40_runs_lands_in_the_papers_band(tmp_path):
    """Every row's |mean|, variance and 2-norm within 3 combined Monte-Carlo standard errors of the
    paper's: ours as the sweep reports them at 40 runs, the paper's from its 200 runs (sqrt(var/200)
    for the mean, var sqrt(2/199) for the variance, for the norm ours scaled to 200 runs: the paper
    gives no spread and its runs had the same disturbance statistics).  A miss must be in EXPLAINED,
    and its reason is checked here."""
    recipe = load_recipe(RECIPES / "butcher_table1.toml")
    result = run_sweep(recipe, runs=40, workers=2, output=tmp_path / "t1")
    last = recipe.run.trials - 1
    final = {row["label"]: row for row in result.stats if row["trial"] == last}
    assert set(final) == set(TABLE_1) | {EVEN}
    misses = set()
    for label, (mean_p, var_p, norm_p) in TABLE_1.items():
        row = final[label]
        assert row["runs"] == 40
        se = {"mean": np.hypot(row["se_mean_eps"], np.sqrt(var_p / 200)),
              "variance": np.hypot(row["se_var_eps"], var_p * np.sqrt(2 / 199)),
              "norm": row["se_norm2"] * np.sqrt(1 + 40 / 200)}
        gaps = {"mean": abs(row["mean_eps"]) - mean_p, "variance": row["var_eps"] - var_p, "norm": row["norm2"] - norm_p}
        misses |= {(label, what) for what in gaps if abs(gaps[what]) > 3 * se[what]}
    assert misses <= set(EXPLAINED), sorted(misses - set(EXPLAINED))
    for (label, what), reason in EXPLAINED.items():
        mean_p, var_p, norm_p = TABLE_1[label]
        if reason == "time":
            eps = expected_error(recipe, label)
            se_paper = np.sqrt(var_p / 200)
            assert abs(abs(eps[149]) - mean_p) <= 3 * se_paper, (label, eps[149])     # t = 14.9 s fits
            assert abs(eps[150] - eps[149]) > 0.5 * se_paper                          # and the sample matters
        else:
            row = final[EVEN]
            assert abs(row["norm2"] - norm_p) <= 3 * row["se_norm2"] * np.sqrt(1 + 40 / 200), row["norm2"]
            assert final[label]["norm2"] - row["norm2"] > 3 * row["se_norm2"]         # the edges matter
            # the edges reach the middle of the trial only faintly: the means at 15 s agree far inside their error
            assert abs(row["mean_eps"] - final[label]["mean_eps"]) < 0.01 * row["se_mean_eps"]
    # the orderings the paper draws: the filter has the smallest norm, forgetting 0.9 (L = L') the largest
    norms = {label: final[label]["norm2"] for label in TABLE_1}
    assert min(norms, key=norms.get) == "low-pass filter 0.3 Hz"
    assert max(norms, key=norms.get) == "forgetting 0.9, L = L'"
    # the measured error's statistics are reported beside the controlled one's
    assert all(np.isfinite(final[label][key]) for label in final for key in ("mean_e", "se_mean_e", "var_e",
                                                                              "se_var_e", "se_norm2_measured"))


FAILING = """
[run]
trials = 8
[plant]
fmu = "lti"
ilc_enters = "input"
[reference]
samples = 100
kind = "point_to_point"
positions = [0.0, 1.0, 0.0]
start = 1.0
move_time = 3.0
dwell = 2.0
[learner]
kind = "heuristic"
kappa = 1.0
[log]
rerun = false
plot = false
[sweep]
runs = 3
"""


def test_a_diverging_grid_point_fails_alone_and_is_reported(tmp_path):
    path = small_recipe(tmp_path, FAILING)
    result = subprocess.run([sys.executable, "-m", "cosim", "sweep", str(path), "--grid", "learner.kappa=1.0,40.0",
                             "--output", str(tmp_path / "out"), "-q"], capture_output=True, text=True)
    assert result.returncode == 3
    assert "3 run(s) failed" in result.stderr and "learner.kappa=40.0" in result.stderr
    assert "the ILC diverges" in result.stderr and "Traceback" not in result.stderr
    with open(tmp_path / "out" / "stats.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {row["label"] for row in rows} == {"learner.kappa=1.0"} and len(rows) == 8
    assert float(rows[-1]["norm2"]) < 0.05 * float(rows[0]["norm2"])


@pytest.mark.slow   # tests/test_kill_injection.py kills sweeps at sampled write points by default
def test_a_killed_sweep_resumes_to_the_same_table(tmp_path):
    path = small_recipe(tmp_path, FAILING.replace("runs = 3", "runs = 40"))
    command = [sys.executable, "-m", "cosim", "sweep", str(path), "--grid", "learner.kappa=0.5,1.0", "-q"]
    whole = subprocess.run(command + ["--output", str(tmp_path / "whole")], capture_output=True, text=True)
    assert whole.returncode == 0, whole.stderr
    jobs = tmp_path / "cut" / "jobs"
    process = subprocess.Popen(command + ["--output", str(tmp_path / "cut")], stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(list(jobs.glob("*.parquet"))) < 2:
        time.sleep(0.02)
    process.kill()
    process.wait()
    import pandas as pd

    # whole files only: the kill may have caught a chunk half-written (its .partial is discarded on resume)
    done = sum(len(set(zip(t.point, t.run))) for t in (pd.read_parquet(f) for f in jobs.glob("*.parquet")))
    assert 0 < done < 80, done       # killed half-way: the whole chunks that landed are kept (chunks are sized
    #                                  from the runs' duration, two runs each at first: cosim.sweep.ChunkPlan)
    resumed = subprocess.run(command + ["--output", str(tmp_path / "cut")], capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert (tmp_path / "cut" / "stats.csv").read_text() == (tmp_path / "whole" / "stats.csv").read_text()
