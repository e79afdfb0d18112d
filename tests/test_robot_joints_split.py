"""robot_joints split into robot_joints_controller + robot_joints_mechanics (issue 17): connected by
cosim's system master (Gauss–Seidel, native loop and Python master) the two FMUs give the monolithic
robot_joints's trial bit for bit when the arm starts where robot_joints starts it, for both FMI
versions, because the split is exact at the controller's sample instants (fmus/robot_joints/README.md);
recipes/robot_joints_split.toml gives robot_joints_heuristic's trials to 1e-12."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from fmpy import read_model_description

from cosim.cli import main
from cosim.fmu import build as fmu_build
from cosim.fmu.ssp import system_from_table
from cosim.fmu.system import SystemPlant, open_recipe_system
from cosim.loop import run_recipe
from cosim.plant import open_plant
from cosim.recipe import load_recipe
from cosim.robot import default_geometry

HERE = Path(__file__).resolve().parent
RECIPES = HERE.parent / "recipes"
AXES = range(3)
CONNECTIONS = [f"ctrl.torque[{i}] -> mech.torque[{i}]" for i in AXES] + [f"mech.q[{i}] -> ctrl.q[{i}]" for i in AXES]
# the monolithic output and the split system's output that must equal it
SAME = {**{f"q[{i}]": f"mech.q[{i}]" for i in AXES}, **{f"torque[{i}]": f"ctrl.torque[{i}]" for i in AXES},
        **{f"tcp_{c}": f"mech.tcp_{c}" for c in "xyz"}}
N = 300    # 1.2 s at 4 ms


def reference() -> np.ndarray:
    """Joint references near p1 of the robot recipes with an ILC-like correction, as r + u_k: moves of
    a few centimetres at the tool, fast enough for the velocity loops and friction to matter."""
    t = np.arange(N) * 0.004
    start = np.array([0.07677189126977804, 0.8779695281136128, -0.5990491790215933])
    move = np.stack([0.04 * np.sin(2 * np.pi * 0.8 * t), 0.03 * (1 - np.cos(2 * np.pi * 1.1 * t)),
                     -0.05 * np.sin(2 * np.pi * 0.6 * t) ** 2], axis=1)
    return start + move + 1e-3 * np.sin(2 * np.pi * 5.0 * t)[:, None] * np.exp(-t)[:, None]


def split_parameters(parameters: dict) -> tuple[dict, dict]:
    """robot_joints's parameters shared out between the halves, by their variable tables."""
    ctrl = {v.name for v in fmu_build.load_table("robot_joints_controller").variables}
    mech = {v.name for v in fmu_build.load_table("robot_joints_mechanics").variables}
    ctrl, mech = ({name.partition("[")[0] for name in half} for half in (ctrl, mech))   # "n[1]" goes where "n" does
    return ({k: v for k, v in parameters.items() if k.partition("[")[0] in ctrl},
            {k: v for k, v in parameters.items() if k.partition("[")[0] in mech})


def split_system(version: int, r0: np.ndarray, parameters: dict) -> SystemPlant:
    ctrl, mech = split_parameters(parameters)
    mech = {**mech, **{f"q0[{i}]": float(r0[i]) for i in AXES}}   # where robot_joints starts the arm
    spec = system_from_table({"components": {"ctrl": {"fmu": "robot_joints_controller", "fmi_version": version,
                                                      "parameters": ctrl},
                                             "mech": {"fmu": "robot_joints_mechanics", "fmi_version": version,
                                                      "parameters": mech}},
                              "connections": CONNECTIONS}, "[plant.system]", HERE)
    return SystemPlant(spec, inputs=[f"ctrl.q_ref[{i}]" for i in AXES], measured=[f"mech.q[{i}]" for i in AXES],
                       controlled=[f"mech.tcp_{c}" for c in "xyz"], isolate="never")


@pytest.mark.parametrize("parameters", [{}, {"gravity_compensation": False, "coulomb": False, "m3": 30.0,
                                             "n[2]": 80.0, "substeps": 3}],
                         ids=["defaults", "other-physics"])
@pytest.mark.parametrize("version", [2, 3])
def test_the_split_system_gives_the_monolithic_trial_bit_for_bit(version, parameters):
    """Same operations in the same order on the same numbers: nothing to round differently, so the
    trial is equal to the last bit (the issue asks 1e-12); the native system loop and the Python master
    both."""
    r = reference()
    with open_plant("robot_joints", fmi_version=version, parameters=parameters, isolate="never") as plant:
        mono = plant.run_trial(r).outputs
    with split_system(version, r[0], parameters) as system:
        assert system._native() is not None          # the native system loop ran this trial
        fast = system.run_trial(r).outputs
        system.native = False
        slow = system.run_trial(r).outputs
    tcp = np.stack([mono[f"tcp_{c}"] for c in "xyz"], axis=1)
    assert np.max(np.linalg.norm(tcp - tcp[0], axis=1)) > 0.02      # the tool really moves (cm)
    for split in (fast, slow):
        worst = {a: float(np.max(np.abs(mono[a] - split[b]))) for a, b in SAME.items()}
        assert all(x <= 1e-12 for x in worst.values()), worst
        assert all(np.array_equal(mono[a], split[b]) for a, b in SAME.items()), worst


def test_the_split_recipe_gives_the_monolithic_trials_to_1e_12(tmp_path):
    """Through ``cosim run``.  Trial 0 is bit for bit.  From trial 1 on the learner's u_k(0) is not
    exactly 0 (the zero-phase Q filter spreads the error back to the first sample, ~1e-14), and
    robot_joints starts its arm at the first sample of r + u_k while the mechanics start at q0 = r(0):
    the trials then differ by that start offset and nothing else."""
    runs = {}
    for name, recipe in (("split", RECIPES / "robot_joints_split.toml"),
                         ("whole", RECIPES / "robot_joints_heuristic.toml")):
        assert main(["run", str(recipe), "--trials", "3", "--output", str(tmp_path / name), "--no-rerun", "-q"]) == 0
        runs[name] = pd.read_parquet(tmp_path / name / "trials")
    split, whole = runs["split"], runs["whole"]
    assert sorted(set(split.trial)) == [0, 1, 2]
    columns = [f"{s}[{i}]" for s in ("r", "u", "y", "z", "e", "e_z") for i in AXES]
    pairs = [(c, c) for c in columns] + [(f"out:ctrl.torque[{i}]", f"out:torque[{i}]") for i in AXES]
    first = split.trial == 0
    for a, b in pairs:
        assert np.array_equal(split[a][first].to_numpy(), whole[b][first].to_numpy()), a
    for k in (1, 2):
        at = split.trial == k
        offset = np.max(np.abs(whole[[f"u[{i}]" for i in AXES]][at].to_numpy()[0]))
        assert 0 < offset < 1e-13
        for c in columns:
            gap = np.max(np.abs(split[c][at].to_numpy() - whole[c][at].to_numpy()))
            assert gap <= 1e-12 and gap <= 2 * offset, (k, c, gap, offset)
    assert np.max(np.abs(split["u[1]"].to_numpy())) > 1e-4        # the learner did move u


def test_the_python_master_runs_the_split_recipe_as_the_native_loop(tmp_path):
    """run_recipe on the recipe's system with the Python master: the native loop's trials."""
    recipe = load_recipe(RECIPES / "robot_joints_split.toml")
    runs = []
    for native in (True, False):
        plant = open_recipe_system(recipe)
        try:
            plant.native = native
            run_recipe(recipe, trials=2, output=tmp_path / str(native), plant=plant)
        finally:
            plant.close()
        runs.append(pd.read_parquet(tmp_path / str(native) / "trials"))
    fast, slow = runs
    assert np.max(np.abs(fast["u[0]"].to_numpy())) > 1e-5
    for c in fast.columns:
        assert np.array_equal(fast[c].to_numpy(), slow[c].to_numpy()), c


@pytest.mark.parametrize("version", [2, 3])
def test_the_mechanics_hold_the_torques_over_a_step_of_several_samples(version):
    """Stepped at 2 Ts, the mechanics integrate two samples with the torques held: the same as two
    steps of Ts with the torques repeated, at every second sample (the same RK4 substeps either way)."""
    rng = np.random.default_rng(3)
    torque = rng.normal(0.0, 0.5, (150, 3))
    path = fmu_build.build_fmu("robot_joints_mechanics", version).path
    trials = []
    for h, u in ((0.008, torque), (0.004, np.repeat(torque, 2, axis=0))):
        with open_plant(path, inputs=[f"torque[{i}]" for i in AXES], measured=[f"q[{i}]" for i in AXES],
                        controlled=["tcp_x", "tcp_y", "tcp_z"], step=h, isolate="never") as plant:
            trials.append(plant.run_trial(u).outputs)
    for name in [f"q[{i}]" for i in AXES] + ["tcp_x", "tcp_y", "tcp_z"]:
        assert np.ptp(trials[0][name]) > 1e-3
        assert np.array_equal(trials[0][name], trials[1][name][::2][:150]), name


@pytest.mark.parametrize("version", [2, 3])
def test_the_model_descriptions_declare_the_feedthrough(version):
    """The controller's torques depend on its inputs within a step; the mechanics' outputs on none (so
    an importer orders the system controller first, with no algebraic loop)."""
    def dependencies(name):
        md = read_model_description(str(fmu_build.build_fmu(name, version).path))
        return {o.variable.name: None if o.dependencies is None else sorted(d.name for d in o.dependencies)
                for o in md.outputs}
    inputs = sorted([f"q_ref[{i}]" for i in AXES] + [f"q[{i}]" for i in AXES])
    assert dependencies("robot_joints_controller") == {f"torque[{i}]": inputs for i in AXES}
    assert dependencies("robot_joints_mechanics") == {**{f"q[{i}]": [] for i in AXES},
                                                      **{f"tcp_{c}": [] for c in "xyz"}}


def test_the_split_halves_share_the_monolithic_plants_variables():
    """Same names, units and start values as in robot_joints; between them the halves take every
    parameter of robot_joints, and add only the mechanics' start angles q0."""
    whole = {v.name: v for v in fmu_build.load_table("robot_joints").variables}
    ctrl = {v.name: v for v in fmu_build.load_table("robot_joints_controller").variables}
    mech = {v.name: v for v in fmu_build.load_table("robot_joints_mechanics").variables}
    for half in (ctrl, mech):
        for name, v in half.items():
            if name.startswith("q0["):
                continue
            twin = whole[name]   # ctrl.q and mech.torque: robot_joints's outputs, inputs of a half now
            assert (v.unit, v.start if v.causality == "parameter" else None) == \
                   (twin.unit, twin.start if v.causality == "parameter" else None), name
    def parameters(table):
        return {n for n, v in table.items() if v.causality == "parameter"}
    assert parameters(ctrl) | parameters(mech) == parameters(whole) | {f"q0[{i}]" for i in AXES}
    assert {"J1", "J_m[0]", "f_c[0]", "substeps"}.isdisjoint(ctrl)      # the controller models gravity only


def test_the_split_recipe_starts_the_mechanics_at_its_first_reference_sample():
    """The recipe's q0 literals are the inverse kinematics of its start point to the last bit (what
    robot_joints_heuristic starts its arm at in trial 0), so a change of the arm's default geometry
    cannot leave the split recipe starting somewhere else unnoticed."""
    raw = tomllib.loads((RECIPES / "robot_joints_split.toml").read_text())
    q0 = raw["plant"]["system"]["components"]["mech"]["parameters"]
    first = default_geometry().inverse(np.array(raw["reference"]["start_point"]))
    assert [q0[f"q0[{i}]"] for i in AXES] == [float(x) for x in first]
