"""A system whose ILC signal is added onto a connection (``ilc_enters = "connection"``) in ``cosim
analyze`` and in manual iterations (``cosim step``): the system's inputs take the reference as in
``cosim run``.  The system is y = B (A r + u): r enters at a.u, u onto the connection a.y -> b.u, with
A and B known difference equations (the bundled lti FMU), so scipy's dlsim is the independent
computation: of the lifted model cosim analyze identifies, and of the machine that manual
iterations drive through their files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from scipy import signal

from cosim.analysis import analyze
from cosim.cli import main
from cosim.loop import prepare
from cosim.recipe import load_recipe

A_TF = (np.array([0.5, 0.1]), np.array([1.0, -0.8]))     # a: (0.5 + 0.1 q^-1) / (1 - 0.8 q^-1)
B_TF = (np.array([0.09516]), np.array([1.0, -0.9048]))   # b: lti's default, 0.09516 q^-1 / (1 - 0.9048 q^-1)
N = 40

CONNECTION = f"""[run]
trials = 4
[plant]
ilc_input = ["b.u"]
ilc_enters = "connection"
[plant.system]
connections = ["a.y -> b.u"]
inputs = ["a.u"]
outputs = ["b.y"]
[plant.system.components.a]
fmu = "lti"
parameters = {{ "num[0]" = 0.5, "num[1]" = 0.1, "den[1]" = -0.8 }}
[plant.system.components.b]
fmu = "lti"
[reference]
samples = {N}
kind = "point_to_point"
[learner]
kind = "heuristic"
kappa = 5.0
delta = 1
q_cutoff = 0.3              # a Q filter: the asymptotic error is not zero, so it carries e_bar
q_order = 2
"""


def dlsim(tf, u):
    return signal.dlsim((*tf, 1.0), u)[1][:, 0]


@pytest.fixture
def recipe_path(tmp_path) -> Path:
    path = tmp_path / "connection.toml"
    path.write_text(CONNECTION)
    return path


def test_analyze_on_a_connection_identifies_the_lifted_model_dlsim_computes(recipe_path):
    """rho, sigma, the frequency condition, the kappa bounds and the asymptotic error of cosim analyze
    equal those of the same learner against B's Markov parameters and e_bar = r - B A r (dlsim)."""
    recipe = load_recipe(recipe_path)
    report = json.loads(json.dumps(__import__("cosim.api", fromlist=["analyze"]).analyze(str(recipe_path))))
    (got,) = report["channels"][0]
    prepared = prepare(recipe)
    try:
        r = prepared.reference[:, 0]
        g = dlsim(B_TF, np.eye(N)[0])                  # B's impulse response: the map from u on the connection to y
        g[-1] = 0.0     # cosim analyze applies its impulse at sample 1, so g(N-1) is unmeasured and taken as 0
        e_bar = r - dlsim(B_TF, dlsim(A_TF, r))         # u = 0: r alone moves the system, through A and B
        w = np.linspace(np.pi / 4096, np.pi, 4096)
        T_freq = np.exp(-1j * np.outer(w, np.arange(N))) @ g
        expected = analyze(prepared.learner, g, e_bar, 0, 1, "dlsim", T_freq, w).as_dict()
    finally:
        prepared.plant.close()
    # the FMU's impulse response is a difference of two trials over an impulse of 1e-3: ~1e-13 of rounding
    for key in ("rho", "sigma", "frequency"):
        assert got[key] == pytest.approx(expected[key], rel=1e-10, abs=1e-12), key
    assert expected["asymptotic_rms"] > 1e-6           # e_bar reaches the analysis: not a zero reference
    assert got["asymptotic_rms"] == pytest.approx(expected["asymptotic_rms"], rel=1e-9), "asymptotic_rms"
    assert got["verdict"] == expected["verdict"]


def machine_trial(run_dir: Path, out: Path) -> dict:
    """The machine, y = B (A r + u) by dlsim: fed r at its input a.u and u onto a.y -> b.u, as the
    next_input file says, and written back as what was measured."""
    table = pq.read_table(run_dir / "next_input.parquet").to_pydict()
    r, u = (np.asarray(table[name], dtype=float) for name in ("a.u", "b.u"))
    y = dlsim(B_TF, dlsim(A_TF, r) + u)
    pq.write_table(pa.table({"trial": table["trial"], "time": table["time"], "b.y": y}), out)
    return {"r": r, "u": u}


def test_manual_iterations_on_a_connection_feed_the_reference_and_equal_cosim_run(recipe_path, tmp_path):
    trials = 4
    manual = tmp_path / "manual"
    assert main(["step", "--init", str(recipe_path), "--output", str(manual), "--no-rerun"]) == 0
    fed = []
    for k in range(trials):
        fed.append(machine_trial(manual, tmp_path / f"measured_{k}.parquet"))
        # kappa = 5 grows this design's error over its 4 trials: the last step, which ends the run, says so
        assert main(["step", str(manual), "--measured", str(tmp_path / f"measured_{k}.parquet")]) == \
            (5 if k == trials - 1 else 0)
    assert not (manual / "next_input.parquet").exists()
    assert main(["run", str(recipe_path), "--output", str(tmp_path / "run"), "--no-rerun", "-q"]) == 5
    run = pd.read_parquet(tmp_path / "run" / "trials")
    stepped = pd.read_parquet(manual / "trials")
    assert np.max(np.abs(fed[1]["u"])) > 1e-3         # the learner moved u: the trials below compare learning
    for k in range(trials):
        a, b = (t[t.trial == k].sort_values("sample") for t in (run, stepped))
        assert np.array_equal(fed[k]["r"], a["r[0]"].to_numpy())          # the system input takes r every trial
        assert np.max(np.abs(fed[k]["u"] - a["u[0]"].to_numpy())) <= 1e-13
        # the FMUs (cosim run) and dlsim (the machine) agree to rounding, and so do the learners they drive
        for column in ("u[0]", "y[0]", "e[0]"):
            assert np.max(np.abs(a[column].to_numpy() - b[column].to_numpy())) <= 1e-13, (k, column)


def test_a_session_on_a_connection_returns_what_the_next_input_file_holds(recipe_path, tmp_path):
    """Session.next_input and record()'s next_input have the file's columns: u_k for the connection
    (b.u) and the reference the system input takes (a.u), in input_names' order."""
    from cosim.api import Session

    session = Session(str(recipe_path), tmp_path / "session", rerun=False)
    assert session.input_names == ["b.u", "a.u"]
    for k in range(3):
        table = pq.read_table(tmp_path / "session" / "next_input.parquet").to_pydict()
        from_file = np.column_stack([np.asarray(table[name], dtype=float) for name in session.input_names])
        given = session.next_input()
        assert np.array_equal(given, from_file)
        u, r = given[:, 0], given[:, 1]
        out = session.record({"b.y": dlsim(B_TF, dlsim(A_TF, r) + u)})
        if out["next_input"] is not None:
            assert np.array_equal(out["next_input"], session.next_input())
    assert np.max(np.abs(session.next_input()[:, 0])) > 1e-3      # the learner moved u_k on the connection
    assert np.array_equal(session.next_input()[:, 1], prepare_reference(recipe_path))      # r, every trial


def prepare_reference(path) -> np.ndarray:
    prepared = prepare(load_recipe(path))
    try:
        return prepared.reference[:, 0]
    finally:
        prepared.plant.close()
