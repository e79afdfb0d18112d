"""Isolation per component: a vendor component in a child process of its own, ours in this one.

An isolated component runs whole trials in its child when the system has no feedback between
components (Gauss–Seidel), and is stepped sample by sample over its socket otherwise (Jacobi, a
loop); both give the values of the same component in this process, bit for bit.  A component that
crashes natively in its child ends the run with one line (exit 4) and the completed trials stay."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cosim.fmu.ssp import system_from_table
from cosim.fmu.system import SystemPlant
from cosim.fmu.isolation import IsolatedPlant

sys.path.insert(0, str(Path(__file__).resolve().parent))
from faulty import build_faulty  # noqa: E402
from system_fmus import strictly_proper  # noqa: E402

HERE = Path(__file__).resolve().parent


@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi"])
def test_an_isolated_component_gives_the_values_of_the_same_component_in_process(master, tmp_path):
    fmu = strictly_proper(tmp_path)          # a .fmu path: isolated under "auto"

    def spec(isolate):
        return system_from_table({"components": {"a": {"fmu": str(fmu), "isolate": isolate,
                                                       "parameters": {"num[0]": 0.5, "den[1]": -0.8}},
                                                 "b": {"fmu": "lti"}},
                                  "connections": ["a.y -> b.u"], "inputs": ["a.u"], "outputs": ["b.y"],
                                  "master": master}, "[plant.system]", HERE)

    u = np.sin(np.arange(60) * 0.17)
    with SystemPlant(spec("auto")) as isolated, SystemPlant(spec("never")) as local:
        assert isinstance(isolated.components["a"], IsolatedPlant)
        assert not isinstance(isolated.components["b"], IsolatedPlant)
        x, y = isolated.run_trial(u), local.run_trial(u)
        x2 = isolated.run_trial(u)
    for name in y.outputs:
        assert np.array_equal(x.outputs[name], y.outputs[name]) and np.array_equal(x2.outputs[name], y.outputs[name])


RECIPE = """[run]
trials = 6
[plant]
ilc_input = ["vendor.u"]
ilc_enters = "input"
measured = ["ours.y"]
controlled = ["ours.y"]
[plant.system]
master = "{master}"
connections = ["vendor.y -> ours.u"]
[plant.system.components.vendor]
fmu = "{fmu}"
isolate = "always"
parameters = {{ crash_trial = 3, crash_step = 20 }}
[plant.system.components.ours]
fmu = "lti"
[reference]
samples = 50
kind = "point_to_point"
[learner]
kind = "heuristic"
"""


@pytest.mark.crashes_natively
@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi"])   # whole trials / sample by sample in the child
def test_a_crashing_isolated_component_ends_the_run_with_one_line_and_keeps_the_trials(master, tmp_path, capsys):
    from cosim.cli import main

    fmu = build_faulty("native_crash", tmp_path)
    recipe = tmp_path / "recipe.toml"
    recipe.write_text(RECIPE.format(master=master, fmu=fmu))
    run = tmp_path / "run"
    code = main(["run", str(recipe), "--output", str(run), "--no-rerun", "-q"])   # the crash is in the child
    err = capsys.readouterr().err
    assert code == 4, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("cosim: error: trial 3: ") and "killed by SIGSEGV" in err, err
    assert "the trials already done are intact" in err
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["trials_done"] == 3
    trials = pd.read_parquet(run / "trials")
    assert sorted(set(trials.trial)) == [0, 1, 2]
    # the faulty plant is lti's default first order until its fault; ours is lti's default too
    a, b = 0.9048, 0.09516
    for k in range(3):
        t = trials[trials.trial == k]
        u = t["u[0]"].to_numpy()
        y1 = np.zeros(len(u))
        y2 = np.zeros(len(u))
        for n in range(len(u) - 1):
            y1[n + 1] = a * y1[n] + b * u[n]
            y2[n + 1] = a * y2[n] + b * y1[n]
        assert np.max(np.abs(t["y[0]"].to_numpy() - y2)) <= 1e-15
