"""two_mass against a python-control model built independently from eqs. (34) of Wallén et al. and F."""

import control as ct
import numpy as np
import pytest

from cosim.plant import open_plant

from oracles import controller_F, two_mass_closed_loop


def reference_model():
    """Closed loop r -> (y, z, z_ddot) and r -> u_bar, from tests/oracles.py."""
    closed = two_mass_closed_loop(with_acceleration=True)
    u_of_r = ct.ss(controller_F()) * (1 - closed[0, 0])      # u_bar = F (r - y)
    return closed, u_of_r


@pytest.fixture(scope="module", params=[2, 3])
def step_trial(request):
    with open_plant("two_mass", fmi_version=request.param) as plant:
        n = 2001  # 2 s at 1 ms
        return plant.run_trial(np.ones(n))


def test_step_response_equals_the_python_control_model(step_trial):
    closed, u_of_r = reference_model()
    t = step_trial.time
    r = np.ones_like(t)
    expected = ct.forced_response(closed, T=t, U=r).outputs
    torque = ct.forced_response(u_of_r, T=t, U=r).outputs
    out = step_trial.outputs
    for name, row in (("motor_angle", 0), ("arm_angle", 1), ("arm_acceleration", 2)):
        scale = np.max(np.abs(expected[row]))
        assert np.max(np.abs(out[name] - expected[row])) <= 1e-6 * scale, name
    assert np.max(np.abs(out["motor_torque"] - torque)) <= 1e-6 * np.max(np.abs(torque))
    # the step is really followed: both angles settle at r (T_yz(1) = 1 with r_g = 1)
    assert abs(out["motor_angle"][-1] - 1) < 1e-6 and abs(out["arm_angle"][-1] - 1) < 1e-6
    assert step_trial.measured.shape == (2001, 1) and step_trial.controlled.shape == (2001, 1)


def test_fmi2_and_fmi3_builds_give_identical_outputs():
    rng = np.random.default_rng(3)
    u = np.cumsum(rng.standard_normal(1500)) * 1e-2
    trials = []
    for version in (2, 3):
        with open_plant("two_mass", fmi_version=version) as plant:
            trials.append(plant.run_trial(u))
    for name in trials[0].outputs:
        assert np.array_equal(trials[0].outputs[name], trials[1].outputs[name]), name


def test_parameters_by_name_change_the_physics():
    """A stiffer gearbox moves the arm closer to the motor: z - y shrinks with k."""
    gaps = []
    for stiffness in (500.0, 5000.0):
        with open_plant("two_mass", parameters={"k": stiffness}) as plant:
            trial = plant.run_trial(np.ones(500))
            gaps.append(np.max(np.abs(trial.outputs["arm_angle"] - trial.outputs["motor_angle"])))
    assert gaps[1] < 0.5 * gaps[0]
