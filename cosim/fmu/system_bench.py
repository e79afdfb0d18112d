"""``cosim bench``'s section on systems of FMUs: time per system step of cosim's masters, of libcosim's
fixed-step algorithm on the same system, and of the components' own compute (each component's
trial, with the inputs the system gave it, stepped by the C driver of :mod:`cosim.bench`).

The system is :data:`SYSTEM` (``two_mass`` split into its controller and mechanics FMUs, a feedback
loop) unless the caller passes another table (with default parameters: the C driver sets none).  A
system with a feedback loop cannot run as whole trials per component, so that line is left out.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: two_mass split into its controller and its mechanics (a feedback loop at 1 ms; default parameters only:
#: the C driver sets none)
SYSTEM = {"components": {"ctrl": {"fmu": "two_mass_controller"}, "mech": {"fmu": "two_mass_mechanics"}},
          "connections": ["ctrl.torque -> mech.torque", "mech.motor_angle -> ctrl.motor_angle"],
          "inputs": ["ctrl.r"], "outputs": ["mech.arm_angle"]}


def _libcosim_seconds(plant, u: np.ndarray, repeats: int) -> float | None:
    """Best wall time of libcosim stepping the system N - 1 steps in one call (None: not installed)."""
    try:
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        from libcosimpy.CosimSlave import CosimLocalSlave
    except ImportError:
        return None
    import time

    log_output_level(CosimLogLevel.FATAL)
    best = float("inf")
    for _ in range(repeats):
        execution = CosimExecution.from_step_size(round(plant.step * 1e9))
        index = {name: execution.add_local_slave(CosimLocalSlave(fmu_path=str(c.path), instance_name=name))
                 for name, c in plant.components.items()}
        for name, comp in plant.components.items():
            for key, value in comp.parameters.items():
                v = comp.variables[key]
                if v.type == "Real":
                    execution.real_initial_value(index[name], v.vr, float(value))
        for (a, b) in plant.spec.connections:
            execution.connect_real_variables(index[a[0]], plant.components[a[0]].variables[a[1]].vr,
                                             index[b[0]], plant.components[b[0]].variables[b[1]].vr)
        start = time.perf_counter()
        assert execution.step(len(u) - 1)
        best = min(best, time.perf_counter() - start)
    return best


def bench_system(quick: bool, table: dict | None = None) -> list[str]:
    from ..bench import _best, _c_driver
    from .ssp import system_from_table
    from .system import SystemPlant

    n, repeats = (2000, 3) if quick else (20000, 5)
    spec = system_from_table(table or SYSTEM, "[plant.system]", Path("."))
    lines = [f"## a system of two FMUs ({', '.join(c.name + ' = ' + c.fmu for c in spec.components)}): {n} samples, "
             f"best of {repeats}; µs per system step (target: cosim <= 1.5x the components' C drivers)"]
    with SystemPlant(spec, isolate="never") as plant:
        u = 0.05 * np.sin(2 * np.pi * np.arange(n) / n)
        blockwise = plant._order is not None
        t_block = _best(lambda: plant.run_trial(u), repeats) if blockwise else None
        plant.blockwise = False
        ref = plant.run_trial(u)
        native = plant._native() is not None
        t_gs_c = _best(lambda: plant.run_trial(u), repeats)
        plant.master = "jacobi"
        t_jacobi_c = _best(lambda: plant.run_trial(u), repeats)
        jac = plant.run_trial(u)
        plant.native, plant.master = False, "gauss-seidel"
        t_gs = _best(lambda: plant.run_trial(u), repeats)
        slow = plant.run_trial(u)
        same = all(np.array_equal(ref.outputs[k], slow.outputs[k]) for k in ref.outputs)
        plant.master = "jacobi"
        t_jacobi = _best(lambda: plant.run_trial(u), repeats)
        plant.master, plant.blockwise, plant.native = "gauss-seidel", True, True
        t_c = 0.0
        for m in plant.members:   # each component's own trial, with the inputs the system gave it
            comp = plant.components[m.name]
            uc = np.column_stack([ref.outputs[f"{src.name}.{src.outputs[r[2]]}"] if r[0] == "out" else
                                  (u if r[0] == "ilc" else np.full(n, r[1]))
                                  for r in m.routes for src in [plant.members[r[1]] if r[0] == "out" else m]])
            seconds, _ = _c_driver(comp, uc, repeats)
            t_c += seconds
        t_lib = _libcosim_seconds(plant, u, repeats)
    us = lambda t: t / n * 1e6   # noqa: E731
    if blockwise:
        lines += [f"{'cosim gauss-seidel, one native call per component':52s}{us(t_block):9.3f}  "
                  f"{t_block / t_c:5.2f}x C"]
    if native:
        lines += [f"{'cosim gauss-seidel, one native call for the system':52s}{us(t_gs_c):9.3f}  {t_gs_c / t_c:5.2f}x C  "
                  f"(= the Python master below)",
                  f"{'cosim jacobi, one native call for the system':52s}{us(t_jacobi_c):9.3f}  {t_jacobi_c / t_c:5.2f}x C"]
    lines += [
              f"{'cosim gauss-seidel, sample by sample (Python master)':52s}{us(t_gs):9.3f}  {t_gs / t_c:5.2f}x C  "
              f"{'identical' if same else 'DIFFER'} to the native loop",
              f"{'cosim jacobi, sample by sample (Python master)':52s}{us(t_jacobi):9.3f}  {t_jacobi / t_c:5.2f}x C",
              f"{'components in the C driver, summed':52s}{us(t_c):9.3f}"]
    if t_lib is not None:
        lines.append(f"{'libcosim fixed-step (one step(N - 1) call)':52s}{us(t_lib):9.3f}  {t_lib / t_c:5.2f}x C")
    else:
        lines.append("libcosim: not installed (pip install libcosimpy)")
    diff = np.max(np.abs(ref.controlled - jac.controlled))
    lines.append(f"jacobi vs gauss-seidel on {', '.join(plant.controlled_names)}: max |difference| {diff:.3g} "
                 "(Jacobi passes each value from one exchange to the next: the controller's torque, which feeds "
                 "through, reaches the mechanics one sample late)")
    return lines


if __name__ == "__main__":
    import sys

    for line in bench_system("--quick" in sys.argv):
        print(line)
