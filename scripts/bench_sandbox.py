"""What the sandbox of an isolated FMU costs (cosim.fmu.sandbox): per plant and per trial, beside the
same isolation without it (``[plant] sandbox = "off"``).

Per plant: the sandbox's own setup, timed inside a child process exactly as an isolated FMU's child
makes it (``enter_namespaces``: three processes, the namespaces and the filesystem view;
``lock_down``: Landlock, capabilities, rlimits, seccomp), and the whole opening of a plant
(``IsolatedPlant``: a Python start, numpy and fmpy, extraction, loading) with the sandbox and
without.  Per trial: an lti trial of 1000 samples through the socket, with the sandbox and without.
Medians of ``--repeat`` runs.  Run: ``python scripts/bench_sandbox.py [--repeat 7]``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from cosim.fmu import build, sandbox
from cosim.fmu.isolation import IsolatedPlant


_SETUP = """
import json, os, sys, time
from cosim.fmu import sandbox
plan = json.loads(sys.argv[1])
a = time.perf_counter()
sandbox.enter_namespaces(plan, keep_fds=())
import resource, tempfile   # imported by the child before its lock-down (numpy, fmpy, the extraction)
b = time.perf_counter()
sandbox.lock_down(plan, plan["work"], None)
c = time.perf_counter()
print(json.dumps([b - a, c - b]), flush=True)
os._exit(0)
"""


def setup_once(plan: dict) -> tuple[float, float]:
    """The sandbox's setup in a fresh interpreter that has imported only what the isolated child has by
    then (the standard library and cosim.fmu.sandbox)."""
    done = subprocess.run([sys.executable, "-c", _SETUP, json.dumps(plan)], capture_output=True, text=True,
                          check=True)
    return tuple(json.loads(done.stdout.strip().splitlines()[-1]))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    fmu = str(build.build_fmu("lti", 2).path)
    spaces, locks = [], []
    for _ in range(args.repeat):
        work = tempfile.mkdtemp(prefix="cosim-bench-")
        s, l = setup_once(sandbox.child_plan(fmu, work, sandbox.Policy()))
        shutil.rmtree(work, ignore_errors=True)
        spaces.append(s)
        locks.append(l)
    print(f"sandbox setup per plant: namespaces + view {1e3 * statistics.median(spaces):.1f} ms, "
          f"lock-down {1e3 * statistics.median(locks):.1f} ms, "
          f"total {1e3 * statistics.median([a + b for a, b in zip(spaces, locks)]):.1f} ms")
    u = np.sin(np.arange(1000) * 0.01)
    opens: dict = {"off": [], "auto": []}
    trials: dict = {"off": [], "auto": []}
    for _ in range(args.repeat):
        for mode in ("off", "auto"):          # interleaved: a loaded machine's drift hits both alike
            started = time.perf_counter()
            plant = IsolatedPlant(fmu=fmu, sandbox=sandbox.Policy(mode=mode))
            opens[mode].append(time.perf_counter() - started)
            plant.run_trial(u)
            started = time.perf_counter()
            for _ in range(20):
                plant.run_trial(u)
            trials[mode].append((time.perf_counter() - started) / 20)
            plant.close()
    for mode in ("off", "auto"):
        print(f"sandbox = {mode!r:6}: opening an isolated plant {1e3 * statistics.median(opens[mode]):.0f} ms, "
              f"a trial of 1000 samples {1e3 * statistics.median(trials[mode]):.2f} ms")
    print(f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")


if __name__ == "__main__":
    main()
