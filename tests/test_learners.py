"""The learner library and its analysis, against the papers' closed forms and independent numbers."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cosim.learners import Problem, learner_class, registered_learners
from cosim.loop import run_recipe
from cosim.models import NominalModel, SisoModel, TfSpec
from cosim.plant import open_plant
from cosim.recipe import load_recipe, parse_recipe

RECIPES = Path(__file__).resolve().parent.parent / "recipes"


def analyze(path):
    result = subprocess.run([sys.executable, "-m", "cosim", "analyze", str(path), "--json"], capture_output=True,
                            text=True)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)["channels"][0][0]


def example1_variant(tmp_path, **changes):
    text = (RECIPES / "norrlof_example1.toml").read_text()
    for key, value in changes.items():
        text = "\n".join(f"{key} = {value}" if line.split("=")[0].strip() == key else line
                         for line in text.splitlines())
    path = tmp_path / "variant.toml"
    path.write_text(text)
    return path


# --- Norrlöf & Gunnarsson, Example 1 -------------------------------------------------------------

@pytest.mark.parametrize("kappa", [1.0, 5.0])
def test_example1_spectral_radius_and_kappa_bounds(tmp_path, kappa):
    report = analyze(example1_variant(tmp_path, kappa=kappa))
    assert report["rho"] == pytest.approx(abs(1 - 0.09516 * kappa), abs=1e-9)
    assert report["kappa_stable"] == pytest.approx(2 / 0.09516, rel=1e-9)       # 0 < kappa < 21.0
    # condition (11): |1 - kappa T(e^{iw}) e^{iw}| < 1 for all w  <=>  kappa < 2 (1 - 0.9048)/0.09516 at w = 0
    assert report["kappa_monotone"] == pytest.approx(2 * (1 - 0.9048) / 0.09516, rel=1e-3)
    expected = "converges monotonically" if kappa == 1.0 else "converges, with transient growth"
    assert report["verdict"].startswith(expected)


def test_example1_without_the_delay_never_converges():
    report = analyze(RECIPES / "norrlof_example1_no_delay.toml")
    assert report["rho"] == pytest.approx(1.0, abs=1e-12)
    assert report["kappa_stable"] == 0.0 and report["verdict"].startswith("does not converge")


def test_analyze_flags_a_gain_past_theorem_1(tmp_path):
    report = analyze(example1_variant(tmp_path, kappa=25.0))
    assert report["rho"] == pytest.approx(abs(1 - 0.09516 * 25), abs=1e-9) and report["verdict"] == "diverges"


# --- Algorithm 3 --------------------------------------------------------------------------------

def small_problem(n=6):
    model = SisoModel.from_control(__import__("control").tf([0.1], [1, -0.9], 1.0))
    r = np.linspace(0, 1, n)[:, None]
    return Problem(reference=r, time=np.arange(n, dtype=float), step=1.0, model=NominalModel((model,)))


def test_algorithm_3_matrices_are_eqs_18_and_19():
    problem = small_problem()
    learner = learner_class("quadratic")(problem, learner_class("quadratic").Params(rho=0.01, lam=0.1))
    Q, L = learner.lifted_operators(0)
    g = np.r_[0.0, 0.1 * 0.9 ** np.arange(5)]
    T = np.array([[g[i - j] if i >= j else 0.0 for j in range(6)] for i in range(6)])
    inner = 0.1 * np.eye(6) + T.T @ T
    assert np.allclose(Q, np.linalg.inv(0.01 * np.eye(6) + inner) @ inner, atol=1e-13)
    assert np.allclose(L, np.linalg.inv(inner) @ T.T, atol=1e-13)
    # and update() is Q (u + L e)
    u, e = np.random.default_rng(0).standard_normal((2, 6, 1))
    assert np.allclose(learner.update(0, u, e)[:, 0], Q @ (u[:, 0] + L @ e[:, 0]), atol=1e-12)


def _lti_recipe(tmp_path, learner_lines, trials=10, model=True):
    text = f"""
[run]
trials = {trials}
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
{'[model]' if model else ''}
{'kind = "tf"' if model else ''}
{'num = [0.09516]' if model else ''}
{'den = [1.0, -0.9048]' if model else ''}
[learner]
{learner_lines}
[log]
rerun = false
plot = false
"""
    path = tmp_path / "recipe.toml"
    path.write_text(text)
    return parse_recipe(text, path)


def test_algorithm_3_with_an_exact_model_never_increases_the_error(tmp_path):
    recipe = _lti_recipe(tmp_path, 'kind = "quadratic"\nrho = 0.01\nlam = 0.1')
    e = [m["e_rms"] for m in run_recipe(recipe, output=tmp_path / "out").metrics]
    assert np.all(np.diff(e) <= 1e-15) and e[-1] < 0.1 * e[0]


# --- every learner, on the lti FMU with an exact model -------------------------------------------

DESIGNS = {
    "heuristic": 'kind = "heuristic"\nkappa = 1.0\ndelta = 1',
    "inverse": 'kind = "inverse"\nh_b = 0.2\nq_cutoff = 0.5',
    "quadratic": 'kind = "quadratic"\nrho = 0.001\nlam = 0.01',
    "noilc": 'kind = "noilc"\nq = 1.0\nr = 0.01',
    "fnoilc": 'kind = "fnoilc"\nq = 1.0\nr = 0.01',
    "forgetting": 'kind = "forgetting"\nalpha = 0.01\nvariant = "update"',
    "decreasing_gain": 'kind = "decreasing_gain"\nkappa = 0.9',
    "filtered": 'kind = "filtered"\nq_cutoff = 0.5\nq_order = 5',
    "gradient": 'kind = "gradient"\nbeta = 1.0',
    "gauss_newton": 'kind = "gauss_newton"\nrho = 0.01\ntol = 1e-12\nmaxiter = 1000',
    "basis": 'kind = "basis"\nderivatives = ["velocity", "acceleration"]',
    "constrained": 'kind = "constrained"\nq = 1.0\nr = 0.001\ns = 0.01\nu_min = -3.0\nu_max = 3.0',
    "model_free": 'kind = "model_free"\nstep_size = 1.0\nperturbation = 0.01',
}


def test_every_registered_learner_is_covered():
    # the estimate-based learner needs a plant with measured and controlled outputs that differ:
    # tests/test_estimate.py runs it on two_mass
    assert set(registered_learners()) - {"estimate"} == set(DESIGNS)


@pytest.mark.parametrize("kind", sorted(DESIGNS))
def test_every_learner_converges_where_its_condition_holds(kind, tmp_path):
    recipe = _lti_recipe(tmp_path, DESIGNS[kind])
    from cosim.analysis import analyze_recipe

    verdict = analyze_recipe(recipe)["channels"][0][0]["verdict"]
    assert verdict.startswith("converges"), verdict
    trials = 30 if kind == "model_free" else None     # three trials per iteration: ten iterations
    e = np.array([m["e_rms"] for m in run_recipe(recipe, trials=trials, output=tmp_path / "out").metrics
                  if m.get("is_current_input", True)])
    assert e[-1] < 0.1 * e[0], e
    assert np.all(np.diff(e) < 1e-12), e


# --- Ratcliffe et al.: NOILC and F-NOILC are the same algorithm ----------------------------------

def test_noilc_and_fnoilc_give_the_same_inputs_on_the_gantry(tmp_path):
    runs = {}
    for kind in ("noilc", "fnoilc"):
        out = tmp_path / kind
        runs[kind] = run_recipe(load_recipe(RECIPES / f"gantry_{kind}.toml"), trials=4, output=out)
        runs[kind + "_trials"] = pd.read_parquet(out / "trials")
    a, b = runs["noilc_trials"], runs["fnoilc_trials"]
    columns = ["u[0]", "u[1]", "u[2]"]
    for k in range(4):
        ua, ub = a[a.trial == k][columns].to_numpy(), b[b.trial == k][columns].to_numpy()
        assert np.max(np.abs(ua - ub)) <= 1e-8 * max(np.max(np.abs(ua)), 1e-300), k
    e = np.array([m["e_rms"] for m in runs["fnoilc"].metrics])
    assert np.all(np.diff(e) < 0) and e[-1] < 0.25 * e[0]      # NOILC's monotone convergence; 0.225 in 4 trials


# --- Butcher et al.: converged error variance against Monte-Carlo --------------------------------

SIGMA_D2 = SIGMA_N2 = 0.0025


def monte_carlo_variance(kind, params, runs=200, trials=10, seed=0):
    """Variance of the controlled error after ``trials`` iterations on the lti FMU configured as
    Butcher's G(s) = 20/((s+1)(s+20)), h = 0.1 s, learner on the perfect model, white d and n."""
    h, n = 0.1, 301
    model = TfSpec(num=(20.0,), den=(1.0, 21.0, 20.0), domain="s").build(h)
    t = np.arange(n) * h
    r = np.where(t <= 20.0, 1 - np.cos(0.1 * np.pi * t), 0.0)[:, None]
    problem = Problem(reference=r, time=t, step=h, ilc_enters="input", model=NominalModel((model,)))
    cls = learner_class(kind)
    plant_params = {"discrete": False, "order": 2, "num[2]": 20.0, "den[0]": 1.0, "den[1]": 21.0, "den[2]": 20.0,
                    "num[1]": 0.0}
    rng = np.random.default_rng(seed)
    final = np.empty((runs, n))
    with open_plant("lti", parameters=plant_params, step=h) as plant:
        for run in range(runs):
            learner = cls(problem, cls.Params(**params))
            u = learner.initial_input()
            for k in range(trials + 1):
                z = plant.run_trial(u).measured + rng.normal(0, np.sqrt(SIGMA_D2), (n, 1))
                y = z + rng.normal(0, np.sqrt(SIGMA_N2), (n, 1))
                if k == trials:
                    final[run] = (r - z)[:, 0]
                    break
                u = learner.update(k, u, r - y)
    # white disturbances and an exact inverse make every sample alike and independent away from the ends:
    # the mean of the per-sample variances, and its standard error from their own spread
    per_sample = np.var(final[:, 20:-20], axis=0, ddof=1)
    return float(per_sample.mean()), float(per_sample.std(ddof=1) / np.sqrt(per_sample.size))


@pytest.mark.parametrize("kind, params, expected, equation", [
    ("forgetting", {"alpha": 0.0}, 2 * SIGMA_D2 + SIGMA_N2, "(34)"),
    ("forgetting", {"alpha": 0.0, "kappa": 0.5}, 2 / 1.5 * SIGMA_D2 + 0.5 / 1.5 * SIGMA_N2, "(37)"),
    ("forgetting", {"alpha": 0.5}, SIGMA_D2 + (SIGMA_D2 + SIGMA_N2) / (1 - 0.25), "(41)"),
    ("forgetting", {"alpha": 0.5, "variant": "update"}, SIGMA_D2 + 0.25 * (SIGMA_D2 + SIGMA_N2), "(44)"),
])
def test_butcher_closed_form_variances(kind, params, expected, equation):
    from cosim.analysis import predicted_variance
    from cosim.disturbance import DisturbanceSection, NoiseSpec

    learner = learner_class(kind)(small_problem(), learner_class(kind).Params(**params))
    white = DisturbanceSection(load=NoiseSpec(variance=SIGMA_D2), measurement=NoiseSpec(variance=SIGMA_N2))
    predicted = predicted_variance(learner, white, 0.1)
    assert predicted["equation"] == equation and predicted["value"] == pytest.approx(expected, rel=1e-12)
    measured, se = monte_carlo_variance(kind, params)
    # 200 runs x 261 samples: the band is the estimate's own Monte-Carlo error (about 0.6 % of it), three
    # standard errors, in place of a fixed 10 %; 0.6 % is sqrt(2/199/261), the normal theory's, as a check
    # to three of the standard error's own relative errors, 1/sqrt(2 x 260) (measured: within 2 %)
    assert se == pytest.approx(measured * np.sqrt(2 / 199 / 261), rel=3 / np.sqrt(2 * 260))
    assert abs(measured - expected) <= 3 * se, (measured, expected, se)


def test_the_registry_table_names_each_built_in_learner_where_it_is_defined():
    """The run imports only its own learner's module, found through this table: every learner the
    package defines is in it, under its own name and module."""
    import importlib
    import pkgutil

    import cosim.learners as package
    from cosim.learners.registry import BUILT_IN

    defined = {}
    for info in pkgutil.iter_modules(package.__path__):
        module = importlib.import_module(f"cosim.learners.{info.name}")
        for value in vars(module).values():
            if isinstance(value, type) and value.__module__ == module.__name__ and "name" in vars(value) \
                    and hasattr(value, "Params"):
                defined[value.name] = info.name
    assert defined == BUILT_IN
