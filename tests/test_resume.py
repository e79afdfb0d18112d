"""Faults during a run keep what is done; --resume continues to the same result; isolation contains
crashes of native FMU code."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cosim.errors import PlantError
from cosim.fmu.build import build_fmu
from cosim.fmu.isolation import IsolatedPlant
from cosim.plant import FmuPlant, open_plant

RECIPES = Path(__file__).resolve().parent.parent / "recipes"


def cosim(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "cosim", *args], capture_output=True, text=True, **kwargs)


def same_results(a: Path, b: Path):
    ta, tb = pd.read_parquet(a / "trials"), pd.read_parquet(b / "trials")
    assert ta.shape == tb.shape
    assert ta.equals(tb)
    ma, mb = pd.read_parquet(a / "metrics.parquet"), pd.read_parquet(b / "metrics.parquet")
    assert ma.equals(mb)


@pytest.mark.parametrize("recipe", ["lpmsm_heuristic.toml",
                                    pytest.param("gantry_fnoilc.toml", marks=pytest.mark.slow)])   # 14 s
def test_resume_after_an_interrupt_gives_the_uninterrupted_result(recipe, tmp_path):
    """SIGINT while the run is at trial ~3 of 6 (F-NOILC too: its in-trial observer state is replayed)."""
    whole = cosim("run", str(RECIPES / recipe), "--output", str(tmp_path / "whole"), "--trials", "6", "-q", "--no-rerun")
    assert whole.returncode == 0, whole.stderr
    cut = tmp_path / "cut"
    process = subprocess.Popen([sys.executable, "-m", "cosim", "run", str(RECIPES / recipe), "--output", str(cut),
                                "--trials", "6", "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (cut / "trials" / "trial_00002.parquet").exists():
        time.sleep(0.005)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    done = len(list((cut / "trials").glob("trial_*.parquet")))
    if done == 6:
        pytest.skip("the run finished before the interrupt arrived")
    assert process.returncode == 130, err
    assert f"the {done} completed trial(s) are in {cut}" in err and "--resume" in err
    assert json.loads((cut / "summary.json").read_text())["status"] == "interrupted"
    resumed = cosim("run", "--resume", str(cut), "-q")
    assert resumed.returncode == 0, resumed.stderr
    same_results(tmp_path / "whole", cut)


def test_resume_refuses_what_it_cannot_do(tmp_path):
    result = cosim("run", "--resume", str(tmp_path))
    assert result.returncode == 2 and "not a cosim run folder" in result.stderr
    done = cosim("run", str(RECIPES / "norrlof_example1.toml"), "--output", str(tmp_path / "r"), "--trials", "4", "-q",
                 "--no-rerun")
    assert done.returncode == 0
    again = cosim("run", "--resume", str(tmp_path / "r"))
    assert again.returncode == 2 and "all 4 trials are done already" in again.stderr
    more = cosim("run", "--resume", str(tmp_path / "r"), "--trials", "6", "-q", "--no-rerun")
    assert more.returncode == 0
    metrics = json.loads((tmp_path / "r" / "summary.json").read_text())["metrics"]
    assert len(metrics) == 6 and metrics[5]["e_rms"] < metrics[3]["e_rms"]


def test_a_fault_mid_run_names_the_trial_and_keeps_the_trials_done(tmp_path):
    """A learner gone wrong: with kappa = 1e154 the input overflows to inf at trial 3, and the FMU refuses it
    through its FMI status (the errors before stay finite: 1e152, 1e305)."""
    text = (RECIPES / "norrlof_example1.toml").read_text().replace("kappa = 1.0", "kappa = 1.0e154")
    recipe = tmp_path / "bad.toml"
    recipe.write_text(text.replace("trials = 10", "trials = 10\ndivergence_factor = 1e308"))
    result = cosim("run", str(recipe), "--output", str(tmp_path / "out"), "-q")
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr
    assert "trial 3: plant 'lti' (FMI 2.0): fmi2SetReal failed" in lines[0]
    assert "the FMU says: u must be finite but was inf" in lines[0] and "the 3 completed trial(s) are in" in lines[0]
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["trials_done"] == 3
    assert len(list((tmp_path / "out" / "trials").glob("*.parquet"))) == summary["trials_done"]


def test_isolated_plant_gives_the_in_process_results():
    path = build_fmu("two_mass", 3).path
    u = np.sin(np.linspace(0, 6, 800))
    with FmuPlant(path) as local, IsolatedPlant(fmu=path) as isolated:
        a, b = local.run_trial(u), isolated.run_trial(u)
        for name in a.outputs:
            assert np.array_equal(a.outputs[name], b.outputs[name])
        assert isolated.measured_names == local.measured_names and isolated.step == local.step
        with pytest.raises(PlantError, match="r must be finite"):
            isolated.run_trial(np.full(10, np.nan))
        assert np.array_equal(isolated.run_trial(u).outputs["arm_angle"], a.outputs["arm_angle"])


def test_vendor_fmus_are_isolated_by_default_and_bundled_ones_are_not():
    path = str(build_fmu("lti", 2).path)
    with open_plant(path) as plant:
        assert isinstance(plant, IsolatedPlant)
    with open_plant(path, isolate="never") as plant:
        assert isinstance(plant, FmuPlant)
    with open_plant("lti") as plant:
        assert isinstance(plant, FmuPlant)


def test_a_killed_fmu_process_is_one_error_not_a_dead_harness():
    with IsolatedPlant(fmu=build_fmu("lti", 2).path) as plant:
        plant.run_trial(np.zeros(5))
        import psutil

        # what a segmentation fault looks like from here: the process holding the FMU dies (sandboxed, the
        # server inside the sandbox's PID namespace: a grandchild of the process cosim started)
        inner = [p for p in psutil.Process(plant.pid).children(recursive=True) if p.ppid() != plant.pid]
        (inner[-1] if inner else psutil.Process(plant.pid)).kill()
        with pytest.raises(PlantError, match=r"the FMU's process killed by SIGKILL .* crashed in its native code"):
            plant.run_trial(np.zeros(5))
