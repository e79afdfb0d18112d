"""Butcher et al. Table 1: tests that tell one convention from another.

Two checks, each exact:

- the recipe IS the lifted model of the paper's reading: the FMU sweep of recipes/butcher_table1.toml
  equals ``LiftedButcher`` (scripts/reproductions.py, with the shipped recipe's conventions) fed the
  same disturbance realizations, to rounding (both are the same arithmetic on the same numbers);
- that reading fits the paper: its exact moments (``LiftedButcher.moments``, no Monte-Carlo error)
  against every printed number, within three of the paper's own 200-run standard errors plus the
  printed last digit, while each alternative convention (first input, trial count, gain start,
  filter edges, noise colour, evaluation time) puts some printed number outside.

A mutation of any convention in the recipe then fails the first check (the mutation test), and the
second says why the shipped conventions are the paper's.  The t = 0 term of L' cannot be told from
the printed table (both readings fit it, docs/reproductions.md); it is decided from the paper's text,
L' = G^-1(q) = (q - a)/b, and checked on the learner itself to rounding.
"""

import copy
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))

import reproductions as paper  # noqa: E402

from cosim.recipe import recipe_from_dict  # noqa: E402
from cosim.sweep import run_sweep  # noqa: E402

RECIPE = ROOT / "recipes" / "butcher_table1.toml"
SHIPPED = tomllib.loads(RECIPE.read_text())
STD, DG, LP, FF9A = "standard", "decreasing gain", "low-pass filter 0.3 Hz", "forgetting 0.9, L = L'/(1-a)"
#: equal arithmetic on equal numbers, in another order: a few ulps of the signals (|eps| <= 2)
ROUNDING = 1e-12


@pytest.fixture(scope="module")
def model():
    return paper.LiftedButcher(recipe_from_dict(copy.deepcopy(SHIPPED), RECIPE))


def cases_of(raw: dict) -> dict:
    return {c["label"]: c["learner"] for c in raw["sweep"]["cases"]}


def mutated(change, labels) -> dict:
    """The shipped recipe with ``change(raw)`` applied and its sweep cut to ``labels``."""
    raw = copy.deepcopy(SHIPPED)
    change(raw)
    raw["sweep"]["cases"] = [c for c in raw["sweep"]["cases"] if c["label"] in labels]
    return raw


def departures(raw: dict, model, tmp_path: Path, runs: int = 1) -> dict:
    """How far the FMU sweep of ``raw`` is from the lifted model of the SHIPPED recipe on the same
    realizations: per case, the largest difference of the mean at the evaluation time and of the
    2-norm, at every trial.  0 to rounding means the recipe runs the shipped conventions."""
    recipe = recipe_from_dict(raw, RECIPE)
    result = run_sweep(recipe, runs=runs, workers=1, output=tmp_path / "sweep", write_outputs=False)
    shipped = cases_of(SHIPPED)
    out = {}
    for label in cases_of(raw):
        rows = sorted((r for r in result.stats if r["label"] == label), key=lambda r: r["trial"])
        last = rows[-1]
        eps = model.run(shipped[label], runs)             # the shipped conventions, the last trial
        out[label] = max(abs(last["mean_eps"] - eps[:, model.sample].mean()),
                         abs(last["norm2"] - np.sqrt(np.mean(eps**2))),
                         abs(len(rows) - model.trials))
    return out


def test_the_recipe_runs_the_lifted_model_of_the_papers_reading(model, tmp_path):
    """Every case of the shipped recipe, a run on the FMU, equals the lifted model to rounding."""
    gaps = departures(copy.deepcopy(SHIPPED), model, tmp_path)
    assert set(gaps) == set(paper.TABLE_1) | {paper.STEADY}
    assert max(gaps.values()) < ROUNDING, gaps


MUTATIONS = {   # name: (what it changes in the recipe, the case that shows it)
    "first input u0 = 0": (lambda raw: [c["learner"].update(u0="zero") for c in raw["sweep"]["cases"]], FF9A),
    "trial count 11": (lambda raw: raw["run"].update(trials=11), FF9A),
    "gain start 1/(k+1) from 1": (lambda raw: [c["learner"].update(k0=0) for c in raw["sweep"]["cases"]
                                               if c["learner"]["kind"] == "decreasing_gain"], DG),
    "t = 0 inverse from rest": (lambda raw: [c["learner"].update(inverse_start="rest")
                                             for c in raw["sweep"]["cases"]], STD),
    "filter edges steady": (lambda raw: [c["learner"].update(q_edges="steady") for c in raw["sweep"]["cases"]
                                         if c["label"] == LP], LP),
    "white measurement noise": (lambda raw: raw["disturbance"].update(measurement={"variance": 0.0015}), STD),
    "evaluation time 15.0 s": (lambda raw: raw["sweep"].update(time=15.0), STD),
}


@pytest.mark.parametrize("name", list(MUTATIONS))
def test_a_mutated_convention_fails_the_recipe_check(name, model, tmp_path):
    change, label = MUTATIONS[name]
    gaps = departures(mutated(change, {label}), model, tmp_path)
    # far outside rounding: the smallest, the t = 0 term, moves the norm by about 3e-4
    assert gaps[label] > 1e6 * ROUNDING, (name, gaps)


def test_the_papers_reading_fits_every_printed_number_and_each_alternative_misses(model):
    cases = cases_of(SHIPPED)
    exact = paper.table1_exact(model, cases)
    assert len(exact) == 27
    assert paper.table1_misses(exact) == [], paper.table1_misses(exact)
    # each alternative, on the rows it changes (the others are the shipped reading's, computed above)
    alternatives = {
        "u0 = 0": ({FF9A: cases[FF9A]}, {"u0": "zero"}, None),
        "11 trials (reading C)": ({FF9A: cases[FF9A]}, {"trials": 11}, None),
        "gain from 1": ({DG: cases[DG]}, {"k0": 0}, None),
        "steady edges": ({LP: cases[LP]}, {"edges": "steady"}, None),
        "white noise of the measured variance": ({STD: cases[STD]}, {"noise": "white"}, None),
        "evaluation at 15.0 s": (cases, {}, 150),
    }
    for name, (subset, conventions, sample) in alternatives.items():
        rows = paper.table1_exact(model, {**cases, **subset}, sample, **conventions)
        changed = {key: v for key, v in rows.items() if key[0] in subset}
        assert paper.table1_misses(changed), name


def test_l_prime_at_t0_is_the_papers_operator_on_the_learner():
    """L' = G^-1(q) = (q - a)/b (eq. 9 with the ZOH model of 1/(s+1)): at t = 0 it is (e(1) - a e(0))/b,
    and the recipe's learner applies exactly that at every t."""
    from cosim.learners.registry import learner_class
    from cosim.loop import prepare

    recipe = recipe_from_dict(copy.deepcopy(SHIPPED), RECIPE)          # its [learner]: the standard case
    prepared = prepare(recipe)
    prepared.plant.close()
    learner, cls = prepared.learner, learner_class(recipe.learner.kind)
    assert recipe.learner.params.inverse_start == "trial"
    e = np.random.default_rng(1).standard_normal((301, 1))
    u = np.zeros((301, 1))
    a = np.exp(-0.1)
    expected = (np.r_[e[1:, 0], 0.0] - a * e[:, 0]) / (1 - a)
    got = learner.update(0, u, e)[:, 0]
    assert np.max(np.abs(got - expected)) < 1e-13 * np.max(np.abs(expected))
    import dataclasses

    rest_params = dataclasses.replace(recipe.learner.params, inverse_start="rest")
    rest = cls(prepared.problem, rest_params).update(0, u, e)[:, 0]
    assert rest[0] - got[0] == pytest.approx(a * e[0, 0] / (1 - a), rel=1e-12)     # the term "rest" drops
    assert np.array_equal(rest[1:], got[1:])
