"""``[plant] interface = "co_simulation" | "model_exchange"``: which interface of an FMU that offers both
runs (default co-simulation), as ``cosim inspect`` proposes it; an interface the FMU does not offer,
or a misspelt one, is refused in one line naming the key.

The FMU is our own held_lag (tests/held_lag_fmus.py), offering both: its co-simulation interface
steps x by the exact ZOH solution, its model exchange is integrated by cosim with CVode at rtol =
1e-10, so the two agree to the solver's tolerance, 1e-7 of max|output| (see test_me_discrete_inputs).
"""

import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from cosim.errors import PlantError
from cosim.fmu.opening import open_plant
from cosim.fmu.plant import FmuPlant

sys.path.insert(0, str(Path(__file__).resolve().parent))
from held_lag_fmus import build_held_lag  # noqa: E402
from hostile import assert_ok, assert_refused, cli, write_recipe  # noqa: E402
from test_me_discrete_inputs import D, IO, TOLERANCE, U  # noqa: E402

PICK = '# interface = "model_exchange"'
TASK = """[run]
trials = 3
[reference]
samples = 41
channels = [{ kind = "one_minus_cosine", amplitude = 0.5, period = 2.0, end = 2.0 },
            { kind = "filtered_steps", times = [0.3], heights = [1.0], cutoff_hz = 2.0 }]
[learner]
kind = "model_free"
[log]
rerun = false
plot = false
"""


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    return build_held_lag(tmp_path_factory.mktemp("held_lag"), 3)


def test_inspect_offers_both_and_each_pasted_table_runs_and_they_agree(both, tmp_path):
    shown = cli(["inspect", both])
    assert_ok(shown)
    assert ('interfaces          co-simulation (held_lag), model exchange (held_lag); runs as co-simulation '
            'unless [plant] interface = "model_exchange"') in shown.out
    table = shown.out[shown.out.index("# paste into a recipe:\n"):]
    assert table.count(PICK) == 1
    table += '\nisolate = "never"\n'   # in this process: two child processes would double the test's time
    pasted = {"co_simulation": table, "model_exchange": table.replace(PICK, PICK.removeprefix("# "))}
    outputs = {}
    for interface, plant in pasted.items():
        recipe = write_recipe(tmp_path, TASK + plant, f"{interface}.toml")
        assert_ok(cli(["run", recipe, "--output", tmp_path / interface]))
        summary = json.loads((tmp_path / interface / "summary.json").read_text())
        assert summary["plant"]["interface"] == interface   # what ran, stated
        trials = sorted((tmp_path / interface / "trials").glob("trial_*.parquet"))
        assert len(trials) == 3
        outputs[interface] = np.array([[pq.read_table(t).column(c).to_numpy() for c in ("y[0]", "y[1]")]
                                       for t in trials])
    scale = np.max(np.abs(outputs["co_simulation"]))
    assert np.max(np.abs(outputs["model_exchange"] - outputs["co_simulation"])) <= TOLERANCE * scale


def test_the_default_is_co_simulation_and_each_choice_runs_its_interface(both):
    u = np.column_stack([U, D])
    runs = {}
    for interface in (None, "auto", "co_simulation", "model_exchange"):
        with FmuPlant(both, interface=interface, **IO) as plant:
            assert plant.model_exchange == (interface == "model_exchange")
            # model exchange steps in Python; co-simulation in the native loop (where a compiler is)
            assert (plant._native_stepper() is None) >= plant.model_exchange
            runs[interface] = plant.run_trial(u).measured
    assert np.array_equal(runs[None], runs["co_simulation"]) and np.array_equal(runs["auto"], runs[None])
    difference = np.max(np.abs(runs["model_exchange"] - runs["co_simulation"]))
    assert 0 < difference <= TOLERANCE * np.max(np.abs(runs["co_simulation"]))   # integrated, not stepped


def test_a_bundled_plant_runs_as_model_exchange_from_its_model_exchange_build():
    with open_plant("lti", interface="model_exchange") as me, open_plant("lti") as cs:
        assert me.model_exchange and me.path.name.startswith("fmi2me-")
        assert not cs.model_exchange and cs.interface == "co_simulation"
    with pytest.raises(PlantError, match=r"^plant 'two_mass': interface = \"model_exchange\" is not offered: "
                                         r"the bundled plant is built for co-simulation only \(did you mean "
                                         r"interface = \"co_simulation\"\?\)$"):
        open_plant("two_mass", interface="model_exchange")


def test_an_interface_the_fmu_does_not_offer_is_one_line(tmp_path):
    only_cs = build_held_lag(tmp_path, 2, ("co_simulation",))
    recipe = write_recipe(tmp_path, TASK + f'[plant]\nfmu = "{only_cs}"\ninterface = "model_exchange"\n'
                          'ilc_input = ["u", "d"]\nmeasured = ["y", "z"]\nisolate = "never"\n')
    line = assert_refused(cli(["run", recipe, "--output", tmp_path / "run"]))
    assert line == (f'cosim: error: {recipe}: [plant] {only_cs.name}: interface = "model_exchange" is not offered: the FMU '
                    'offers only "co_simulation" (did you mean interface = "co_simulation"?)')
    assert not (tmp_path / "run" / "trials").exists()
    with pytest.raises(PlantError) as isolated:   # the same line from the FMU's child process
        open_plant(only_cs, inputs=["u", "d"], interface="model_exchange", isolate="always")
    assert str(isolated.value) == line.split(": [plant] ", 1)[1]


def test_a_misspelt_interface_is_one_line_with_a_did_you_mean(both, tmp_path):
    recipe = write_recipe(tmp_path, TASK + f'[plant]\nfmu = "{both}"\ninterface = "model-exchange"\n')
    line = assert_refused(cli(["run", recipe]))
    assert line.startswith(f"cosim: error: {recipe}: [plant] interface: expected one of "), line
    assert "'auto', 'co_simulation', 'model_exchange'" in line and "did you mean 'model_exchange'" in line, line
