"""Resource budgets: a run that cannot fit is refused before it allocates or writes anything.

A recipe's numbers multiply: ``trials × samples × channels``.  A typo (``samples = 100000000``,
``trials = 1000000000``) must end in one line saying what it would take, not in a MemoryError half
way through or a full disk.  The estimates here are deliberately simple upper bounds:

- memory of one trial's arrays: ``N × (SIGNALS_PER_CHANNEL × channels + recorded outputs) × 8`` bytes
  (r, u, y, z, e, z_d, e_z, d, n and the learner's copies; every recorded FMU output), plus the
  metrics rows kept per trial;
- disk of a whole run: per trial, its Parquet file (time, the signals per channel, every recorded
  output, 8 bytes a value) and the rerun recording of the logged signals, plus the metrics rows.

The budgets: ``COSIM_MEMORY_BUDGET`` (default 4 GiB) and ``COSIM_DISK_BUDGET`` (default 20 GiB), in
bytes or with a unit (``512M``, ``8G``, ``1.5T``; binary multiples), and never more than the free
space of the output folder's file system.  ``MAX_SAMPLES`` bounds a trial's length regardless.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

from .errors import CosimError, RecipeError

MAX_SAMPLES = 10**8
DEFAULT_MEMORY_BUDGET = 4 * 2**30
DEFAULT_DISK_BUDGET = 20 * 2**30
SIGNALS_PER_CHANNEL = 10
METRICS_BYTES_PER_TRIAL = 2048       # a metrics row in memory, in metrics.parquet and summary.json

_UNITS = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


def _budget(variable: str, default: int) -> int:
    text = os.environ.get(variable, "").strip()
    if not text:
        return default
    match = re.fullmatch(r"(\d+(?:\.\d*)?)\s*([KMGT]?)(?:i?B)?", text, flags=re.IGNORECASE)
    if not match:
        raise CosimError(f"{variable}: expected a size in bytes, optionally with K, M, G or T (e.g. 8G) but was "
                         f"{text!r}")
    return int(float(match.group(1)) * _UNITS[match.group(2).upper()])


def memory_budget() -> int:
    return _budget("COSIM_MEMORY_BUDGET", DEFAULT_MEMORY_BUDGET)


def disk_budget() -> int:
    return _budget("COSIM_DISK_BUDGET", DEFAULT_DISK_BUDGET)


def size_text(n: float) -> str:
    for unit, scale in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{int(n)} B"


def check_memory(needed: float, what: str, where: str) -> None:
    """Refuse ``needed`` bytes of memory beyond the budget, naming ``what`` needs them."""
    budget = memory_budget()
    if needed > budget:
        raise RecipeError(f"{where}: {what} needs ~{size_text(needed)} of memory, more than the memory budget of "
                          f"{size_text(budget)} (set COSIM_MEMORY_BUDGET to change it, e.g. COSIM_MEMORY_BUDGET=16G)")


def check_samples(n: int, where: str) -> None:
    if n > MAX_SAMPLES:
        raise RecipeError(f"{where}: expected at most {MAX_SAMPLES:.0e} samples per trial but the trial has "
                          f"{n:.4g}; shorten the trial or lengthen the step")


def trial_memory(n: int, channels: int, recorded: int) -> int:
    return 8 * n * (SIGNALS_PER_CHANNEL * channels + recorded)


def run_disk(n: int, channels: int, recorded: int, trials: int, logged: int) -> int:
    """Bytes a run writes: per trial its Parquet columns (time, 9 signals per channel, the recorded
    outputs) and ``logged`` signals per channel in the rerun recording, plus the metrics."""
    per_trial = 8 * n * (1 + 9 * channels + recorded + logged * channels) + METRICS_BYTES_PER_TRIAL
    return trials * per_trial


def _existing(path: Path) -> Path:
    path = Path(path).absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def check_disk(needed: int, output: Path, where: str) -> None:
    """Refuse a run that would write more than the disk budget or the free space where it writes."""
    budget = disk_budget()
    if needed > budget:
        raise RecipeError(f"{where}: the run would write ~{size_text(needed)}, more than the disk budget of "
                          f"{size_text(budget)} (set COSIM_DISK_BUDGET to change it, e.g. COSIM_DISK_BUDGET=100G; "
                          "or fewer trials, fewer samples, [log] rerun = false)")
    try:
        free = shutil.disk_usage(_existing(output)).free
    except OSError:
        return
    if needed > free:
        raise RecipeError(f"{where}: the run would write ~{size_text(needed)} but only {size_text(free)} are free "
                          f"on the file system of {output}")
