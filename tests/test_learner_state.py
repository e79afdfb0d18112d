"""Every learner's state() / restore(): a learner restored from its state file (bytes written and read
back as cosim step stores them) continues exactly as the one that learned from every trial itself."""

from pathlib import Path

import numpy as np
import pytest

from cosim.learners import learner_class, registered_learners
from cosim.loop import _Offset, prepare
from cosim.manual import decode_state, encode_state
from cosim.recipe import load_recipe
from test_learners import DESIGNS, _lti_recipe

RECIPES = Path(__file__).resolve().parent.parent / "recipes"
TRIALS = 5
SPLITS = (1, 3)          # restored after trial 1 and after trial 3 (model_free: mid-iteration, then a new one)


def _estimate_recipe(tmp_path):
    """The estimate learner needs measured and controlled outputs that differ: two_mass, case C (its
    estimate uses the trial's signals), on 0.5 s."""
    text = (RECIPES / "two_mass_case_c.toml").read_text().replace("duration = 2.0", "duration = 0.5")
    path = tmp_path / "estimate.toml"
    path.write_text(text)
    return load_recipe(path)


def _fmu_model_recipe(tmp_path):
    """gradient on the lti FMU as its own model, linearized every third trial: a restored learner takes
    the FMU model's linearization again where the stored state says it was taken."""
    from cosim.recipe import parse_recipe

    _lti_recipe(tmp_path, 'kind = "gradient"\nbeta = 1.0\nrelinearize = 3', model=False)
    path = tmp_path / "recipe.toml"
    text = path.read_text().replace("[learner]", '[model]\nkind = "fmu"\nfmu = "lti"\n[learner]')
    path.write_text(text)
    return parse_recipe(text, path)


RECIPE_OF = {"estimate": _estimate_recipe, "gradient_fmu_model": _fmu_model_recipe}


def _trial(prepared, recipe, learner, k, u):
    """Trial k with input u, as the loop runs it (in-trial learners sample by sample): (u as applied, e, trial)."""
    r = prepared.reference
    offset = r if recipe.plant.ilc_enters == "reference" else np.zeros_like(r)
    policy = learner.in_trial(k, u) if hasattr(learner, "in_trial") else None
    trial = prepared.plant.run_trial(offset + u, feedback=_Offset(policy, offset) if policy else None)
    if policy is not None:
        u = trial.inputs - offset
    return u, r - trial.measured, trial


def test_every_registered_learner_is_checked():
    assert set(registered_learners()) == set(DESIGNS) | {"estimate"}


@pytest.mark.parametrize("case", sorted(set(DESIGNS) | set(RECIPE_OF)))
def test_a_restored_learner_continues_as_the_replayed_one(case, tmp_path):
    recipe = RECIPE_OF[case](tmp_path) if case in RECIPE_OF else _lti_recipe(tmp_path, DESIGNS[case])
    kind = recipe.learner.kind
    prepared = prepare(recipe)
    try:
        def fresh():
            return learner_class(kind)(prepared.problem, recipe.learner.params)

        learner, states = fresh(), {}
        u, inputs = learner.initial_input(), []
        for k in range(TRIALS):
            applied, e, trial = _trial(prepared, recipe, learner, k, u)
            inputs.append(applied)
            u = learner.update(k, applied, e, trial)
            states[k] = (encode_state({"learner": kind}, learner.state(), {}), u)
        inputs.append(u)
        scale = max(1.0, max(float(np.max(np.abs(x))) for x in inputs))
        assert not np.array_equal(inputs[0], inputs[-1])   # it learns: a state to carry
        for split in SPLITS:
            data, u = states[split]
            restored = fresh()
            restored.restore(decode_state(data, "state")[1])
            for k in range(split + 1, TRIALS):
                applied, e, trial = _trial(prepared, recipe, restored, k, u)
                np.testing.assert_allclose(applied, inputs[k], rtol=0, atol=1e-12 * scale, err_msg=f"trial {k}")
                u = restored.update(k, applied, e, trial)
            np.testing.assert_allclose(u, inputs[TRIALS], rtol=0, atol=1e-12 * scale)
        stateless = not learner.state()
        assert stateless == (case in {"heuristic", "inverse", "quadratic", "noilc", "forgetting", "decreasing_gain",
                                      "filtered"})
    finally:
        close = getattr(prepared.problem.model, "close", None)
        if close is not None:
            close()
        prepared.plant.close()
