"""Constrained ILC (a QP per trial, OSQP): its bounds hold on the Parquet signals, it is quadratic /
noilc when no bound is active, it beats clipping on the gantry, and it is the QP's solution by an
independent dense method."""

import subprocess
import sys
from pathlib import Path

import control
import numpy as np
import pandas as pd
import pytest
from scipy.linalg import toeplitz
from scipy.optimize import minimize

from cosim.learners import Problem, learner_class
from cosim.loop import run_recipe
from cosim.models import NominalModel, SisoModel
from cosim.recipe import load_recipe

RECIPES = Path(__file__).resolve().parent.parent / "recipes"


def problem(n, ilc_enters="input", seed=0):
    model = SisoModel.from_control(control.tf([0.09516], [1, -0.9048], 0.1))   # Norrlöf's Example 1
    t = np.arange(n) * 0.1
    r = np.sin(2 * np.pi * t / (n * 0.1))[:, None]
    return Problem(reference=r, time=t, step=0.1, ilc_enters=ilc_enters, model=NominalModel((model,))), model


def constrained(pb, **params):
    cls = learner_class("constrained")
    return cls(pb, cls.Params(**params))


@pytest.mark.parametrize("ilc_enters", ["input", "reference"])
def test_with_no_bound_active_it_is_quadratic_and_noilc(ilc_enters):
    pb, _ = problem(300, ilc_enters)
    rng = np.random.default_rng(1)
    Quadratic, NormOptimal = learner_class("quadratic"), learner_class("noilc")
    quad = Quadratic(pb, Quadratic.Params(rho=0.001, lam=0.01, w_e=2.0))
    noilc = NormOptimal(pb, NormOptimal.Params(q=1.0, r=0.01))
    c_quad = constrained(pb, q=2.0, r=0.001, s=0.01, u_max=1e3, u_min=-1e3)     # far bounds: inactive
    c_noilc = constrained(pb, q=1.0, r=0.0, s=0.01, du_max=1e3)
    for k in range(3):   # later solves are warm-started on the kept factorization
        u, e = rng.standard_normal((2, 300, 1))
        for mine, theirs in ((c_quad, quad), (c_noilc, noilc)):
            a, b = mine.update(k, u, e), theirs.update(k, u, e)
            assert np.max(np.abs(a - b)) <= 1e-8 * np.max(np.abs(b)), (k, mine.params)


def dense_qp(pb, model, u_k, e_k, q, r, s, u_lo, u_hi, du_max, y_max):
    """The same QP, condensed on the dense T, by scipy's SLSQP (an active-set SQP method)."""
    n = len(u_k)
    T = toeplitz(model.markov(n), np.zeros(n))
    ref = pb.reference[:, 0]

    def cost(u):
        eps = e_k - T @ (u - u_k)
        return q * eps @ eps + r * u @ u + s * (u - u_k) @ (u - u_k)

    def grad(u):
        eps = e_k - T @ (u - u_k)
        return -2 * q * T.T @ eps + 2 * r * u + 2 * s * (u - u_k)

    D = np.eye(n, k=1)[:-1] - np.eye(n)[:-1]
    cons = [{"type": "ineq", "fun": lambda u: du_max - D @ u, "jac": lambda u: -D},
            {"type": "ineq", "fun": lambda u: du_max + D @ u, "jac": lambda u: D},
            # y = r - eps <= y_max
            {"type": "ineq", "fun": lambda u: y_max - (ref - e_k + T @ (u - u_k)), "jac": lambda u: -T}]
    res = minimize(cost, u_k, jac=grad, bounds=list(zip(u_lo, u_hi)), constraints=cons, method="SLSQP",
                   options={"ftol": 1e-13, "maxiter": 2000})
    assert res.success, res.message
    return res.x


def test_it_is_the_qp_solution_of_an_independent_dense_solver():
    n = 40
    pb, model = problem(n, "reference")
    u_k = np.zeros(n)
    e_k = pb.reference[:, 0] - model.apply(pb.reference[:, 0])      # the nominal error of u = 0
    params = dict(q=1.0, r=0.001, s=0.05, u_min=-1.3, u_max=1.15, du_max=0.08, y_max=0.5)
    learner = constrained(pb, **params)
    ours = learner.update(0, u_k[:, None], e_k[:, None])[:, 0]
    ref = pb.reference[:, 0]
    theirs = dense_qp(pb, model, u_k, e_k, 1.0, 0.001, 0.05, -1.3 - ref, 1.15 - ref, 0.08, 0.5)
    # the bounds are active, else the test would be the closed form's again
    T = toeplitz(model.markov(n), np.zeros(n))
    assert np.isclose(np.max(ref + ours), 1.15, atol=1e-6) or np.isclose(np.max(np.abs(np.diff(ours))), 0.08, atol=1e-6)
    assert np.max(ref - e_k + T @ ours) == pytest.approx(0.5, abs=1e-6)
    assert np.max(np.abs(ours - theirs)) <= 1e-6 * np.max(np.abs(theirs))


def _trials(out):
    return pd.read_parquet(out / "trials")


def test_gantry_bounds_hold_in_every_trial_and_beat_clipping(tmp_path):
    runs, limit = {}, 5.0
    for name in ("gantry_constrained", "gantry_noilc_clipped"):
        runs[name] = run_recipe(load_recipe(RECIPES / f"{name}.toml"), output=tmp_path / name)
    signals = _trials(tmp_path / "gantry_constrained")
    columns = ["u[0]", "u[1]", "u[2]"]
    assert signals.trial.nunique() == 10
    # ilc_enters = "input": u is the plant input (the amplifier voltage); every trial, every axis
    assert np.max(np.abs(signals[columns].to_numpy())) <= limit
    # metrics.parquet names the axes riding the bound: the margin to +-5 V per axis and trial, read back,
    # equals the trial files'; by trial 9 Y and Z sit at it (OSQP's 5e-8 V), X does not
    metrics = pd.read_parquet(tmp_path / "gantry_constrained" / "metrics.parquet")
    for k in range(10):
        u = signals[signals.trial == k][columns].to_numpy()
        row = metrics[metrics.trial == k].iloc[0]
        assert [row[f"u_peak[{c}]"] for c in range(3)] == list(np.max(np.abs(u), axis=0)), k
        assert [row[f"u_margin[{c}]"] for c in range(3)] == list(np.min(np.minimum(limit - u, u + limit), axis=0)), k
    last = metrics.iloc[-1]
    assert last["u_margin[0]"] > 1.0 and max(last["u_margin[1]"], last["u_margin[2]"]) < 1e-6
    assert "du_peak[0]" not in metrics      # no du_max in this recipe
    # the premise: NOILC's update passes the limit (clipping takes it to the limit itself on Y and Z)
    clipped = _trials(tmp_path / "gantry_noilc_clipped")
    assert [np.max(np.abs(clipped[c])) == limit for c in columns] == [False, True, True]
    e_con = runs["gantry_constrained"].metrics[-1]["e_rms"]
    e_clip = runs["gantry_noilc_clipped"].metrics[-1]["e_rms"]
    assert e_con < e_clip, (e_con, e_clip)
    # and before any bound is active the two are the same NOILC (trial 1: 1e-8 from the QP tolerance)
    assert runs["gantry_constrained"].metrics[1]["e_rms"] == pytest.approx(
        runs["gantry_noilc_clipped"].metrics[1]["e_rms"], rel=1e-8)


def test_a_rate_limit_holds_on_the_parquet_signals(tmp_path):
    pb, model = problem(120, "reference")
    text = f"""
[run]
trials = 4
[plant]
fmu = "lti"
ilc_enters = "reference"
[reference]
samples = 120
kind = "point_to_point"
positions = [0.0, 1.0, 0.0]
start = 1.0
move_time = 3.0
dwell = 2.0
[model]
kind = "tf"
num = [0.09516]
den = [1.0, -0.9048]
[learner]
kind = "constrained"
q = 1.0
s = 0.01
du_max = 0.02
u_max = 1.2
[log]
rerun = false
plot = false
"""
    path = tmp_path / "rate.toml"
    path.write_text(text)
    result = run_recipe(load_recipe(path), output=tmp_path / "out")
    s = _trials(tmp_path / "out")
    for k in range(4):
        d = s[s.trial == k]
        u, r = d["u[0]"].to_numpy(), d["r[0]"].to_numpy()
        assert np.max(np.abs(np.diff(u))) <= 0.02 and np.max(r + u) <= 1.2, k
    assert np.max(np.abs(np.diff(s[s.trial == 3]["u[0]"]))) == pytest.approx(0.02, rel=1e-5)   # it is active
    e = [m["e_rms"] for m in result.metrics]
    assert np.all(np.diff(e) < 0)
    # metrics.parquet, read back: per trial the plant input's peak (r + u: it enters the reference), its
    # margin to u_max (no u_min: the nearer bound is u_max) and the ILC signal's peak step, against the
    # trial files, exactly (the same float64 arithmetic on the same numbers)
    metrics = pd.read_parquet(tmp_path / "out" / "metrics.parquet")
    for k in range(4):
        d, row = s[s.trial == k], metrics[metrics.trial == k].iloc[0]
        p, u = d["r[0]"].to_numpy() + d["u[0]"].to_numpy(), d["u[0]"].to_numpy()
        assert (row["u_peak[0]"], row["u_margin[0]"], row["du_peak[0]"]) == \
            (np.max(np.abs(p)), np.min(1.2 - p), np.max(np.abs(np.diff(u)))), k
    assert metrics["u_margin[0]"].min() >= 0 and metrics["du_peak[0]"].iloc[-1] == pytest.approx(0.02, rel=1e-5)


BAD = [
    ("u_min = 2.0\nu_max = 1.0", "infeasible bounds: u_min = 2 > u_max = 1"),
    ("r = 0.0\ns = 0.0", "r and s are both 0"),
    ("u_max = 0.5", "past u_max = 0.5"),               # trial 0's plant input r already passes it
    ("y_min = 0.5", "y_min = 0.5"),                    # the delayed model's output is 0 at sample 0
]


def _lti_text(learner, model=True):
    return f"""
[plant]
fmu = "lti"
ilc_enters = "reference"
[reference]
samples = 50
kind = "point_to_point"
positions = [0.0, 1.0, 0.0]
start = 0.5
move_time = 1.5
dwell = 1.0
{'[model]' + chr(10) + 'kind = "tf"' + chr(10) + 'num = [0.09516]' + chr(10) + 'den = [1.0, -0.9048]' if model else ''}
[learner]
{learner}
"""


@pytest.mark.parametrize("keys, message", BAD + [(None, "y_min/y_max bound the predicted output")])
def test_bad_bounds_are_one_line_errors_before_trial_0(tmp_path, keys, message):
    text = _lti_text('kind = "constrained"\n' + (keys or "y_max = 2.0"), model=keys is not None)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    result = subprocess.run([sys.executable, "-m", "cosim", "run", str(path), "--output", str(tmp_path / "o")],
                            capture_output=True, text=True)
    assert result.returncode == 2, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and message in result.stderr, result.stderr
    assert "bad.toml" in result.stderr and not (tmp_path / "o" / "trials").exists()


def test_analyze_reports_the_unconstrained_limit(tmp_path):
    from cosim.analysis import analyze_recipe
    from cosim.recipe import parse_recipe

    text = _lti_text('kind = "constrained"\nq = 1.0\nr = 0.001\ns = 0.01\nu_max = 5.0')
    quad = parse_recipe(_lti_text('kind = "quadratic"\nw_e = 1.0\nrho = 0.001\nlam = 0.01'), tmp_path / "q.toml")
    ours = analyze_recipe(parse_recipe(text, tmp_path / "c.toml"))["channels"][0]
    theirs = analyze_recipe(quad)["channels"][0]
    for mine, other in zip(ours, theirs):
        assert any("can only slow" in note for note in mine["notes"])
        for key in ("rho", "sigma", "asymptotic_rms"):
            assert mine[key] == pytest.approx(other[key], rel=1e-12), key


def test_resume_replays_the_qps_to_the_same_inputs(tmp_path):
    from cosim.recipe import parse_recipe

    text = _lti_text('kind = "constrained"\nq = 1.0\ns = 0.01\ndu_max = 0.05\nu_max = 1.1') + \
        "[log]\nrerun = false\nplot = false\n"
    recipe = parse_recipe(text, tmp_path / "c.toml")
    run_recipe(recipe, trials=6, output=tmp_path / "whole")
    run_recipe(recipe, trials=3, output=tmp_path / "cut")
    run_recipe(recipe, trials=6, output=tmp_path / "cut", resume=True)
    for name in ("trials", "metrics.parquet"):
        assert pd.read_parquet(tmp_path / "whole" / name).equals(pd.read_parquet(tmp_path / "cut" / name)), name
