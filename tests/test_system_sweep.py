"""Sweeps of a system of FMUs: a grid over a component's parameter (each point = a plain ``cosim
run`` with that parameter set), and the component FMUs shipped to Dask workers that share no file
system with the sweep."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cosim.cli import main
from cosim.recipe import load_recipe
from cosim.sweep import run_sweep

RECIPES = Path(__file__).resolve().parent.parent / "recipes"
SPLIT = (RECIPES / "two_mass_split.toml").read_text()
J_M = [0.04, 0.07]          # motor inertia of the mechanics component (its default is 0.05)
TRIALS = 3
KEY = "plant.system.components.mech.parameters.J_m"


def split_recipe(tmp_path: Path, name: str, mech: str = '{ fmu = "two_mass_mechanics" }', extra: str = "") -> Path:
    text = SPLIT.replace('mech = { fmu = "two_mass_mechanics" }', f"mech = {mech}")
    assert text != SPLIT or mech == '{ fmu = "two_mass_mechanics" }'
    path = tmp_path / f"{name}.toml"
    path.write_text(text + extra)
    return path


def plain_run(tmp_path: Path, j_m: float) -> dict:
    """``cosim run`` of the split recipe with J_m written into the recipe: per trial, the controlled
    error at the sweep's evaluation sample (the middle one), its 2-norm and the measured error's."""
    path = split_recipe(tmp_path, f"plain_{j_m}", f'{{ fmu = "two_mass_mechanics", parameters = {{ J_m = {j_m!r} }} }}')
    out = tmp_path / f"run_{j_m}"
    assert main(["run", str(path), "--trials", str(TRIALS), "--output", str(out), "--no-rerun", "-q"]) == 0
    trials = pd.read_parquet(out / "trials")
    got = {"mean_eps": [], "norm2": [], "norm2_measured": []}
    for k in range(TRIALS):
        t = trials[trials.trial == k].sort_values("sample")
        eps, e = t["e_z[0]"].to_numpy(), t["e[0]"].to_numpy()
        got["mean_eps"].append(eps[len(eps) // 2])
        got["norm2"].append(np.sqrt(np.mean(eps ** 2)))
        got["norm2_measured"].append(np.sqrt(np.mean(e ** 2)))
    return got


def per_point(result, point: int) -> dict:
    rows = sorted((r for r in result.stats if r["point"] == point), key=lambda r: r["trial"])
    assert [r["trial"] for r in rows] == list(range(TRIALS)) and all(r["runs"] == 1 for r in rows)
    return {name: [r[name] for r in rows] for name in ("mean_eps", "norm2", "norm2_measured")}


def assert_same(a: dict, b: dict) -> None:
    for name in a:
        assert np.allclose(a[name], b[name], rtol=1e-12, atol=1e-15), name


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    folder = tmp_path_factory.mktemp("plain")
    return {j: plain_run(folder, j) for j in J_M}


def test_a_grid_over_a_components_parameter_gives_each_points_plain_run(tmp_path, plain):
    recipe = load_recipe(split_recipe(tmp_path, "split"))
    result = run_sweep(recipe, runs=1, trials=TRIALS, grid={KEY: J_M}, output=tmp_path / "sweep", write_outputs=False)
    assert not result.failures and [p.label for p in result.points] == [f"{KEY}={j}" for j in J_M]
    for i, j in enumerate(J_M):
        assert_same(per_point(result, i), plain[j])
    # the parameter matters: the two points' errors differ far beyond rounding
    assert abs(plain[J_M[0]]["norm2"][-1] / plain[J_M[1]]["norm2"][-1] - 1) > 1e-3
    # the table tells the points apart although their labels are longer than its column
    rows = result.table.splitlines()[1:3]
    assert rows[0].startswith("...") and rows[0][:40] != rows[1][:40] and "J_m=0.04" in rows[0]


def test_sweep_cases_and_the_plant_parameters_key_set_the_same_component_parameter(tmp_path, plain):
    cases = "\n[sweep]\ncases = [" + ", ".join(f'{{ label = "J_m {j}", "{KEY}" = {j} }}' for j in J_M) + "]\n"
    by_case = run_sweep(load_recipe(split_recipe(tmp_path, "cases", extra=cases)), runs=1, trials=TRIALS,
                        output=tmp_path / "cases", write_outputs=False)
    # [plant] parameters by component: mech.J_m = ... in TOML is the table { mech = { J_m = ... } }
    by_plant = run_sweep(load_recipe(split_recipe(tmp_path, "plant")), runs=1, trials=TRIALS,
                         grid={"plant.parameters.mech.J_m": J_M}, output=tmp_path / "plant", write_outputs=False)
    for result in (by_case, by_plant):
        assert not result.failures
        for i, j in enumerate(J_M):
            assert_same(per_point(result, i), plain[j])


@pytest.mark.parametrize("key, message", [
    ("plant.system.components.mehc.parameters.J_m",
     "sweep override 'plant.system.components.mehc.parameters.J_m': the system has no component 'mehc' "
     "(did you mean 'mech'?); its components are: ctrl, mech"),
    ("plant.system.components.mech.parameters.Jm",
     "component 'mech': plant 'two_mass_mechanics' (FMI 2.0): no variable 'Jm' to use as parameter "
     "(did you mean 'J_m'?)"),
    ("plant.parameters.mehc.J_m", "parameter 'mehc.J_m': no component 'mehc' (did you mean 'mech'?)"),
])
def test_a_misspelt_component_or_parameter_is_one_line_with_did_you_mean(tmp_path, capsys, key, message):
    path = split_recipe(tmp_path, "split")
    assert main(["sweep", str(path), "--runs", "1", "--trials", "1", "--grid", f"{key}=0.04,0.07", "-q",
                 "--output", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and str(path) in err, err


@pytest.mark.slow     # over 8 s on two cores; run with -m slow
def test_a_system_file_sweeps_its_components_parameter_as_plant_parameters(tmp_path, capsys, plain):
    from cosim.fmu.ssp import system_from_table, write_ssp

    spec = system_from_table(load_recipe(RECIPES / "two_mass_split.toml").plant.system, "[plant.system]", RECIPES)
    write_ssp(tmp_path / "split.ssp", spec)
    text = SPLIT.replace("[plant.system]\n", "").replace(
        'components = { ctrl = { fmu = "two_mass_controller" }, mech = { fmu = "two_mass_mechanics" } }\n', "")
    text = text.replace('connections = [["ctrl.torque", "mech.torque"], ["mech.motor_angle", "ctrl.motor_angle"]]\n',
                        "").replace('ilc_enters = "reference"', 'ilc_enters = "reference"\nsystem = "split.ssp"')
    (tmp_path / "ssp.toml").write_text(text)
    assert main(["sweep", str(tmp_path / "ssp.toml"), "--runs", "1", "--grid", f"{KEY}=0.04", "-q",
                 "--output", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "[plant] system is the file 'split.ssp', not a table; set a component's " \
        "parameter as plant.parameters.mech.J_m" in err, err
    result = run_sweep(load_recipe(tmp_path / "ssp.toml"), runs=1, trials=TRIALS, grid={"plant.parameters.mech.J_m": J_M},
                       output=tmp_path / "ssp", write_outputs=False)
    assert not result.failures
    for i, j in enumerate(J_M):
        assert_same(per_point(result, i), plain[j])


def test_a_bare_ssd_packs_into_an_ssp_that_runs_the_same_and_a_source_outside_it_is_refused(tmp_path):
    """What a cluster worker receives for an .ssd (cosim.fmu.ssp.pack_ssd): the same bytes each time,
    the same trial as the .ssd beside its FMUs; a source outside the .ssd's folder is one line."""
    import zipfile

    from cosim.errors import RecipeError
    from cosim.fmu.ssp import pack_ssd, read_system_file, system_from_table, write_ssp
    from cosim.fmu.system import SystemPlant

    spec = system_from_table(load_recipe(RECIPES / "two_mass_split.toml").plant.system, "[plant.system]", RECIPES)
    with zipfile.ZipFile(write_ssp(tmp_path / "split.ssp", spec)) as z:
        z.extractall(tmp_path / "ssd")
    ssd = tmp_path / "ssd" / "SystemStructure.ssd"
    data = pack_ssd(ssd, "[plant] system")
    assert pack_ssd(ssd, "[plant] system") == data
    (tmp_path / "packed.ssp").write_bytes(data)
    u = np.sin(np.linspace(0.0, 3.0, 300))
    trials = []
    for path in (ssd, tmp_path / "packed.ssp"):
        with SystemPlant(read_system_file(str(path), tmp_path, "[plant] system"), inputs=["ctrl.r"],
                         measured=["mech.motor_angle"], controlled=["mech.arm_angle"], isolate="never") as plant:
            trials.append(plant.run_trial(u).outputs)
    assert np.max(np.abs(trials[0]["mech.arm_angle"])) > 0.1
    for name in trials[0]:
        assert np.array_equal(trials[0][name], trials[1][name]), name
    (tmp_path / "ssd" / "resources" / "mech.fmu").rename(tmp_path / "mech.fmu")
    ssd.write_text(ssd.read_text().replace('source="resources/mech.fmu"', 'source="../mech.fmu"'))
    with pytest.raises(RecipeError, match=r"^\[plant\] system: component 'mech' source '\.\./mech\.fmu' climbs out "
                                          r"with '\.\.'; sources must be paths inside the system's folder or archive"):
        pack_ssd(ssd, "[plant] system")
