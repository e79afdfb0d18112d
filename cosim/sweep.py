"""Monte-Carlo runs and parameter sweeps of a recipe, on local processes or a Dask cluster.

A sweep is a set of *points* — the ``cases`` of a ``[sweep]`` table (each a named set of recipe
overrides, e.g. a whole ``[learner]`` table) times the Cartesian product of its ``grid`` (and of
``--grid key=v1,v2`` on the command line) — each run ``runs`` times.  A system's component parameter
is the key ``plant.system.components.<component>.parameters.<name>`` of an inline system, or
``plant.parameters.<component>.<name>`` of any system.  Run ``j`` of every point
draws the same disturbance realizations (they are seeded from the recipe's seed, the run index,
the trial and the channel only), so the points are compared on equal terms, as Butcher et al. did.

The runs go to the workers in chunks (consecutive runs of one point), sized as the sweep goes from
the runs' measured duration (:class:`ChunkPlan`: about CHUNK_SECONDS each, smaller near the end so
that no worker idles).  Every finished chunk is written at once to
``jobs/p<point>_r<first>-<last>.parquet`` (one row per run and trial), so an interrupted sweep keeps
what it did and the next call with the same output folder only runs what is missing.  A run that fails (an exception, or a diverging ILC) is recorded and reported; the
sweep carries on.  The statistics per point and iteration — mean and variance of the controlled
error at the evaluation time, and Butcher's 2-norm (31) ``(1/N sum_t E{eps_k(t)^2})^(1/2)``, each
with its Monte-Carlo standard error — go to ``stats.csv``/``stats.parquet``, a table like
Butcher's Table 1 on stdout, ``sweep.png`` and ``sweep.rrd``.
"""

from __future__ import annotations

import copy
import itertools
import math
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import CosimError, FmuFailure, RecipeError, ResultsError, did_you_mean
from .paths import names_fmu_file
from .recipe import MAX_RUNS, SweepSection


MAX_WORKERS = 1024


@dataclass(frozen=True)
class Point:
    index: int
    label: str
    overrides: dict


def apply_overrides(raw: dict, overrides: dict) -> dict:
    """A copy of the recipe table with ``overrides`` applied: ``"learner.alpha": 0.5`` sets one key,
    ``"learner": {...}`` replaces a whole section."""
    out = copy.deepcopy(raw)
    for dotted, value in overrides.items():
        keys = dotted.split(".")
        _check_system_path(out, dotted, keys)
        table = out
        for key in keys[:-1]:
            table = table.setdefault(key, {})
            if not isinstance(table, dict):
                raise RecipeError(f"sweep override '{dotted}': '{key}' is not a table in the recipe")
        table[keys[-1]] = copy.deepcopy(value)
    return out


def _check_system_path(raw: dict, dotted: str, keys: list[str]) -> None:
    """A key into a system's components (``plant.system.components.<name>...``) names one of them: a
    misspelt component is an error with a "did you mean", not a new component without an FMU; a
    system given as a file has no table to set keys in (its parameters are set as
    ``plant.parameters.<component>.<parameter>``)."""
    if keys[:2] != ["plant", "system"] or len(keys) < 3:
        return
    system = raw.get("plant", {}).get("system") if isinstance(raw.get("plant"), dict) else None
    file = system if isinstance(system, str) else system.get("file") if isinstance(system, dict) else None
    if isinstance(file, str) and keys[2] != "file":
        hint = (f"; set a component's parameter as plant.parameters.{keys[3]}.{keys[-1]}"
                if len(keys) >= 6 and keys[2] == "components" and keys[4] == "parameters" else "")
        raise RecipeError(f"sweep override '{dotted}': [plant] system is the file '{file}', not a table{hint}")
    components = system.get("components") if isinstance(system, dict) else None
    if keys[2] == "components" and len(keys) > 4 and isinstance(components, dict) and keys[3] not in components:
        raise RecipeError(f"sweep override '{dotted}': the system has no component '{keys[3]}'"
                          f"{did_you_mean(keys[3], components)}; its components are: {', '.join(components)}")


def sweep_points(recipe, extra_grid: dict | None = None) -> list[Point]:
    section = recipe.sweep or SweepSection()
    grid = dict(section.grid) | dict(extra_grid or {})
    cases = [dict(c) for c in section.cases] or [{}]
    keys = list(grid)
    points = []
    for case, combo in itertools.product(cases, itertools.product(*(grid[k] for k in keys))):
        case = dict(case)
        label = str(case.pop("label", ""))
        overrides = case | dict(zip(keys, combo))
        grid_label = ", ".join(f"{k}={v}" for k, v in zip(keys, combo))
        label = "; ".join(x for x in (label, grid_label) if x) or "recipe"
        points.append(Point(index=len(points), label=label, overrides=overrides))
    return points


# --- one chunk of runs, executed wherever the executor puts it ----------------------------------

_PLANTS: dict = {}    # per worker process: open plants by their recipe [plant] table
_RECIPES: dict = {}   # per worker process: each point's checked recipe, by the recipe and the point
_MAX_RECIPES = 256    # a long-lived cluster worker serves many sweeps: it keeps the newest only


def run_chunk(recipe_raw: dict, recipe_path: str, point: Point, runs: list[int], trials: int | None,
              eval_time: float | None, folder: str | None = None) -> dict:
    """Run ``runs`` of one point (never raises): ``{"records": [...], "file": ..., "sha256": ...}``,
    each record a dict of per-trial lists.  With ``folder``, the chunk's job file is written by the
    worker as soon as its runs end, and named with its checksum for the parent's manifest."""
    import time

    started = time.perf_counter()
    records = _run_chunk(recipe_raw, recipe_path, point, runs, trials, eval_time)
    out = {"records": records, "file": None, "sha256": None, "seconds": time.perf_counter() - started}
    if folder is not None:
        from .writer import write_into

        relative, data = _job_file(records)
        try:
            write_into(Path(folder), relative, data)
        except CosimError as exc:
            return {**out, "error": str(exc)}
        out |= {"file": relative, "sha256": _sha(data)}
    return out


def run_shipped_chunk(recipe_raw: dict, recipe_path: str, point: Point, runs: list[int], trials: int | None,
                      eval_time: float | None, identity: dict, keys: list[str], shas: list[str],
                      names: list[str], *blobs: bytes) -> dict:
    """:func:`run_chunk` on a cluster worker that may share no file system with the sweep: the FMU and
    every file the recipe names arrive as bytes (``blobs``, with their recipe keys, SHA-256 and file
    names), are checked against their checksums, kept in the worker's cache, and the point's recipe
    is pointed at them.  A worker whose cosim is not the sweep's (another version or source) computes
    nothing: its numbers would not be the ones the manifest vouches for."""
    from .folders import cosim_identity

    mine = cosim_identity()
    if mine != identity:
        why = (f"this worker runs cosim {mine['version']} (source {mine['source'][:12]}), the sweep cosim "
               f"{identity['version']} (source {identity['source'][:12]}): install the same cosim on every worker")
        return {"records": [], "file": None, "sha256": None, "error": why}
    local = {}
    for key, sha, name, data in zip(keys, shas, names, blobs):
        try:
            local[key] = str(_materialise(sha, name, data))
        except (OSError, CosimError) as exc:
            return {"records": [], "file": None, "sha256": None, "error": f"worker cache: {exc}"}
    shipped = Point(point.index, point.label, {**point.overrides, **local})
    raw = recipe_raw
    if "plant.fmu" in local and "fmi_version" in raw.get("plant", {}):
        raw = copy.deepcopy(raw)
        raw["plant"].pop("fmi_version")      # the shipped file is the build the sweep chose
    if any(key.startswith("plant.system.") for key in local):
        from .fmu.system import use_shipped

        raw = use_shipped(raw, local)
    return run_chunk(raw, recipe_path, shipped, runs, trials, eval_time)


def _materialise(sha: str, name: str, data: bytes) -> Path:
    """``data`` as a file in this machine's cosim cache, named by its SHA-256 (written once, atomically)."""
    from .folders import sha256_bytes, write_atomic

    if sha256_bytes(data) != sha:
        raise CosimError(f"{name}: the bytes received do not match their SHA-256 {sha[:12]}")
    from .fmu.build import cache_root

    cache = cache_root() / "shipped" / sha
    path = cache / Path(name).name
    if not path.is_file() or sha256_bytes(path.read_bytes()) != sha:
        cache.mkdir(parents=True, exist_ok=True)
        write_atomic(path, data)
    return path


def _shipment(point_recipes, ledgers) -> dict[int, dict[str, Path]]:
    """Per point, the files a worker elsewhere needs, by the recipe key each stands for: the FMU
    (built here for a bundled plant), or a system's file or component FMUs
    (cosim.fmu.system.shipment), and every other input file the point read (its cosim.reader
    ledger: a CSV reference, say) under the plain dotted key that names it.  An input file read
    that none of these carries is a RecipeError before anything runs: a worker without it would
    compute other numbers, or fail."""
    from .fmu.build import cache_root
    from .reader import Ledger

    cache = str(cache_root().resolve()) + "/"
    out = {}
    for index, (recipe, ledger) in enumerate(zip(point_recipes, ledgers)):
        ledger = ledger or Ledger()
        if recipe.plant.system is None:
            files = {"plant.fmu": _fmu_file(recipe)}
        else:
            from .fmu.system import shipment

            files = dict(shipment(recipe))
        shipped = {str(path.resolve()) for path in files.values()}
        source = _system_source(recipe)      # a bare .ssd is packed with every file read beside it
        packed = [str(source.parent.resolve()) + "/"] if source.suffix.lower() == ".ssd" else []
        named = _keys_naming(recipe.raw, recipe.base)
        for entry in ledger.entries.values():
            inside = ledger.archive_of(entry.path)
            if entry.path in shipped or (inside and inside[0] in shipped) or \
                    any(entry.path.startswith(folder) for folder in packed):
                continue
            if entry.path in named:
                files[named[entry.path]] = Path(entry.path)
            elif entry.path.startswith(cache) and entry.name is not None:
                continue     # a bundled plant's build (a [model] fmu): the worker's cosim is the sweep's
            else:
                raise RecipeError(f"{recipe.path}: cannot send the {entry.role} {entry.path} to the cluster: "
                                  "the point reads it, but no recipe key names it for a worker to be pointed at "
                                  "(name it by a plain key of the recipe, or run the sweep locally)")
        out[index] = files
    return out


def _system_source(recipe) -> Path:
    """The .ssp/.ssd a recipe's system is read from (a path that never exists for an inline table)."""
    raw = recipe.plant.system
    name = raw if isinstance(raw, str) else raw.get("file", "") if isinstance(raw, dict) else ""
    return Path(name) if Path(name).is_absolute() else recipe.base / name


def _keys_naming(raw: dict, base: Path) -> dict[str, str]:
    """The plain dotted recipe keys (no list index: a worker's recipe is pointed at its copies by
    key) whose string values name an existing file, by that file's resolved path."""
    out: dict[str, str] = {}

    def walk(value, key):
        if isinstance(value, dict):
            for k, v in value.items():
                walk(v, f"{key}.{k}" if key else str(k))
        elif isinstance(value, str) and value and "\x00" not in value and len(value) < 4096:
            try:
                path = Path(value) if Path(value).is_absolute() else base / value
                if path.is_file():
                    out.setdefault(str(path.resolve()), key)
            except OSError:
                pass

    walk(raw, "")
    return out


def _dotted(raw: dict, key: str):
    for part in key.split("."):
        raw = raw[part]
    return raw


def _sha(data: bytes) -> str:
    from .folders import sha256_bytes

    return sha256_bytes(data)


def close_plants() -> None:
    """Close the plants this process keeps open for its chunks (the in-process sweep's, at its end),
    and forget its point recipes."""
    _RECIPES.clear()
    while _PLANTS:
        _, plant = _PLANTS.popitem()
        try:
            plant.close()
        except Exception:  # noqa: BLE001 - a plant that cannot close cleanly is killed by its own close
            pass


def _run_chunk(recipe_raw, recipe_path, point, runs, trials, eval_time) -> list[dict]:
    from .loop import open_recipe_plant, run_recipe
    from .recipe import recipe_from_dict

    out = []
    try:
        # a point's recipe is parsed and checked once per process, not once per chunk (3 ms each).  The
        # key is the whole recipe table and the point's overrides: a file a recipe names is read when
        # it is parsed, and a shipped file's path names its SHA-256, so a changed file is a new key.
        cached = repr((recipe_path, recipe_raw, sorted(point.overrides.items())))
        recipe = _RECIPES.get(cached)
        if recipe is None:
            recipe = recipe_from_dict(apply_overrides(recipe_raw, point.overrides), Path(recipe_path))
            if len(_RECIPES) >= _MAX_RECIPES:
                _RECIPES.pop(next(iter(_RECIPES)))
            _RECIPES[cached] = recipe
        key = repr(sorted(recipe.raw.get("plant", {}).items())) + recipe_path
        if key not in _PLANTS:
            _PLANTS[key] = open_recipe_plant(recipe)
        plant = _PLANTS[key]
    except CosimError as exc:
        return [{"point": point.index, "run": run, "status": "failed", "message": str(exc)} for run in runs]
    for run in runs:
        record = {"eps_t": [], "e_t": [], "mse": [], "e_rms": [], "z_rms": [], "checksum": 0.0}

        def collect(k, signals, record=record):
            eps = signals["e_z"]
            t_index = (len(eps) // 2 if eval_time is None else
                       min(len(eps) - 1, int(round(eval_time / plant.step))))
            record["eps_t"].append(float(eps[t_index, 0]))
            record["e_t"].append(float(signals["e"][t_index, 0]))
            with np.errstate(over="ignore"):   # a diverging run's 1e200 errors square to inf: data, not a warning
                record["mse"].append(float(np.mean(eps[:, 0] ** 2)))
            record["checksum"] += float(np.sum(signals.get("d", 0.0)) + np.sum(signals.get("n", 0.0)))

        try:
            result = run_recipe(recipe, store=False, run_index=run, on_trial=collect, plant=plant, trials=trials)
            record["e_rms"] = [m["e_rms"] for m in result.metrics]
            record["z_rms"] = [m["z_rms"] for m in result.metrics]
            ok = result.status in ("completed", "converged")
            out.append({"point": point.index, "run": run, "status": "done" if ok else "failed",
                        "message": "" if ok else result.message, **record})
        except Exception as exc:  # noqa: BLE001 - a failed run is data, the sweep carries on
            out.append({"point": point.index, "run": run, "status": "failed", "message": f"{type(exc).__name__}: "
                        f"{exc}"})
            if isinstance(exc, FmuFailure):
                # a crashed or hung FMU's process is gone: the next run gets a fresh plant, not a dead one
                _PLANTS.pop(key, None)
                try:
                    plant.close()
                    plant = _PLANTS[key] = open_recipe_plant(recipe)
                except CosimError as again:
                    return out + [{"point": point.index, "run": r, "status": "failed", "message": str(again)}
                                  for r in runs[runs.index(run) + 1:]]
    return out


# --- the sweep ----------------------------------------------------------------------------------


def _jobs_done(folder, n_points: int):
    """The runs of the job files the sweep folder's manifest lists, one ((point, run), table) at a
    time (a 10^5-run sweep's files are not all held at once), each file checked against its checksum
    and its name against the point it holds."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    for relative in sorted(folder.listed("jobs/")):
        where = folder.path / relative
        data = folder.verified(relative)
        try:
            table = pq.read_table(pa.BufferReader(data)).to_pydict()
            points = set(table["point"])
        except Exception as exc:  # noqa: BLE001 - pyarrow raises several kinds for damaged files
            raise CosimError(f"{where}: not a readable job file ({type(exc).__name__})") from None
        named = int(Path(relative).name[1:4])
        if points != {named} or named >= n_points:
            raise CosimError(f"{where}: holds point(s) {sorted(points)} but is named for point {named} of "
                             f"{n_points}; start the sweep afresh with --fresh")
        rows: dict = {}
        for i, key in enumerate(zip(table["point"], table["run"])):
            rows.setdefault(key, []).append(i)
        for key, at in rows.items():
            yield key, {column: [values[i] for i in at] for column, values in table.items()}


def _record_table(record: dict) -> dict:
    """A run's record as the columns of its job file: one row per trial (one row if it failed early)."""
    trials = len(record.get("e_rms", []))
    rows = max(trials, 1)
    return {
        "point": [record["point"]] * rows, "run": [record["run"]] * rows,
        "trial": list(range(rows)), "status": [record["status"]] * rows,
        "message": [record.get("message", "")] * rows,
        "eps_t": record.get("eps_t", [math.nan])[:rows] if trials else [math.nan],
        "e_t": record.get("e_t", [math.nan])[:rows] if trials else [math.nan],
        "mse": record.get("mse", [math.nan])[:rows] if trials else [math.nan],
        "e_rms": record.get("e_rms", [math.nan]) if trials else [math.nan],
        "z_rms": record.get("z_rms", [math.nan]) if trials else [math.nan],
        "checksum": [record.get("checksum", math.nan)] * rows,
    }


def _job_file(records: list[dict]) -> tuple[str, bytes]:
    """One file per finished chunk (one point, consecutive runs): its name in the folder and bytes."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = [_record_table(r) for r in records]
    merged = {column: sum((t[column] for t in tables), []) for column in tables[0]}
    first, last = records[0], records[-1]
    from .results import arrow_table

    sink = pa.BufferOutputStream()
    pq.write_table(arrow_table(merged), sink)
    return (f"jobs/p{first['point']:03d}_r{first['run']:05d}-{last['run']:05d}.parquet",
            sink.getvalue().to_pybytes())


#: a chunk's planned duration: its fixed cost (the job file, the round trip to a worker, about 3 ms)
#: stays near 1 %, an interrupted sweep loses at most this much per worker, and the progress line moves
CHUNK_SECONDS = 0.25
#: the most runs in one chunk (one job file), however short the runs
MAX_CHUNK = 4096


class ChunkPlan:
    """Which runs go to a worker next: consecutive missing runs of one point, in point order.

    With a fixed ``size`` every chunk has that many runs.  Otherwise (guided self-scheduling) the
    first chunks have 2 runs, to measure a run's duration; then a chunk is planned to take
    CHUNK_SECONDS, but never more than half the remaining runs per worker, so that near the end
    every worker still has a chunk and none waits for a long last one.  Which runs share a chunk
    changes only the job files, never the statistics (:class:`Statistics` takes runs in order)."""

    def __init__(self, points, runs: int, done: set, workers: int, size: int | None = None):
        self._queue = [(p, [r for r in range(runs) if (p.index, r) not in done]) for p in points]
        self._queue = [(p, missing) for p, missing in reversed(self._queue) if missing]
        self.remaining = sum(len(missing) for _, missing in self._queue)
        self._workers, self._size = workers, size
        self._per_run = None     # seconds, measured by the workers

    def take(self):
        """The next (point, runs), or None when every run is planned."""
        if not self._queue:
            return None
        point, missing = self._queue[-1]
        n = min(self._size or self._planned(), len(missing))
        runs, rest = missing[:n], missing[n:]
        if rest:
            self._queue[-1] = (point, rest)
        else:
            self._queue.pop()
        self.remaining -= n
        return point, runs

    def ran(self, runs: int, seconds: float | None) -> None:
        """A chunk of ``runs`` took ``seconds`` of its worker's time."""
        if runs and seconds is not None and seconds >= 0:
            per_run = seconds / runs
            self._per_run = per_run if self._per_run is None else 0.5 * (self._per_run + per_run)

    def _planned(self) -> int:
        if self._per_run is None:
            return 2
        n = CHUNK_SECONDS / max(self._per_run, 1e-9)
        tail = math.ceil(self.remaining / (2 * self._workers))
        return max(1, min(int(n), tail, MAX_CHUNK))


@dataclass
class SweepResult:
    output: Path
    points: list[Point]
    stats: object          # pandas-free: a list of dict rows
    failures: list[str]
    table: str
    #: wall seconds of the parent's phases: "before" the runs (checks, folder, workers' start is not
    #: in it), "runs" (until the last result landed) and "after" (statistics and outputs)
    phases: dict = field(default_factory=dict)
    #: runs read back from the folder's earlier job files instead of run again, of ``planned`` in all
    reused: int = 0
    planned: int = 0


def sweep_provenance(recipe, points: list[Point], ledgers: list, trials: int | None,
                     eval_time: float | None) -> dict:
    """What determines a sweep's job files (its runs count aside, which only adds or leaves out runs):
    the recipe as it runs (less its name, output and logging), the points, the trial count and the
    evaluation time, the SHA-256 of every input file any point read (``ledgers``, one
    cosim.reader.Ledger per point, as :func:`_check_points` returns them), cosim."""
    import copy

    from .folders import cosim_identity
    from .loop import input_digests
    from .reader import Ledger

    raw = copy.deepcopy(recipe.raw)
    for key in ("name", "output", "trials"):        # the trial count is "trials" below, after --trials
        raw.get("run", {}).pop(key, None)
    raw.pop("log", None)
    raw.get("sweep", {}).pop("runs", None)
    every = Ledger()
    for ledger in ledgers:
        every.merge(ledger)
    return {"recipe": raw, "points": [{"label": p.label, "overrides": p.overrides} for p in points],
            "trials": trials if trials is not None else recipe.run.trials, "eval_time": eval_time,
            "inputs": input_digests(every, recipe.base), "cosim": cosim_identity()}


def _fmu_file(recipe) -> Path:
    """The FMU file a recipe's plant runs (a bundled plant is built, or found in the cache)."""
    from .fmu import build as fmu_build

    if recipe.plant.system is not None:   # a system of FMUs: the file describing it (cosim.fmu.system)
        from .fmu.system import system_file

        return system_file(recipe)
    fmu = recipe.plant.fmu
    if names_fmu_file(fmu):
        path = Path(fmu) if Path(fmu).is_absolute() else recipe.base / fmu
        from .fmu.loading import check_fmu_file

        check_fmu_file(path, f"{recipe.path}: [plant] fmu")
        return path
    fmu_build.check_plant_name(fmu)
    return fmu_build.build_fmu(fmu, recipe.plant.fmi_version or 2).path


def _points_change(old: list, new: list[Point]) -> str | None:
    """How the points of a sweep changed, as ``grid value learner.kappa changed: 0.3 -> 1.9``."""
    from .folders import canonical, difference

    if len(old) != len(new):
        return f"the sweep has {len(new)} points now but had {len(old)}"
    for before, p in zip(old, new):
        after = canonical({"label": p.label, "overrides": p.overrides})
        if before != after:
            what = difference(before.get("overrides", {}), after["overrides"])
            return f"point {p.index} ({before.get('label')}): grid value {what}" if what else \
                f"point {p.index} was '{before.get('label')}' and is '{p.label}' now"
    return None


def run_sweep(recipe, *, runs: int | None = None, grid: dict | None = None, workers: int = 1,
              scheduler: str | None = None, output: Path | None = None, trials: int | None = None,
              quiet: bool = True, chunk: int | None = None, write_outputs: bool = True, fresh: bool = False) -> SweepResult:
    """Run every point ``runs`` times; see the module docstring for what it writes.

    The folder's finished runs are reused only when the sweep's provenance is the one its manifest
    records (else ResultsError names what changed); ``fresh`` removes them and starts over."""
    from .folders import Folder, check_output_path
    from .loop import PROVENANCE_LABELS
    from .recipe import recipe_from_dict

    import time

    started = time.perf_counter()
    if recipe.machine is not None:      # before any folder or worker: a sweep is Monte-Carlo on the FMU
        raise RecipeError(f"{recipe.path}: [machine]: a sweep runs the FMU many times, never the machine: "
                          "expected cosim run for a [machine] recipe (or the recipe without [machine] to sweep it)")
    section = recipe.sweep or SweepSection()
    runs = runs if runs is not None else section.runs
    if not 1 <= runs <= MAX_RUNS:
        raise RecipeError(f"--runs: expected a whole number in [1, {MAX_RUNS}] but was {runs}")
    if not 1 <= workers <= MAX_WORKERS:
        raise RecipeError(f"--workers: expected a whole number in [1, {MAX_WORKERS}] but was {workers}")
    if trials is not None and trials < 1:
        raise RecipeError(f"--trials: expected a whole number >= 1 but was {trials}")
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1):
        raise RecipeError(f"chunk: expected a whole number >= 1 (runs per job file) or None (sized from the runs' "
                          f"duration) but was {chunk!r}")
    points = sweep_points(recipe, grid)
    path = check_output_path(output or Path("runs") / f"{recipe.run.name}-sweep", "--output")
    outputs = None
    if write_outputs:
        from .recording import SweepOutputs

        # sweep.rrd's and sweep.png's writer: rerun and Pillow load in their own process while the runs run
        outputs = SweepOutputs()
    try:
        # validate every point before any run: a typo in a case is an error, not a failed run
        try:
            point_recipes = [recipe_from_dict(apply_overrides(recipe.raw, p.overrides), recipe.path) for p in points]
        except RecipeError as exc:
            text = str(exc)
            raise RecipeError(text if text.startswith(str(recipe.path)) else f"{recipe.path}: {text}") from None
        ledgers = _check_points(recipe, points, trials, section.time)
        provenance = sweep_provenance(recipe, points, ledgers, trials, section.time)
        hint = f"start it afresh with --fresh, or choose another --output than {path}"

        def reuse(earlier) -> None:
            changed = _points_change(earlier.provenance.get("points", []), points)
            if changed:
                raise ResultsError(f"{path}: {changed} since its runs were computed; {hint}")
            earlier.check_provenance(provenance, hint, PROVENANCE_LABELS | {"trials": "--trials / [run] trials",
                                                                             "eval_time": "[sweep] time"})

        folder = Folder.claim(path, "sweep", provenance, reuse=None if fresh else reuse)
        try:
            from .loop import note_inputs
            from .reader import Ledger

            every = Ledger().merge(recipe.reads)
            for ledger in ledgers:
                every.merge(ledger)
            note_inputs(folder, every.listing(recipe.base))
            folder.subfolder("jobs")
            moments = Statistics(points, runs)
            done_keys = set()
            for key, table in _jobs_done(folder, len(points)):
                if key[1] < runs and key not in done_keys:
                    done_keys.add(key)
                    moments.add(table)
            plan = ChunkPlan(points, runs, done_keys, workers, chunk)
            total = len(points) * runs
            reused = total - plan.remaining
            args = (recipe.raw, str(recipe.path))
            progress = _Progress(total, total - plan.remaining, quiet)
            shipping = _shipment(point_recipes, ledgers) if scheduler else None
            saved = time.monotonic()
            runs_started = time.perf_counter()
            for result in _execute(plan, args, trials, section.time, workers, scheduler, str(folder.path), shipping):
                if result.get("error"):
                    raise ResultsError(result["error"])
                if result["file"] is None:
                    relative, data = _job_file(result["records"])
                    folder.write(relative, data, sync=False, save=False)
                else:
                    folder.record(result["file"], result["sha256"], save=False)
                # The manifest lists every job file: saved at most twice a second, not after each of a
                # 10^5-run sweep's thousands of chunks.  One that lags lists fewer files than landed,
                # never more, and the unlisted chunks run again when the sweep is resumed.
                if time.monotonic() - saved >= 0.5:
                    folder.save(sync=False)
                    saved = time.monotonic()
                for record in result["records"]:
                    moments.add(_record_table(record))
                    progress.advance(record)
            folder.save(sync=False)
            progress.close()
            runs_ended = time.perf_counter()
            stats, failures = moments.rows()
            table = format_table(stats, points, recipe)
            if write_outputs:
                _write_outputs(folder, stats, points, recipe, outputs)
            folder.manifest["status"] = "failed runs" if failures else "done"
            folder.save()
        finally:
            folder.release()
        phases = {"before": runs_started - started, "runs": runs_ended - runs_started,
                  "after": time.perf_counter() - runs_ended}
        return SweepResult(output=folder.path, points=points, stats=stats, failures=failures, table=table,
                           phases=phases, reused=reused, planned=total)
    finally:
        if outputs is not None:
            outputs.abandon()       # ends its process unless it finished its files


#: seconds to connect to a Dask scheduler, all in (a port that accepts but never answers included)
CONNECT_LIMIT = 10.0

_ADDRESS = re.compile(r"(?:(?P<scheme>tcp|tls)://)?(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(?P<port>[0-9]{1,5})")


def check_scheduler_address(address: str) -> str:
    """``address`` if it is a Dask scheduler address cosim can connect to, else a one-line CosimError.

    Accepted: ``tcp://HOST:PORT``, ``tls://HOST:PORT``, ``HOST:PORT`` (tcp) and ``inproc://NAME``
    (a scheduler in this process); PORT is 1..65535, HOST a name, an IPv4 address or ``[IPv6]``."""
    expected = "expected tcp://HOST:PORT, tls://HOST:PORT, HOST:PORT or inproc://NAME"
    if address.startswith("inproc://") and len(address) > len("inproc://"):
        return address
    match = _ADDRESS.fullmatch(address)
    if match is None:
        raise CosimError(f"--scheduler {address!r}: not a Dask scheduler address: {expected}")
    if not 1 <= int(match["port"]) <= 65535:
        raise CosimError(f"--scheduler {address!r}: port {int(match['port'])} is out of range: {expected} "
                         "with PORT 1..65535")
    return address


def _connect(scheduler: str):
    """A dask.distributed Client of ``scheduler`` within CONNECT_LIMIT seconds, or a one-line CosimError.

    Client's own ``timeout`` bounds each connection attempt, not the handshake after it: a port that
    accepts and never answers held it for 54 s.  So the client is made in a daemon thread and waited
    for with one deadline; a thread still stuck at the deadline is abandoned (it does not keep the
    process alive) and the sweep stops with exit code 2."""
    import threading

    from distributed import Client

    outcome: dict = {}

    def connect():
        try:
            outcome["client"] = Client(scheduler, timeout=f"{CONNECT_LIMIT:g}s")
        except BaseException as exc:   # noqa: BLE001 - reported below, in the caller's thread
            outcome["error"] = exc

    thread = threading.Thread(target=connect, name="cosim-dask-connect", daemon=True)
    thread.start()
    thread.join(CONNECT_LIMIT)
    if thread.is_alive():
        raise CosimError(f"--scheduler {scheduler}: no answer from a Dask scheduler there within "
                         f"{CONNECT_LIMIT:g} s (is that port a scheduler's?)")
    if "error" in outcome:
        exc = outcome["error"]
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise CosimError(f"--scheduler {scheduler}: cannot connect to a Dask scheduler there ({text})") from None
    return outcome["client"]


def _worker_start(parent: int, tmp: str | None = None) -> None:
    """Each local worker dies with the sweep (SIGKILL when its parent dies: a ``kill -9`` of the sweep
    leaves no worker computing for nobody), and ignores Ctrl-C: the parent handles it and shuts the
    pool down.  Its temporary files (FMU extractions) go to ``tmp``, a folder the parent removes: a
    worker ends without running exit handlers."""
    import signal

    from .watchdog import die_with_parent

    if tmp is not None:
        from . import scratch

        scratch.use_for_children(tmp)
    die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _check_points(recipe, points, trials, eval_time) -> list:
    """Every point made concrete once before any run (its recipe checked, plant opened, reference,
    model and learner built): a user error in a case or grid value is the sweep's error (exit 2), not
    a failed run per Monte-Carlo repetition.  Returns each point's input files (cosim.reader ledgers),
    what the sweep's provenance names and what a cluster is sent."""
    from .loop import open_recipe_plant, prepare
    from .recipe import recipe_from_dict

    plants, ledgers = {}, []
    try:
        for p in points:
            point_recipe = recipe_from_dict(apply_overrides(recipe.raw, p.overrides), recipe.path)
            key = repr(sorted(point_recipe.raw.get("plant", {}).items()))
            if key not in plants:
                plants[key] = open_recipe_plant(point_recipe)
            prepared = prepare(point_recipe, plants[key], trials=trials)
            ledgers.append(prepared.reads)
            end = float(prepared.time[-1])
            if eval_time is not None and eval_time > end + 1e-12 * max(1.0, end):
                raise RecipeError(f"{recipe.path}: [sweep] time: expected a time within the trial (at most {end:g} s) "
                                  f"but was {eval_time:g} s" + (f" (point {p.label})" if len(points) > 1 else ""))
    finally:
        for plant in plants.values():
            plant.close()
    return ledgers


def _execute(plan: ChunkPlan, args, trials, eval_time, workers, scheduler, folder, shipping=None):
    """Each chunk's result as it lands.  Chunks are planned as results come back (``plan`` learns
    the runs' duration from them), with two in flight per worker: one running, one queued, so that a
    worker never waits for the parent between chunks."""
    if scheduler:
        yield from _on_cluster(plan, args, trials, eval_time, scheduler, shipping)
    elif workers > 1:
        yield from _on_local_processes(plan, args, trials, eval_time, workers, folder)
    else:
        try:
            while (chunk := plan.take()) is not None:
                result = run_chunk(*args, *chunk, trials, eval_time, folder)
                plan.ran(len(chunk[1]), result.get("seconds"))
                yield result
        finally:
            close_plants()


def _on_cluster(plan, args, trials, eval_time, scheduler, shipping):
    check_scheduler_address(scheduler)
    try:
        from distributed import as_completed
    except ImportError:
        raise CosimError("--scheduler needs dask.distributed: pip install 'cosim[dask]'") from None
    from . import reader
    from .folders import cosim_identity, sha256_bytes

    client = _connect(scheduler)
    try:
        # A cluster's workers may share no file system with this machine: each distinct file is
        # sent to the cluster once (scattered; the scheduler moves it to the workers that need it)
        # and the records come back; the parent writes the job files.  A worker that dies has its
        # chunks run again elsewhere: a chunk's numbers depend on its (point, run) seeds alone.
        blobs, files = {}, {}
        for index, named in (shipping or {}).items():
            files[index] = []
            for key, path in named.items():
                data = reader.read(path, "file shipped to the cluster", limit=2**31)
                sha = sha256_bytes(data)
                if sha not in blobs:
                    blobs[sha] = client.scatter(data, hash=False)
                files[index].append((key, sha, path.name))
        identity = cosim_identity()

        def submit(point, runs):
            shipped = files.get(point.index, [])
            keys, shas, names = ([f[i] for f in shipped] for i in range(3))
            return client.submit(run_shipped_chunk, *args, point, runs, trials, eval_time, identity,
                                 keys, shas, names, *(blobs[sha] for sha in shas), pure=False)

        running, in_flight = as_completed(), 0

        def top_up() -> None:
            # two chunks per worker thread the cluster has now: workers that join mid-sweep get work
            nonlocal in_flight
            wanted = 2 * max(1, sum(client.nthreads().values()))
            while in_flight < wanted and (chunk := plan.take()) is not None:
                running.add(submit(*chunk))
                in_flight += 1

        top_up()
        for future in running:
            in_flight -= 1
            result = future.result()            # the parent writes the job file
            plan.ran(len(result["records"]), result.get("seconds"))
            top_up()
            yield result
    finally:
        client.close()


def _on_local_processes(plan, args, trials, eval_time, workers, folder):
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    # fork where it is safe (POSIX, and the parent has started no rerun threads: it has opened no
    # plant and logged nothing yet), so workers start in milliseconds instead of re-importing
    # numpy, scipy and fmpy; spawn elsewhere.  One BLAS thread per worker: the workers are the
    # parallelism, more threads only oversubscribe.
    single = {name: "1" for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    saved = {name: os.environ.get(name) for name in single}
    os.environ.update(single)
    try:
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() and "rerun" not in sys.modules \
            else "spawn"
        from . import scratch

        workers_tmp = scratch.make("cosim-sweep-")
        pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context(method),
                                   initializer=_worker_start, initargs=(os.getpid(), workers_tmp))
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
    # the forked workers share the parent's memory until they write to it, and a garbage collection
    # writes to every object it scans: frozen, the parent's objects are never scanned there
    import gc

    gc.freeze()
    try:
        running = set()

        def submit() -> bool:
            chunk = plan.take()
            if chunk is not None:
                running.add(pool.submit(run_chunk, *args, *chunk, trials, eval_time, folder))
            return chunk is not None

        while len(running) < 2 * workers and submit():
            pass
        while running:
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in finished:
                running.discard(future)
                result = future.result()
                plan.ran(len(result["records"]), result.get("seconds"))
                submit()
                yield result
    except BaseException:   # Ctrl-C, SIGTERM, a failure: stop the workers now, not after their chunks
        for process in list((getattr(pool, "_processes", None) or {}).values()):
            process.kill()
        pool.shutdown(wait=False, cancel_futures=True)
        scratch.remove(workers_tmp)
        raise
    finally:
        gc.unfreeze()
    pool.shutdown()
    scratch.remove(workers_tmp)


class _Progress:
    """``run 120/1800 [##......] 6.7 %, 14.2 runs/s, ETA 1 min 58 s, failed 0`` on stderr: redrawn in
    place on a terminal, else a line at most every two seconds (a log file stays short)."""

    def __init__(self, total, done, quiet):
        import time

        self.total, self.done, self.quiet, self.failed = total, done, quiet, 0
        self.tty = sys.stderr.isatty()
        self._clock = time.monotonic
        self.first, self.at_start, self.shown = None, done, -math.inf

    def advance(self, record):
        self.done += 1
        if record["status"] != "done":
            self.failed += 1
            print(f"cosim sweep: point {record['point']} run {record['run']} failed: {record['message']}",
                  file=sys.stderr)
        if self.quiet:
            return
        now = self._clock()
        if self.first is None:      # the rate counts from the first result: worker start-up is not a run
            self.first = now
        if not self.tty and now - self.shown < 2.0 and self.done < self.total:
            return
        self.shown = now
        sys.stderr.write(("\r" + self.line(now)) if self.tty else self.line(now) + "\n")

    def line(self, now: float) -> str:
        width = 24
        filled = int(width * self.done / self.total)
        elapsed, new = now - self.first, self.done - self.at_start - 1
        rate = new / elapsed if elapsed > 0 and new > 0 else math.nan
        eta = (self.total - self.done) / rate if rate > 0 else math.nan
        return (f"run {self.done}/{self.total} [{'#' * filled}{'.' * (width - filled)}] "
                f"{100 * self.done / self.total:.1f} %, {'?' if math.isnan(rate) else f'{rate:.3g}'} runs/s, "
                f"ETA {_duration(eta)}, "
                f"failed {self.failed}")

    def close(self):
        if not self.quiet and self.tty:
            sys.stderr.write("\n")


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    if seconds < 60:
        return f"{seconds:.0f} s"
    minutes, s = divmod(int(round(seconds)), 60)
    if minutes < 60:
        return f"{minutes} min {s:02d} s"
    return f"{minutes // 60} h {minutes % 60:02d} min"


class _Moments:
    """Count, mean and sum of squared deviations of per-trial values, one run at a time (Welford), so
    that a sweep holds a few numbers per point and trial however many runs it has."""

    def __init__(self):
        self.n, self.mean, self.m2 = 0, None, None

    def add(self, x: np.ndarray) -> None:
        if self.mean is None:
            self.n, self.mean, self.m2 = 1, x.astype(float), np.zeros(len(x))
            return
        if len(x) < len(self.mean):       # only the trials every good run has are reported
            self.mean, self.m2 = self.mean[:len(x)], self.m2[:len(x)]
        x = x[:len(self.mean)]
        self.n += 1
        delta = x - self.mean
        self.mean = self.mean + delta / self.n
        self.m2 = self.m2 + delta * (x - self.mean)

    def var(self) -> np.ndarray:
        return self.m2 / (self.n - 1) if self.n > 1 else np.full(len(self.mean), math.nan)


class Statistics:
    """Per point and trial: mean, variance (unbiased) and 2-norm of the error at the evaluation time,
    with Monte-Carlo standard errors, accumulated as runs land.

    Runs are taken in the order of their run number, whatever order the executor returns them in (a
    run that arrives early waits for the ones before it), so the numbers do not depend on the number
    of workers, the chunk size or the cluster: the same sweep gives byte-identical statistics."""

    _SERIES = ("eps_t", "mse", "e_ms", "e_t")

    def __init__(self, points: list[Point], runs: int):
        self.points, self.runs = points, runs
        self._next = {p.index: 0 for p in points}
        self._waiting: dict[int, dict[int, dict]] = {p.index: {} for p in points}
        self._moments = {p.index: {name: _Moments() for name in self._SERIES} for p in points}
        self._good = {p.index: 0 for p in points}
        self._failures: dict[int, list[str]] = {p.index: [] for p in points}

    def add(self, table: dict) -> None:
        """One run's job table (columns as in a job file)."""
        point, run = table["point"][0], table["run"][0]
        self._waiting[point][run] = table
        while self._next[point] in self._waiting[point]:
            self._absorb(point, self._waiting[point].pop(self._next[point]))
            self._next[point] += 1

    def _absorb(self, point: int, t: dict) -> None:
        if t["status"][0] != "done":
            label = self.points[point].label
            self._failures[point].append(f"{label} run {t['run'][0]}: {t['message'][0]}")
            return
        self._good[point] += 1
        series = {"eps_t": t["eps_t"], "mse": t["mse"], "e_ms": np.square(np.asarray(t["e_rms"], dtype=float)),
                  "e_t": t.get("e_t") or [math.nan] * len(t["eps_t"])}
        for name, values in series.items():
            self._moments[point][name].add(np.asarray(values, dtype=float))

    def rows(self) -> tuple[list[dict], list[str]]:
        """The statistics rows (one per point and trial) and the failed runs, one line each."""
        for point, waiting in self._waiting.items():      # runs after a gap (a run never returned)
            for run in sorted(waiting):
                self._absorb(point, waiting[run])
            waiting.clear()
        rows, failures = [], []
        for p in self.points:
            failures += self._failures[p.index]
            m = self._moments[p.index]
            r = self._good[p.index]
            if not r:
                rows.append({"point": p.index, "label": p.label, "trial": None, "runs": 0})
                continue
            var_eps, var_mse, var_ems, var_e = (m[name].var() for name in self._SERIES)
            for k in range(len(m["eps_t"].mean)):
                var = float(var_eps[k])
                norm2 = float(np.sqrt(m["mse"].mean[k]))
                se_mse = math.sqrt(var_mse[k] / r) if r > 1 else math.nan
                rows.append({"point": p.index, "label": p.label, "trial": k, "runs": r,
                             "mean_eps": float(m["eps_t"].mean[k]), "se_mean_eps": math.sqrt(var / r) if r > 1 else math.nan,
                             "var_eps": var, "se_var_eps": var * math.sqrt(2 / (r - 1)) if r > 1 else math.nan,
                             "norm2": norm2, "se_norm2": se_mse / (2 * norm2) if norm2 > 0 else math.nan,
                             **_measured_stats(r, float(m["e_t"].mean[k]), float(var_e[k]), float(m["e_ms"].mean[k]),
                                               float(var_ems[k]))})
        return rows, failures


def _measured_stats(r: int, mean_e: float, var_e: float, mean_ems: float, var_ems: float) -> dict:
    """The measured error's mean and variance at the evaluation time and 2-norm, with standard errors
    as for the controlled error (Butcher et al.'s Tables 2-3 are on e, not eps)."""
    norm = math.sqrt(mean_ems)
    return {"norm2_measured": norm,
            "se_norm2_measured": math.sqrt(var_ems / r) / (2 * norm) if r > 1 and norm > 0 else math.nan,
            "mean_e": mean_e, "se_mean_e": math.sqrt(var_e / r) if r > 1 else math.nan,
            "var_e": var_e, "se_var_e": var_e * math.sqrt(2 / (r - 1)) if r > 1 else math.nan}


def format_table(stats: list[dict], points: list[Point], recipe) -> str:
    last = {}
    for row in stats:
        if row["trial"] is not None:
            last[row["point"]] = row
    lines = [f"{'point':40s} {'runs':>5s} {'|E{eps_k(t)}|':>21s} {'E{(eps - E eps)^2}':>21s} {'||eps_k||_2':>21s} "
             f"{'||e_k||_2':>10s}"]
    for p in points:
        row = last.get(p.index)
        if row is None:
            lines.append(f"{_short(p.label, 40):40s} {0:5d}   every run failed")
            continue
        lines.append(f"{_short(p.label, 40):40s} {row['runs']:5d} {abs(row['mean_eps']):10.4g} ± {_se(row['se_mean_eps'])} "
                     f"{_variance(row['var_eps'])} ± {_se(row['se_var_eps'])} {row['norm2']:10.4g} ± "
                     f"{_se(row['se_norm2'])} {row['norm2_measured']:10.4g}")
    k = max((row["trial"] for row in last.values()), default=0)
    single = any(row["runs"] < 2 for row in last.values())
    lines.append(f"(trial k = {k}; eps = z_d - z, the controlled error, at the evaluation time; e = r - y, the "
                 "measured one; ± one Monte-Carlo standard error" +
                 ("; n/a: a variance or standard error needs at least two runs" if single else "") + ")")
    return "\n".join(lines)


def _variance(value: float) -> str:
    """A variance over runs in 10 characters; ``n/a`` for one run (nan), where it is not defined."""
    return f"{'n/a':>10s}" if isinstance(value, float) and math.isnan(value) else f"{value:10.4g}"


def _se(value: float) -> str:
    """A standard error in the table's 8 characters; ``n/a`` where it needs two runs (nan), not ``nan``."""
    return f"{'n/a':<8s}" if isinstance(value, float) and math.isnan(value) else f"{value:<8.2g}"


def _short(label: str, width: int) -> str:
    """``label`` in ``width`` characters: a longer one keeps its end, where grid labels differ
    (``...mech.parameters.J_m=0.05``, not two rows reading ``plant.system.components.mech.para``)."""
    return label if len(label) <= width else "..." + label[len(label) - width + 3:]


def _write_outputs(folder, stats: list[dict], points: list[Point], recipe, outputs) -> None:
    import csv
    import io

    import pyarrow as pa
    import pyarrow.parquet as pq
    good = [row for row in stats if row["trial"] is not None]
    if not good:
        outputs.abandon()
        return
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=list(good[0]))
    writer.writeheader()
    writer.writerows(good)
    folder.write("stats.csv", text.getvalue().encode(), save=False)
    from .results import arrow_table

    sink = pa.BufferOutputStream()
    pq.write_table(arrow_table({key: [row.get(key) for row in good] for key in good[0]}), sink)
    folder.write("stats.parquet", sink.getvalue().to_pybytes(), save=False)

    title = f"{recipe.run.name}: {good[0]['runs']} runs per point"
    try:
        png = outputs.finish(None, recipe.run.name, points, good, title, fd=folder.open_for_child("sweep.rrd"))
    except RuntimeError as exc:
        import warnings

        from .results import sweep_png

        warnings.warn(f"cosim: {folder.path / 'sweep.rrd'}: {exc}; the statistics are in stats.csv", stacklevel=2)
        png = sweep_png(points, good, title)
    folder.write("sweep.png", png, checksum=False, save=False, sync=False)
