"""two_mass split into two_mass_controller + two_mass_mechanics: connected by hand (tests/split_system.py,
Gauss-Seidel, controller first) the two FMUs give the monolithic two_mass's trial to 1e-12, for both FMI
versions, because the split is exact at the controller's sample instants (fmus/two_mass/README.md)."""

import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

from cosim.fmu import build as fmu_build
from cosim.errors import BuildError
from cosim.plant import open_plant
from cosim.references import PointToPoint

from split_system import Component, gauss_seidel

CONNECTIONS = [("ctrl.torque", "mech.torque"), ("mech.motor_angle", "ctrl.motor_angle")]
# the monolithic output and the split system's output that must equal it
SAME = {"motor_angle": "mech.motor_angle", "arm_angle": "mech.arm_angle",
        "arm_acceleration": "mech.arm_acceleration", "motor_torque": "ctrl.torque"}
N = 2001   # recipes/two_mass_heuristic.toml: 2 s at 1 ms


def reference_with_correction() -> np.ndarray:
    """The reference of recipes/two_mass_heuristic.toml plus an ILC-like correction, as r + u_k."""
    t = np.arange(N) * 0.001
    r = PointToPoint(positions=(0.0, 1.0, 0.0), start=0.1, move_time=0.6, dwell=0.4)(t, None)
    return r + 0.02 * np.sin(2 * np.pi * 3.0 * t) * np.exp(-t)


def split_parameters(parameters: dict) -> tuple[dict, dict]:
    """two_mass's parameters shared out between the halves (Ts goes to both)."""
    ctrl = {k: v for k, v in parameters.items() if k in ("K_p", "K_d", "T_f", "Ts")}
    mech = {k: v for k, v in parameters.items() if k not in ("K_p", "K_d", "T_f")}
    return ctrl, mech


def run_split(version: int, r: np.ndarray, parameters: dict | None = None, order=("ctrl", "mech"), h: float = 0.001,
              mechanics=None):
    ctrl_params, mech_params = split_parameters(parameters or {})
    ctrl = Component(fmu_build.build_fmu("two_mass_controller", version).path, "ctrl", ctrl_params)
    mech = Component(mechanics or fmu_build.build_fmu("two_mass_mechanics", version).path, "mech", mech_params)
    try:
        return gauss_seidel({"ctrl": ctrl, "mech": mech}, CONNECTIONS, lambda n: {"ctrl.r": r[n]}, len(r), h,
                            order=order)
    finally:
        ctrl.close()
        mech.close()


def run_monolithic(version: int, r: np.ndarray, parameters: dict | None = None) -> dict:
    with open_plant("two_mass", fmi_version=version, parameters=parameters, isolate="never") as plant:
        return plant.run_trial(r).outputs


def worst(mono: dict, split: dict) -> dict:
    """Per output: the largest difference relative to the output's largest magnitude."""
    return {a: float(np.max(np.abs(mono[a] - split[b])) / np.max(np.abs(mono[a]))) for a, b in SAME.items()}


@pytest.mark.parametrize("parameters", [{}, {"k": 800.0, "d": 0.2, "J_a": 0.15, "K_p": 40.0, "T_f": 0.004}],
                         ids=["defaults", "other-physics"])
@pytest.mark.parametrize("version", [2, 3])
def test_the_split_system_gives_the_monolithic_trial_to_1e_12(version, parameters):
    r = reference_with_correction()
    mono = run_monolithic(version, r, parameters)
    split = run_split(version, r, parameters)
    assert np.max(np.abs(mono["arm_angle"])) > 0.9          # the joint really moves (0 -> 1 rad -> 0)
    assert all(x <= 1e-12 for x in worst(mono, split).values()), worst(mono, split)


def test_the_wrong_order_is_not_exact():
    """Mechanics first: it gets the controller's torque before the controller saw sample n's motor angle
    (the torque of n - 1's inputs, one sample late), which the closed loop turns into a visible error."""
    r = reference_with_correction()
    late = run_split(2, r, order=("mech", "ctrl"))
    assert worst(run_monolithic(2, r), late)["arm_angle"] > 1e-3


@pytest.mark.parametrize("version", [2, 3])
def test_the_mechanics_hold_the_torque_over_a_step_of_several_samples(version):
    """Stepped at 2 Ts, the mechanics take two ZOH steps of Ts with the torque held: the same as two
    steps of Ts with the torque repeated, at every second sample."""
    rng = np.random.default_rng(2)
    torque = rng.normal(0.0, 1.0, 300)
    path = fmu_build.build_fmu("two_mass_mechanics", version).path
    trials = []
    for h, u in ((0.002, torque), (0.001, np.repeat(torque, 2))):
        with open_plant(path, inputs=["torque"], measured=["motor_angle"], controlled=["arm_angle"], step=h,
                        isolate="never") as plant:
            trials.append(plant.run_trial(u).outputs)
    for name in ("motor_angle", "arm_angle", "arm_acceleration"):
        assert np.max(np.abs(trials[0][name])) > 0
        assert np.max(np.abs(trials[0][name] - trials[1][name][::2])) <= 1e-12 * np.max(np.abs(trials[0][name]))


@pytest.mark.parametrize("version", [2, 3])
def test_the_model_descriptions_declare_the_feedthrough(version):
    """The controller's torque depends on both its inputs within a step; the mechanics' outputs on none
    (so an importer can order the system, controller first, with no algebraic loop)."""
    def dependencies(name):
        md = read_model_description(str(fmu_build.build_fmu(name, version).path))
        return {o.variable.name: None if o.dependencies is None else sorted(d.name for d in o.dependencies)
                for o in md.outputs}
    assert dependencies("two_mass_controller") == {"torque": ["motor_angle", "r"]}
    assert dependencies("two_mass_mechanics") == {"motor_angle": [], "arm_angle": [], "arm_acceleration": []}


def test_the_split_halves_share_the_monolithic_plants_variables():
    """Same names, units and start values as in two_mass: one table per plant, no second meaning."""
    whole = {v.name: v for v in fmu_build.load_table("two_mass").variables}
    ctrl = {v.name: v for v in fmu_build.load_table("two_mass_controller").variables}
    mech = {v.name: v for v in fmu_build.load_table("two_mass_mechanics").variables}
    assert set(ctrl) == {"K_p", "K_d", "T_f", "Ts", "r", "motor_angle", "torque"}
    assert set(mech) == {"J_m", "J_a", "k", "d", "f_m", "k_u", "r_g", "Ts", "torque", "motor_angle", "arm_angle",
                         "arm_acceleration"}
    for half in (ctrl, mech):
        for name, v in half.items():
            twin = whole.get(name) or whole["motor_torque"]
            assert (v.unit, v.start if v.causality == "parameter" else None) == \
                   (twin.unit, twin.start if v.causality == "parameter" else None), name


def test_each_component_alone_in_the_c_driver_computes_its_part_of_the_monolithic_trial():
    """cosim.bench times each half alone in the C driver, driven by the signals it sees in the closed
    loop; what it computes there is the monolithic trial's (a benchmark figure, no time asserted)."""
    from cosim.bench import split_components

    figures = split_components(n_samples=300, repeats=1)
    assert figures["identical"]
    assert figures["ctrl"] > 0 and figures["mech"] > 0 and figures["sum"] == figures["ctrl"] + figures["mech"]


RECIPES = Path(__file__).resolve().parent.parent / "recipes"


def recipe_table(name: str) -> dict:
    return tomllib.loads((RECIPES / name).read_text())


def check_system(recipe: dict, variables_of) -> None:
    """Every connection goes from a component's output to another's input, and the recipe's ILC input,
    measured and controlled signals are the system's free input and its outputs."""
    system = recipe["plant"]["system"]
    kinds = {name: variables_of(spec["fmu"]) for name, spec in system["components"].items()}

    def causality(signal):
        component, variable = signal.split(".", 1)
        return kinds[component][variable]
    assert all(causality(a) == "output" and causality(b) == "input" for a, b in system["connections"])
    connected = {b for _, b in system["connections"]}
    free = {f"{c}.{v}" for c, vs in kinds.items() for v, k in vs.items() if k == "input"} - connected
    assert set(recipe["plant"]["ilc_input"]) == free == {"ctrl.r"}
    assert all(causality(s) == "output" for s in recipe["plant"]["measured"] + recipe["plant"]["controlled"])


def test_the_split_recipe_is_two_mass_heuristic_on_the_two_fmu_system():
    split, whole = recipe_table("two_mass_split.toml"), recipe_table("two_mass_heuristic.toml")
    assert {k: v for k, v in split.items() if k != "plant"} == {k: v for k, v in whole.items() if k != "plant"}
    assert split["plant"]["ilc_enters"] == whole["plant"]["ilc_enters"]
    assert [s.split(".", 1)[1] for s in split["plant"]["measured"] + split["plant"]["controlled"]] == \
        whole["plant"]["measured"] + whole["plant"]["controlled"]
    check_system(split, lambda fmu: {v.name: v.causality for v in fmu_build.load_table(fmu).variables})


@pytest.mark.parametrize("spec, message", [
    ('depends_on = ["torqe"]', "variables.motor_angle.depends_on: 'torqe' is not an input (did you mean 'torque'?); "
                               "inputs are: torque"),
    ('depends_on = "torque"', "variables.motor_angle.depends_on: only an output has one, a list of the inputs it "
                              "depends on within a step (expected a list of names but was 'torque')"),
])
def test_a_wrong_depends_on_names_the_table_and_key(tmp_path, monkeypatch, spec, message):
    sources = tmp_path / "fmus"
    for folder in ("common", "two_mass_mechanics"):
        shutil.copytree(fmu_build.source_root() / folder, sources / folder)
    table = sources / "two_mass_mechanics" / "variables.toml"
    table.write_text(table.read_text().replace('motor_angle = { causality = "output", unit = "rad", depends_on = []',
                                               f'motor_angle = {{ causality = "output", unit = "rad", {spec}'))
    with pytest.raises(BuildError) as info:
        fmu_build.load_table("two_mass_mechanics", sources)
    assert str(info.value) == f"{table}: {message}"
