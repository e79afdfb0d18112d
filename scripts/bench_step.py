"""Wall time of `cosim step` (manual iterations) against trial number, and of a 1-trial `cosim run`.

Each step is a fresh `python -m cosim step` process, as an operator runs it between experiments; the
machine is the recipe's own FMU, run in this process and written to the measured file (y only, as a
machine measures).  Prints one line per measured step and the 1-trial run's time::

    python scripts/bench_step.py [RECIPE] [--trials 10] [--rerun] [--with-z]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parent.parent


def cosim(*args: str) -> str:
    """Wall and CPU seconds (its own and its children's: the FMU sandbox, the recording) of one
    `python -m cosim ...` process; its output is checked, not shown.  On a loaded machine the CPU
    time is the steadier figure."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "cosim", *args], check=True, capture_output=True, text=True)
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return f"{wall:5.2f} s wall, {cpu:5.2f} s CPU"


def main() -> None:
    import cosim as api

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recipe", nargs="?", default=str(ROOT / "recipes" / "two_mass_heuristic.toml"))
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--rerun", action="store_true", help="write run.rrd too (default: --no-rerun)")
    parser.add_argument("--with-z", action="store_true", help="write the controlled outputs z too")
    args = parser.parse_args()
    rerun = [] if args.rerun else ["--no-rerun"]
    spec = api.load_recipe(args.recipe).plant
    with tempfile.TemporaryDirectory() as tmp:
        run_dir, tmp = Path(tmp) / "manual", Path(tmp)
        init = cosim("step", "--init", args.recipe, "--output", str(run_dir), "--trials", str(args.trials), *rerun)
        print(f"init: {init}")
        with api.open_plant(spec.fmu, inputs=spec.ilc_input, measured=spec.measured, controlled=spec.controlled,
                            parameters=spec.parameters, step=spec.step) as plant:
            names = [*plant.measured_names, *(plant.controlled_names if args.with_z else [])]
            for k in range(args.trials):
                table = pq.read_table(run_dir / "next_input.parquet").to_pydict()
                u = np.column_stack([np.asarray(table[name], float) for name in plant.input_names])
                trial = plant.run_trial(u)
                measured = tmp / f"measured_{k}.parquet"
                pq.write_table(pa.table({"trial": table["trial"], "time": table["time"],
                                         **{n: trial.outputs[n] for n in names}}), measured)
                took = cosim("step", str(run_dir), "--measured", str(measured), *rerun)
                print(f"step {k + 1:2d} (trial {k}): {took}", flush=True)
        run = cosim("run", args.recipe, "--trials", "1", "--output", str(tmp / "run"), "-q", *rerun)
        print(f"cosim run --trials 1: {run}")


if __name__ == "__main__":
    main()
