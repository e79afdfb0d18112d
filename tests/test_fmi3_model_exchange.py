"""FMI 3.0 model exchange: cosim integrates it with the held-input CVode scheme of FMI 2.0
(cosim.fmu.model_exchange.ModelExchange) and handles its events as FMI 3.0 says.

Two FMUs of our own:

- the FMI 3.0 model-exchange build of the bundled ``lti`` plant, compared with its FMI 3.0
  co-simulation build (an exact ZOH by matrix exponential).  Tolerance as in test_model_exchange:
  CVode at rtol = 1e-10 (abstol 1e-10 x nominal 1), restarted at every communication point; the
  measured global error over 300 steps is 1.1e-8 (Butcher's plant) and 3.6e-9 (4th order) of
  max|y|, identical to the FMI 2.0 model-exchange build; compared to 1e-6 max|y| (100 x measured).
- ``tests/me_fmus/bouncing_ball``: h' = v, v' = u - g, a state event at ground contact (event
  indicator h, v <- -e v) and a time event at t_kick (v <- v + dv), its input u stepping once.
  The impact times it records (the times at which cosim put it into event mode) are compared with
  the analytic ones (piecewise-constant acceleration: the roots of quadratics).  Measured error of
  the impact times: 1.0e-7 s at rtol 1e-10 (9.4e-6 at 1e-8, 1.1e-9 at 1e-12: the solver's error of
  h, divided by the impact speed), so 1e-6 s is 10 x the measured error; h at the samples agrees
  to 9.8e-8 m, compared to 1e-6 m.  The time event is hit exactly (stepped to nextEventTime).
"""

import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from cosim.fmu import build as fmu_build
from cosim.errors import PlantError
from cosim.fmu.archive import interface_refusal
from cosim.loop import run_recipe
from cosim.fmu.fmi3 import Fmi3ME
from cosim.fmu.plant import FmuPlant
from cosim.recipe import load_recipe

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_lti import lti_parameters  # noqa: E402
from test_model_exchange import BUTCHER, FOURTH, IO, RECIPE, TOLERANCE  # noqa: E402

SOURCES = Path(__file__).resolve().parent / "me_fmus"
BALL = {"g": 9.81, "e": 0.7, "h0": 1.0, "v0": 0.0, "t_kick": 0.2537, "dv": 2.0}   # t_kick inside a step
STEP, SAMPLES = 0.01, 201
EVENT_TOLERANCE = 1e-6   # s; see the module docstring
HEIGHT_TOLERANCE = 1e-6  # m


@pytest.fixture(scope="module")
def ball_fmu(tmp_path_factory):
    """The FMI 3.0 model-exchange build of bouncing_ball, from a copy of fmus/common plus the test plant."""
    root = tmp_path_factory.mktemp("me-sources")
    shutil.copytree(fmu_build.source_root() / "common", root / "common")
    shutil.copytree(SOURCES / "bouncing_ball", root / "bouncing_ball")
    old = os.environ.get("COSIM_FMU_SOURCES")
    os.environ["COSIM_FMU_SOURCES"] = str(root)
    try:
        built = fmu_build.build_fmu("bouncing_ball", 3, interface="me")
        with pytest.raises(fmu_build.BuildError, match="with event indicators is FMI 3.0 only"):
            fmu_build.build_fmu("bouncing_ball", 2, interface="me")
    finally:
        if old is None:
            os.environ.pop("COSIM_FMU_SOURCES")
        else:
            os.environ["COSIM_FMU_SOURCES"] = old
    target = root / "bouncing_ball.fmu"
    shutil.copyfile(built.path, target)
    return target


@pytest.fixture(scope="module")
def lti_me3():
    return fmu_build.build_fmu("lti", 3, interface="me").path


def ball_input() -> np.ndarray:
    """u = 1.5 m/s^2 for 1.2 s, then -2 m/s^2 (a step at a communication point)."""
    return np.where(np.arange(SAMPLES) < 120, 1.5, -2.0)


def analytic_ball(u, step, n_samples, g, e, h0, v0, t_kick, dv):
    """The exact trajectory: impact times and (h, v) at the samples, the acceleration u[n] - g held
    over each step, the kick at t_kick.  Each impact is the first root of h + v s + a s^2/2 = 0 while
    falling, from the numerically stable quadratic formula."""
    x, v, kicked, impacts = h0, v0, False, []
    samples = [(x, v)]
    for n in range(n_samples - 1):
        a = u[n] - g
        t0, t1 = n * step, (n + 1) * step
        cuts = [t0, t_kick, t1] if not kicked and t0 <= t_kick < t1 else [t0, t1]
        for ta, tb in zip(cuts, cuts[1:]):
            if not kicked and ta == t_kick:
                v += dv
                kicked = True
            t = ta
            while True:
                disc = v * v - 2 * a * x
                roots = []
                if disc >= 0:
                    q = -0.5 * (v + np.copysign(np.sqrt(disc), v if v != 0 else 1.0))
                    roots = [r for r in (q / (0.5 * a), x / q if q else None) if r is not None]
                roots = [r for r in roots if r > 1e-12 and v + a * r < 0 and t + r <= tb]
                if not roots:
                    s = tb - t
                    x, v = x + v * s + 0.5 * a * s * s, v + a * s
                    break
                s = min(roots)
                t += s
                x, v = 0.0, -e * (v + a * s)
                impacts.append(t)
        samples.append((x, v))
    return np.array(impacts), np.array(samples)


def test_the_model_exchange_builds_validate_and_declare_states_and_event_indicators(ball_fmu, lti_me3):
    for fmu, states, indicators in ((ball_fmu, 2, 1), (lti_me3, 10, 0)):
        assert validate_fmu(str(fmu)) == []
        md = read_model_description(str(fmu))
        assert md.fmiVersion == "3.0" and md.coSimulation is None and md.modelExchange is not None
        assert md.numberOfContinuousStates == states and md.numberOfEventIndicators == indicators
        assert interface_refusal(md, "x.fmu") is None
    md = read_model_description(str(ball_fmu))
    assert [v.variable.name for v in md.eventIndicators] == ["event_indicator[0]"]
    assert [d.variable.derivative.name for d in md.derivatives] == ["x[0]", "x[1]"]


@pytest.mark.parametrize("t_kick", [BALL["t_kick"], 0.25], ids=["kick_inside_a_step", "kick_at_a_sample"])
def test_the_bouncing_ball_meets_its_state_and_time_events_at_the_analytic_times(ball_fmu, t_kick):
    u = ball_input()
    ball = BALL | {"t_kick": t_kick}
    impacts, exact = analytic_ball(u, STEP, SAMPLES, **ball)
    assert len(impacts) == 5 and np.min(np.diff(impacts)) > 10 * STEP   # every impact shows at a sample
    recorded = ["h", "v", "impacts", "t_impact", "t_kicked"]
    with FmuPlant(ball_fmu, parameters=ball, step=STEP, measured=recorded, controlled=["h"]) as plant:
        assert plant.model_exchange and plant.fmi_version == 3
        first = plant.run_trial(u)
        again = plant.run_trial(u)    # after reset: the same trial, events and all
    for name in recorded:
        assert np.array_equal(first.outputs[name], again.outputs[name])
    out = first.outputs
    seen = np.array(sorted(set(out["t_impact"]) - {-1.0}))
    assert out["impacts"][-1] == len(impacts) == len(seen)
    assert np.max(np.abs(seen - impacts)) <= EVENT_TOLERANCE
    assert set(out["t_kicked"]) == {-1.0, t_kick}   # stepped to nextEventTime exactly
    assert np.array_equal(out["t_kicked"] == t_kick, first.time >= t_kick)
    assert np.max(np.abs(out["h"] - exact[:, 0])) <= HEIGHT_TOLERANCE
    assert np.min(out["h"]) >= 0.0


def test_the_input_reaches_the_ball(ball_fmu):
    """With u = g the ball floats: no impact, h = h0 + dv (t - t_kick) after the kick."""
    with FmuPlant(ball_fmu, parameters=BALL, step=STEP, measured=["h", "impacts"], controlled=["h"]) as plant:
        out = plant.run_trial(np.full(50, BALL["g"])).outputs
    t = np.arange(50) * STEP
    expected = BALL["h0"] + np.where(t > BALL["t_kick"], BALL["dv"] * (t - BALL["t_kick"]), 0.0)
    np.testing.assert_allclose(out["h"], expected, rtol=0, atol=HEIGHT_TOLERANCE)
    assert out["impacts"][-1] == 0.0


@pytest.mark.parametrize("plant", [BUTCHER, FOURTH], ids=["butcher", "fourth_order"])
def test_fmi3_model_exchange_equals_the_co_simulation_build_within_the_solver_tolerance(lti_me3, plant):
    params = lti_parameters(*plant, discrete=False)
    u = np.random.default_rng(1).standard_normal(301)
    with FmuPlant(lti_me3, parameters=params, step=0.1, **IO) as me3, \
            FmuPlant(fmu_build.build_fmu("lti", 3).path, parameters=params, step=0.1, **IO) as cs3, \
            FmuPlant(fmu_build.build_fmu("lti", 2, interface="me").path, parameters=params, step=0.1, **IO) as me2:
        assert me3.model_exchange and me3.fmi_version == 3 and not cs3.model_exchange
        y_me3, y_cs3, y_me2 = me3.run_trial(u), cs3.run_trial(u), me2.run_trial(u)
    scale = np.max(np.abs(y_cs3.measured))
    assert np.max(np.abs(y_me3.measured - y_cs3.measured)) <= TOLERANCE * scale
    # the same C model and the same solver calls: FMI 3.0 and 2.0 model exchange agree to rounding
    assert np.max(np.abs(y_me3.measured - y_me2.measured)) <= 1e-12 * scale


def test_a_discrete_lti_as_fmi3_model_exchange_is_refused_in_one_line(lti_me3):
    with FmuPlant(lti_me3, parameters=lti_parameters([0.09516], [1.0, -0.9048], True), **IO) as plant:
        with pytest.raises(PlantError) as info:
            plant.run_trial(np.zeros(5))
    message = str(info.value)
    assert "\n" not in message and "fmi3ExitInitializationMode" in message
    assert message.endswith("run it as co-simulation, or set discrete = false for model exchange")


def test_an_fmi3_model_exchange_fmu_through_a_recipe_converges_like_the_co_simulation_build(lti_me3, tmp_path):
    (tmp_path / "me.toml").write_text(RECIPE.format(fmu=lti_me3))
    (tmp_path / "cs.toml").write_text(RECIPE.format(fmu="lti").replace('fmu = "lti"', 'fmu = "lti"\nfmi_version = 3'))
    me = run_recipe(load_recipe(tmp_path / "me.toml"), output=tmp_path / "me")   # isolated: a foreign path
    cs = run_recipe(load_recipe(tmp_path / "cs.toml"), output=tmp_path / "cs")
    e = [m["e_rms"] for m in me.metrics]
    assert me.status == "completed" and len(e) == 6
    assert all(b < a for a, b in zip(e, e[1:])) and e[-1] < 0.2 * e[0], e
    assert e == pytest.approx([m["e_rms"] for m in cs.metrics], rel=0, abs=TOLERANCE * e[0])


def test_a_scheduled_execution_only_fmu_is_still_refused_naming_its_interface():
    md = read_model_description(str(fmu_build.build_fmu("lti", 3, interface="me").path))
    md.scheduledExecution, md.modelExchange = md.modelExchange, None
    assert interface_refusal(md, "x.fmu") == ("x.fmu: the FMU offers only scheduled execution (FMI 3.0 "
                                              "<ScheduledExecution>), which cosim cannot run (expected a "
                                              "<CoSimulation> or <ModelExchange> interface)")


def test_the_fmi3_solver_tolerance_is_the_documented_one():
    assert Fmi3ME.rtol == 1e-10
