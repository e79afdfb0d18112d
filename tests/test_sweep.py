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
from cosim.recipe import load_recipe, parse_recipe
from cosim.sweep import run_sweep

RECIPES = Path(__file__).resolve().parent.parent / "recipes"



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


# Butcher et al.'s Table 1 is checked exactly in tests/test_fidelity_butcher.py: the sweep of
# recipes/butcher_table1.toml against its lifted model to rounding, and that model's exact moments
# against every printed number (a 40-run Monte-Carlo check here had bands of +-3-548 % on the mean).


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
