"""Monte-Carlo runs and parameter sweeps of a recipe, on local processes or a Dask cluster.

A sweep is a set of *points* — the ``cases`` of a ``[sweep]`` table (each a named set of recipe
overrides, e.g. a whole ``[learner]`` table) times the Cartesian product of its ``grid`` (and of
``--grid key=v1,v2`` on the command line) — each run ``runs`` times.  Run ``j`` of every point
draws the same disturbance realizations (they are seeded from the recipe's seed, the run index,
the trial and the channel only), so the points are compared on equal terms, as Butcher et al. did.

Every finished chunk of runs is written at once to ``jobs/p<point>_r<first>-<last>.parquet`` (one
row per run and trial), so an interrupted sweep keeps what it did and the next call with the same
output folder only runs what is missing.  A run that fails (an exception, or a diverging ILC) is recorded and reported; the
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
import sys
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import CosimError, RecipeError


#: Monte-Carlo runs per point at most (each is a row per trial in the job files, and a task to schedule).
MAX_RUNS = 10**6
MAX_WORKERS = 1024


@dataclass(frozen=True)
class SweepSection:
    runs: int = field(default=1, metadata={"doc": "Monte-Carlo runs per point", "ge": 1, "le": MAX_RUNS})
    time: float | None = field(default=None, metadata={
        "unit": "s", "doc": "when E{eps(t)} and its variance are evaluated (default: the middle of the trial)",
        "ge": 0.0})
    cases: tuple[dict, ...] = field(default=(), metadata={
        "doc": "named variants: tables of 'label' and dotted recipe keys (or whole sections) to override"})
    grid: dict = field(default_factory=dict, metadata={"doc": "dotted recipe key = [values]: the Cartesian product"})


def parse_sweep(raw: dict, where: str) -> SweepSection:
    from .recipe import parse_table

    section = parse_table(SweepSection, raw, where)
    for i, case in enumerate(section.cases):
        if not isinstance(case, dict):
            raise RecipeError(f"{where} cases[{i}]: expected a table but was {case!r}")
    for key, values in section.grid.items():
        if not isinstance(values, list) or not values:
            raise RecipeError(f"{where} grid.{key}: expected a non-empty list of values but was {values!r}")
    return section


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
        table = out
        for key in keys[:-1]:
            table = table.setdefault(key, {})
            if not isinstance(table, dict):
                raise RecipeError(f"sweep override '{dotted}': '{key}' is not a table in the recipe")
        table[keys[-1]] = copy.deepcopy(value)
    return out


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


def run_chunk(recipe_raw: dict, recipe_path: str, point: Point, runs: list[int], trials: int | None,
              eval_time: float | None, folder: str | None = None) -> list[dict]:
    """Run ``runs`` of one point; each result is a dict of per-trial lists (never raises).  With
    ``folder``, each run's job file is written by the worker as soon as the run ends."""
    records = _run_chunk(recipe_raw, recipe_path, point, runs, trials, eval_time)
    if folder is not None:
        _write_jobs(Path(folder), records)
    return records


def _run_chunk(recipe_raw, recipe_path, point, runs, trials, eval_time) -> list[dict]:
    from .loop import open_recipe_plant, run_recipe
    from .recipe import recipe_from_dict

    out = []
    try:
        recipe = recipe_from_dict(apply_overrides(recipe_raw, point.overrides), Path(recipe_path))
        key = repr(sorted(recipe.raw.get("plant", {}).items())) + recipe_path
        if key not in _PLANTS:
            _PLANTS[key] = open_recipe_plant(recipe)
        plant = _PLANTS[key]
    except CosimError as exc:
        return [{"point": point.index, "run": run, "status": "failed", "message": str(exc)} for run in runs]
    for run in runs:
        record = {"eps_t": [], "mse": [], "e_rms": [], "z_rms": [], "checksum": 0.0}

        def collect(k, signals, record=record):
            eps = signals["e_z"]
            t_index = (len(eps) // 2 if eval_time is None else
                       min(len(eps) - 1, int(round(eval_time / plant.step))))
            record["eps_t"].append(float(eps[t_index, 0]))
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
    return out


# --- the sweep ----------------------------------------------------------------------------------


def _jobs_done(folder: Path) -> dict:
    """The job tables already on disk, by (point, run)."""
    import pyarrow.parquet as pq

    done = {}
    for path in sorted((folder / "jobs").glob("p*_r*.parquet")):
        table = pq.read_table(path).to_pydict()
        for key in sorted(set(zip(table["point"], table["run"]))):
            rows = [i for i, k in enumerate(zip(table["point"], table["run"])) if k == key]
            done[key] = {column: [values[i] for i in rows] for column, values in table.items()}
    return done


def _record_table(record: dict) -> dict:
    """A run's record as the columns of its job file: one row per trial (one row if it failed early)."""
    trials = len(record.get("e_rms", []))
    rows = max(trials, 1)
    return {
        "point": [record["point"]] * rows, "run": [record["run"]] * rows,
        "trial": list(range(rows)), "status": [record["status"]] * rows,
        "message": [record.get("message", "")] * rows,
        "eps_t": record.get("eps_t", [math.nan])[:rows] if trials else [math.nan],
        "mse": record.get("mse", [math.nan])[:rows] if trials else [math.nan],
        "e_rms": record.get("e_rms", [math.nan]) if trials else [math.nan],
        "z_rms": record.get("z_rms", [math.nan]) if trials else [math.nan],
        "checksum": [record.get("checksum", math.nan)] * rows,
    }


def _write_jobs(folder: Path, records: list[dict]) -> None:
    """One file per finished chunk (one point, consecutive runs), written atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = [_record_table(r) for r in records]
    merged = {column: sum((t[column] for t in tables), []) for column in tables[0]}
    first, last = records[0], records[-1]
    path = folder / "jobs" / f"p{first['point']:03d}_r{first['run']:05d}-{last['run']:05d}.parquet"
    partial = path.with_name(path.name + ".partial")
    pq.write_table(pa.table(merged), partial)
    os.replace(partial, path)


def _chunks(points, runs, done, per_chunk):
    for point in points:
        missing = [r for r in range(runs) if (point.index, r) not in done]
        for i in range(0, len(missing), per_chunk):
            yield point, missing[i:i + per_chunk]


@dataclass
class SweepResult:
    output: Path
    points: list[Point]
    stats: object          # pandas-free: a list of dict rows
    failures: list[str]
    table: str


def run_sweep(recipe, *, runs: int | None = None, grid: dict | None = None, workers: int = 1,
              scheduler: str | None = None, output: Path | None = None, trials: int | None = None,
              quiet: bool = True, chunk: int = 8, write_outputs: bool = True) -> SweepResult:
    """Run every point ``runs`` times; see the module docstring for what it writes."""
    section = recipe.sweep or SweepSection()
    runs = runs if runs is not None else section.runs
    if not 1 <= runs <= MAX_RUNS:
        raise RecipeError(f"--runs: expected a whole number in [1, {MAX_RUNS}] but was {runs}")
    if not 1 <= workers <= MAX_WORKERS:
        raise RecipeError(f"--workers: expected a whole number in [1, {MAX_WORKERS}] but was {workers}")
    points = sweep_points(recipe, grid)
    folder = Path(output or Path("runs") / f"{recipe.run.name}-sweep")
    (folder / "jobs").mkdir(parents=True, exist_ok=True)
    # validate every point before any run: a typo in a case is an error, not a failed run
    _check_points(recipe, points, trials, section.time)
    for partial in (folder / "jobs").glob("*.partial"):
        partial.unlink()          # a chunk an interrupted call was writing when it died
    records = {key: table for key, table in _jobs_done(folder).items() if key[1] < runs}
    todo = list(_chunks(points, runs, records, chunk))
    total = len(points) * runs
    done = total - sum(len(c[1]) for c in todo)
    args = (recipe.raw, str(recipe.path))
    progress = _Progress(total, done, quiet)
    for chunk_records in _execute(todo, args, trials, section.time, workers, scheduler, str(folder)):
        for record in chunk_records:
            records[(record["point"], record["run"])] = _record_table(record)
            progress.advance(record)
    progress.close()
    stats, failures = statistics(records, points, runs)
    table = format_table(stats, points, recipe)
    if write_outputs:
        _write_outputs(folder, stats, points, recipe)
    return SweepResult(output=folder, points=points, stats=stats, failures=failures, table=table)


def _check_points(recipe, points, trials, eval_time) -> None:
    """Every point made concrete once before any run (its recipe checked, plant opened, reference,
    model and learner built): a user error in a case or grid value is the sweep's error (exit 2), not
    a failed run per Monte-Carlo repetition."""
    from .loop import open_recipe_plant, prepare
    from .recipe import recipe_from_dict

    plants = {}
    try:
        for p in points:
            point_recipe = recipe_from_dict(apply_overrides(recipe.raw, p.overrides), recipe.path)
            key = repr(sorted(point_recipe.raw.get("plant", {}).items()))
            if key not in plants:
                plants[key] = open_recipe_plant(point_recipe)
            prepared = prepare(point_recipe, plants[key], trials=trials)
            end = float(prepared.time[-1])
            if eval_time is not None and eval_time > end + 1e-12 * max(1.0, end):
                raise RecipeError(f"{recipe.path}: [sweep] time: expected a time within the trial (at most {end:g} s) "
                                  f"but was {eval_time:g} s" + (f" (point {p.label})" if len(points) > 1 else ""))
    finally:
        for plant in plants.values():
            plant.close()


def _execute(todo, args, trials, eval_time, workers, scheduler, folder):
    if scheduler:
        try:
            from distributed import Client, as_completed
        except ImportError:
            raise CosimError("--scheduler needs dask.distributed: pip install 'cosim[dask]'") from None
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise CosimError(f"--scheduler {scheduler}: cannot connect to a Dask scheduler there ({exc})") from None
        try:
            # a cluster's workers may not share this file system: the records come back, the parent writes
            futures = [client.submit(run_chunk, *args, point, runs, trials, eval_time, pure=False)
                       for point, runs in todo]
            for future in as_completed(futures):
                records = future.result()
                _write_jobs(Path(folder), records)
                yield records
            return
        finally:
            client.close()
    elif workers > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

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
            pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context(method))
        finally:
            for name, value in saved.items():
                if value is None:
                    os.environ.pop(name, None)
                else:
                    os.environ[name] = value
        with pool:
            futures = [pool.submit(run_chunk, *args, point, runs, trials, eval_time, folder) for point, runs in todo]
            for future in as_completed(futures):
                yield future.result()
    else:
        for point, runs in todo:
            yield run_chunk(*args, point, runs, trials, eval_time, folder)


class _Progress:
    def __init__(self, total, done, quiet):
        self.total, self.done, self.quiet, self.failed = total, done, quiet, 0
        self.tty = sys.stderr.isatty()

    def advance(self, record):
        self.done += 1
        if record["status"] != "done":
            self.failed += 1
            print(f"cosim sweep: point {record['point']} run {record['run']} failed: {record['message']}",
                  file=sys.stderr)
        if self.quiet:
            return
        width = 24
        filled = int(width * self.done / self.total)
        line = f"run {self.done}/{self.total} [{'#' * filled}{'.' * (width - filled)}] failed {self.failed}"
        sys.stderr.write(("\r" + line) if self.tty else line + "\n")

    def close(self):
        if not self.quiet and self.tty:
            sys.stderr.write("\n")


def statistics(records: dict, points: list[Point], runs: int) -> tuple[list[dict], list[str]]:
    """Per point and trial: mean, variance (unbiased) and 2-norm with Monte-Carlo standard errors,
    from the job tables ``records[(point, run)]``."""
    rows, failures = [], []
    for p in points:
        tables = [records[(p.index, r)] for r in range(runs) if (p.index, r) in records]
        good = [t for t in tables if t["status"][0] == "done"]
        for t in tables:
            if t["status"][0] != "done":
                failures.append(f"{p.label} run {t['run'][0]}: {t['message'][0]}")
        if not good:
            rows.append({"point": p.index, "label": p.label, "trial": None, "runs": 0})
            continue
        n_trials = min(len(t["trial"]) for t in good)
        eps = np.array([t["eps_t"][:n_trials] for t in good])
        mse = np.array([t["mse"][:n_trials] for t in good])
        e_ms = np.array([t["e_rms"][:n_trials] for t in good]) ** 2
        r = len(good)
        for k in range(n_trials):
            mean, var = float(np.mean(eps[:, k])), float(np.var(eps[:, k], ddof=1)) if r > 1 else math.nan
            norm2 = float(np.sqrt(np.mean(mse[:, k])))
            se_mse = float(np.std(mse[:, k], ddof=1) / np.sqrt(r)) if r > 1 else math.nan
            rows.append({"point": p.index, "label": p.label, "trial": k, "runs": r,
                         "mean_eps": mean, "se_mean_eps": math.sqrt(var / r) if r > 1 else math.nan,
                         "var_eps": var, "se_var_eps": var * math.sqrt(2 / (r - 1)) if r > 1 else math.nan,
                         "norm2": norm2, "se_norm2": se_mse / (2 * norm2) if norm2 > 0 else math.nan,
                         "norm2_measured": float(np.sqrt(np.mean(e_ms[:, k])))})
    return rows, failures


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
            lines.append(f"{p.label[:40]:40s} {0:5d}   every run failed")
            continue
        lines.append(f"{p.label[:40]:40s} {row['runs']:5d} {abs(row['mean_eps']):10.4g} ± {row['se_mean_eps']:<8.2g} "
                     f"{row['var_eps']:10.4g} ± {row['se_var_eps']:<8.2g} {row['norm2']:10.4g} ± "
                     f"{row['se_norm2']:<8.2g} {row['norm2_measured']:10.4g}")
    k = max((row["trial"] for row in last.values()), default=0)
    lines.append(f"(trial k = {k}; eps = z_d - z, the controlled error, at the evaluation time; e = r - y, the "
                 "measured one; ± one Monte-Carlo standard error)")
    return "\n".join(lines)


def _write_outputs(folder: Path, stats: list[dict], points: list[Point], recipe) -> None:
    import csv

    import pyarrow as pa
    import pyarrow.parquet as pq

    good = [row for row in stats if row["trial"] is not None]
    if not good:
        return
    columns = list(good[0])
    with open(folder / "stats.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        writer.writerows(good)
    pq.write_table(pa.Table.from_pylist(good), folder / "stats.parquet")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=100)
    for p in points:
        rows = [row for row in good if row["point"] == p.index]
        if rows:
            ax.semilogy([row["trial"] for row in rows], [row["norm2"] for row in rows], "o-", ms=3, label=p.label)
    ax.set_xlabel("iteration k")
    ax.set_ylabel("||eps_k||_2 (eq. 31)")
    ax.set_title(f"{recipe.run.name}: {good[0]['runs']} runs per point")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(folder / "sweep.png")
    plt.close(fig)
    from .log import log_sweep

    log_sweep(folder / "sweep.rrd", recipe.run.name, points, good)
