"""Whether a run's learning worked: its verdict, and the numbers that decided it.

A run's ``status`` says how it ended (completed, converged, diverged, failed, interrupted); its
``verdict`` says whether the learning did what ILC is for, judged on the learning error's RMS
``e_rms`` of its *iterations*: the trials of the learner's current input (``is_current_input``;
model_free's probe experiments are not iterations), numbered j = 0 ... K - 1.

======================  ==========================================================================
verdict                 rule (first that applies)
======================  ==========================================================================
``diverged``            the run stopped because the learning error grew past ``divergence_factor``
                        times iteration 0's, or stopped being finite (exit code 3)
``converged``           the controlled RMS reached ``[run] tolerance`` (the run stopped there)
``too short``           fewer than 2 iterations: nothing to compare (``--trials`` more)
``not converging``      the last RMS is not 0 and not below the first (it rose, or stayed where it began);
                        or it grew back to more than :data:`REGROWTH` times its best and the trend
                        over the last :data:`TREND_WINDOW` iterations still rises (exit code 5)
``converging``          the last RMS is exactly 0 (nothing left to learn); otherwise, when no rule
                        above applies: the error fell, and is still falling or has settled near its
                        floor (a noisy run ends at its noise floor, which it may cross up and down)
======================  ==========================================================================

The trend is the least-squares slope of log10 ``e_rms`` against the iteration number over the last
``min(K, TREND_WINDOW)`` iterations (a zero RMS counted as 1e-300), reported with the window it
covers.  A rise to within :data:`REGROWTH` times the best is read as a noise floor: noise measured
in one trial is learned into the next input and can raise the settled error above the best one seen
on the way down, but not, for a learner that does not amplify it, past twice that.  Only a run that
ended (completed, converged or diverged) gets a verdict; a failed or interrupted one gets none (its
resumed run is judged).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

VERDICTS = ("converged", "converging", "not converging", "diverged", "too short")
#: iterations the trend is fitted over (the last ones; fewer when the run has fewer)
TREND_WINDOW = 5
#: a settled error may lie up to this factor above its best before a rise counts as not converging
REGROWTH = 2.0
#: the trend's fall per iteration under which the last line says "settled" rather than "still falling"
SETTLED = 0.01
#: a zero RMS, on the log scale of the trend
_FLOOR = 1e-300


@dataclass(frozen=True)
class Verdict:
    """A run's verdict (one of :data:`VERDICTS`), the sentence that says it, and its numbers.

    ``first_rms``, ``best_rms`` (at ``best_iteration``) and ``last_rms`` are learning RMS values of
    iterations 0, the smallest and K - 1; ``trend_slope`` is log10 RMS per iteration over iterations
    ``trend_from`` ... K - 1 (``trend_window`` of them; None with fewer than 2)."""

    verdict: str
    message: str
    iterations: int
    first_rms: float | None
    best_rms: float | None
    best_iteration: int | None
    last_rms: float | None
    trend_window: int
    trend_from: int | None
    trend_slope: float | None

    def basis(self) -> dict:
        """summary.json's ``verdict_basis``: the numbers, the window and the rule's constants."""
        out = asdict(self)
        out.pop("verdict")
        out.pop("message")
        out.update(trend_window_max=TREND_WINDOW, regrowth_factor=REGROWTH)
        return out


def iteration_rows(metrics: list[dict]) -> list[dict]:
    """The metrics rows of the run's iterations: its current-input trials when the rows mark them
    (``is_current_input``), else every row."""
    if any("is_current_input" in row for row in metrics):
        return [row for row in metrics if row.get("is_current_input")]
    return list(metrics)


def iteration_number(row: dict) -> int:
    """The iteration a metrics row belongs to (``iteration`` when the learner has trial roles)."""
    return int(row.get("iteration", row["trial"]))


def trend_slope(values: list[float]) -> float | None:
    """Least-squares slope of log10(values) per step, None for fewer than two values."""
    if len(values) < 2:
        return None
    logs = np.log10(np.maximum(np.asarray(values, dtype=float), _FLOOR))
    x = np.arange(len(logs), dtype=float)
    x -= x.mean()
    return float(np.dot(x, logs - logs.mean()) / np.dot(x, x))


def judge(metrics: list[dict], status: str, tolerance: float = 0.0, stop: str = "") -> Verdict | None:
    """The verdict of a run that ended with ``status`` after the trials of ``metrics`` (rows as
    :func:`cosim.loop.trial_metrics` gives them, with ``trial`` and the role columns); None for a
    run that did not end (failed, interrupted) or has no trial.  ``tolerance`` is ``[run] tolerance``,
    ``stop`` the loop's message of a diverged run (what stopped it)."""
    if status not in ("completed", "converged", "diverged"):
        return None
    rows = iteration_rows(metrics)
    if not rows:
        return None
    e = [float(row["e_rms"]) for row in rows]
    finite = [(v, iteration_number(row)) for v, row in zip(e, rows) if math.isfinite(v)]
    first, last, k = e[0], e[-1], len(rows)
    best, best_at = min(finite) if finite else (None, None)
    window = e[-TREND_WINDOW:]
    slope = trend_slope(window) if all(math.isfinite(v) for v in window) else None
    n = f"{k} iteration{'' if k == 1 else 's'}"
    numbers = dict(iterations=k, first_rms=first, best_rms=best, best_iteration=best_at, last_rms=last,
                   trend_window=len(window), trend_from=iteration_number(rows[-len(window)]), trend_slope=slope)
    if status == "diverged":
        grew = f"learning RMS grew from {first:.3e} to {last:.3e} in {n}" if math.isfinite(last) and last > first \
            else stop or f"the learning error stopped being finite after iteration {iteration_number(rows[-1])}"
        return Verdict("diverged", f"diverged: {grew} (see cosim analyze)", **numbers)
    if status == "converged":
        z = float(rows[-1]["z_rms"])
        return Verdict("converged", f"converged: controlled RMS {z:.3e} reached the tolerance {tolerance:g} at "
                       f"iteration {iteration_number(rows[-1])}; learning RMS fell from {first:.3e} to {last:.3e}",
                       **numbers)
    if k < 2:
        return Verdict("too short", f"too short to judge: {n} (learning RMS {first:.3e}); run at least 2",
                       **numbers)
    trend = _trend_words(slope, numbers["trend_from"], iteration_number(rows[-1]))
    if last == 0:       # nothing left to learn (a task the plant tracks exactly, e.g. a trial of two samples)
        return Verdict("converging", f"converging: learning RMS {first:.3e} at iteration 0, exactly 0 at "
                       f"iteration {iteration_number(rows[-1])}", **numbers)
    if not last < first:
        moved = f"rose from {first:.3e} to {last:.3e}" if last > first else f"stayed at {first:.3e}"
        return Verdict("not converging", f"not converging: learning RMS {moved} in {n} (see cosim analyze)",
                       **numbers)
    if last > REGROWTH * best and slope is not None and slope > 0:
        return Verdict("not converging", f"not converging: learning RMS fell from {first:.3e} to {best:.3e} at "
                       f"iteration {best_at}, then rose to {last:.3e} ({trend}) (see cosim analyze)", **numbers)
    # the words only (not the verdict): still falling is more than 1 % per iteration, and ending at its best
    # (a run at its noise floor has a trend of noise, and ends above the best it crossed)
    falling = slope is not None and 10 ** slope < 1 - SETTLED and last <= (1 + SETTLED) * best
    settled = "still falling" if falling else f"settled near its floor (best {best:.3e})"
    return Verdict("converging", f"converging: learning RMS fell from {first:.3e} to {last:.3e} in {n}, "
                   f"{settled} ({trend})", **numbers)


def _trend_words(slope: float | None, start: int, end: int) -> str:
    if slope is None:
        return "no trend"
    return f"x{10 ** slope:.4g} per iteration over iterations {start}-{end}"
