"""Model exchange with a discrete-time input, FMI 2.0 and 3.0: cosim sets a changed discrete input in
event mode and updates the discrete states there (cosim.fmu.model_exchange.ModelExchange.set_real), as
the standards ask; a continuous input is set in continuous-time mode.

The FMU is our own (tests/held_lag_fmu/held_lag.c, built by tests/held_lag_fmus.py): ``x' = (u - x)/T``
with a continuous input u, a discrete input d taken into the discrete state q at each event, outputs
``y = x`` and ``z = q + C x``.  Like the Modelica Reference-FMUs it refuses d in continuous-time mode,
and it takes d into q only in the event iteration, so a run that skipped either would fail or read
a stale z (a jump of |d| in z, far beyond the tolerance).

Tolerance: cosim and fmpy both integrate with CVode at rtol = 1e-10 (abstol = rtol x nominal 1),
restarted at every communication point (fmpy: at every input event of its table).  Measured against
the co-simulation build, which steps x by its exact ZOH solution, the error of a 41-sample trial is
3.4e-9 (34 rtol) for cosim and for fmpy, and the two differ by 5.5e-10; the bound is 1e-7 of the
outputs' largest value (1000 rtol, 30 times the measured error).
"""

import sys
from pathlib import Path

import fmpy
import numpy as np
import pyarrow.parquet as pq
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model
from fmpy.fmi3 import FMU3Model
from fmpy.validation import validate_fmu

from cosim.fmu.plant import FmuPlant
from cosim.loop import run_recipe
from cosim.recipe import load_recipe

sys.path.insert(0, str(Path(__file__).resolve().parent))
from held_lag_fmus import STEP, build_held_lag  # noqa: E402

TOLERANCE = 1e-7   # of max|output|; see the module docstring
IO = {"inputs": ["u", "d"], "measured": ["y", "z"], "controlled": ["y", "z"]}
N = 41
U = np.sin(np.arange(N) * 0.3) + 0.2
D = np.repeat([0.0, 1.0, 1.0, -0.5], [7, 11, 9, 14])   # changes at samples 7 and 27, set unchanged between


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("held_lag")
    return {(v, kind): build_held_lag(tmp, v, (kind,)) for v in (2, 3) for kind in ("model_exchange", "co_simulation")}


def fmpy_simulation(fmu: Path, u: np.ndarray, d: np.ndarray) -> np.ndarray:
    """fmpy's own ME loop (simulate_fmu) on the held inputs: (y, z) at each sample."""
    t = np.arange(len(u)) * STEP
    # held as fmpy's input table holds a value: each new one at a repeated time point (an input event)
    rows = list(zip(np.repeat(t, 2)[1:], np.repeat(u, 2)[:-1], np.repeat(d, 2)[:-1]))
    signals = np.array(rows, dtype=[("time", float), ("u", float), ("d", float)])
    result = fmpy.simulate_fmu(str(fmu), fmi_type="ModelExchange", stop_time=t[-1], output_interval=STEP,
                               input=signals, output=["y", "z"], relative_tolerance=1e-10, record_events=False)
    assert np.allclose(result["time"], t, rtol=0, atol=1e-12)
    return np.column_stack([result["y"], result["z"]])


@pytest.mark.parametrize("version", [2, 3])
def test_the_fmu_refuses_its_discrete_input_in_continuous_time_mode(fmus, version, tmp_path):
    """What makes the other tests able to fail: set d outside event mode and the FMU says no."""
    path = fmus[version, "model_exchange"]
    assert validate_fmu(str(path)) == [] and validate_fmu(str(fmus[version, "co_simulation"])) == []
    md = read_model_description(str(path))
    kind = FMU2Model if version == 2 else FMU3Model
    fmu = kind(guid=md.guid, unzipDirectory=extract(str(path), unzipdir=str(tmp_path / "x")),
               modelIdentifier="held_lag", instanceName="probe")
    logged = []   # our own logger, kept alive here: fmpy's default one goes through its logger proxy,
    # which holds one native callback per process (another plant's, since freed, after cosim ran one)
    if version == 2:
        from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(lambda env, name, status, category, message: logged.append(status))
        fmu.instantiate(callbacks=callbacks)
    else:
        fmu.instantiate(logMessage=lambda env, status, category, message: logged.append(status))
    if version == 2:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.newDiscreteStates()
        set_real = fmu.setReal
    else:
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.updateDiscreteStates()
        set_real = fmu.setFloat64
    fmu.enterContinuousTimeMode()
    set_real([1], [0.5])                     # u, continuous: fine here
    with pytest.raises(FMICallException, match="status 3"):
        set_real([2], [1.0])                 # d, discrete: event mode only
    assert logged == [3]
    fmu.enterEventMode()
    set_real([2], [1.0])
    fmu.freeInstance()


@pytest.mark.parametrize("version", [2, 3])
def test_a_trial_equals_fmpy_and_the_exact_co_simulation_step(fmus, version):
    u = np.column_stack([U, D])
    with FmuPlant(fmus[version, "model_exchange"], **IO) as me, FmuPlant(fmus[version, "co_simulation"], **IO) as cs:
        assert me.model_exchange and not cs.model_exchange
        ours, exact = me.run_trial(u).measured, cs.run_trial(u).measured
        assert np.array_equal(me.run_trial(u).measured, ours)   # the next trial (after a reset) is the same
    theirs = fmpy_simulation(fmus[version, "model_exchange"], U, D)
    scale = np.max(np.abs(exact))
    assert np.max(np.abs(ours - theirs)) <= TOLERANCE * scale
    assert np.max(np.abs(ours - exact)) <= TOLERANCE * scale
    # z jumps with d at the samples where it changes (q was updated in the event iteration there)
    assert ours[7, 1] - ours[6, 1] == pytest.approx(1.0 + 0.5 * (ours[7, 0] - ours[6, 0]), abs=1e-9)
    assert ours[27, 1] - ours[26, 1] == pytest.approx(-1.5 + 0.5 * (ours[27, 0] - ours[26, 0]), abs=1e-9)


RECIPE = """[run]
trials = 9
[plant]
fmu = "{fmu}"
ilc_enters = "input"
ilc_input = ["u", "d"]
measured = ["y", "z"]
controlled = ["y", "z"]
isolate = "{isolate}"
[reference]
samples = 41
channels = [{{ kind = "one_minus_cosine", amplitude = 0.5, period = 2.0, end = 2.0 }},
            {{ kind = "filtered_steps", times = [0.3, 1.2], heights = [1.0, -0.6], cutoff_hz = 2.0 }}]
[learner]
kind = "model_free"
[log]
rerun = false
plot = false
"""


@pytest.mark.parametrize("version", [2, 3])
def test_a_two_channel_ilc_converges_and_its_trial_equals_fmpy(fmus, version, tmp_path):
    fmu = fmus[version, "model_exchange"]
    # FMI 2.0 isolated (the default for a foreign FMU), FMI 3.0 in this process (the time of a child saved)
    (tmp_path / "r.toml").write_text(RECIPE.format(fmu=fmu, isolate="auto" if version == 2 else "never"))
    run = run_recipe(load_recipe(tmp_path / "r.toml"), output=tmp_path / "run")
    assert run.status == "completed"
    current = [m["e_rms"] for m in run.metrics if m["is_current_input"]]
    assert len(current) == 3 and current[1] < current[0] and current[2] < 0.1 * current[0], current
    last = max(m["trial"] for m in run.metrics if m["is_current_input"])
    table = pq.read_table(tmp_path / "run" / "trials" / f"trial_{last:05d}.parquet").to_pydict()
    u, d = np.array(table["u[0]"]), np.array(table["u[1]"])
    assert len(np.unique(d)) > 2   # the learned discrete input moves from sample to sample
    ours = np.column_stack([table["y[0]"], table["y[1]"]])
    theirs = fmpy_simulation(fmu, u, d)
    assert np.max(np.abs(ours - theirs)) <= TOLERANCE * np.max(np.abs(theirs))
