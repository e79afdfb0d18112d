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
import tempfile
import time

import numpy as np

from cosim.fmu import build, sandbox
from cosim.fmu.isolation import IsolatedPlant


def setup_once(plan: dict) -> tuple[float, float]:
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(read)
        a = time.perf_counter()
        sandbox.enter_namespaces(plan, keep_fds=())
        b = time.perf_counter()
        sandbox.lock_down(plan, plan["work"], None)
        c = time.perf_counter()
        os.write(write, json.dumps([b - a, c - b]).encode())
        os._exit(0)
    os.close(write)
    data = os.read(read, 1000)
    os.close(read)
    os.waitpid(pid, 0)
    return tuple(json.loads(data))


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
    for mode in ("off", "auto"):
        opens, trials = [], []
        for _ in range(args.repeat):
            started = time.perf_counter()
            plant = IsolatedPlant(fmu=fmu, sandbox=sandbox.Policy(mode=mode))
            opens.append(time.perf_counter() - started)
            plant.run_trial(u)
            started = time.perf_counter()
            for _ in range(20):
                plant.run_trial(u)
            trials.append((time.perf_counter() - started) / 20)
            plant.close()
        print(f"sandbox = {mode!r:6}: opening an isolated plant {1e3 * statistics.median(opens):.0f} ms, "
              f"a trial of 1000 samples {1e3 * statistics.median(trials):.2f} ms")
    print(f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")


if __name__ == "__main__":
    main()
