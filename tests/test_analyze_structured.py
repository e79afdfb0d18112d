"""`cosim analyze`'s structured criteria (cosim.lifted) against dense algebra, their rounding bounds,
and verdicts that rounding cannot flip.

At N = 200-500 the iteration map H = A_u - A_e T is formed densely from the same products and its
rho (eigenvalues), sigma (SVD) and frequency condition (a dense DTFT) are compared with the
structured ones (diagonal or Arnoldi, Lanczos, FFT grid): they must agree to the sum of their
stated bounds.  Multiplying the plant or the model by 1 +- 1e-12 must never move a criterion from
met to not met or back."""

from pathlib import Path

import numpy as np
import pytest

from cosim import lifted
from cosim.analysis import analyze, iteration_map, learner_maps, plant_delay
from cosim.learners import Problem, learner_class
from cosim.models import NominalModel, TfSpec

# Norrlöf's Example 1 and a lightly damped second-order plant with a delay of 2
FIRST_ORDER = TfSpec(num=(0.09516,), den=(1.0, -0.9048))
RESONANT = TfSpec(num=(0.02, 0.015), den=(1.0, -1.6, 0.8, 0.0))
NON_MINIMUM_PHASE = TfSpec(num=(0.05, -0.08), den=(1.0, -0.9))      # zero at 1.6: anti-causal inverse

LEARNERS = {
    "heuristic, Q = 1, lead = delay": ("heuristic", {"kappa": 1.0, "delta": 1}, FIRST_ORDER),
    "heuristic, Q = 1, no lead": ("heuristic", {"kappa": 1.0, "delta": 0}, FIRST_ORDER),
    "heuristic, zero-phase Q, lead past the delay": ("heuristic", {"kappa": 0.8, "delta": 4, "q_cutoff": 0.3},
                                                    RESONANT),
    "filtered, zero-phase Q zero edges": ("filtered", {"l": "lead", "kappa": 0.5, "delta": 2, "q_cutoff": 0.4,
                                                       "q_order": 3, "q_edges": "zero"}, RESONANT),
    "inverse of a non-minimum-phase model": ("inverse", {"h_b": 0.2, "q_cutoff": 0.5}, NON_MINIMUM_PHASE),
    "forgetting, inverse L": ("forgetting", {"alpha": 0.05, "variant": "update"}, RESONANT),
    "noilc": ("noilc", {"q": 2.0, "r": 0.05}, RESONANT),
    "quadratic": ("quadratic", {"rho": 0.01, "lam": 0.1}, FIRST_ORDER),
}


def build(kind, params, spec, n, scale=1.0):
    model = spec.build(1.0)
    nominal = NominalModel(channels=(model,))
    problem = Problem(reference=np.zeros((n, 1)), time=np.arange(n) * 1.0, step=1.0, ilc_enters="input",
                      model=nominal)
    cls = learner_class(kind)
    return cls(problem, cls.Params(**params)), scale * model.markov(n), model


@pytest.mark.parametrize("name", list(LEARNERS))
def test_the_structured_maps_and_their_transposes_are_the_learners_own(name):
    """Each structured A_u, A_e reproduces the update (learner_maps checks it) and its rmatvec is the
    transpose of its matvec, to rounding."""
    kind, params, spec = LEARNERS[name]
    learner, g, _ = build(kind, params, spec, 120)
    A_u, A_e, how = learner_maps(learner, 0, 120, 1)
    assert how == "structured"
    for M in (A_u, A_e):
        dense = M.dense()
        transposed = np.asarray(M.rmatvec(np.eye(120)))
        assert np.max(np.abs(dense.T - transposed)) <= 1e-13 * max(1.0, np.max(np.abs(dense))), name


#: the lifted learners' products are Cholesky solves: their Lanczos and Arnoldi runs take seconds
HEAVY = ("noilc", "quadratic")


@pytest.mark.parametrize("n", [200, pytest.param(500, marks=pytest.mark.slow)])
@pytest.mark.parametrize("name", [pytest.param(x, marks=pytest.mark.slow) if x in HEAVY else x for x in LEARNERS])
def test_structured_criteria_equal_the_dense_ones_to_their_bounds(name, n):
    kind, params, spec = LEARNERS[name]
    learner, g, model = build(kind, params, spec, n)
    e_bar = np.sin(np.linspace(0, 3, n))
    w = np.linspace(np.pi / 1024, np.pi, 1024)
    # the dense side takes T(e^{iw}) as the N x frequencies DTFT product of the same Markov parameters
    dense = analyze(learner, g, e_bar, 0, 1, "model", np.exp(-1j * np.outer(w, np.arange(n))) @ g, w, dense_limit=n)
    structured = analyze(learner, g, e_bar, 0, 1, "model", lifted.frequency_grid_response(g, 1024), w,
                         dense_limit=0)
    # the lifted quadratic learners' sigma comes from their structure (closed form, block Lanczos within it)
    method = structured.criteria["sigma"].method
    assert "dense" in dense.criteria["sigma"].method and ("Lanczos" in method or "structure" in method), method
    assert set(dense.criteria) == set(structured.criteria)
    for key in {"sigma", "frequency"} & set(dense.criteria):
        a, b = dense.criteria[key], structured.criteria[key]
        assert abs(a.value - b.value) <= a.bound + b.bound, (key, a, b)
    a, b = dense.criteria["rho"], structured.criteria["rho"]
    if b.value is not None and np.isfinite(b.bound):
        assert abs(a.value - b.value) <= a.bound + b.bound, (a, b)
    if b.upper is not None:                               # rho <= sigma + its bound, also for the dense rho
        assert b.upper >= a.value - a.bound
    # a structured rho may be undetermined where Arnoldi iteration does not converge (a far-from-normal
    # map), but never contradicts the dense one
    assert {a.status, b.status} != {"met", "not met"}, (a, b)
    assert dense.verdict == structured.verdict or "undetermined" in (dense.verdict, structured.verdict)


def test_the_lower_triangular_rho_is_the_diagonal():
    learner, g, _ = build("heuristic", {"kappa": 1.0, "delta": 1}, FIRST_ORDER, 300)
    A_u, A_e, _ = learner_maps(learner, 0, 300, 1)
    H, _ = iteration_map(A_u, A_e, g, plant_delay(g))
    assert H.upper == 0
    rho = lifted.rho_triangular(H, 1.0)
    assert abs(rho.value - abs(1 - 0.09516)) <= rho.bound < 1e-12


def test_sigma_from_lanczos_brackets_the_svd():
    rng = np.random.default_rng(3)
    M = rng.standard_normal((300, 300)) / 30
    sigma = lifted.sigma_lanczos(lifted.dense_map(M), threshold=None)
    exact = np.linalg.norm(M, 2)
    assert sigma.value <= exact + 1e-12 and exact - sigma.value <= sigma.bound


#: designs on the RESONANT and FIRST_ORDER models: monotone, transient growth, diverging and rho = 1
#: by construction (no lead: the diagonal of H is 1)
DESIGNS = {
    "monotone": ("heuristic", {"kappa": 1.0, "delta": 1}, FIRST_ORDER, FIRST_ORDER, "converges monotonically"),
    "transient": ("quadratic", {"rho": 0.0, "lam": 0.01}, TfSpec(num=(0.09516,), den=(1.0, -0.8)), FIRST_ORDER,
                  "converges, with transient growth"),
    "diverging": ("heuristic", {"kappa": 25.0, "delta": 1}, FIRST_ORDER, FIRST_ORDER, "diverges"),
    "rho = 1": ("heuristic", {"kappa": 1.0, "delta": 0}, FIRST_ORDER, FIRST_ORDER, "does not converge"),
    "noilc, rho = 1 - tiny": ("noilc", {"q": 100.0, "r": 0.01}, RESONANT, RESONANT, None),
}


@pytest.mark.parametrize("design", [pytest.param(x, marks=pytest.mark.slow) if x in ("transient", "noilc, rho = 1 - tiny")
                                    else x for x in DESIGNS])
@pytest.mark.parametrize("dense_limit", [0, 400])
def test_one_part_in_1e12_never_flips_a_criterion(design, dense_limit):
    """The plant's (the analysed Markov parameters') and the model's (the learner's) gains times
    1 +- 1e-12: every criterion keeps its status, or moves to or from "at the limit", never between
    met and not met; the verdict stays."""
    kind, params, spec, plant, verdict = DESIGNS[design]
    n = 200
    w = np.linspace(np.pi / 512, np.pi, 512)
    statuses, verdicts = [], set()
    for plant_scale, model_scale in ((1.0, 1.0), (1 + 1e-12, 1.0), (1 - 1e-12, 1.0), (1.0, 1 + 1e-12),
                                     (1.0, 1 - 1e-12)):
        scaled = TfSpec(num=tuple(model_scale * x for x in spec.num), den=spec.den)
        learner, _, _ = build(kind, params, scaled, n)
        g = plant_scale * plant.build(1.0).markov(n)
        entry = analyze(learner, g, np.ones(n), 0, 1, "plant", lifted.frequency_grid_response(g, 512), w,
                        dense_limit=dense_limit)
        statuses.append({k: c.status for k, c in entry.criteria.items()})
        verdicts.add(entry.verdict)
    for key in statuses[0]:
        seen = {s[key] for s in statuses}
        assert not {"met", "not met"} <= seen, (key, statuses)
    assert len(verdicts) == 1, verdicts
    if verdict is not None:
        got = verdicts.pop()
        # Arnoldi iteration does not settle the far-from-normal transient map's rho (its dense eigenvalue is
        # well-conditioned): structured, that design stays undetermined rather than guessed
        assert got.startswith(verdict) or (design == "transient" and dense_limit == 0 and got == "undetermined"), got


def test_the_power_bound_proves_rho_below_one_where_sigma_is_above_it():
    """rho(H) <= ||H^k||^(1/k) (lifted.rho_power_bound): on H = 0.5 I + u v' with v'u = 0 (rho = 0.5,
    sigma = 1.2, H^k = 0.5^k I + k 0.5^(k-1) u v') the bound is the dense ||H^4||^(1/4) to the Lanczos
    tolerance it asks for (1e-3, under the 4th root) and decides Theorem 1 although sigma > 1; on a map
    with rho > 1 it never does."""
    n = 300
    rng = np.random.default_rng(5)
    u, v = rng.standard_normal(n), rng.standard_normal(n)
    v -= (v @ u) / (u @ u) * u
    u, v = u / np.linalg.norm(u), v / np.linalg.norm(v)
    M = 0.5 * np.eye(n) + 1.0 * np.outer(u, v)
    sigma = np.linalg.norm(M, 2)
    assert sigma > 1.1 and max(abs(np.linalg.eigvals(M))) == pytest.approx(0.5, abs=1e-6)
    bound = lifted.rho_power_bound(lifted.dense_map(M), sigma)
    exact = np.linalg.norm(np.linalg.matrix_power(M, 4), 2) ** 0.25
    assert bound.status == "met" and bound.method.startswith("bounded by ||H^4||")
    assert exact <= bound.upper <= exact * (1 + 2e-3) ** 0.25 + 1e-12
    # a Jordan block past the unit circle (rho = 1.02): whatever power, never below 1
    J = 1.02 * np.eye(n) + 0.1 * np.eye(n, k=1)
    assert lifted.rho_power_bound(lifted.dense_map(J), np.linalg.norm(J, 2)).status is None


def test_the_two_mass_recipe_is_called_convergent_with_transient_growth_and_its_run_converges(tmp_path):
    """two_mass_heuristic (a lead of 10 past the delay, a zero-phase Q): sigma = 1.15 > 1 at N = 2000, and
    Arnoldi cannot pin down rho; ||H^4||^(1/4) = 0.90 proves rho < 1, so the verdict is "converges, with
    transient growth" -- and the run's learning error falls every trial."""
    import cosim
    from cosim.analysis import analyze_recipe
    from cosim.recipe import load_recipe

    recipe = load_recipe(Path(__file__).resolve().parent.parent / "recipes" / "two_mass_heuristic.toml")
    (entry,) = analyze_recipe(recipe)["channels"][0]
    assert entry["verdict"] == "converges, with transient growth", entry["because"]
    assert entry["criteria"]["sigma"]["status"] == "not met" and entry["criteria"]["rho"]["upper"] < 0.95
    run = cosim.run(recipe.path, trials=5, output=tmp_path / "run")
    rms = run.metrics["e_rms"].to_numpy()
    assert np.all(np.diff(rms) < 0) and run.verdict in ("converging", "converged")
