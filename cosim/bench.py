"""``cosim bench``: how fast cosim runs, as ratios measured side by side in one run.

Benchmarks, not tests: nothing here asserts a time.  Each section prints its measurements and the
issue-8 target it is judged against:

- trial stepping on each bundled plant: the harness's native path, its Python loop, fmpy's own
  high-level loop (FMU2Slave/FMU3Slave setReal/doStep/getReal) and a C driver that dlopens the same
  shared library from the extracted FMU (cosim/fmu/_native/driver.c); µs per sample, harness / C driver;
- learner update per trial: F-NOILC vs lifted NOILC on the gantry X axis (7 states), each (learner,
  N) in its own subprocess with tracemalloc's peak; lifted skipped where its N×N matrices do not fit;
- an F-NOILC trial with its in-trial state feedback and observer (gantry, N = 2000, 3 channels):
  the native loop against the per-sample Python policy;
- a trial's cost through the harness against the C driver at N = 2000 and 20 000;
- start-up: whole-process wall time of ``cosim --help`` and ``cosim run`` against ``python -c pass``;
- what the rerun recording adds to ``cosim run`` (every bundled recipe with and without ``--no-rerun``);
- ``cosim analyze`` against ``cosim run --no-rerun`` for every bundled recipe (issue 27: analysing a
  design must cost less than trying it);
- the Butcher Table 1 sweep with 1 and 2 workers, and its serial part;
- a system of two FMUs (two_mass split into controller and mechanics): time per system step of each
  master and of libcosim, against the components' own compute in the C driver.

:func:`bench_split_components` (each half of the split two_mass timed alone by the C driver, checked
against the monolithic trial) is not a section of its own: the systems section holds that budget.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# The gantry X axis, eq. (12) of Ratcliffe et al., as in recipes/gantry_fnoilc.toml's [model]
GANTRY_X = dict(gain=9.032734325588838e-06,
                zeros=((-500.19, 0.0), (-4.90e5, 0.0), (-10.99, 169.93), (-5.29, 106.86)),
                poles=((0.0, 0.0), (-69.74, 459.75), (-10.69, 141.62), (-12.00, 79.10)))
LEARNER_SIZES = (2000, 8192, 100_000, 1_000_000)
QUICK_LEARNER_SIZES = (2000,)


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        cpu = platform.processor() or cpu
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    mem = _meminfo("MemTotal")
    mem_text = f", {mem / 2**30:.1f} GiB RAM" if mem else ""
    import numpy
    return (f"{cpu}, {cores} cores available{mem_text}; {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}, numpy {numpy.__version__}")


def _meminfo(key: str) -> int | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


#: rounds of a timed pair (cosim's loop and the C driver, say) run in alternation, each side's best
#: kept: a busy second on a shared machine slows one round of both, not one side of the ratio
ROUNDS = 5


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


# --- trial stepping -------------------------------------------------------------------------------


def _fmpy_loop(plant, u: np.ndarray):
    """fmpy's own high-level API on a second instance of the same FMU, looped like simulate_fmu."""
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave

    md = plant.model_description
    cls = FMU2Slave if plant.fmi_version == 2 else FMU3Slave
    fmu = cls(guid=md.guid, unzipDirectory=plant._unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName="bench")
    fmu.instantiate()
    vr_in = [plant.variables[n].vr for n in plant.input_names]
    vr_out = [plant.variables[n].vr for n in plant.recorded_names]
    h, n_samples, v2 = plant.step, len(u), plant.fmi_version == 2
    setter, getter = (fmu.setReal, fmu.getReal) if v2 else (fmu.setFloat64, fmu.getFloat64)
    state = {"fresh": True}
    out = np.empty((n_samples, len(vr_out)))

    def trial():
        if not state["fresh"]:
            fmu.reset()
        state["fresh"] = False
        if v2:
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
        else:
            fmu.enterInitializationMode(startTime=0.0)
        for n in range(n_samples):
            setter(vr_in, list(u[n]))
            if n == 0:
                fmu.exitInitializationMode()
            out[n] = getter(vr_out)
            if n < n_samples - 1:
                fmu.doStep(currentCommunicationPoint=n * h, communicationStepSize=h)
    return fmu, trial, out


def _c_driver(plant, u: np.ndarray, repeats: int) -> tuple[float, np.ndarray]:
    return c_driver(plant.path, plant.input_names, plant.recorded_names, u, plant.step, repeats,
                    unzipdir=plant._unzipdir)


def c_driver(fmu: str | Path, inputs: list[str], outputs: list[str], u: np.ndarray, step: float, repeats: int,
             unzipdir: str | Path | None = None) -> tuple[float, np.ndarray]:
    """Time one FMU's own compute: the C driver (cosim/fmu/_native/driver.c) runs whole trials of it.

    Parameters
    ----------
    fmu : str or Path
        A co-simulation FMU (FMI 2.0 or 3.0).
    inputs, outputs : list of str
        The Real variables set at each sample (from ``u``) and read at each sample.
    u : ndarray
        Inputs, shape (N,) or (N, len(inputs)); row n is set at sample n, as in cosim's trials.
    step : float
        Communication step h in seconds.
    repeats : int
        Trials run; the best is reported.
    unzipdir : str or Path, optional
        Where the FMU is already extracted (default: extract it to a temporary folder).

    Returns
    -------
    seconds : float
        The best wall time of one trial.
    y : ndarray
        The outputs of the last trial, shape (N, len(outputs)).
    """
    import fmpy
    from fmpy import read_model_description

    from .fmu import native

    md = read_model_description(str(fmu))
    version = 2 if md.fmiVersion == "2.0" else 3
    vrs = {v.name: v.valueReference for v in md.modelVariables}
    u = np.asarray(u, dtype=np.float64).reshape(len(u), -1)
    with tempfile.TemporaryDirectory(prefix="cosim-bench-") as tmp:
        if unzipdir is None:
            unzipdir = Path(tmp) / "fmu"
            fmpy.extract(str(fmu), str(unzipdir))
        folder = fmpy.platform if version == 2 else fmpy.platform_tuple
        lib = Path(unzipdir) / "binaries" / folder / (md.coSimulation.modelIdentifier + fmpy.sharedLibraryExtension)
        u_file, y_file = Path(tmp) / "u.bin", Path(tmp) / "y.bin"
        np.ascontiguousarray(u).tofile(u_file)
        cmd = [str(native.driver()), str(lib), str(version), md.guid, str(len(u)), "0", repr(step),
               str(repeats), ",".join(str(vrs[n]) for n in inputs), ",".join(str(vrs[n]) for n in outputs),
               str(u_file), str(y_file)]
        result = subprocess.run(cmd, capture_output=True, text=True)
        if result.returncode != 0:
            raise RuntimeError(f"C driver failed: {result.stderr.strip()[:300]}")
        seconds = float(result.stdout.split()[-1])
        y = np.fromfile(y_file).reshape(len(u), len(outputs))
    return seconds, y


def bench_stepping(quick: bool) -> list[str]:
    from .fmu import build as fmu_build, native
    from .plant import open_plant

    n_samples, repeats = (2000, 3) if quick else (20000, 5)
    versions = (2,) if quick else (2, 3)
    width = max(13, 1 + max(map(len, fmu_build.bundled_plants())))   # the plant column fits every name
    lines = [f"## trial stepping: {n_samples} samples per trial, best of {repeats}; µs per sample "
             "(target: harness <= 1.5x the C driver)",
             f"{'plant':{width}s}{'FMI':>4s}{'native':>9s}{'python':>9s}{'fmpy':>9s}{'C drv':>9s}"
             f"{'native/C':>10s}{'python/C':>10s}{'fmpy/C':>9s}  outputs"]
    if native.library() is None:
        lines.append(f"(the native stepper is unavailable: {native._REASON}; 'native' below is the Python loop)")
    for name in fmu_build.bundled_plants():
        for version in versions:
            plant = open_plant(name, fmi_version=version)
            try:
                rng = np.random.default_rng(0)
                u = 0.01 * np.cumsum(rng.standard_normal((n_samples, plant.n_inputs)), axis=0) / np.sqrt(n_samples)
                u += 0.05 * np.sin(2 * np.pi * np.arange(n_samples)[:, None] / n_samples)
                plant.native = True
                t_native = _best(lambda: plant.run_trial(u), repeats)
                ref = plant.run_trial(u)
                plant.native = False
                t_python = _best(lambda: plant.run_trial(u), repeats)
                slow = plant.run_trial(u)
                fmu, trial, out_fmpy = _fmpy_loop(plant, u)
                try:
                    t_fmpy = _best(trial, repeats)
                finally:
                    fmu.freeInstance()
                t_c, y_c = _c_driver(plant, u, repeats)
            finally:
                plant.close()
            out = np.column_stack([ref.outputs[n] for n in plant.recorded_names])
            out_py = np.column_stack([slow.outputs[n] for n in plant.recorded_names])
            same = (np.array_equal(out, out_py, equal_nan=True) and np.array_equal(out, y_c, equal_nan=True)
                    and np.array_equal(out, out_fmpy, equal_nan=True))
            us = [t / n_samples * 1e6 for t in (t_native, t_python, t_fmpy, t_c)]
            lines.append(f"{name:{width}s}{version:>4d}{us[0]:9.3f}{us[1]:9.3f}{us[2]:9.3f}{us[3]:9.3f}"
                         f"{t_native / t_c:9.2f}x{t_python / t_c:9.2f}x{t_fmpy / t_c:8.2f}x  "
                         f"{'identical' if same else 'DIFFER'}")
    return lines


# --- learner update per trial ---------------------------------------------------------------------


def _learner_case(kind: str, n: int) -> dict:
    """Build one learner on the gantry X axis at N samples and time its setup and update (worker)."""
    import tracemalloc

    from .learners import Problem
    from .learners.norm_optimal import FastNormOptimal
    from .learners.quadratic import NormOptimal
    from .models import NominalModel, ZpkSpec

    model = NominalModel(channels=(ZpkSpec(**GANTRY_X).build(0.001),))
    h = 0.001
    t = np.arange(n) * h
    reference = np.sin(2 * np.pi * t / max(t[-1], h))[:, None]
    problem = Problem(reference=reference, time=t, step=h, ilc_enters="input", model=model)
    rng = np.random.default_rng(1)
    u = rng.standard_normal((n, 1)) * 0.1
    e = rng.standard_normal((n, 1)) * 0.01
    tracemalloc.start()
    started = time.perf_counter()
    if kind == "fnoilc":
        learner = FastNormOptimal(problem, FastNormOptimal.Params(q=100.0, r=0.01))
        setup = time.perf_counter() - started

        def update():
            learner.in_trial(1, u)
            learner.update(1, u, e)
    else:
        learner = NormOptimal(problem, NormOptimal.Params(q=100.0, r=0.01))
        setup = time.perf_counter() - started

        def update():
            learner.update(1, u, e)
    repeats = 5 if n <= 10_000 else 2
    seconds = _best(update, repeats)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {"setup": setup, "update": seconds, "peak": peak}


def _run_case(kind: str, n: int) -> dict:
    code = f"import json; from cosim.bench import _learner_case; print(json.dumps(_learner_case({kind!r}, {n})))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if result.returncode != 0:
        tail = (result.stderr.strip().splitlines() or ["(no output)"])[-1]
        return {"error": f"exit {result.returncode}: {tail}"}
    return json.loads(result.stdout.strip().splitlines()[-1])


def _lifted_bytes(n: int) -> int:
    return 5 * 8 * n * n     # T, T'T, the identity, their sum and its Cholesky factor, N x N each


def bench_learners(quick: bool) -> list[str]:
    sizes = QUICK_LEARNER_SIZES if quick else LEARNER_SIZES
    lines = ["## learner update per trial: F-NOILC vs lifted NOILC, gantry X axis (7 states), q = 100, r = 0.01 "
             "(targets: >= 50x faster at N = 8192; N = 1e6 completes)",
             f"{'N':>9s}  {'F-NOILC setup':>13s} {'update':>10s} {'peak':>10s}   {'NOILC setup':>11s} "
             f"{'update':>10s} {'peak':>10s}   {'update ratio':>12s}"]
    available = _meminfo("MemAvailable") or 8 * 2**30
    for n in sizes:
        f = _run_case("fnoilc", n)
        if "error" in f:
            lines.append(f"{n:>9d}  F-NOILC failed: {f['error']}")
            continue
        left = f"{n:>9d}  {f['setup']:12.3f}s {f['update'] * 1e3:8.3f}ms {f['peak'] / 2**20:7.1f}MiB"
        need = _lifted_bytes(n)
        if need > 0.8 * available:
            lines.append(f"{left}   lifted NOILC skipped: its N x N matrices need ~{need / 2**30:.0f} GiB, "
                         f"{available / 2**30:.1f} GiB available")
            continue
        g = _run_case("noilc", n)
        if "error" in g:
            lines.append(f"{left}   lifted NOILC failed: {g['error']}")
            continue
        lines.append(f"{left}   {g['setup']:10.3f}s {g['update'] * 1e3:8.3f}ms {g['peak'] / 2**20:7.1f}MiB   "
                     f"{g['update'] / f['update']:11.1f}x")
    return lines


# --- F-NOILC's in-trial state feedback -----------------------------------------------------------


def bench_in_trial(quick: bool) -> list[str]:
    """One F-NOILC trial (trial 1, after a real trial 0 and update) on the gantry recipe, N = 2000 and
    3 channels: the policy and observer inside the native loop vs sample by sample from Python."""
    from .loop import prepare
    from .recipe import load_recipe

    header = "## F-NOILC trial with in-trial state feedback + observer: native loop vs Python policy, best of {}"
    path = Path(__file__).resolve().parent.parent / "recipes" / "gantry_fnoilc.toml"
    if not path.exists():
        return [header.format("-"), f"{path.name}: not found (not a source checkout): skipped"]
    repeats = 3 if quick else 7
    prepared = prepare(load_recipe(path))
    plant, learner, r = prepared.plant, prepared.learner, prepared.reference
    try:
        u = learner.initial_input()
        trial = plant.run_trial(u, t0=0.0, feedback=learner.in_trial(0, u))
        u = learner.update(0, u, r - trial.measured, trial)
        times, runs = {}, {}
        for native in (True, False):
            plant.native = native

            def one():
                runs[native] = plant.run_trial(u, t0=0.0, feedback=learner.in_trial(1, u))
            times[native] = _best(one, repeats)
        plant.native = True
    finally:
        plant.close()
    a, b = runs[True], runs[False]
    rel = max(float(np.linalg.norm(a.inputs - b.inputs) / np.linalg.norm(b.inputs)),
              float(np.linalg.norm(a.measured - b.measured) / np.linalg.norm(b.measured)))
    n, c = u.shape
    return [header.format(repeats),
            f"gantry_fnoilc  N = {n}, {c} channels: native {times[True] * 1e3:8.2f} ms, python "
            f"{times[False] * 1e3:8.2f} ms: {times[False] / times[True]:6.1f}x; inputs and outputs agree to "
            f"{rel:.1e} relative"]


# --- the fixed cost of a trial, and start-up --------------------------------------------------------


def bench_trial_overhead(quick: bool) -> list[str]:
    """A whole trial through ``FmuPlant.run_trial`` (native) against the C driver stepping the same
    library, at two trial lengths: at N = 2000 the harness's fixed cost per trial shows, at 20 000
    the per-sample cost."""
    from .fmu import build as fmu_build, native
    from .plant import open_plant

    repeats = 3 if quick else 7
    lines = [f"## trial cost, harness / C driver, best of {repeats} in each of {ROUNDS if not quick else 1} "
             "alternating rounds (target: <= 1.5x at N = 2000)",
             f"{'plant':13s}{'N':>7s}{'harness µs':>12s}{'C µs':>10s}{'ratio':>8s}"]
    if native.library() is None:
        return lines + [f"the native stepper is unavailable: {native._REASON}"]
    for name in ("two_mass", "lti"):
        if name not in fmu_build.bundled_plants():
            continue
        plant = open_plant(name, fmi_version=2)
        try:
            for n in (2000, 20_000):
                u = 0.05 * np.sin(2 * np.pi * np.arange(n)[:, None] / n) * np.ones((1, plant.n_inputs))
                plant.run_trial(u)
                t_harness = t_c = float("inf")
                for _ in range(ROUNDS if not quick else 1):     # alternating, each at its best (see ROUNDS)
                    t_harness = min(t_harness, _best(lambda: plant.run_trial(u), repeats))
                    t_c = min(t_c, _c_driver(plant, u, repeats)[0])
                lines.append(f"{name:13s}{n:7d}{t_harness * 1e6:12.1f}{t_c * 1e6:10.1f}{t_harness / t_c:7.2f}x")
        finally:
            plant.close()
    return lines


SPLIT = {"ctrl": ("two_mass_controller", ["r", "motor_angle"], ["torque"]),
         "mech": ("two_mass_mechanics", ["torque"], ["motor_angle", "arm_angle", "arm_acceleration"])}
"""The split two_mass (issue 17): per component its bundled plant, the inputs and the outputs it has
in the system ``ctrl.torque -> mech.torque``, ``mech.motor_angle -> ctrl.motor_angle``."""


def split_components(n_samples: int = 2000, repeats: int = 3, fmi_version: int = 2) -> dict:
    """The own compute of each component of the split two_mass, timed alone by the C driver.

    Each component is driven by the signals it sees in the closed loop (from a trial of the monolithic
    two_mass on a 1 - cos move of 1 rad: r and the motor angle for the controller, the torque for the
    mechanics), so it computes what it would compute in the system.

    Parameters
    ----------
    n_samples : int
        Samples per trial.
    repeats : int
        Trials timed per FMU; the best counts.
    fmi_version : int
        Which build (2 or 3) of the three plants.

    Returns
    -------
    dict
        Best seconds per trial of ``ctrl``, ``mech``, their ``sum`` and the ``monolithic`` two_mass, and
        ``identical``: whether the components' outputs equal the monolithic trial's (the split is exact).
    """
    from .fmu import build as fmu_build
    from .plant import open_plant

    t = np.arange(n_samples) / n_samples
    r = 0.5 - 0.5 * np.cos(2 * np.pi * t)
    with open_plant("two_mass", fmi_version=fmi_version, isolate="never") as plant:
        mono = plant.run_trial(r).outputs
        t_mono, _ = _c_driver(plant, r[:, None], repeats)
    seen = {"r": r, "motor_angle": mono["motor_angle"], "torque": mono["motor_torque"]}
    expected = {"torque": mono["motor_torque"], "motor_angle": mono["motor_angle"], "arm_angle": mono["arm_angle"],
                "arm_acceleration": mono["arm_acceleration"]}
    times, identical = {}, True
    for key, (name, inputs, outputs) in SPLIT.items():
        built = fmu_build.build_fmu(name, fmi_version)
        u = np.column_stack([seen[n] for n in inputs])
        times[key], y = c_driver(built.path, inputs, outputs, u, fmu_build.load_table(name).step, repeats)
        identical &= all(np.array_equal(y[:, j], expected[n]) for j, n in enumerate(outputs))
    return {**times, "sum": times["ctrl"] + times["mech"], "monolithic": t_mono, "identical": identical}


def bench_split_components(quick: bool) -> list[str]:
    """Lines for the split two_mass's components' own compute (the denominator of issue 17's target:
    the two-FMU system's trial <= 1.5x the sum), at N = 2000 and 20 000 samples."""
    repeats = 3 if quick else 7
    lines = [f"## split two_mass, each component alone in the C driver, best of {repeats} (FMI 2; the sum is "
             "the two-FMU system's compute budget: its trial <= 1.5x the sum)",
             f"{'N':>7s}{'ctrl µs':>10s}{'mech µs':>10s}{'sum µs':>10s}{'two_mass µs':>13s}  outputs"]
    for n in (2000,) if quick else (2000, 20_000):
        f = split_components(n, repeats)
        lines.append(f"{n:7d}{f['ctrl'] * 1e6:10.1f}{f['mech'] * 1e6:10.1f}{f['sum'] * 1e6:10.1f}"
                     f"{f['monolithic'] * 1e6:13.1f}  {'identical to two_mass' if f['identical'] else 'DIFFER'}")
    return lines


def bench_startup(quick: bool) -> list[str]:
    """Whole-process wall time of ``cosim --help`` and of ``cosim run two_mass_heuristic`` (with and
    without its recording) as ratios to ``python -c pass``, medians of interleaved runs."""
    import statistics

    recipe = Path(__file__).resolve().parent.parent / "recipes" / "two_mass_heuristic.toml"
    repeats = 3 if quick else 7
    commands = {"python -c pass": [sys.executable, "-c", "pass"],
                "cosim --help": [sys.executable, "-m", "cosim", "--help"]}
    if recipe.exists():
        commands["cosim run two_mass_heuristic --no-rerun"] = [sys.executable, "-m", "cosim", "run", "-q",
                                                                str(recipe), "--no-rerun"]
        commands["cosim run two_mass_heuristic"] = [sys.executable, "-m", "cosim", "run", "-q", str(recipe)]
    walls: dict[str, list[float]] = {name: [] for name in commands}
    with tempfile.TemporaryDirectory(prefix="cosim-bench-") as tmp:
        for i in range(repeats + 1):
            for name, argv in commands.items():
                # --fresh: each round replaces the last one's run (a run is never replaced unasked)
                argv = argv + (["--output", str(Path(tmp) / "run"), "--fresh"] if "run" in argv else [])
                started = time.perf_counter()
                subprocess.run(argv, capture_output=True)
                if i:                                   # the first round warms the caches
                    walls[name].append(time.perf_counter() - started)
    base = statistics.median(walls["python -c pass"])
    lines = [f"## start-up: whole process, median of {repeats} (targets: cosim --help < 0.3 s, cosim run < 1.0 s)"]
    for name, values in walls.items():
        median = statistics.median(values)
        lines.append(f"{name:44s} {median:7.3f} s  {median / base:6.1f}x python -c pass")
    return lines


# --- rerun logging share --------------------------------------------------------------------------


def run_recipe_names(folder: Path) -> list[str]:
    """The bundled recipes a benchmark runs: those without a [sweep] (the sweep benchmark's) or a
    [machine] (a live controller's)."""
    import tomllib

    return sorted(p.name for p in folder.glob("*.toml")
                  if not {"sweep", "machine"} & set(tomllib.loads(p.read_text())))


def bench_logging(quick: bool, names: list[str] | None = None) -> list[str]:
    """What the rerun recording adds to a ``cosim run`` as the user waits for it: the whole command
    timed with and without ``--no-rerun``, interleaved, medians.  Every bundled run recipe (with
    ``--quick``: two_mass_heuristic at 3 trials, once).

    The recording is written by a process of its own (cosim.recording), so the figure that counts is
    the wall time; the CPU time of both processes is printed beside it, since on a machine whose other
    cores are busy the recording's CPU becomes wall time too."""
    import resource
    import statistics

    folder = Path(__file__).resolve().parent.parent / "recipes"
    if not folder.is_dir():
        return ["## rerun logging", "recipes/ not found (not a source checkout): skipped"]
    repeats = 1 if quick else 3
    names = names or (["two_mass_heuristic.toml"] if quick else run_recipe_names(folder))
    lines = [f"## rerun logging: `cosim run` with and without --no-rerun, whole process, median of {repeats} "
             f"interleaved (target: <= 10 % of the wall time)",
             f"{'recipe':34s} {'off s':>7s} {'on s':>7s} {'wall +':>7s}   {'cpu off':>7s} {'cpu on':>7s} {'cpu +':>6s}"]
    shares = []
    with tempfile.TemporaryDirectory(prefix="cosim-bench-") as tmp:
        for name in names:
            base = [sys.executable, "-m", "cosim", "run", "-q", str(folder / name)]
            if quick:
                base += ["--trials", "3"]
            wall, cpu = {True: [], False: []}, {True: [], False: []}
            failed = None
            for rerun in (False, True) * repeats:
                out = Path(tmp) / f"{name}-{rerun}"
                before = resource.getrusage(resource.RUSAGE_CHILDREN)
                started = time.perf_counter()
                done = subprocess.run(base + ["--output", str(out), "--fresh"] + ([] if rerun else ["--no-rerun"]),
                                      capture_output=True, text=True)
                wall[rerun].append(time.perf_counter() - started)
                after = resource.getrusage(resource.RUSAGE_CHILDREN)
                cpu[rerun].append(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)
                if done.returncode not in (0, 3, 5):    # 3 diverged, 5 not converging: it ran, and is timed
                    failed = (done.stderr.strip().splitlines() or ["?"])[-1]
                    break
            if failed:
                lines.append(f"{name:34s} failed: {failed}")
                continue
            w = {k: statistics.median(v) for k, v in wall.items()}
            c = {k: statistics.median(v) for k, v in cpu.items()}
            share = (w[True] - w[False]) / w[True]
            shares.append(share)
            lines.append(f"{name:34s} {w[False]:7.2f} {w[True]:7.2f} {100 * share:6.1f} %   "
                         f"{c[False]:7.2f} {c[True]:7.2f} {100 * (c[True] - c[False]) / c[True]:5.1f} %")
    if shares:
        lines.append(f"largest wall share {100 * max(shares):.1f} %, median {100 * statistics.median(shares):.1f} %")
    return lines


def bench_analyze(quick: bool, repeats: int | None = None, names: list[str] | None = None) -> list[str]:
    """``cosim analyze`` against ``cosim run --no-rerun`` of the same recipe, whole processes timed in
    alternation (medians), for every bundled run recipe (with ``--quick``: two_mass_heuristic once).
    Issue 27's target: analysing a design costs less wall time than trying it.  Beside the times,
    each recipe's verdicts (one per channel and system analysed against)."""
    import statistics

    from .errors import EXIT_DIVERGED, EXIT_DONE, EXIT_NOT_CONVERGING

    folder = Path(__file__).resolve().parent.parent / "recipes"
    if not folder.is_dir():
        return ["## cosim analyze", "recipes/ not found (not a source checkout): skipped"]
    repeats = repeats or (1 if quick else 3)
    if names is None:
        names = ["two_mass_heuristic.toml"] if quick else run_recipe_names(folder)
    lines = [f"## cosim analyze against cosim run --no-rerun, whole process, median of {repeats} interleaved "
             "(target: analyze < run)",
             f"{'recipe':34s} {'analyze s':>9s} {'run s':>7s} {'ratio':>6s}  verdicts"]
    within = 0
    with tempfile.TemporaryDirectory(prefix="cosim-bench-") as tmp:
        for name in names:
            times = {"analyze": [], "run": []}
            verdicts, failed = "", None
            for i in range(repeats):
                for what in ("analyze", "run"):
                    argv = ([sys.executable, "-m", "cosim", "analyze", "--json", str(folder / name)] if what == "analyze"
                            else [sys.executable, "-m", "cosim", "run", "-q", "--no-rerun", str(folder / name),
                                  "--output", str(Path(tmp) / f"{name}-{i}")])
                    started = time.perf_counter()
                    done = subprocess.run(argv, capture_output=True, text=True)
                    times[what].append(time.perf_counter() - started)
                    # a run that ends diverged (3) or not converging (5) has still run: its time counts
                    if done.returncode not in (EXIT_DONE, EXIT_DIVERGED, EXIT_NOT_CONVERGING):
                        failed = f"{what}: " + (done.stderr.strip().splitlines() or ["?"])[-1]
                    elif what == "analyze" and not verdicts:
                        report = json.loads(done.stdout)
                        verdicts = "; ".join(sorted({e["verdict"] for entries in report["channels"] for e in entries}))
                if failed:
                    break
            if failed:
                lines.append(f"{name:34s} failed: {failed[:120]}")
                continue
            a, r = statistics.median(times["analyze"]), statistics.median(times["run"])
            within += a < r
            lines.append(f"{name:34s} {a:9.2f} {r:7.2f} {a / r:6.2f}  {verdicts}")
    lines.append(f"{within} of {len(names)} recipe(s) analysed in less wall time than their run")
    return lines


# --- sweep ----------------------------------------------------------------------------------------


#: sweeps of each kind timed, interleaved (the medians are reported)
SWEEP_REPEATS = 5


def bench_sweep(quick: bool) -> list[str]:
    import importlib.util

    header = ("## Butcher Table 1 sweep (200 runs per case; targets: < 10 s on 2 cores, >= 1.8x from 1 to 2 "
              "workers, serial part < 0.5 s)")
    if importlib.util.find_spec("cosim.sweep") is None:
        return [header, "not available yet: cosim.sweep does not exist"]
    from . import sweep

    if not hasattr(sweep, "run_sweep"):
        return [header, "not available yet: cosim.sweep has no run_sweep"]
    if quick:
        return [header, "skipped with --quick"]
    from .recipe import load_recipe

    path = Path(__file__).resolve().parent.parent / "recipes" / "butcher_table1.toml"
    if not path.exists():
        return [header, "not available yet: no recipes/butcher_table1.toml"]
    import statistics

    times, serial = {1: [], 2: []}, {1: [], 2: []}
    try:
        recipe = load_recipe(path)
        with tempfile.TemporaryDirectory(prefix="cosim-bench-") as tmp:
            # warm: the imports, the FMU build and the caches are the first sweep's, not the compared ones'
            sweep.run_sweep(recipe, workers=1, runs=2, output=Path(tmp) / "warm", quiet=True)
        for _ in range(SWEEP_REPEATS):        # interleaved: a slow minute of the machine hits both
            for workers in (1, 2):
                with tempfile.TemporaryDirectory(prefix="cosim-bench-") as tmp:
                    started = time.perf_counter()
                    result = sweep.run_sweep(recipe, workers=workers, output=Path(tmp) / "sweep", quiet=True)
                    times[workers].append(time.perf_counter() - started)
                    serial[workers].append(result.phases["before"] + result.phases["after"])
    except Exception as exc:  # a module still in the works: say so rather than fail the whole bench
        return [header, f"not available: run_sweep({path.name}, workers=...) failed: {type(exc).__name__}: {exc}"]
    t = {w: statistics.median(v) for w, v in times.items()}
    s = {w: statistics.median(v) for w, v in serial.items()}
    pairs = ", ".join(f"{a / b:.2f}x" for a, b in zip(times[1], times[2]))
    return [header, f"{path.name}, median of {SWEEP_REPEATS} interleaved: 1 worker {t[1]:.2f} s, 2 workers "
                    f"{t[2]:.2f} s: {t[1] / t[2]:.2f}x from 1 to 2 workers (pairs: {pairs})",
            f"serial part (the parent before the first run and after the last; target < 0.5 s): "
            f"{s[1]:.2f} s with 1 worker, {s[2]:.2f} s with 2"]


# --- systems of FMUs --------------------------------------------------------------------------------
# Time per system step of cosim's masters, of libcosim's fixed-step algorithm on the same system, and
# of the components' own compute (each component's trial, with the inputs the system gave it, stepped
# by the C driver above).  The system is SPLIT_SYSTEM (two_mass split into its controller and
# mechanics FMUs, a feedback loop) unless the caller passes another table (default parameters only:
# the C driver sets none); a system with a feedback loop cannot run as whole trials per component,
# so that line is left out.

#: two_mass split into its controller and its mechanics (a feedback loop at 1 ms; default parameters only:
#: the C driver sets none)
SPLIT_SYSTEM = {"components": {"ctrl": {"fmu": "two_mass_controller"}, "mech": {"fmu": "two_mass_mechanics"}},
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
    from .fmu.ssp import system_from_table
    from .fmu.system import SystemPlant

    n, repeats = (2000, 3) if quick else (20000, 5)
    spec = system_from_table(table or SPLIT_SYSTEM, "[plant.system]", Path("."))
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
        inputs = {}
        for m in plant.members:   # each component's own trial, with the inputs the system gave it
            inputs[m.name] = np.column_stack([ref.outputs[f"{src.name}.{src.outputs[r[2]]}"] if r[0] == "out" else
                                              (u if r[0] == "ilc" else np.full(n, r[1]))
                                              for r in m.routes
                                              for src in [plant.members[r[1]] if r[0] == "out" else m]])
        t_c = float("inf")      # the native system and the C drivers in alternating ROUNDS
        plant.blockwise = False
        for _ in range(ROUNDS if not quick else 1):
            t_c = min(t_c, sum(_c_driver(plant.components[name], uc, repeats)[0] for name, uc in inputs.items()))
            t_gs_c = min(t_gs_c, _best(lambda: plant.run_trial(u), repeats))
        plant.blockwise = True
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


def run(quick: bool = False, out=print) -> int:
    out(f"cosim bench{' --quick' if quick else ''}: {machine()}")
    for section in (bench_stepping, bench_system, bench_trial_overhead, bench_learners, bench_in_trial, bench_startup,
                    bench_logging, bench_analyze, bench_sweep):
        out("")
        for line in section(quick):
            out(line)
    return 0
