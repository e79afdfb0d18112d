"""`cosim analyze` of the estimate-based learner (Wallén et al., cases A-D) on the real two_mass FMU.

The analysis builds H = Q(I - L M), M the map from u to zhat, from the FMU's impulse responses of the
signals the estimate reads and the learner's own estimate of them, and takes the input directions a
zero of M outside the unit circle blocks out (they keep their value, as the delay's samples do).
Here, at N = 301, the reference is the dense H probed column by column through the learner's own
update on synthetic trials (the unexcited trial plus each impulse response times a unit input):
the structured rho and sigma must equal its dense eigenvalues and singular values to the sum of
their stated bounds.  Then each bundled case recipe's verdict is set against what its run does."""

from pathlib import Path

import numpy as np
import pytest

from cosim import lifted
from cosim.analysis import analyze_estimate, analyze_recipe, blocked_directions, trial_signal, with_signals
from cosim.loop import prepare, run_recipe
from cosim.recipe import parse_recipe

RECIPES = Path(__file__).resolve().parent.parent / "recipes"


def recipe(case: str, tmp_path, duration: float | None = None, trials: int | None = None):
    text = (RECIPES / f"two_mass_case_{case.lower()}.toml").read_text()
    if duration is not None:
        text = text.replace("duration = 2.0", f"duration = {duration}")
        text = text.replace("dwell = 0.4", "dwell = 0.01").replace("move_time = 0.6", "move_time = 0.1")
        text = text.replace("start = 0.1", "start = 0.02")
    if trials is not None:
        text = text.replace("trials = 10", f"trials = {trials}")
    text += "\n[log]\nrerun = false\nplot = false\n"
    return parse_recipe(text, tmp_path / f"case_{case}.toml")


def dense_reference(learner, plant, base, zero_trial, amplitude, m):
    """H (m x m) from the learner's update: column j is update(e_j) - update(0) on the zero-input trial
    with every signal the estimate reads moved by its impulse response shifted to sample j."""
    n = base.shape[0]
    excited = np.array(base)
    excited[1, 0] += amplitude
    base_trial, excited_trial = plant.run_trial(base), plant.run_trial(excited)
    responses = {}
    for s in learner.estimate_inputs():
        g = np.zeros(n)
        g[:n - 1] = ((trial_signal(excited_trial, s) - trial_signal(base_trial, s)) / amplitude)[1:]
        responses[s] = g
    zero = np.zeros((n, 1))
    offset = learner.update(0, zero, zero, zero_trial)[:, 0]
    H = np.empty((m, m))
    for j in range(m):
        u = zero.copy()
        u[j, 0] = 1.0
        moved = {s: trial_signal(zero_trial, s) + np.concatenate([np.zeros(j), g[:n - j]]) for s, g in responses.items()}
        H[:, j] = (learner.update(0, u, zero, with_signals(zero_trial, moved)) - offset[:, None])[:m, 0]
    return H, learner.estimate_from(responses)


@pytest.mark.parametrize("case", "ABCD")
def test_structured_rho_and_sigma_equal_the_dense_ones_from_the_update(case, tmp_path):
    prepared = prepare(recipe(case, tmp_path, duration=0.3))
    plant, learner, r = prepared.plant, prepared.learner, prepared.reference
    try:
        n = r.shape[0]
        w = np.linspace(np.pi / 512, np.pi, 512)
        base = np.tile(r[0], (n, 1))
        zero_trial, base_trial = plant.run_trial(r), plant.run_trial(base)
        amplitude = 1e-3 * float(np.max(np.abs(r)))
        entries = analyze_estimate(learner, plant, base, base_trial, zero_trial, amplitude, 0, 1, w, 512,
                                   dense_limit=0)
        H, m_zhat = dense_reference(learner, plant, base, zero_trial, amplitude, n - 1)
    finally:
        plant.close()
    entry = entries[0]                        # against the plant
    assert entry["samples"] == n - 1 and "structured products" in " ".join(entry["notes"])
    from cosim.filters import _polynomials

    zeros = np.roots(_polynomials(learner.nominal_estimate())[0])
    blocked = blocked_directions(lifted.dense_map(H), m_zhat[1:], zeros[np.abs(zeros) > 1])
    assert (blocked is None) == (case == "A"), case      # T_uy has no zero outside the unit circle, T_uz one
    deflation = 0.0
    if blocked is not None:
        V, deflation, _ = blocked
        P = np.eye(n - 1) - V @ V.T
        H = P @ H @ P
    sigma_dense = float(np.linalg.norm(H, 2))
    rho_dense = float(np.max(np.abs(np.linalg.eigvals(H))))
    dense_bound = lifted.roundoff(n - 1, sigma_dense) + deflation
    sigma = entry["criteria"]["sigma"]
    assert "Lanczos" in sigma["method"]
    assert abs(sigma["value"] - sigma_dense) <= sigma["bound"] + dense_bound, (sigma, sigma_dense)
    rho = entry["criteria"]["rho"]
    if rho["value"] is not None and np.isfinite(rho["bound"]):
        assert abs(rho["value"] - rho_dense) <= rho["bound"] + dense_bound, (rho, rho_dense)
    assert rho.get("upper", np.inf) >= rho_dense - dense_bound


@pytest.mark.parametrize("case", "ABCD")
def test_the_nominal_map_u_to_zhat_is_the_learners_estimate_of_the_nominal_loop(case, tmp_path):
    """nominal_estimate (a state-space composite) has the Markov parameters estimate_from gives of the
    nominal loop's y, z, ū, z'': the two ways of forming M agree to rounding."""
    learner = prepare(recipe(case, tmp_path, duration=0.3)).learner
    n = 301
    signals = {s: learner.model.siso(learner.nominal_output(s)).markov(n) for s in learner.estimate_inputs()}
    m = learner.nominal_estimate().markov(n)
    assert np.max(np.abs(learner.estimate_from(signals) - m)) <= 4 * n * lifted.EPS * np.max(np.abs(m))


#: the analysis' verdict of each bundled case recipe (N = 2001) and what its run then shows
VERDICTS = {"A": "converges monotonically", "B": "undetermined", "C": "converges monotonically",
            "D": "converges monotonically"}


@pytest.mark.parametrize("case", "ABCD")
def test_each_bundled_case_recipes_verdict_is_what_its_run_does(case, tmp_path):
    rec = recipe(case, tmp_path, trials=4)
    report = analyze_recipe(rec)
    plant_entry, model_entry = report["channels"][0]
    for entry in (plant_entry, model_entry):
        assert entry["verdict"] == VERDICTS[case], (case, entry["verdict"], entry["because"])
    run = run_recipe(rec, output=tmp_path / "out")
    assert run.status == "completed" and run.verdict.verdict == "converging", (run.status, run.verdict)
    z = np.array([row["z_rms"] for row in run.metrics])
    if VERDICTS[case] == "converges monotonically":
        # sigma < 1e-7: u is at its limit after one update, so the run's controlled error is the predicted
        # one from iteration 1 on, to the fixed point's solve (GMRES, residual 1e-10 ||b||, I - H within
        # sigma of I) and the trials' rounding
        predicted = plant_entry["asymptotic_controlled_rms"]
        assert plant_entry["sigma"] + plant_entry["criteria"]["sigma"]["bound"] < 1e-2
        assert np.all(np.abs(z[1:] - predicted) <= 1e-9 * z[0] + 1e-12), (z, predicted)
    else:
        # case B: sigma > 1 from the trial's end (a zero of M the inverse of T_uz does not cancel), rho not
        # determined, the N -> infinity frequency condition 0.999, within its bound of 1 against the plant:
        # the run neither diverges nor learns geometrically fast
        assert plant_entry["criteria"]["sigma"]["status"] == "not met"
        assert abs(plant_entry["frequency"] - 0.999) < 1e-3
        assert z[-1] < 1e-4 * z[0] and 0.5 < z[-1] / z[-2] < 2.0, z


def test_a_model_error_the_run_diverges_on_is_never_called_convergent(tmp_path):
    """Case C with the nominal k 10 % low and the accelerometer trusted (sigma_acc = 0.01): the learner's
    docstring's max |1 - L T_u,zhat| = 6.3; the run diverges.  Against the plant the analysis may not say
    it converges (M has no zero outside the unit circle there to deflate: the Newton refinement of the
    nominal one must fail cleanly, not overflow into the criteria)."""
    text = (RECIPES / "two_mass_case_c.toml").read_text().replace("sigma_acc = 10.0 ", "sigma_acc = 0.01 ")
    text = text.replace("kappa = 1.0", "kappa = 1.0\nnominal = { k = 450.0 }")
    text += "\n[log]\nrerun = false\nplot = false\n"
    rec = parse_recipe(text, tmp_path / "c_k450.toml")
    plant_entry = analyze_recipe(rec)["channels"][0][0]
    assert abs(plant_entry["frequency"] - 6.32) < 0.01 and plant_entry["criteria"]["frequency"]["status"] == "not met"
    assert plant_entry["criteria"]["sigma"]["status"] == "not met"
    assert "converge" not in plant_entry["verdict"] or plant_entry["verdict"].startswith("does not"), plant_entry
    run = run_recipe(rec, output=tmp_path / "out")
    assert run.verdict.verdict == "diverged"
