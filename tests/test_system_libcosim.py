"""Cross-check of the system master against libcosim (DNV's co-simulation library, libcosimpy): the
same two-FMU system run by libcosim's fixed-step algorithm and by cosim's Jacobi master at the same
step gives the same outputs to 1e-12.

libcosim's fixed-step algorithm steps every FMU from t_k to t_{k+1} with the inputs it was given,
reads the outputs, and then passes each connection's value on for the next step; its observer reads
after the step.  cosim's Jacobi master passes the value each source had at t_k before any input of
sample k was set (cosim.fmu.master), which is the same exchange; what differs is only when an
output is *recorded*: libcosim after the step (before the next input), cosim after sample k's input
is set (the single-FMU convention of cosim.plant).  So an output without direct feedthrough is
compared at every sample, and an output with feedthrough from a system input is compared at the
samples where that input is held from the previous one (the input is held over pairs of samples,
as tests/test_libcosim.py does for one FMU).

The pair is a parameter (``PAIRS``): two ``lti`` FMUs in series (one feeding through), and two_mass
split into its controller and mechanics FMUs (a feedback loop).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cosim.fmu.ssp import system_from_table
from cosim.fmu.system import SystemPlant

libcosim = pytest.importorskip("libcosimpy.CosimExecution", reason="libcosimpy (pip install libcosimpy) is not "
                               "importable on this machine")

from libcosimpy.CosimLogging import CosimLogLevel, log_output_level  # noqa: E402
from libcosimpy.CosimManipulator import CosimManipulator  # noqa: E402
from libcosimpy.CosimObserver import CosimObserver  # noqa: E402
from libcosimpy.CosimSlave import CosimLocalSlave  # noqa: E402

N = 400

#: name -> (the [plant.system] table, system inputs, outputs compared at every sample, outputs compared where
#: the input is held; the scale of the random input).  Outputs "at every sample" must not feed through
#: (a mechanics FMU's angles); "where held" ones may, but only from the system input itself.
PAIRS = {
    "lti_feedthrough_into_lti": (
        {"components": {"a": {"fmu": "lti", "parameters": {"num[0]": 0.5, "num[1]": 0.1, "den[1]": -0.8}},
                        "b": {"fmu": "lti"}},
         "connections": ["a.y -> b.u"]},
        ["a.u"], ["b.y"], ["a.y"], 1.0),
    # two_mass split into its controller (torque feeds through from the motor angle and r) and its
    # mechanics (angles without feedthrough): a feedback loop, stepped sample by sample
    "two_mass_split": (
        {"components": {"ctrl": {"fmu": "two_mass_controller"}, "mech": {"fmu": "two_mass_mechanics"}},
         "connections": ["ctrl.torque -> mech.torque", "mech.motor_angle -> ctrl.motor_angle"]},
        ["ctrl.r"], ["mech.motor_angle", "mech.arm_angle"], [], 0.05),
}


def libcosim_system(plant: SystemPlant, u: np.ndarray, names: list[str]) -> np.ndarray:
    """The system stepped by libcosim: rows k + 1 after the step from t_k, with input row k held over it."""
    execution = libcosim.CosimExecution.from_step_size(round(plant.step * 1e9))   # nanoseconds
    index = {}
    for name, comp in plant.components.items():
        index[name] = execution.add_local_slave(CosimLocalSlave(fmu_path=str(comp.path), instance_name=name))
        for key, value in comp.parameters.items():
            v = comp.variables[key]
            if v.type == "Real":
                execution.real_initial_value(index[name], v.vr, float(value))
            elif v.type == "Integer":
                execution.integer_initial_value(index[name], v.vr, int(value))
            else:
                execution.boolean_initial_value(index[name], v.vr, bool(value))

    def ref(name):
        comp, var = name.split(".", 1)
        return index[comp], plant.components[comp].variables[var].vr

    for (a, b) in plant.spec.connections:
        execution.connect_real_variables(*ref(f"{a[0]}.{a[1]}"), *ref(f"{b[0]}.{b[1]}"))
    inputs = [ref(n) for n in plant.input_names]
    for (slave, vr), value in zip(inputs, u[0]):
        execution.real_initial_value(slave, vr, float(value))
    override = CosimManipulator.create_override()
    execution.add_manipulator(override)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    outputs = [ref(n) for n in names]
    y = np.full((len(u), len(names)), np.nan)
    for k in range(len(u) - 1):
        for (slave, vr), value in zip(inputs, u[k]):
            override.slave_real_values(slave, [vr], [float(value)])
        assert execution.step(1)
        y[k + 1] = [observer.last_real_values(slave, [vr])[0] for slave, vr in outputs]
    return y


@pytest.mark.parametrize("pair", sorted(PAIRS))
def test_libcosim_and_the_jacobi_master_give_the_same_outputs(pair):
    log_output_level(CosimLogLevel.FATAL)   # FMI Library's complaint about 'time' is documented in the readmes
    table, inputs, every, held, scale = PAIRS[pair]
    spec = system_from_table({**table, "master": "jacobi"}, "[plant.system]", Path(__file__).parent)
    rng = np.random.default_rng(7)
    with SystemPlant(spec, inputs=inputs, measured=every + held, controlled=every + held) as plant:
        u = np.repeat(rng.normal(0.0, scale, (N // 2, len(inputs))), 2, axis=0)
        ours = plant.run_trial(u)
        theirs = libcosim_system(plant, u, every + held)
        for name in every:
            a, b = ours.outputs[name][1:], theirs[1:, (every + held).index(name)]
            assert np.max(np.abs(a)) > 0
            assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(a))), (name, np.max(np.abs(a - b)))
        odd = np.arange(1, N, 2)
        for name in held:
            a, b = ours.outputs[name][odd], theirs[odd, (every + held).index(name)]
            assert np.max(np.abs(a)) > 0
            assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(a))), (name, np.max(np.abs(a - b)))
        plant.master = "gauss-seidel"      # the other master differs where a source feeds through
        gs = plant.run_trial(u)
    i = (every + held).index(every[0])
    assert np.max(np.abs(gs.outputs[every[0]][1:] - theirs[1:, i])) > 1e-6
