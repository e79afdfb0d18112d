"""Estimate-based ILC (Wallén, Norrlöf & Gunnarsson 2009), cases A-D on the real two_mass FMU.

Every expected number comes from a python-control model built here from eqs. (34) and the PD
controller F (as tests/test_two_mass.py), not from cosim's own nominal model."""

from pathlib import Path

import control as ct
import numpy as np
import pandas as pd
import pytest
from scipy.linalg import toeplitz

from cosim.errors import RecipeError
from cosim.loop import run_recipe
from cosim.recipe import load_recipe

RECIPES = Path(__file__).resolve().parent.parent / "recipes"

from oracles import T_yz, Ts, k
from oracles import two_mass_closed_loop as closed_loop


def run(tmp_path_factory, recipe: str, name: str, replace: dict | None = None, trials: int | None = None):
    text = (RECIPES / recipe).read_text()
    for old, new in (replace or {}).items():
        assert old in text, old
        text = text.replace(old, new)
    folder = tmp_path_factory.mktemp(name)
    path = folder / f"{name}.toml"
    path.write_text(text)
    result = run_recipe(load_recipe(path), output=folder / "out", trials=trials)
    assert result.status == "completed", result.message
    trials_df = pd.read_parquet(folder / "out" / "trials")
    return result.metrics, trials_df


def markov(system, n):
    """g(0..n-1): the response to a unit pulse (control's impulse_response has area 1, not height 1)."""
    pulse = np.zeros(n)
    pulse[0] = 1.0
    return ct.forced_response(system, T=np.arange(n) * Ts, U=pulse).outputs


def rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    out = {c: run(tmp_path_factory, f"two_mass_case_{c.lower()}.toml", c) for c in "ABCD"}
    out["B_k450"] = run(tmp_path_factory, "two_mass_case_b.toml", "B_k450",
                        {"kappa = 1.0\n": "kappa = 1.0\nnominal = { k = 450.0 }\n"})
    return out


def last_trial(trials_df):
    last = trials_df[trials_df.trial == trials_df.trial.max()]
    return last.time.to_numpy(), last["r[0]"].to_numpy(), last["z[0]"].to_numpy()


def test_case_a_leaves_one_minus_T_yz_on_the_arm(cases):
    """Table I, row A: e_inf = (1 - T_yz^0) r, y sampled, z the continuous response to it."""
    metrics, trials_df = cases["A"]
    assert len(metrics) == 10
    assert metrics[-1]["e_rms"] < 1e-9 * metrics[0]["e_rms"]        # r - y learned away
    t, r, z = last_trial(trials_df)
    predicted = r - ct.forced_response(T_yz(), T=t, U=r).outputs   # y = r, linearly interpolated
    assert abs(metrics[-1]["z_rms"] - rms(predicted)) <= 0.02 * rms(predicted)
    assert rms((r - z) - predicted) <= 0.02 * rms(predicted)
    assert metrics[-1]["z_rms"] > 0.05 * metrics[0]["z_rms"]       # the arm error stays


def test_cases_c_and_d_drive_the_arm_error_to_zero(cases):
    a = cases["A"][0][-1]["z_rms"]
    for case in "CD":
        metrics = cases[case][0]
        assert metrics[-1]["z_rms"] < 0.01 * a, case
        assert metrics[-1]["z_rms"] < 1e-9, case                   # exact model, no noise: to rounding


def test_case_b_beats_case_a_and_degrades_with_a_stiffness_error(cases):
    a = cases["A"][0][-1]["z_rms"]
    exact = cases["B"][0][-1]["z_rms"]
    wrong, trials_df = cases["B_k450"]
    assert exact < 0.01 * a                                        # only the hold of T_yz is left
    assert wrong[-1]["z_rms"] > 10 * exact
    assert wrong[-1]["z_rms"] < 0.2 * a                            # still far better than case A
    # Table I, row B: e_inf = (1 - T_yz^0 T_yz^-1) r with the nominal k = 450
    t, r, z = last_trial(trials_df)
    ratio = ct.minreal(T_yz(500.0) / T_yz(450.0), verbose=False)
    predicted = r - ct.forced_response(ratio, T=t, U=r).outputs
    assert abs(wrong[-1]["z_rms"] - rms(predicted)) <= 0.05 * rms(predicted)
    assert rms((r - z) - predicted) <= 0.05 * rms(predicted)


def test_lemma_1_spectral_radius_predicts_convergence_to_u_inf_of_lemma_3(tmp_path_factory):
    """Case A with L = 0.5 T_uy^-1: H = I - L T_uy^0 from lifted matrices (T_uy^0 from the model
    here, L the learner's operator applied to unit vectors), rho(H) < 1, u_k -> u_inf (eq. 27)."""
    from cosim.learners import Problem
    from cosim.learners.estimate import Estimate

    metrics, trials_df = run(tmp_path_factory, "two_mass_case_a.toml", "lemma1", {"kappa = 1.0": "kappa = 0.5"})
    n = trials_df[trials_df.trial == 0].shape[0]
    g = markov(closed_loop()[0, 0], n)
    T0 = toeplitz(g, np.zeros(n))                                # T_uy^0 = T_ry^0, lower triangular
    assert g[0] == 0 and g[1] != 0                               # one sample of delay
    learner = Estimate(Problem(reference=np.zeros((n, 1)), time=np.arange(n) * Ts, step=Ts),
                       Estimate.Params(case="A", kappa=0.5))
    L = np.column_stack([learner.L(col[:, None])[:, 0] for col in np.eye(n)])   # column j: L e_j
    H = np.eye(n) - L @ T0
    # the last sample of u reaches no output within the trial: an eigenvalue 1 the ILC cannot move.
    # On the samples that do (u(0..N-2) -> y(1..N-1)) the system is closed and Lemma 1 applies.
    assert np.allclose(H[:-1, -1], 0.0) and H[-1, -1] == pytest.approx(1.0)
    R = slice(0, n - 1)
    rho = np.max(np.abs(np.linalg.eigvals(H[R, R])))
    assert rho < 1
    assert rho == pytest.approx(0.5, abs=1e-6)
    r = trials_df[trials_df.trial == 0]["r[0]"].to_numpy()
    H_r = L @ (np.eye(n) - T0)                                   # Q = I, F_r = F_u = 0, F_y = I
    u_inf = np.linalg.solve(np.eye(n - 1) - H[R, R], (H_r @ r)[R])
    dist = [np.linalg.norm(trials_df[trials_df.trial == j]["u[0]"].to_numpy()[R] - u_inf) for j in range(10)]
    dist = np.array(dist) / np.linalg.norm(u_inf)
    assert dist[0] == pytest.approx(1.0)                          # u_0 = 0
    assert np.allclose(dist, rho ** np.arange(10), rtol=1e-3, atol=1e-8)   # ||u_k - u_inf|| = rho^k ||u_inf||
    # the arm error of trial 9 is that of u_9 = u_inf + H^9 (u_0 - u_inf), on its way to e_inf (eq. 28)
    T_uz0 = closed_loop()[1, 0]
    t = np.arange(n) * Ts
    u_9 = u_inf - np.linalg.matrix_power(H[R, R], 9) @ u_inf
    e_9 = r - ct.forced_response(T_uz0, T=t, U=r + np.append(u_9, 0.0)).outputs
    e_inf = r - ct.forced_response(T_uz0, T=t, U=r + np.append(u_inf, 0.0)).outputs
    assert metrics[-1]["z_rms"] == pytest.approx(rms(e_9), rel=1e-4)
    assert abs(metrics[-1]["z_rms"] - rms(e_inf)) < 0.05 * rms(e_inf)


def test_nominal_closed_loop_equals_the_feedback_model():
    """cosim.models.two_mass_closed_loop against python-control's feedback of the same equations."""
    from cosim.models import two_mass_closed_loop

    model = two_mass_closed_loop()
    expected = closed_loop()
    n = 400
    for i, siso in ((0, model.T_uy), (1, model.T_uz)):
        g = markov(expected[i, 0], n)
        assert np.max(np.abs(siso.markov(n) - g)) <= 1e-9 * np.max(np.abs(g))
    stiff = two_mass_closed_loop({"k": 450.0})
    assert not np.allclose(stiff.T_uz.markov(n), model.T_uz.markov(n))


def test_observer_estimate_equals_the_arm_angle_on_an_exact_model(cases):
    from cosim.learners import Problem
    from cosim.learners.estimate import Estimate
    from cosim.plant import open_plant

    rng = np.random.default_rng(7)
    u = np.cumsum(rng.standard_normal(1500)) * 1e-3
    with open_plant("two_mass") as plant:
        trial = plant.run_trial(u)
    for observer in ("kalman", "poles"):
        learner = Estimate(Problem(reference=u[:, None], time=trial.time, step=Ts),
                           Estimate.Params(case="C", observer=observer))
        z = trial.controlled[:, 0]
        assert np.max(np.abs(learner.estimate(trial) - z)) <= 1e-9 * np.max(np.abs(z)), observer


def test_unknown_nominal_parameter_is_refused_with_a_hint(tmp_path):
    text = (RECIPES / "two_mass_case_b.toml").read_text()
    text = text.replace("kappa = 1.0\n", "kappa = 1.0\nnominal = { kk = 1.0 }\n")
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(RecipeError, match=r"unknown two_mass parameter 'kk' \(did you mean 'k'\?\)"):
        run_recipe(load_recipe(path), output=tmp_path / "out")
