"""An FMI 3.0 FMU of our own with array variables and a structural parameter, driven element-wise.

``tests/array_fmus/gain_array`` declares n independent channels x_i <- a x_i + b g_i u_i, y_i = x_i:
its FMI 3.0 build has the arrays ``u`` and ``y`` whose size is the structural parameter ``n``
(UInt64, set in configuration mode); a recipe names single elements (``u[0]``, ``u[2]``)."""

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from cosim.fmu import build as fmu_build
from cosim.cli import main
from cosim.errors import PlantError
from cosim.loop import run_recipe
from cosim.plant import FmuPlant
from cosim.recipe import load_recipe
from cosim.results import read_trial

SOURCES = Path(__file__).resolve().parent / "array_fmus"
A, B, G = 0.9048, 0.09516, (1.0, 2.0, 0.5, 3.0)   # as in gain_array/variables.toml


@pytest.fixture(scope="module")
def array_fmu(tmp_path_factory):
    """The FMI 3.0 build of gain_array, from a copy of fmus/common plus the test-only plant."""
    root = tmp_path_factory.mktemp("array-sources")
    shutil.copytree(fmu_build.source_root() / "common", root / "common")
    shutil.copytree(SOURCES / "gain_array", root / "gain_array")
    old = os.environ.get("COSIM_FMU_SOURCES")
    os.environ["COSIM_FMU_SOURCES"] = str(root)
    try:
        built = fmu_build.build_fmu("gain_array", 3)
    finally:
        if old is None:
            os.environ.pop("COSIM_FMU_SOURCES")
        else:
            os.environ["COSIM_FMU_SOURCES"] = old
    target = root / "gain_array.fmu"
    shutil.copyfile(built.path, target)
    return target


def channel(u: np.ndarray, i: int) -> np.ndarray:
    """The independent computation: y_i[0] = 0, y_i[k+1] = a y_i[k] + b g_i u_i[k]."""
    return signal.lfilter([0.0, B * G[i]], [1.0, -A], u)


def test_the_model_description_has_arrays_and_a_structural_parameter_and_validates(array_fmu):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(array_fmu)) == []
    md = {v.name: v for v in read_model_description(str(array_fmu)).modelVariables}
    assert md["n"].causality == "structuralParameter" and md["n"].type == "UInt64"
    for name in ("u", "y"):
        assert [d.valueReference for d in md[name].dimensions] == [md["n"].valueReference]
    assert "u[0]" not in md


def test_elements_are_driven_and_read_with_the_size_set_in_configuration_mode(array_fmu):
    rng = np.random.default_rng(1)
    u = rng.standard_normal((50, 2))
    with FmuPlant(array_fmu, inputs=["u[0]", "u[2]"], measured=["y[0]", "y[2]"], controlled=["y[2]"],
                  parameters={"n": 3}) as plant:
        assert plant.recorded_names == ["y[0]", "y[2]", "y[1]"]   # the default outputs: every element of n = 3
        for _ in range(2):   # the second trial goes through reset and configuration mode again
            trial = plant.run_trial(u)
            np.testing.assert_allclose(trial.measured[:, 0], channel(u[:, 0], 0), rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(trial.measured[:, 1], channel(u[:, 1], 2), rtol=1e-12, atol=1e-15)
            np.testing.assert_array_equal(trial.controlled[:, 0], trial.measured[:, 1])
            np.testing.assert_array_equal(trial.outputs["y[1]"], 0.0)   # undriven: u[1] keeps its start 0
        with pytest.raises(PlantError, match=r"variable 'y' has 3 elements, index 3 is out of range"):
            FmuPlant(array_fmu, inputs=["u[0]"], measured=["y[3]"], parameters={"n": 3})
        with pytest.raises(PlantError, match=r"'u' is an array of 3 elements: name one element"):
            FmuPlant(array_fmu, inputs=["u"], measured=["y[0]"], parameters={"n": 3})


RECIPE = """
[run]
trials = 8

[plant]
fmu = "{fmu}"
isolate = "never"
ilc_enters = "input"
ilc_input = ["u[0]", "u[2]"]
measured = ["{y0}", "y[2]"]
controlled = ["{y0}", "y[2]"]
parameters = {{ n = 3 }}

[reference]
samples = 100
channels = [
  {{ kind = "point_to_point", positions = [0.0, 1.0, 0.0], start = 1.0, move_time = 3.0, dwell = 2.0 }},
  {{ kind = "point_to_point", positions = [0.0, -0.5, 0.0], start = 1.0, move_time = 3.0, dwell = 2.0 }},
]

[learner]
kind = "heuristic"
kappa = 1.0
delta = 1
"""


def test_a_recipe_drives_two_elements_and_converges_on_the_exact_dynamics(array_fmu, tmp_path):
    path = tmp_path / "arrays.toml"
    path.write_text(RECIPE.format(fmu=array_fmu, y0="y[0]"))
    result = run_recipe(load_recipe(path), output=tmp_path / "run")
    e = [m["e_rms"] for m in result.metrics]
    assert result.status == "completed" and len(e) == 8, result.message
    assert all(b < a for a, b in zip(e, e[1:])) and e[-1] < 0.2 * e[0], e
    for k in range(8):
        trial = read_trial(tmp_path / "run", k)
        u, y = trial["u"], trial["y"]
        np.testing.assert_allclose(y[:, 0], channel(u[:, 0], 0), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(y[:, 1], channel(u[:, 1], 2), rtol=1e-12, atol=1e-15)


def test_an_index_out_of_range_is_one_line_with_exit_code_2(array_fmu, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(RECIPE.format(fmu=array_fmu, y0="y[5]"))
    assert main(["run", str(path), "--output", str(tmp_path / "run"), "-q"]) == 2
    err = capsys.readouterr().err
    assert err == (f"cosim: error: {path}: [plant] gain_array.fmu: variable 'y' has 3 elements, index 5 is out "
                   "of range (use y[0] .. y[2])\n")
    assert not (tmp_path / "run").exists()


def test_a_wrong_array_name_gets_did_you_mean(array_fmu, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(RECIPE.format(fmu=array_fmu, y0="yy[0]"))
    assert main(["run", str(path), "--output", str(tmp_path / "run"), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no variable 'yy[0]' to use as measured output (did you mean 'y[0]'?)" in err


def test_the_fmu_takes_its_size_only_in_configuration_mode(array_fmu, tmp_path):
    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Slave

    md = read_model_description(str(array_fmu))
    fmu = FMU3Slave(guid=md.guid, unzipDirectory=extract(str(array_fmu), str(tmp_path / "x")),
                    modelIdentifier="gain_array")
    fmu.instantiate()
    try:
        with pytest.raises(Exception, match="fmi3SetUInt64"):
            fmu.setUInt64([1], [2])
        fmu.enterConfigurationMode()
        fmu.setUInt64([1], [2])
        fmu.exitConfigurationMode()
        fmu.enterInitializationMode()
        fmu.setFloat64([8], [1.0, 1.0])   # u now holds n = 2 values
        fmu.exitInitializationMode()
        fmu.doStep(0.0, 0.1)
        assert fmu.getFloat64([12], 2) == pytest.approx([B * G[0], B * G[1]], rel=1e-15)
    finally:
        fmu.freeInstance()


def test_inspect_offers_the_elements_to_paste(array_fmu, capsys):
    assert main(["inspect", str(array_fmu)]) == 0
    table = capsys.readouterr().out.split("# paste into a recipe:\n", 1)[1]
    assert 'ilc_input = ["u[0]", "u[1]", "u[2]", "u[3]"]' in table.splitlines()
    assert "# n = 4          # UInt64, fixed, structural" in table.splitlines()
