"""A sweep's memory does not grow with its number of runs.

The parent streams the runs' statistics (cosim.sweep.Statistics: a few numbers per point and trial)
and lists job files without re-reading them; it never holds every run's trials.  Stated bound: the
parent's peak resident memory, from its own accounting (``getrusage``), stays within 40 MiB of the
same sweep at 50 runs.  The full 10^5 runs take minutes on two cores (``pytest -m slow``); the
suite runs 5000.
"""

import subprocess
import sys

import pytest

RECIPE = """[run]
trials = 3
seed = 5
[plant]
fmu = "lti"
ilc_enters = "input"
[reference]
samples = 11
kind = "point_to_point"
[learner]
kind = "heuristic"
[disturbance]
measurement = {{ variance = 1e-4 }}
[log]
rerun = false
plot = false
[sweep]
runs = {runs}
time = 0.5
"""

SCRIPT = """import resource, sys
from cosim.cli import main
code = main(sys.argv[1:])
print("peak-kib", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
sys.exit(code)
"""
BOUND_MIB = 40.0


def peak_mib(tmp_path, runs: int) -> float:
    recipe = tmp_path / f"sweep{runs}.toml"
    recipe.write_text(RECIPE.format(runs=runs))
    done = subprocess.run([sys.executable, "-c", SCRIPT, "sweep", str(recipe), "--output", str(tmp_path / f"out{runs}"),
                           "--workers", "2", "-q"], capture_output=True, text=True, timeout=3600)
    assert done.returncode == 0, done.stderr
    stats = (tmp_path / f"out{runs}" / "stats.csv").read_text().splitlines()
    assert len(stats) == 1 + 3 and stats[1].split(",")[3] == str(runs)     # header + 3 trials, every run counted
    return int(done.stdout.split("peak-kib")[-1]) / 1024


def _check(tmp_path, runs: int) -> None:
    small, large = peak_mib(tmp_path, 50), peak_mib(tmp_path, runs)
    assert large - small < BOUND_MIB, f"{runs} runs: peak {large:.1f} MiB against {small:.1f} MiB at 50 runs"


@pytest.mark.slow     # over 8 s on two cores; run with -m slow
def test_a_5000_run_sweep_stays_within_the_memory_bound(tmp_path):
    _check(tmp_path, 5000)


@pytest.mark.slow
def test_a_100000_run_sweep_stays_within_the_memory_bound(tmp_path):
    _check(tmp_path, 100_000)
