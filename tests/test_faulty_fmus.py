"""Run-time faults of real FMUs (tests/faulty_fmus): one clear line naming the FMU, trial, time and
the FMU's own log line; completed trials stay on disk; nothing written outside the run folder."""

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cosim.errors import PlantError
from cosim.plant import FmuPlant

sys.path.insert(0, str(Path(__file__).resolve().parent))
from faulty import build_faulty  # noqa: E402

A, B, H = 0.9048, 0.09516, 0.1


def first_order(u: np.ndarray) -> np.ndarray:
    """The faulty plants' dynamics, independently: y[0] = 0, y[n+1] = a y[n] + b u[n]."""
    y = np.zeros(len(u))
    for n in range(len(u) - 1):
        y[n + 1] = A * y[n] + B * u[n]
    return y


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    folder = tmp_path_factory.mktemp("faulty")
    return {name: build_faulty(name, folder) for name in ("error_step", "nan_output", "silent_nan", "native_crash")}


@pytest.mark.parametrize("native", [True, False], ids=["native", "python"])
@pytest.mark.parametrize("status, word", [(3, "error"), (2, "discard")])
def test_error_status_names_the_fmu_the_time_and_its_log_line(corpus, native, status, word):
    u = np.sin(np.arange(50) * 0.2)
    with FmuPlant(corpus["error_step"], parameters={"fail_trial": 1, "fail_step": 20, "fail_status": status}) as plant:
        plant.native = native
        ok = plant.run_trial(u)                       # trial 0 of this process: no fault
        assert np.allclose(ok.measured[:, 0], first_order(u), rtol=0, atol=1e-15)
        with pytest.raises(PlantError) as caught:
            plant.run_trial(u)                        # trial 1: doStep 20, from t = 2 s, fails
    message = str(caught.value)
    assert message.startswith(f"error_step.fmu: fmi2DoStep failed with status {status} ({word})"), message
    assert "(in the step from t = 2 s to 2.1 s)" in message and "\n" not in message
    assert message.endswith(f"; the FMU says: injected fault: doStep 20 of trial 1 (from t = 2 s) fails with "
                            f"status {status}"), message


def test_nan_output_is_reported_by_the_fmu_with_its_time(corpus):
    with FmuPlant(corpus["nan_output"], parameters={"nan_time": 1.5}) as plant, \
            pytest.raises(PlantError) as caught:
        plant.run_trial(np.ones(50))
    assert str(caught.value).endswith("(in the step from t = 1.4 s to 1.5 s); the FMU says: output y is nan at "
                                      "t = 1.5 s")


def test_silent_nan_reaches_the_harness_from_the_given_sample_on(corpus):
    u = np.ones(50)
    with FmuPlant(corpus["silent_nan"], parameters={"nan_time": 1.5}) as plant:
        y = plant.run_trial(u).measured[:, 0]
    assert np.array_equal(y[:15], first_order(u)[:15])
    assert np.isnan(y[15:]).all()


CRASH = """
import numpy as np
from cosim.plant import FmuPlant
plant = FmuPlant({fmu!r}, parameters={{"crash_step": 7, "how": {how}}})
plant.run_trial(np.ones(20))
print("survived")
"""


@pytest.mark.crashes_natively
@pytest.mark.parametrize("how, sig", [(0, signal.SIGSEGV), (1, signal.SIGABRT)], ids=["null", "abort"])
def test_native_crash_kills_the_process_that_steps_it(corpus, how, sig, tmp_path):
    """In a child process: the crash is real (the other tests see it isolated, never in pytest)."""
    code = textwrap.dedent(CRASH.format(fmu=str(corpus["native_crash"]), how=how))
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert result.returncode == -sig, (result.returncode, result.stderr[-500:])
    assert "survived" not in result.stdout


RECIPE = """[run]
trials = 6
[plant]
fmu = "{fmu}"
ilc_enters = "input"
parameters = {{ {parameters} }}
[reference]
samples = 50
kind = "point_to_point"
[learner]
kind = "heuristic"
"""

# fault -> (parameters, exit code (4: the FMU failed), what the one line must say besides "trial 3" and the FMU's name)
RUN_FAULTS = {
    "error_step": ("fail_trial = 3, fail_step = 20", 4,
                   ["(in the step from t = 2 s to 2.1 s)", "the FMU says: injected fault: doStep 20 of trial 3 (from t = 2 s) "
                                            "fails with status 3"]),
    "nan_output": ("nan_trial = 3, nan_time = 1.5", 4,
                   ["(in the step from t = 1.4 s to 1.5 s)", "the FMU says: output y is nan at t = 1.5 s"]),
    "native_crash": ("crash_trial = 3, crash_step = 20", 4, ["killed by SIGSEGV"]),
    "native_crash_abort": ("crash_trial = 3, crash_step = 20, how = 1", 4, ["killed by SIGABRT"]),
}


def files_under(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.mark.crashes_natively
@pytest.mark.parametrize("fault", sorted(RUN_FAULTS))
def test_cosim_run_keeps_the_trials_before_the_fault_and_says_what_happened(fault, tmp_path, corpus):
    name = fault.removesuffix("_abort")
    parameters, code, says = RUN_FAULTS[fault]
    fmu = tmp_path / f"{name}.fmu"
    fmu.write_bytes(corpus[name].read_bytes())
    recipe = tmp_path / "recipe.toml"
    recipe.write_text(RECIPE.format(fmu=fmu.name, parameters=parameters))
    tmpdir, run = tmp_path / "TMPDIR", tmp_path / "run"
    tmpdir.mkdir()
    result = subprocess.run([sys.executable, "-m", "cosim", "run", str(recipe), "--output", str(run), "-q"],
                            capture_output=True, text=True, env={**os.environ, "TMPDIR": str(tmpdir)})
    err = result.stderr
    assert result.returncode == code, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("cosim: error: trial 3: ") and f"{fmu.name}: " in err, err   # the FMU's name or path
    for text in says:
        assert text in err, err
    # what was done is on disk, as it was computed; nothing beside the run folder and the inputs
    if name != "native_crash":   # see test_a_native_crash_leaves_no_extraction_folder
        assert files_under(tmpdir) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["TMPDIR", "recipe.toml", fmu.name, "run"])
    assert sorted(p.name for p in (run / "trials").iterdir()) == [f"trial_{k:05d}.parquet" for k in range(3)]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["trials_done"] == 3
    trials = pd.read_parquet(run / "trials")
    for k in range(3):
        trial = trials[trials.trial == k]
        assert np.allclose(trial["y[0]"].to_numpy(), first_order(trial["u[0]"].to_numpy()), rtol=0, atol=1e-15)


@pytest.mark.crashes_natively
def test_a_native_crash_leaves_no_extraction_folder(tmp_path, corpus):
    recipe = tmp_path / "recipe.toml"
    recipe.write_text(RECIPE.format(fmu=corpus["native_crash"], parameters="crash_trial = 1, crash_step = 3"))
    tmpdir = tmp_path / "TMPDIR"
    tmpdir.mkdir()
    result = subprocess.run([sys.executable, "-m", "cosim", "run", str(recipe), "--output", str(tmp_path / "run"),
                             "-q"], capture_output=True, text=True, env={**os.environ, "TMPDIR": str(tmpdir)})
    assert result.returncode == 4 and "killed by SIGSEGV" in result.stderr, result.stderr
    assert "its last log line: injected crash" in result.stderr    # what the FMU said just before it died
    assert files_under(tmpdir) == []


def test_cosim_run_on_silent_nan_stops_at_the_trial_with_exit_3(tmp_path, corpus):
    recipe = tmp_path / "recipe.toml"
    recipe.write_text(RECIPE.format(fmu=corpus["silent_nan"], parameters="nan_trial = 3, nan_time = 1.5"))
    run = tmp_path / "run"
    result = subprocess.run([sys.executable, "-m", "cosim", "run", str(recipe), "--output", str(run), "-q"],
                            capture_output=True, text=True)
    assert result.returncode == 3, result.stderr
    assert result.stderr.count("\n") == 1 and "trial 3" in result.stderr and "not finite" in result.stderr
    trials = pd.read_parquet(run / "trials")
    assert sorted(set(trials.trial)) == [0, 1, 2, 3]
    y3 = trials[trials.trial == 3]["y[0]"].to_numpy()
    assert np.isfinite(y3[:15]).all() and np.isnan(y3[15:]).all()
