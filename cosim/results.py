"""Results on disk: per-trial signals and metrics as Parquet, summary.json, and a PNG of the errors.

Everything is (re)written after every trial, so a run that stops — diverged, failed, interrupted —
leaves its completed trials readable:

- ``trials/trial_<k>.parquet``: one row per sample: trial, sample, time and per channel
  ``r[c]``, ``u[c]``, ``y[c]``, ``z[c]``, ``e[c]`` (learning error) and ``e_z[c]`` (r - z), the
  disturbances ``d[c]``, ``n[c]`` when there are any, and every raw FMU output as ``out:<name>``
  (what ``cosim run --resume`` replays the learner from).
  ``pandas.read_parquet(run_dir / "trials")`` reads all of them as one table.
- ``metrics.parquet``: one row per trial, the same numbers as ``summary.json``'s ``metrics``.
- ``summary.json``: the recipe as written, the plant, the learner, metrics per trial, status, wall time.
- ``errors.png``: RMS of the learning and controlled errors against iteration.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    partial = path.with_name(path.name + ".partial")
    partial.write_bytes(data)
    os.replace(partial, path)


def write_trial(run_dir: Path, k: int, time: np.ndarray, signals: dict[str, np.ndarray],
                outputs: dict[str, np.ndarray] | None = None) -> Path:
    """Write one trial's signals (each ``(N, channels)``) and the FMU's raw outputs (each ``(N,)``, as
    columns ``out:<name>``) to ``trials/trial_<k>.parquet``."""
    folder = run_dir / "trials"
    folder.mkdir(parents=True, exist_ok=True)
    n = len(time)
    columns = {"trial": pa.array(np.full(n, k, dtype=np.int32)), "sample": pa.array(np.arange(n, dtype=np.int32)),
               "time": pa.array(time)}
    for name, values in signals.items():
        for c in range(values.shape[1]):
            columns[f"{name}[{c}]"] = pa.array(values[:, c])
    for name, values in (outputs or {}).items():
        columns[f"out:{name}"] = pa.array(values)
    path = folder / f"trial_{k:05d}.parquet"
    partial = path.with_name(path.name + ".partial")
    pq.write_table(pa.table(columns), partial)
    os.replace(partial, path)
    return path


def write_metrics(run_dir: Path, metrics: list[dict]) -> None:
    if not metrics:
        return
    table = pa.Table.from_pylist(metrics)
    partial = run_dir / "metrics.parquet.partial"
    pq.write_table(table, partial)
    os.replace(partial, run_dir / "metrics.parquet")


def write_summary(run_dir: Path, summary: dict) -> None:
    _atomic_write_bytes(run_dir / "summary.json", json.dumps(summary, indent=2, default=_jsonable).encode())


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serializable: {type(x).__name__}")


def write_plot(run_dir: Path, metrics: list[dict], title: str) -> Path:
    """Semilog plot of the learning (y) and controlled (z) error RMS against iteration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = [m["trial"] for m in metrics]
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
    few = len(k) <= 40
    def shown(key):   # matplotlib's log axis overflows near 1e308: a diverged run's huge errors end at 1e300
        v = np.array([m[key] for m in metrics], dtype=float)
        return np.where(np.isfinite(v), np.clip(v, 1e-300, 1e300), np.nan)

    ax.semilogy(k, shown("e_rms"), "o-" if few else "-", label="learning error (RMS)")
    ax.semilogy(k, shown("z_rms"), "s--" if few else "--", label="controlled error r - z (RMS)")
    ax.set_xlabel("iteration k")
    ax.set_ylabel("RMS error")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    import warnings

    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)   # a diverged run's 1e300 errors still get a plot
        fig.tight_layout()
        path = run_dir / "errors.png"
        fig.savefig(path)
    plt.close(fig)
    return path


def read_trial(run_dir: Path, k: int) -> dict:
    """A trial file back as {signal: (N, channels)} plus ``outputs`` {name: (N,)} and ``time``."""
    table = pq.read_table(run_dir / "trials" / f"trial_{k:05d}.parquet").to_pydict()
    signals: dict = {}
    outputs = {}
    for column, values in table.items():
        if column.startswith("out:"):
            outputs[column[4:]] = np.asarray(values, dtype=float)
        elif "[" in column:
            name, c = column[:-1].split("[")
            signals.setdefault(name, {})[int(c)] = np.asarray(values, dtype=float)
    out = {name: np.column_stack([cols[c] for c in sorted(cols)]) for name, cols in signals.items()}
    out["outputs"] = outputs
    out["time"] = np.asarray(table["time"], dtype=float)
    return out
