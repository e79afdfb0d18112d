"""robot_joints against the paper's identified models, an independent model of its dynamics, and
its own kinematics."""

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import control as ct
import numpy as np
import pytest
from fmpy.validation import validate_fmu

from cosim.fmu import build as fmu_build
from cosim.identify import experiment, fit_arx, prbs
from cosim.plant import check_plant, open_plant
from cosim.recipe import load_recipe
from cosim.robot import default_geometry

ROOT = Path(__file__).resolve().parent.parent
RECIPE = ROOT / "recipes" / "robot_joints_heuristic.toml"
P1 = np.array([1.3, 0.1, 0.66])
START = {v.name: v.start for v in fmu_build.load_table("robot_joints").variables}


def nominal():
    return default_geometry().inverse(P1)


# --- an independent model of the arm: M(q) and gravity from link Jacobians and the potential ----

def _frames(q):
    c1, s1 = np.cos(q[0]), np.sin(q[0])
    er, et, ez = np.array([c1, s1, 0.0]), np.array([-s1, c1, 0.0]), np.array([0.0, 0.0, 1.0])
    up = np.sin(q[1]) * er + np.cos(q[1]) * ez
    up_x = np.cos(q[1]) * er - np.sin(q[1]) * ez
    fore = np.cos(q[1] + q[2]) * er - np.sin(q[1] + q[2]) * ez
    fore_z = np.sin(q[1] + q[2]) * er + np.cos(q[1] + q[2]) * ez
    shoulder = START["a1"] * er + START["d1"] * ez
    elbow = shoulder + START["a2"] * up
    return er, et, ez, up, up_x, fore, fore_z, shoulder, elbow


def mass_matrix(q):
    """sum_i m_i Jv_i^T Jv_i + Jw_i^T I_i Jw_i, plus the reflected motor inertias n^2 J_m."""
    er, et, ez, up, up_x, fore, fore_z, shoulder, elbow = _frames(q)
    c2 = shoulder + 0.5 * START["a2"] * up
    c3 = elbow + START["c3"] * fore
    zero = np.zeros(3)
    Jv2 = np.column_stack([np.cross(ez, c2), np.cross(et, c2 - shoulder), zero])
    Jv3 = np.column_stack([np.cross(ez, c3), np.cross(et, c3 - shoulder), np.cross(et, c3 - elbow)])
    Jw = [np.column_stack([ez, zero, zero]), np.column_stack([ez, et, zero]), np.column_stack([ez, et, et])]
    rod2 = START["m2"] * START["a2"] ** 2 / 12
    rod3 = START["m3"] * START["a3"] ** 2 / 12
    inertia = [START["J1"] * np.outer(ez, ez), rod2 * (np.outer(up_x, up_x) + np.outer(et, et)),
               rod3 * (np.outer(et, et) + np.outer(fore_z, fore_z))]
    M = START["m2"] * Jv2.T @ Jv2 + START["m3"] * Jv3.T @ Jv3
    M += sum(J.T @ I @ J for J, I in zip(Jw, inertia))
    n = np.array([START[f"n[{i}]"] for i in range(3)])
    J_m = np.array([START[f"J_m[{i}]"] for i in range(3)])
    return M + np.diag(n**2 * J_m)


def small_signal_model(q0):
    """Discrete closed loop r -> q around q0 at rest: ZOH of M0 dq'' + B dq' = tau with the sampled
    P/PI cascade (velocity by backward difference); gravity is cancelled by the compensation."""
    h = START["Ts"]
    n = np.array([START[f"n[{i}]"] for i in range(3)])
    B = np.diag(n**2 * np.array([START[f"f_v[{i}]"] for i in range(3)]))
    Minv = np.linalg.inv(mass_matrix(q0))
    A_c = np.block([[np.zeros((3, 3)), np.eye(3)], [np.zeros((3, 3)), -Minv @ B]])
    B_c = np.vstack([np.zeros((3, 3)), Minv])
    arm = ct.c2d(ct.ss(A_c, B_c, np.hstack([np.eye(3), np.zeros((3, 3))]), 0), h, "zoh")
    Kp = np.diag([START[f"Kp[{i}]"] for i in range(3)])
    Kv = np.diag([START[f"Kv[{i}]"] for i in range(3)])
    Ki = np.diag([START[f"Ki[{i}]"] for i in range(3)])
    # states: x (6), q_prev (3), integral (3); e_v = Kp (r - q) - (q - q_prev)/h
    Cq = arm.C
    Ev_x = -(Kp + np.eye(3) / h) @ Cq
    Ev_prev, Ev_r = np.eye(3) / h, Kp
    I_x, I_prev, I_I, I_r = Ki * h @ Ev_x, Ki * h @ Ev_prev, np.eye(3), Ki * h @ Ev_r
    tau_x, tau_prev, tau_I, tau_r = Kv @ Ev_x + I_x, Kv @ Ev_prev + I_prev, I_I, Kv @ Ev_r + I_r
    A = np.block([[arm.A + arm.B @ tau_x, arm.B @ tau_prev, arm.B @ tau_I],
                  [Cq, np.zeros((3, 3)), np.zeros((3, 3))],
                  [I_x, I_prev, I_I]])
    Bm = np.vstack([arm.B @ tau_r, np.zeros((3, 3)), I_r])
    C = np.hstack([Cq, np.zeros((3, 6))])
    return ct.ss(A, Bm, C, 0, h)


# --- tests ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("version", [2, 3])
def test_fmus_validate_and_pass_check_plant(version):
    assert validate_fmu(str(fmu_build.build_fmu("robot_joints", version).path)) == []
    with open_plant("robot_joints", fmi_version=version) as plant:
        check_plant(plant, n_samples=100)


def test_fmi2_and_fmi3_agree_exactly():
    recipe = load_recipe(RECIPE)
    t = np.arange(300) * 0.004
    r = recipe.reference.channels[0](t)
    outs = []
    for version in (2, 3):
        with open_plant("robot_joints", fmi_version=version) as plant:
            outs.append(plant.run_trial(r))
    for name in outs[0].outputs:
        assert np.array_equal(outs[0].outputs[name], outs[1].outputs[name]), name


def test_arx_111_models_match_the_papers_20_and_21():
    """PRBS of 6 bits, each bit held 40 samples (0.16 s), 2 mrad, twice, around p1; ARX(1,1,1)."""
    excitation = np.repeat(prbs(6, 2, 0.002), 40)
    expected_pole = [0.9, 0.9, 0.87]
    with open_plant("robot_joints") as plant:
        for axis in range(3):
            dy = experiment(plant, excitation, channel=axis, base_input=nominal())[:, axis]
            model = fit_arx(excitation, dy, 1, 1, 1, plant.step)
            pole = -model.den[0][0][1]
            dc = model.num[0][0][-1] / (1 - pole)
            assert abs(pole - expected_pole[axis]) <= 0.03, (axis, pole)
            assert abs(dc - 1) <= 0.05, (axis, dc)


def test_small_signal_response_equals_an_independent_linear_model():
    """Coulomb friction off, a 10 urad step on all axes at p1: the FMU's RNEA dynamics against
    M(q) from link Jacobians (this file), to 1e-4 relative (the rest is second order in the step)."""
    q0 = nominal()
    n = 250
    step = np.zeros((n, 3))
    step[5:] = 1e-5 * np.array([1.0, -0.7, 0.5])
    with open_plant("robot_joints", parameters={"coulomb": False}) as plant:
        dq = plant.run_trial(q0 + step).measured - q0
    model = small_signal_model(q0)
    expected = ct.forced_response(model, T=np.arange(n) * START["Ts"], U=step.T).outputs.T
    assert np.max(np.abs(dq - expected)) <= 1e-4 * np.max(np.abs(expected))


@pytest.mark.parametrize("compensation", [True, False])
def test_the_arm_starts_at_rest_and_holds_against_gravity(compensation):
    q0 = nominal()
    with open_plant("robot_joints", parameters={"gravity_compensation": compensation}) as plant:
        trial = plant.run_trial(np.tile(q0, (200, 1)))
    assert np.max(np.abs(trial.measured - q0)) < 1e-12
    assert np.allclose(trial.controlled[0], P1, atol=1e-12)


def test_inverse_kinematics_round_trips_the_shipped_path_and_matches_the_fmu():
    recipe = load_recipe(RECIPE)
    program = recipe.reference.channels[0]
    t = np.arange(701) * 0.004
    path = program.tool_path(t)
    q = program(t)
    geometry = default_geometry()
    assert np.max(np.abs(geometry.forward(q) - path)) < 1e-9
    assert np.allclose(path[0], P1, atol=1e-15) and np.allclose(path[-1], P1, atol=1e-12)
    # passes every zone point within the 1 mm zone, and moves at 100 mm/s between corners
    corners = P1 + np.array(program.points)
    distance = np.min(np.linalg.norm(path[:, None, :] - corners[None], axis=2), axis=0)
    assert np.all(distance <= 0.001 + 1e-6)
    speed = np.linalg.norm(np.diff(path, axis=0), axis=1) / 0.004
    assert abs(np.median(speed[speed > 0.05]) - 0.1) < 1e-3
    # the FMU's forward kinematics is the same: its tool position for a held pose equals ours
    with open_plant("robot_joints") as plant:
        held = plant.run_trial(np.tile(q[300], (3, 1)))
    assert np.max(np.abs(held.controlled[0] - path[300])) < 1e-12


def test_halving_the_rk4_step_changes_the_outputs_by_less_than_1e_6():
    recipe = load_recipe(RECIPE)
    r = recipe.reference.channels[0](np.arange(701) * 0.004)
    runs = []
    for substeps in (8, 16):
        with open_plant("robot_joints", parameters={"substeps": substeps}) as plant:
            runs.append(plant.run_trial(r))
    for name in ("q[0]", "q[1]", "q[2]", "tcp_x", "tcp_z"):
        a, b = runs[0].outputs[name], runs[1].outputs[name]
        assert np.max(np.abs(a - b)) <= 1e-6 * np.max(np.abs(b - b[0]) + 1e-300), name


def test_design_1_recipe_converges_through_cosim_run(tmp_path):
    result = subprocess.run([sys.executable, "-m", "cosim", "run", str(RECIPE), "--output", str(tmp_path), "-q"],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    metrics = json.loads((tmp_path / "summary.json").read_text())["metrics"]
    e = np.array([m["e_rms"] for m in metrics])
    assert len(e) == 11 and np.all(np.diff(e[:11]) < 0)
    assert e[10] < 0.1 * e[0]
    assert metrics[-1]["z_rms"] < 0.1 * metrics[0]["z_rms"]   # the tool follows the path too


@pytest.mark.slow     # over 8 s on two cores; run with -m slow
def test_designs_2_3a_3b_on_identified_arx_models_converge_as_the_paper_ranks_them(tmp_path):
    """Models identified from the FMU with ARX(1,1,1) as the paper did; 11 iterations each.  The
    model inverse learns fastest; a larger rho (3b) is more robust but leaves a higher floor."""
    from cosim.loop import run_recipe

    final = {}
    for design in ("2", "3a", "3b"):
        metrics = run_recipe(load_recipe(ROOT / "recipes" / f"robot_joints_design{design}.toml"),
                             output=tmp_path / design).metrics
        v2 = np.array([m["e_V2"] for m in metrics])
        # falls, then rests on its floor (changes there are below 1 % of the value)
        assert len(v2) == 11 and v2[-1] < 0.1 and np.all(np.diff(v2) <= 0.01 * v2[1:]), (design, v2)
        final[design] = v2
    assert final["2"][1] < final["3a"][1] < final["3b"][1]          # speed of the first step
    assert final["3a"][-1] < final["3b"][-1]                        # rho trades floor for robustness
