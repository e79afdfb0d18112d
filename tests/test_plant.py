"""cosim.plant on the real bundled FMUs: trial semantics, check_plant, and FMI error reporting."""

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from cosim.fmu import build as fmu_build
from cosim.errors import PlantError
from cosim.plant import FmuPlant, check_plant, open_plant

PLANTS = fmu_build.bundled_plants()


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", PLANTS)
def test_check_plant_holds_for_every_plant(name, version):
    with open_plant(name, fmi_version=version) as plant:
        check_plant(plant)


def test_time_is_t0_plus_n_h_and_arrays_are_n_by_channels():
    with open_plant("two_mass") as plant:
        trial = plant.run_trial(np.zeros(1000), t0=0.3)
    assert np.array_equal(trial.time, 0.3 + np.arange(1000) * 0.001)
    assert trial.inputs.shape == (1000, 1) and trial.measured.shape == (1000, 1)
    assert set(trial.outputs) == {"motor_angle", "arm_angle", "arm_acceleration", "motor_torque"}


@pytest.mark.parametrize("version", [2, 3])
def test_unknown_value_reference_is_an_fmi_error_not_a_crash(version):
    with open_plant("two_mass", fmi_version=version) as plant:
        plant.run_trial(np.zeros(10))
        fmu = plant._fmi.fmu
        getter = fmu.getReal if version == 2 else fmu.getFloat64
        with pytest.raises(FMICallException, match="status 3"):
            getter([999])
        assert "unknown value reference 999" in plant.log[-1][2]
        # the process and the plant carry on
        assert plant.run_trial(np.ones(50)).measured[-1, 0] > 0


@pytest.mark.parametrize("version", [2, 3])
def test_nan_input_is_reported_through_the_fmi_status(version):
    u = np.ones(20)
    u[7] = np.nan
    with open_plant("two_mass", fmi_version=version) as plant:
        with pytest.raises(PlantError, match=r"r must be finite but was nan.*|t = 0.007 s.*r must be finite"):
            plant.run_trial(u)
        assert np.isfinite(plant.run_trial(np.ones(20)).measured).all()


@pytest.mark.parametrize("version", [2, 3])
def test_fmu_state_get_set_and_serialize_replays_exactly(version):
    """Save the state mid-trial, run on, restore (also via bytes) and run on again: same numbers."""
    with open_plant("two_mass", fmi_version=version) as plant:
        plant.run_trial(np.ones(2))
        fmu, h = plant._fmi.fmu, plant.step
        vr = [plant.variables["arm_angle"].vr]
        get = fmu.getReal if version == 2 else fmu.getFloat64
        t = 0.001
        for n in range(1, 100):
            fmu.doStep(t, h)
            t = (n + 1) * h
        if version == 2:
            state = fmu.getFMUstate()
            blob = fmu.serializeFMUstate(state)
        else:
            state = fmu.getFMUState()
            blob = fmu.serializeFMUState(state)

        def run_on(t):
            values = []
            for n in range(100, 150):
                fmu.doStep(n * h, h)
                values.append(get(vr)[0])
            return values

        first = run_on(t)
        if version == 2:
            fmu.setFMUstate(state)
        else:
            fmu.setFMUState(state)
        second = run_on(t)
        restored = fmu.deSerializeFMUstate(blob) if version == 2 else fmu.deserializeFMUState(blob)
        (fmu.setFMUstate if version == 2 else fmu.setFMUState)(restored)
        third = run_on(t)
    assert first == second == third
    assert first[-1] != 0.0


def test_step_at_the_wrong_time_is_refused():
    with open_plant("lti") as plant:
        plant.run_trial(np.zeros(3))
        with pytest.raises(FMICallException):
            plant._fmi.fmu.doStep(5.0, 0.1)
        assert "doStep from t = 5 s but the FMU is at t = 0.2 s" in plant.log[-1][2]


def test_two_instances_in_one_process_are_independent():
    with open_plant("lti") as a, open_plant("lti", parameters={"den[1]": -0.5}) as b:
        ya = a.run_trial(np.ones(30)).measured
        yb = b.run_trial(np.ones(30)).measured
        assert not np.allclose(ya, yb)
        assert np.array_equal(a.run_trial(np.ones(30)).measured, ya)


def test_bad_configuration_messages_name_the_thing():
    with pytest.raises(PlantError, match=r"no variable 'motor_angel' to use as measured output "
                                         r"\(did you mean 'motor_angle'\?\)"):
        open_plant("two_mass", measured=["motor_angel"])
    with pytest.raises(PlantError, match=r"'J_m' cannot be the controlled output: expected causality output or "
                                         r"local but it is parameter"):
        open_plant("two_mass", controlled=["J_m"])
    with pytest.raises(PlantError, match=r"parameter 'order' is an Integer: expected a whole number but was 2.5"):
        open_plant("lti", parameters={"order": 2.5})
    with open_plant("two_mass") as plant:
        with pytest.raises(PlantError, match=r"shape \(10, 2\).*1 input\(s\) \(r\): expected \(N, 1\)"):
            plant.run_trial(np.zeros((10, 2)))
    with pytest.raises(PlantError, match="no such FMU file"):
        FmuPlant("/nonexistent/plant.fmu")


def test_parameter_out_of_declared_range_is_an_fmi_error():
    # refused up front, against the min/max the modelDescription declares ...
    with pytest.raises(PlantError, match=r"parameter 'order': expected a value in \[1, 10\] .* but was 11"):
        open_plant("lti", parameters={"order": 11})
    # ... and by the FMU itself, should a value get past that check
    with open_plant("lti") as plant:
        plant.parameters["order"] = 11
        with pytest.raises(PlantError, match=r"order must lie in \[1, 10\] but was 11"):
            plant.run_trial(np.zeros(3))
