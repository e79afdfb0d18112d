"""The learner's model as an FMU (issue 16): H v and H' w of [model] kind = "fmu" and of linear models,
the gradient and Gauss-Newton learners, and basis-function ILC with its [evaluate] trial.

Every number is checked against an independent computation: the lifted updates of noilc and
quadratic (H = T on lti), dense Toeplitz products, central differences at two step sizes, the
least-squares parameters of a dense lifted model, and the two-mass joint's physics."""

import json
from pathlib import Path

import control
import numpy as np
import pytest
from scipy.linalg import toeplitz

from cosim.fmu.build import load_table
from cosim.fmu_model import FmuModel, dot_test
from cosim.learners import Problem, learner_class
from cosim.loop import prepare, run_recipe
from cosim.models import NominalModel, SisoModel
from cosim.recipe import parse_recipe

RECIPES = Path(__file__).resolve().parent.parent / "recipes"

LTI = """
[plant]
fmu = "lti"
ilc_enters = "input"
[reference]
samples = 300
kind = "point_to_point"
positions = [0.0, 1.0, 0.0]
start = 2.0
move_time = 10.0
dwell = 6.0
"""
EXACT_FMU = '[model]\nkind = "fmu"\nfmu = "lti"\n'
EXAMPLE_1_TF = '[model]\nkind = "tf"\nnum = [0.09516]\nden = [1, -0.9048]\n'   # the lti FMU's defaults


def prepared(tmp_path, text, name="r"):
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return prepare(parse_recipe(text, path))


def close(p):
    model = p.problem.model
    if hasattr(model, "close"):
        model.close()
    p.plant.close()


def random_pair(n, c=1, seed=1):
    rng = np.random.default_rng(seed)
    return 0.1 * rng.standard_normal((n, c)), np.cumsum(rng.standard_normal((n, c)), axis=0) / 10


# --- H v and H' w --------------------------------------------------------------------------------


def test_linear_model_products_are_T_and_its_transpose():
    a = SisoModel.from_control(control.tf([0.1, 0.02], [1, -1.5, 0.7], 1.0))
    b = SisoModel.from_control(control.tf([0.3], [1, -0.5], 1.0))
    model = NominalModel((a, b))
    n = 40
    v, w = random_pair(n, 2, seed=4)
    Ta, Tb = toeplitz(a.markov(n), np.zeros(n)), toeplitz(b.markov(n), np.zeros(n))
    hv, htw = model.jvp(v), model.vjp(w)
    assert np.max(np.abs(hv - np.column_stack([Ta @ v[:, 0], Tb @ v[:, 1]]))) <= 1e-12 * np.max(np.abs(hv))
    assert np.max(np.abs(htw - np.column_stack([Ta.T @ w[:, 0], Tb.T @ w[:, 1]]))) <= 1e-12 * np.max(np.abs(htw))
    assert dot_test(model, v) < 1e-12


def test_exact_fmu_model_is_the_lifted_T(tmp_path):
    gn = prepared(tmp_path, LTI + EXACT_FMU + '[learner]\nkind = "gradient"\n', "g")
    lin = prepared(tmp_path, LTI + EXAMPLE_1_TF + '[learner]\nkind = "gradient"\n', "l")
    try:
        model = gn.problem.model
        assert isinstance(model, FmuModel)
        model.linearize(np.zeros((300, 1)))
        T = toeplitz(lin.problem.model[0].markov(300), np.zeros(300))
        # the model FMU's differences: rounding of outputs ~1 over fd_step 1e-6
        assert np.max(np.abs(model.lifted() - T)) <= 1e-9
        for seed in range(3):
            assert dot_test(model, np.zeros((300, 1)), seed=seed) < 1e-6
    finally:
        close(gn)
        close(lin)


ROBOT_SMALL = """[reference]
samples = {n}
kind = "movel"
start_point = [1.3, 0.1, 0.66]
points = {points}
speed = {speed}
zone = {zone}
accel_time = {accel}
start = 0.1
"""


def robot_recipe(name: str, n: int, points: str, speed=1.5, zone=0.05, accel=0.15) -> str:
    """A shipped robot recipe with a shorter move of N samples in place of its [reference]."""
    text = (RECIPES / name).read_text()
    a, b = text.index("[reference]"), text.index("[model]")
    return text[:a] + ROBOT_SMALL.format(n=n, points=points, speed=speed, zone=zone, accel=accel) + "\n" + text[b:]


def test_directional_product_agrees_with_central_differences_at_two_steps(tmp_path):
    text = robot_recipe("robot_joints_gauss_newton.toml", 80, "[[0.0, 0.05, 0.03]]", speed=1.0, zone=0.01,
                        accel=0.05)
    p = prepared(tmp_path, text.replace('columns = "forward"', 'columns = "central"'))
    try:
        model = p.problem.model
        rng = np.random.default_rng(3)
        u = 0.01 * np.cumsum(rng.standard_normal((80, 3)), axis=0) / 9
        v = np.cumsum(rng.standard_normal((80, 3)), axis=0) / 9
        model.linearize(u)
        hv = model.jvp(v)

        def central(h):
            step = h * max(1.0, np.max(np.abs(model.offset + u))) / np.max(np.abs(v))
            return (model.output(u + step * v) - model.output(u - step * v)) / (2 * step)

        errors = [np.linalg.norm(central(h) - hv) / np.linalg.norm(hv) for h in (1e-4, 1e-5)]
        # a central difference's error is O(h^2): 100x smaller for a 10x smaller step, converging on H v
        assert errors[0] < 1e-6
        assert errors[1] < errors[0] / 30
        for seed in range(3):
            assert dot_test(model, u, seed=seed) < 1e-6
        # the columns from saved FMU states are the columns of whole trials (to the differences' rounding)
        J = model.lifted()
        snapshots = model._snapshot_stepper
        model._snapshot_stepper, model._J = (lambda: None), None
        try:
            assert np.max(np.abs(model.lifted() - J)) <= 1e-8 * np.max(np.abs(J))
        finally:
            model._snapshot_stepper = snapshots
    finally:
        close(p)


# --- the learners on an exact model equal the lifted laws -----------------------------------------


@pytest.mark.parametrize("model_table", [EXACT_FMU, EXAMPLE_1_TF], ids=["fmu", "tf"])
def test_gradient_and_gauss_newton_with_an_exact_model_are_the_lifted_laws(tmp_path, model_table):
    u, e = random_pair(300)
    cases = [
        ('kind = "gauss_newton"\nw_e = 2.0\nrho = 0.05\ntol = 1e-13\nmaxiter = 2000',
         'kind = "noilc"\nq = 2.0\nr = 0.05'),
        ('kind = "gauss_newton"\nw_e = 1.0\nrho = 0.1\nw_u = 0.01\ntol = 1e-13\nmaxiter = 2000',
         'kind = "quadratic"\nrho = 0.01\nlam = 0.1\nw_e = 1.0'),
    ]
    for mine, lifted in cases:
        a = prepared(tmp_path, LTI + model_table + f"[learner]\n{mine}\n", "a")
        b = prepared(tmp_path, LTI + EXAMPLE_1_TF + f"[learner]\n{lifted}\n", "b")
        try:
            ours, theirs = a.learner.update(0, u, e, None), b.learner.update(0, u, e, None)
            assert np.max(np.abs(ours - theirs)) <= 1e-8 * np.max(np.abs(theirs - u)), (mine, lifted)
        finally:
            close(a)
            close(b)
    g = prepared(tmp_path, LTI + model_table + '[learner]\nkind = "gradient"\nbeta = 0.7\n', "g")
    q = prepared(tmp_path, LTI + EXAMPLE_1_TF + '[learner]\nkind = "quadratic"\n', "q")
    try:
        T = q.learner.T[0]
        expected = u + 0.7 * (T.T @ e)
        assert np.max(np.abs(g.learner.update(0, u, e, None) - expected)) <= 1e-8 * np.max(np.abs(expected - u))
    finally:
        close(g)
        close(q)


def test_gauss_newton_beats_design_2_on_a_fast_robot_move(tmp_path):
    """A reduced move (N = 200, 3 channels) of the shipped robot recipes: the perturbed-FMU Gauss-Newton
    error falls monotonically and reaches 1 % of trial 0's in fewer trials than design 2's inverse."""
    points = "[[0.0, 0.2, 0.1], [-0.1, 0.25, -0.05]]"
    runs = {}
    for name in ("robot_joints_gauss_newton.toml", "robot_joints_design2_fast.toml"):
        text = robot_recipe(name, 200, points)
        path = tmp_path / name
        path.write_text(text)
        result = run_recipe(parse_recipe(text, path), trials=4, store=False)
        e = np.array([m["e_rms"] for m in result.metrics])
        runs[name] = e / e[0]
    gn, d2 = runs["robot_joints_gauss_newton.toml"], runs["robot_joints_design2_fast.toml"]
    assert np.all(np.diff(gn) < 0), gn
    reached = {k: int(np.argmax(v <= 0.01)) if np.any(v <= 0.01) else len(v) for k, v in runs.items()}
    assert reached["robot_joints_gauss_newton.toml"] < reached["robot_joints_design2_fast.toml"], runs
    assert gn[-1] < d2[-1]


# --- basis-function ILC ---------------------------------------------------------------------------


def test_basis_update_is_the_projected_least_squares_step():
    """With an exact linear model and rho = 0, one update gives theta = argmin ||e_0 - T Psi theta||."""
    from cosim.learners.basis import basis_matrix

    model = SisoModel.from_control(control.tf([0.02, 0.01], [1, -1.6, 0.65], 1e-3))
    n, h = 1500, 1e-3
    t = np.arange(n) * h
    r = (np.clip(t - 0.1, 0, None) ** 3 * np.exp(-4 * t))[:, None]
    problem = Problem(reference=r, time=t, step=h, model=NominalModel((model,)))
    cls = learner_class("basis")
    learner = cls(problem, cls.Params(derivatives=("velocity", "acceleration"), fir=1, rho=0.0))
    e0 = r[:, 0] - model.apply(r[:, 0])
    learner.update(0, learner.initial_input(), e0[:, None], None)
    psi, _ = basis_matrix(r[:, 0], h, ("velocity", "acceleration"), 1)
    T = toeplitz(model.markov(n), np.zeros(n))
    expected = np.linalg.lstsq(T @ psi, e0, rcond=None)[0]
    assert np.max(np.abs(learner.theta - expected)) <= 1e-8 * np.max(np.abs(expected))


def run_stored(tmp_path, text: str, name: str) -> dict:
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    result = run_recipe(parse_recipe(text, path), output=tmp_path / name)
    assert result.status == "completed", result.message
    return json.loads((tmp_path / name / "summary.json").read_text())


def test_basis_on_two_mass_carries_over_to_a_new_move(tmp_path):
    text = (RECIPES / "two_mass_basis.toml").read_text()
    summary = run_stored(tmp_path, text, "basis")
    ev = summary["evaluation"]
    assert ev["samples"] == 7001
    assert 5 * ev["e_rms"] <= ev["e_rms_without"]
    assert ev["e_rms"] < ev["e_rms_reused"]
    # the plain ILC signal of the training reference (heuristic ILC, recipes/two_mass_heuristic.toml's
    # learner, converged on the same move) replayed on the new one does worse than the learned basis
    heuristic = (RECIPES / "two_mass_heuristic.toml").read_text()
    plain_learner = heuristic[heuristic.index("[learner]"):]
    plain = text[:text.index("[model]")] + plain_learner + text[text.index("[evaluate]"):]
    plain = plain.replace("trials = 4", "trials = 12")
    plain_summary = run_stored(tmp_path, plain, "plain")
    assert plain_summary["metrics"][-1]["e_rms"] < 0.2 * plain_summary["metrics"][0]["e_rms"]   # it did learn
    assert ev["e_rms"] < plain_summary["evaluation"]["e_rms_reused"]
    # theta against the physics: the ideal feedforward is u = (C P)^-1 r, C = K_p + K_d s / (T_f s + 1) the PD,
    # P the joint of eqs. (34); expanded at s = 0, (C P)^-1 = f_m/K_p s + ((J_m + J_a)/K_p - K_d f_m/K_p^2) s^2 + ...
    start = {v.name: v.start for v in load_table("two_mass").variables}
    J_m, J_a, f_m, K_p, K_d = (start[k] for k in ("J_m", "J_a", "f_m", "K_p", "K_d"))
    theta = ev["theta"]
    velocity, acceleration = f_m / K_p, (J_m + J_a) / K_p - K_d * f_m / K_p**2
    assert abs(theta["velocity (channel 0)"] / velocity - 1) < 0.10, theta
    assert abs(theta["acceleration (channel 0)"] / acceleration - 1) < 0.10, theta


def test_basis_on_lpmsm_carries_over(tmp_path):
    text = (RECIPES / "lpmsm_basis.toml").read_text().replace("trials = 4", "trials = 2")
    ev = run_stored(tmp_path, text, "lpmsm")["evaluation"]
    assert 5 * ev["e_rms"] <= ev["e_rms_without"]
    assert ev["e_rms"] < ev["e_rms_reused"]


def test_analyze_reports_the_gradient_contraction_on_the_model(tmp_path):
    """cosim analyze of gradient ILC with an exact FMU model on lti: max |1 - beta s_i^2| over T's non-zero
    singular values, from an SVD of the Toeplitz matrix of the Example-1 model (0.09516 q^-1 / (1 - 0.9048 q^-1))."""
    from cosim.analysis import analyze_recipe

    text = LTI + EXACT_FMU + '[learner]\nkind = "gradient"\nbeta = 1.5\n'
    path = tmp_path / "g.toml"
    path.write_text(text)
    plant_entry, model_entry = analyze_recipe(parse_recipe(text, path))["channels"][0]
    T = toeplitz(0.09516 * 0.9048 ** np.arange(-1, 299) * (np.arange(300) > 0), np.zeros(300))
    s = np.linalg.svd(T, compute_uv=False)
    s = s[s > 1e-9 * s[0]]
    contraction = float(np.max(np.abs(1 - 1.5 * s**2)))
    note = next(n for n in model_entry["notes"] if n.startswith("contraction"))
    assert abs(float(note.rsplit("= ", 1)[1]) - contraction) <= 1e-5
    # on the reachable inputs I - beta T'T is symmetric: its 2-norm is the contraction
    assert abs(model_entry["sigma"] - contraction) <= 1e-6
    assert model_entry["verdict"] == plant_entry["verdict"] == "converges monotonically"


@pytest.mark.slow     # over 8 s on two cores; run with -m slow
def test_gradient_on_the_robot_falls_monotonically_below_its_step_bound(tmp_path):
    """Gradient ILC with the perturbed robot FMU as model: cosim analyze gives the model's contraction
    max |1 - beta s_i^2|; beta = 0.25 keeps it below 1 and the plant's error falls every trial."""
    from cosim.analysis import analyze_recipe

    text = robot_recipe("robot_joints_gauss_newton.toml", 150, "[[0.0, 0.12, 0.06], [-0.05, 0.15, -0.03]]")
    text = text[:text.index("[learner]")] + '[learner]\nkind = "gradient"\nbeta = 0.25\nrelinearize = 10\n'
    path = tmp_path / "gradient.toml"
    path.write_text(text)
    recipe = parse_recipe(text, path)
    model_entry = analyze_recipe(recipe)["channels"][0][1]
    assert model_entry["sigma"] < 1 and model_entry["verdict"] == "converges monotonically"
    e = np.array([m["e_rms"] for m in run_recipe(recipe, trials=5, store=False).metrics])
    assert np.all(np.diff(e) < 0) and e[-1] < 0.5 * e[0], e
