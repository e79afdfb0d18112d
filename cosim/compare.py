"""``cosim compare``: runs side by side — their convergence in one chart and one recording, a table
of their final metrics and verdicts, and the recipe keys that differ between them.

- ``compare.png``: the RMS of the learning error (dark, solid markers) and of the controlled error
  z_d - z (the same hue, lighter) against iteration, one hue per run, on a log axis
  (:func:`cosim.chart.semilog_png`), over each run's current-input trials where its metrics mark them;
- ``compare.rrd``: the same curves as log10 RMS on the ``iteration`` timeline,
  ``convergence/r<i>_<run>/learning`` and ``.../controlled`` (``i`` the run's place on the command
  line), in the same colours;
- the table: per run its status, trials, final learning and controlled RMS, and verdict (``-``
  where the run has none), and below it the recipe keys that differ, flattened
  (``learner.kappa: 1.0 | 0.5``; ``-`` where a recipe does not set the key).

Every file read from a run folder is checked against that folder's manifest; a missing or changed
file is one line (exit 2).  The outputs are written by :class:`cosim.export.OutputFolder`.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

from .errors import RecipeError

#: what stands for a value a run does not have
ABSENT = "-"


@dataclass
class Comparison:
    """What :func:`compare_runs` found.

    Attributes
    ----------
    runs : list of str
        The runs' labels (their folder names, or their paths where two names are alike).
    rows : list of dict
        Per run: ``run``, ``status``, ``trials``, ``e_rms``, ``z_rms`` (the last current-input
        trial's), ``verdict`` (as summary.json holds it, None when absent).
    differences : dict
        Flattened recipe key -> the values per run (None where a recipe does not set it).
    curves : dict
        Per run: ``{"trial": [...], "e_rms": [...], "z_rms": [...]}``, the plotted iterations.
    table : str
        The text ``cosim compare`` prints.
    png, rrd : pathlib.Path or None
        Where the chart and the recording were written (None when no output was asked for).
    """

    runs: list
    rows: list
    differences: dict
    curves: dict
    table: str
    png: Path | None = None
    rrd: Path | None = None


def colors(i: int, n: int) -> tuple[tuple, tuple]:
    """Run i's (learning, controlled) colours: one hue per run, the controlled one lighter."""
    from .chart import point_color

    return tuple(point_color(i, n)), tuple(point_color(i, n, light=True))


def flatten(value, key: str = "", out: dict | None = None) -> dict:
    """A recipe's tables as ``{"learner.kappa": 1.0, ...}`` (a list stays one value)."""
    out = {} if out is None else out
    if isinstance(value, dict) and value:
        for k, v in value.items():
            flatten(v, f"{key}.{k}" if key else str(k), out)
    elif key:
        out[key] = value
    return out


def shown(value) -> str:
    """A recipe value as TOML would write it (strings quoted, lists in brackets)."""
    if value is None:          # TOML has no null: a key this recipe does not set
        return ABSENT
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return json.dumps(value, ensure_ascii=False)


def verdict_text(verdict) -> str:
    """summary.json's ``verdict`` in a table cell: a string as it is, an object by its first text
    field of ``verdict``, ``result``, ``status``, ``label`` (else compact JSON), absent as ``-``."""
    if verdict is None:
        return ABSENT
    if isinstance(verdict, str):
        return verdict
    if isinstance(verdict, dict):
        for key in ("verdict", "result", "status", "label"):
            if isinstance(verdict.get(key), str):
                return verdict[key]
    text = json.dumps(verdict, ensure_ascii=False, separators=(",", ":"))
    return text if len(text) <= 40 else text[:37] + "..."


def _iterations(metrics: list[dict]) -> list[dict]:
    """The trials that are the learner's iterations (not its auxiliary experiments)."""
    if any("is_current_input" in m for m in metrics):
        return [m for m in metrics if m.get("is_current_input")]
    return list(metrics)


def _number(value) -> float:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else math.nan


def _labels(paths: list[Path]) -> list[str]:
    names = [p.name for p in paths]
    if len(set(names)) == len(names):
        return names
    return [str(p) for p in paths]


def _format(value: float) -> str:
    return f"{value:.4g}" if math.isfinite(value) else ("nan" if math.isnan(value) else f"{value}")


def compare_runs(run_dirs, output=None) -> Comparison:
    """Compare the run folders ``run_dirs`` (two or more); with ``output``, write compare.png and
    compare.rrd there."""
    from .export import read_run

    paths = [Path(p) for p in run_dirs]
    if len(paths) < 2:
        raise RecipeError(f"compare: expected two or more run folders but got {len(paths)}")
    resolved = [os.path.realpath(p) for p in paths]
    for i, p in enumerate(resolved):
        if p in resolved[:i]:
            raise RecipeError(f"compare: {paths[i]} is given twice (as {paths[resolved.index(p)]}): expected "
                              "different runs")
    runs = [read_run(p, trials=False) for p in paths]
    labels = _labels(paths)
    rows, curves = [], {}
    for label, run in zip(labels, runs):
        shown_trials = _iterations(run.metrics)
        curves[label] = {"trial": [m.get("trial") for m in shown_trials],
                         "e_rms": [_number(m.get("e_rms")) for m in shown_trials],
                         "z_rms": [_number(m.get("z_rms")) for m in shown_trials]}
        last = shown_trials[-1] if shown_trials else {}
        rows.append({"run": label, "status": run.summary.get("status"), "trials": run.summary.get("trials_done"),
                     "e_rms": _number(last.get("e_rms")), "z_rms": _number(last.get("z_rms")),
                     "verdict": run.summary.get("verdict")})
    recipes = []
    for run in runs:
        recipe = run.summary.get("recipe")
        contents = recipe.get("contents") if isinstance(recipe, dict) else None
        recipes.append(flatten(contents) if isinstance(contents, dict) else {})
    differences = {}
    for key in sorted(set().union(*recipes)):
        values = [r.get(key) for r in recipes]
        if any(json.dumps(v, sort_keys=True, default=str) != json.dumps(values[0], sort_keys=True, default=str)
               for v in values[1:]):
            differences[key] = values
    comparison = Comparison(labels, rows, differences, curves, format_table(rows, differences))
    if output is not None:
        from .export import OutputFolder

        target = OutputFolder(output)
        try:
            comparison.png = target.write("compare.png", chart_png(comparison))
            comparison.rrd = target.write("compare.rrd", recording(comparison))
        except BaseException:
            target.close(prune=False)
            raise
        target.close(prune=False)       # compare.png and compare.rrd: the same names each time
    return comparison


def default_output(run_dirs: list[Path]) -> Path:
    """``compare-A-vs-B`` beside the first run (``compare`` when the names make too long a name)."""
    first = Path(os.path.abspath(run_dirs[0]))
    name = "compare-" + "-vs-".join(Path(os.path.abspath(p)).name for p in run_dirs)
    return first.parent / (name if len(name.encode()) <= 100 else "compare")


def format_table(rows: list[dict], differences: dict) -> str:
    """The table of final metrics and verdicts, then the recipe keys that differ."""
    header = ["run", "status", "trials", "learning RMS", "controlled RMS", "verdict"]
    cells = [[r["run"], str(r["status"] or ABSENT), str(r["trials"] if r["trials"] is not None else ABSENT),
              _format(r["e_rms"]), _format(r["z_rms"]), verdict_text(r["verdict"])] for r in rows]
    widths = [max(len(h), *(len(c[i]) for c in cells)) for i, h in enumerate(header)]
    numeric = {2, 3, 4}

    def line(values):
        return "  ".join(v.rjust(w) if i in numeric else v.ljust(w)
                         for i, (v, w) in enumerate(zip(values, widths))).rstrip()

    lines = [line(header), line(["-" * w for w in widths]), *(line(c) for c in cells)]
    if differences:
        lines += ["", "recipe keys that differ (" + " | ".join(r["run"] for r in rows) + "):"]
        lines += [f"  {key}: " + " | ".join(shown(v) for v in values) for key, values in differences.items()]
    else:
        lines += ["", "the recipes are the same"]
    return "\n".join(lines)


def series(comparison: Comparison) -> list:
    """The chart's lines: per run, its learning and its controlled RMS."""
    from .chart import Series

    out = []
    n = len(comparison.runs)
    for i, label in enumerate(comparison.runs):
        dark, light = colors(i, n)
        c = comparison.curves[label]
        out.append(Series(f"{label}: learning e", c["trial"], c["e_rms"], dark))
        out.append(Series(f"{label}: controlled z_d - z", c["trial"], c["z_rms"], light))
    return out


def chart_png(comparison: Comparison) -> bytes:
    from .chart import semilog_png

    return semilog_png(series(comparison), "convergence: " + " vs ".join(comparison.runs), "iteration k", "RMS error")


def recording(comparison: Comparison) -> bytes:
    """compare.rrd's bytes: log10 RMS per run on the ``iteration`` timeline, encoded in memory
    (rerun's binary stream) for the writer to land."""
    import numpy as np
    import rerun as rr
    import rerun.blueprint as rrb

    rec = rr.RecordingStream("cosim-compare")
    stream = rec.binary_stream()
    rec.send_blueprint(rrb.Blueprint(
        rrb.TimeSeriesView(name="convergence: log10 RMS of e (learning, dark) and z_d − z (controlled, light)",
                           origin="/convergence", plot_legend=rrb.PlotLegend(corner="RightTop")),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="iteration", state="collapsed")))
    n = len(comparison.runs)
    for i, label in enumerate(comparison.runs):
        c = comparison.curves[label]
        k = np.array(c["trial"], dtype=np.int64)
        entity = "convergence/" + _entity(label, i)
        for part, values, color in (("learning", c["e_rms"], colors(i, n)[0]),
                                    ("controlled", c["z_rms"], colors(i, n)[1])):
            v = np.array(values, dtype=float)
            with np.errstate(divide="ignore", invalid="ignore"):
                logged = np.where(v > 0, np.log10(v), np.nan)
            rec.send_columns(f"{entity}/{part}", indexes=[rr.TimeColumn("iteration", sequence=k)],
                             columns=rr.Scalars.columns(scalars=logged))
            rec.log(f"{entity}/{part}", rr.SeriesLines(names=[f"{label}: {part}"], colors=[list(color)],
                                                       widths=[2.0]), static=True)
    rec.flush()
    data = stream.read(flush=True)
    rec.disconnect()
    return data


def _entity(label: str, i: int) -> str:
    """A run's entity path part: its label's letters, digits, ``_`` and ``-``, numbered."""
    import re

    return f"r{i}_" + (re.sub(r"[^0-9A-Za-z_-]+", "_", label).strip("_") or "run")
