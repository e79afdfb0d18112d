"""What isolation costs a system of FMUs per step: the ``.ssp`` two_mass split (controller and
mechanics, a feedback loop, both vendor FMUs inside the archive) at its defaults, stepped

- **isolated, hosted**: both components in ONE sandboxed child (the default, ``isolate = "auto"``):
  a whole trial is one request, stepped there by the native system loop;
- **isolated, separate**: each component in a child of its own (``isolate = "separate"``), stepped
  sample by sample through the pipes by cosim's Python master;
- **in-process**: the same system with ``isolate = "never"``, the native system loop here;
- **libcosim**: DNV's libcosim (libcosimpy) stepping the same FMUs, one ``step(N - 1)`` call.

Gauss–Seidel (cosim's default), N samples per trial (default 2000), best of ``--repeat`` trials,
the hosted and in-process trials interleaved in rounds so a slow moment of the machine hits both;
the hosted trial's outputs are checked equal to the in-process ones, bit for bit.  Prints µs per
system step and the targets' ratios (hosted at least 10x faster than libcosim, within 2x of in-process).
Run: ``python scripts/bench_system.py [--samples 2000] [--repeat 30]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from cosim.bench import SPLIT_SYSTEM, _libcosim_seconds, machine
from cosim.fmu.ssp import read_system_file, system_from_table, write_ssp
from cosim.fmu.system import SystemPlant


def _seconds(plant, u) -> float:
    started = time.perf_counter()
    plant.run_trial(u)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--repeat", type=int, default=30, help="trials per way (the separate one: a fifth)")
    args = parser.parse_args()
    n = args.samples
    u = 0.05 * np.sin(2 * np.pi * np.arange(n) / n)
    with tempfile.TemporaryDirectory(prefix="cosim-bench-system-") as tmp:
        spec = system_from_table(SPLIT_SYSTEM, "[plant.system]", Path("."))
        archive = write_ssp(Path(tmp) / "two_mass_split.ssp", spec, name="two_mass_split")
        ssp = read_system_file(str(archive), Path(tmp), "[plant] system")
        best = {}
        with SystemPlant(ssp) as hosted, SystemPlant(ssp, isolate="never") as local:
            assert hosted._whole_host is not None, "the system is not hosted whole"
            a, b = hosted.run_trial(u), local.run_trial(u)     # warm, and the values compared
            same = all(np.array_equal(a.outputs[k], b.outputs[k]) for k in b.outputs)
            best["hosted"] = best["local"] = float("inf")
            for _ in range(args.repeat):
                best["hosted"] = min(best["hosted"], _seconds(hosted, u))
                best["local"] = min(best["local"], _seconds(local, u))
            best["libcosim"] = _libcosim_seconds(local, u, max(3, args.repeat // 5))
        with SystemPlant(ssp, isolate="separate") as separate:
            separate.run_trial(u)
            best["separate"] = min(_seconds(separate, u) for _ in range(max(2, args.repeat // 10)))
    us = {k: (v / (n - 1) * 1e6 if v is not None else None) for k, v in best.items()}
    print(f"bench_system: {machine()}")
    print(f"two_mass split as an .ssp (two vendor FMUs, a feedback loop), Gauss-Seidel, N = {n}, best trial; "
          "µs per system step:")
    rows = [("isolated, hosted (one child, the native loop there)", "hosted"),
            ("isolated, separate (a child per component)", "separate"),
            ("in-process (isolate = \"never\", the native loop)", "local"),
            ("libcosim (libcosimpy, one step(N - 1) call)", "libcosim")]
    for text, key in rows:
        print(f"  {text:54s}" + (f"{us[key]:10.3f}" if us[key] is not None else "  not installed (pip install "
                                                                                  "libcosimpy)"))
    print(f"hosted = in-process bit for bit: {'yes' if same else 'NO'}")
    print(f"hosted / in-process: {us['hosted'] / us['local']:.2f}x (target <= 2x); separate / hosted: "
          f"{us['separate'] / us['hosted']:.0f}x")
    if us["libcosim"] is not None:
        print(f"libcosim / hosted: {us['libcosim'] / us['hosted']:.0f}x faster (target >= 10x)")


if __name__ == "__main__":
    main()
