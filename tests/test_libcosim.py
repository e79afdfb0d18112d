"""Cross-check in another importer: every bundled plant (FMI 2.0 build) stepped by libcosim (DNV's
co-simulation library, which reads the FMU through FMI Library) gives cosim's outputs to 1e-12.

libcosim's order within a step differs from cosim's: its override manipulator sets the input before
the step and its observer reads the outputs after it, where cosim sets sample n's input at t_n and
reads sample n's outputs after setting it.  With an input held over pairs of samples
(u[2m] = u[2m+1]) both read the same thing at the odd samples: the state at t_{2m+1} reached with
u[2m], and the same input applied - so the odd samples are compared, which holds for plants with
direct feed-through (two_mass's controller output) too."""

import numpy as np
import pytest

from cosim.fmu import build as fmu_build
from cosim.plant import open_plant

libcosim = pytest.importorskip("libcosimpy.CosimExecution", reason="libcosimpy (pip install libcosimpy) is not "
                               "importable on this machine")

from libcosimpy.CosimLogging import CosimLogLevel, log_output_level  # noqa: E402
from libcosimpy.CosimManipulator import CosimManipulator  # noqa: E402
from libcosimpy.CosimObserver import CosimObserver  # noqa: E402
from libcosimpy.CosimSlave import CosimLocalSlave  # noqa: E402

N = 400


def libcosim_outputs(path, step: float, inputs: list[int], outputs: list[int], u: np.ndarray) -> np.ndarray:
    """Outputs after each of N - 1 libcosim steps (row k + 1 after the step from t_k), input row k held over it."""
    execution = libcosim.CosimExecution.from_step_size(round(step * 1e9))     # libcosim counts nanoseconds
    index = execution.add_local_slave(CosimLocalSlave(fmu_path=str(path), instance_name="plant"))
    for vr, value in zip(inputs, u[0]):
        # cosim sets the first input before initialization ends (robot_joints starts at rest there)
        execution.real_initial_value(index, vr, float(value))
    override = CosimManipulator.create_override()
    execution.add_manipulator(override)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    y = np.full((len(u), len(outputs)), np.nan)
    for k in range(len(u) - 1):
        override.slave_real_values(index, inputs, [float(x) for x in u[k]])
        assert execution.step(1)
        y[k + 1] = observer.last_real_values(index, outputs)
    return y


@pytest.mark.parametrize("name", fmu_build.bundled_plants())
def test_libcosim_steps_the_bundled_plant_as_cosim_does(name):
    log_output_level(CosimLogLevel.FATAL)   # FMI Library's complaint about 'time' is documented in the readmes
    rng = np.random.default_rng(1)
    with open_plant(name, isolate="never") as plant:
        scale = 0.05 if name != "lpmsm" else 1e-3
        u = np.repeat(rng.normal(0.0, scale, (N // 2, plant.n_inputs)), 2, axis=0)
        ours = plant.run_trial(u)
        names = plant.recorded_names
        expected = np.column_stack([ours.outputs[x] for x in names])
        theirs = libcosim_outputs(plant.path, plant.step, [plant.variables[x].vr for x in plant.input_names],
                                  [plant.variables[x].vr for x in names], u)
    odd = np.arange(1, N, 2)
    assert np.all(np.isfinite(expected[odd])) and np.max(np.abs(expected[odd])) > 0
    for j, output in enumerate(names):
        a, b = expected[odd, j], theirs[odd, j]
        assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(a))), (name, output, np.max(np.abs(a - b)))
