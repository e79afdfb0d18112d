"""Model-exchange FMUs run like co-simulation ones: the FMI 2.0 model-exchange build of our ``lti``
sources (FMI 3.0: tests/test_fmi3_model_exchange.py), integrated between communication points by
fmpy's CVode (cosim.fmu.fmi2.Fmi2ME), gives the co-simulation build's trial (an exact ZOH by matrix
exponential) within the solver's tolerance.

Tolerance: CVode runs at rtol = 1e-10 (abstol = rtol x nominal 1) and is restarted at every
communication point; its global error over a 300-step trial grows to ~100 rtol (measured: 1.1e-8
of max|y| for Butcher's plant, 3.6e-9 for the 4th-order one; 4.1e-5 at rtol 1e-6, 1.9e-10 at
1e-12), so the trials are compared to 1e-6 max|y|: 100 times the measured error, 1e4 rtol.
"""

import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from cosim.fmu import build as fmu_build
from cosim.errors import BuildError, PlantError
from cosim.loop import run_recipe
from cosim.fmu.fmi2 import Fmi2ME
from cosim.fmu.plant import FmuPlant
from cosim.recipe import load_recipe

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_lti import lti_parameters  # noqa: E402

TOLERANCE = 1e-6   # relative to max|y|; see the module docstring
BUTCHER = ([20.0], [1.0, 21.0, 20.0])                        # G(s) = 20/((s+1)(s+20))
FOURTH = ([1.0, 2.0], [1.0, 2.6, 3.1, 1.8, 0.4])             # a 4th-order plant with a zero
IO = {"inputs": ["u"], "measured": ["y"], "controlled": ["y"]}


@pytest.fixture(scope="module")
def me_fmu():
    return fmu_build.build_fmu("lti", 2, interface="me").path


def test_the_model_exchange_build_validates_with_zero_problems(me_fmu):
    assert validate_fmu(str(me_fmu)) == []
    md = read_model_description(str(me_fmu))
    assert md.coSimulation is None and md.modelExchange.modelIdentifier == "lti"
    assert md.numberOfContinuousStates == 10 and len(md.derivatives) == 10
    assert [d.variable.name for d in md.derivatives][:2] == ["der(x[0])", "der(x[1])"]
    assert md.derivatives[0].variable.derivative.name == "x[0]"


def test_the_model_exchange_build_is_cached_apart_from_the_co_simulation_one(me_fmu):
    cs = fmu_build.build_fmu("lti", 2).path
    assert cs != me_fmu and cs.parent == me_fmu.parent and me_fmu.name.startswith("fmi2me-")
    assert not fmu_build.build_fmu("lti", 2, interface="me").compiled


@pytest.mark.parametrize("plant", [BUTCHER, FOURTH], ids=["butcher", "fourth_order"])
def test_a_trial_equals_the_co_simulation_build_within_the_solver_tolerance(me_fmu, plant):
    params = lti_parameters(*plant, discrete=False)
    u = np.random.default_rng(1).standard_normal(301)
    with FmuPlant(me_fmu, parameters=params, step=0.1, **IO) as me, \
            FmuPlant(fmu_build.build_fmu("lti", 2).path, parameters=params, step=0.1, **IO) as cs:
        assert me.model_exchange and not cs.model_exchange
        y_me, y_cs = me.run_trial(u), cs.run_trial(u)
    assert np.array_equal(y_me.time, y_cs.time)
    assert y_me.measured[0, 0] == 0.0   # the sample convention: y[0] before any step
    assert np.max(np.abs(y_me.measured - y_cs.measured)) <= TOLERANCE * np.max(np.abs(y_cs.measured))


def test_same_input_twice_gives_identical_output_and_reset_leaves_no_state(me_fmu):
    params = lti_parameters(*FOURTH, discrete=False)
    rng = np.random.default_rng(3)
    u, other = rng.standard_normal(200), rng.standard_normal(200)
    with FmuPlant(me_fmu, parameters=params, step=0.1, **IO) as plant:
        first = plant.run_trial(u).measured
        assert np.array_equal(plant.run_trial(u).measured, first)
        plant.run_trial(other)
        assert np.array_equal(plant.run_trial(u).measured, first)
        plant.native = True            # no native stepper for model exchange: the same Python path
        assert np.array_equal(plant.run_trial(u).measured, first)


def test_a_discrete_lti_as_model_exchange_is_refused_in_one_line(me_fmu):
    with FmuPlant(me_fmu, parameters=lti_parameters([0.09516], [1.0, -0.9048], True), **IO) as plant:
        with pytest.raises(PlantError) as info:
            plant.run_trial(np.zeros(5))
    message = str(info.value)
    assert "\n" not in message
    assert "fmi2ExitInitializationMode" in message
    assert message.endswith("the FMU says: a discrete plant (discrete = true) has no continuous states to "
                            "integrate: run it as co-simulation, or set discrete = false for model exchange")


def test_model_exchange_builds_need_declared_states():
    with pytest.raises(BuildError, match=r"plant 'two_mass' has no model-exchange build"):
        fmu_build.build_fmu("two_mass", 2, interface="me")
    with pytest.raises(BuildError, match=r"plant 'two_mass' has no model-exchange build"):
        fmu_build.build_fmu("two_mass", 3, interface="me")


def test_fmi2_and_fmi3_model_exchange_only_fmus_are_accepted():
    """FMI 3.0 model exchange runs too (tests/test_fmi3_model_exchange.py); only an FMU with neither
    interface, or with scheduled execution only, is refused."""
    from cosim.fmu.archive import interface_refusal

    for version in (2, 3):
        md = read_model_description(str(fmu_build.build_fmu("lti", version).path))
        md.modelExchange, md.coSimulation = md.coSimulation, None
        assert interface_refusal(md, "x.fmu") is None
        md.modelExchange = None
        assert interface_refusal(md, "x.fmu").startswith("x.fmu: the FMU offers neither co-simulation nor model "
                                                         "exchange")


RECIPE = """[run]
trials = 6
[plant]
fmu = "{fmu}"
ilc_enters = "input"
step = 0.1
parameters = {{ discrete = false, order = 2, "num[0]" = 0.0, "num[1]" = 0.0, "num[2]" = 20.0, "den[0]" = 1.0, "den[1]" = 21.0, "den[2]" = 20.0 }}
[reference]
samples = 301
kind = "one_minus_cosine"
[model]
kind = "tf"
num = [1.0]
den = [1.0, 1.0]
domain = "s"
[learner]
kind = "forgetting"
alpha = 0.0
[log]
rerun = false
plot = false
"""


def test_a_model_exchange_fmu_through_a_recipe_converges_like_the_co_simulation_build(me_fmu, tmp_path):
    (tmp_path / "me.toml").write_text(RECIPE.format(fmu=me_fmu))
    (tmp_path / "cs.toml").write_text(RECIPE.format(fmu="lti"))
    me = run_recipe(load_recipe(tmp_path / "me.toml"), output=tmp_path / "me")   # isolated: a foreign path
    cs = run_recipe(load_recipe(tmp_path / "cs.toml"), output=tmp_path / "cs")
    e = [m["e_rms"] for m in me.metrics]
    assert me.status == "completed" and len(e) == 6
    assert all(b < a for a, b in zip(e, e[1:])) and e[-1] < 0.2 * e[0], e
    # the same errors to TOLERANCE of the signal's scale (late trials' e_rms ~1e-6 are themselves tiny)
    assert e == pytest.approx([m["e_rms"] for m in cs.metrics], rel=0, abs=TOLERANCE * e[0])


def test_the_solver_tolerance_is_the_documented_one():
    assert Fmi2ME.rtol == 1e-10
