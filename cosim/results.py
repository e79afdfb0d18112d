"""Results on disk: per-trial signals and metrics as Parquet, summary.json, and a PNG of the errors.

Each trial's file is written as soon as the trial ends, and entered in the folder's manifest once
it has landed (:mod:`cosim.folders`), so a run that stops — diverged, failed, interrupted, killed —
leaves its completed trials readable and checkable:

- ``trials/trial_<k>.parquet``: one row per sample: trial, sample, time and per channel
  ``r[c]``, ``u[c]``, ``y[c]``, ``z[c]``, ``e[c]`` (learning error) and ``e_z[c]`` (r - z), the
  disturbances ``d[c]``, ``n[c]`` when there are any, and every raw FMU output as ``out:<name>``
  (what ``cosim run --resume`` replays the learner from).
  ``pandas.read_parquet(run_dir / "trials")`` reads all of them as one table.  Each signal column
  carries Arrow field metadata naming what it is (:class:`ColumnNames`): ``variable`` (the FMU
  variable: ``y[0]`` of two_mass is ``motor_angle``), ``unit`` (the FMU's, absent where it declares
  none) and ``signal`` (``measured output y`` ...).  A trial file of a cosim before these has none;
  its readers (:func:`decode_trial`, ``cosim export``) work on it all the same.
- ``metrics.parquet``: one row per trial, the same numbers as ``summary.json``'s ``metrics``.
- ``summary.json``: the recipe as written, the plant, the learner, metrics per trial, status, wall time,
  the run's ``verdict`` with ``verdict_message`` and ``verdict_basis`` (see :mod:`cosim.verdict`);
  strict JSON (a non-finite number is ``null``, its place listed in ``non_finite``), written last.
- ``cosim-manifest.json``: provenance, fingerprint and checksums (see :mod:`cosim.folders`).
- ``errors.png``: RMS of the learning and controlled errors against the iteration number, one point
  per iteration: the current-input trials when the metrics mark them (``is_current_input``), at
  their ``iteration`` (not drawn for a run that failed or was interrupted, which must end at once;
  its resumed run draws it).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .errors import ResultsError


def trial_file(k: int) -> str:
    """Where trial k lives inside a run folder."""
    return f"trials/trial_{k:05d}.parquet"


def arrow_array(values: np.ndarray):
    """A 1-D NumPy array as a pyarrow array sharing its memory.  ``pa.array`` would do, but for a NumPy
    argument it imports pandas to ask whether it is a pandas object: 0.2 s of a short run."""
    values = np.ascontiguousarray(values)
    if values.ndim != 1:
        raise ValueError(f"expected a 1-D array but found shape {values.shape}")
    return pa.Array.from_buffers(pa.from_numpy_dtype(values.dtype), len(values), [None, pa.py_buffer(values)])


#: what each signal of a trial file is, and which of the plant's variable lists names its channels
#: (``learned``: the measured outputs when the learner learns from y, else the controlled ones)
SIGNALS = {"r": ("reference", "measured"), "u": ("ILC input", "inputs"), "y": ("measured output", "measured"),
           "z": ("controlled output", "controlled"), "e": ("learning error", "learned"),
           "z_d": ("desired controlled output", "controlled"), "e_z": ("controlled error", "controlled"),
           "d": ("disturbance on z", "controlled"), "n": ("measurement noise on y", "measured")}


class ColumnNames:
    """What the columns of a trial file are: per column its FMU variable, unit and kind of signal.

    Parameters
    ----------
    inputs, measured, controlled : sequence of str
        The plant's ILC inputs, measured outputs y and controlled outputs z (FMU variable names).
    learn_from : {"measured", "controlled"}
        What the learning error e is the error of.
    units : mapping of str to str, optional
        The FMU's unit per variable (a variable without one is left out).
    """

    def __init__(self, inputs, measured, controlled, learn_from: str = "measured", units=None):
        self.groups = {"inputs": list(inputs), "measured": list(measured), "controlled": list(controlled)}
        self.groups["learned"] = self.groups["controlled" if learn_from == "controlled" else "measured"]
        self.units = {k: v for k, v in dict(units or {}).items() if v}

    @classmethod
    def from_plant(cls, plant, learn_from: str = "measured") -> ColumnNames:
        """The names and units of an open plant (its modelDescription's variables)."""
        variables = getattr(plant, "variables", None) or {}

        def unit(name):
            v = variables.get(name) or variables.get(name.split("[", 1)[0])
            return getattr(v, "unit", None)

        units = {name: unit(name) for name in variables}
        for name in (*plant.input_names, *plant.measured_names, *plant.controlled_names):
            units[name] = unit(name)          # array elements (q[1]) by their array's unit
        return cls(plant.input_names, plant.measured_names, plant.controlled_names, learn_from, units)

    def describe(self, column: str) -> dict[str, str] | None:
        """``{"variable", "signal"[, "unit"]}`` of a column (``y[0]``, ``out:arm_angle``, ``time``), or
        None for the bookkeeping columns (``trial``, ``sample``) and a channel the plant does not name."""
        if column == "time":
            return {"variable": "time", "unit": "s", "signal": "time"}
        if column.startswith("out:"):
            variable, signal = column[4:], "FMU output"
        elif column.endswith("]") and "[" in column:
            name, _, index = column[:-1].partition("[")
            if name not in SIGNALS or not index.isdigit():
                return None
            signal, group = SIGNALS[name]
            names = self.groups[group]
            if int(index) >= len(names):
                return None
            variable = names[int(index)]
            signal = f"{signal} {name}"
        else:
            return None
        out = {"variable": variable, "signal": signal}
        if self.units.get(variable):
            out["unit"] = self.units[variable]
        return out


def column_descriptions(schema) -> dict[str, dict[str, str]]:
    """The field metadata of a trial file's Arrow schema, by column (empty for a file written before
    cosim kept it)."""
    out = {}
    for field in schema:
        meta = field.metadata or {}
        described = {key.decode(): value.decode() for key, value in meta.items()
                     if key in (b"variable", b"unit", b"signal")}
        if "variable" in described:
            out[field.name] = described
    return out


def encode_trial(k: int, time: np.ndarray, signals: dict[str, np.ndarray],
                 outputs: dict[str, np.ndarray] | None = None, names: ColumnNames | None = None) -> bytes:
    """One trial's signals (each ``(N, channels)``) and the FMU's raw outputs (each ``(N,)``, as
    columns ``out:<name>``) as the bytes of ``trials/trial_<k>.parquet``; with ``names``, each column
    it describes carries its variable, unit and signal as Arrow field metadata."""
    n = len(time)
    columns = {"trial": arrow_array(np.full(n, k, dtype=np.int32)),
               "sample": arrow_array(np.arange(n, dtype=np.int32)), "time": arrow_array(np.asarray(time, dtype=float))}
    for name, values in signals.items():
        for c in range(values.shape[1]):
            columns[f"{name}[{c}]"] = arrow_array(np.asarray(values[:, c], dtype=float))
    for name, values in (outputs or {}).items():
        columns[f"out:{name}"] = arrow_array(np.asarray(values, dtype=float))
    table = pa.table(columns)
    if names is not None:
        fields = []
        for field in table.schema:
            described = names.describe(field.name)
            fields.append(field.with_metadata({key: value.encode() for key, value in described.items()})
                          if described else field)
        table = pa.Table.from_arrays(table.columns, schema=pa.schema(fields))   # no copy
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return sink.getvalue().to_pybytes()


def decode_trial(data: bytes, k: int, where: str, samples: int | None = None) -> dict:
    """The bytes of a trial file back as {signal: (N, channels)} plus ``outputs`` {name: (N,)} and
    ``time`` — after checking that they hold trial ``k`` (and ``samples`` rows), else ResultsError."""
    try:
        table = pq.read_table(pa.BufferReader(data)).to_pydict()
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several kinds for damaged files
        raise ResultsError(f"{where}: not a readable Parquet trial file ({type(exc).__name__})") from None
    for column in ("trial", "sample", "time"):
        if column not in table:
            raise ResultsError(f"{where}: no '{column}' column: not a cosim trial file")
    if set(table["trial"]) != {k}:
        found = sorted(set(table["trial"]))[:3]
        raise ResultsError(f"{where}: expected trial {k} but the file holds trial(s) {found}")
    n = len(table["sample"])
    if table["sample"] != list(range(n)) or (samples is not None and n != samples):
        raise ResultsError(f"{where}: expected samples 0..{(samples or n) - 1} but the file holds {n} "
                           "rows out of order or of another length")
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


def read_trial(run_dir: Path, k: int) -> dict:
    """Trial k of a run folder, checked against the folder's manifest (see cosim.folders)."""
    from .folders import Folder

    folder = Folder.reopen(Path(run_dir), "run")
    try:
        return decode_trial(folder.verified(trial_file(k)), k, str(Path(run_dir) / trial_file(k)))
    finally:
        folder.release()


def arrow_column(values: list):
    """A column of Python values (None where missing) as the pyarrow array ``pa.array(values)`` gives
    for bools, whole numbers, numbers and text, built from NumPy and bytes (see :func:`arrow_array`)."""
    present = [v is not None for v in values]
    known = [v for v in values if v is not None]
    if not known:
        return pa.nulls(len(values))
    validity = None if all(present) else pa.py_buffer(np.packbits(np.array(present), bitorder="little"))
    if all(isinstance(v, str) for v in known):
        encoded = [v.encode() if v is not None else b"" for v in values]
        offsets = np.zeros(len(values) + 1, dtype=np.int32)
        np.cumsum([len(b) for b in encoded], out=offsets[1:])
        return pa.Array.from_buffers(pa.string(), len(values), [validity, pa.py_buffer(offsets),
                                                                pa.py_buffer(b"".join(encoded))])
    if all(isinstance(v, bool) for v in known):
        kind, dtype = pa.bool_(), np.uint8
    elif all(isinstance(v, int) and not isinstance(v, bool) for v in known):
        kind, dtype = pa.int64(), np.int64
    elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in known):
        kind, dtype = pa.float64(), np.float64
    else:
        return pa.array(values)          # anything else: pyarrow's own conversion
    data = np.array([v if v is not None else 0 for v in values], dtype=dtype)
    if kind == pa.bool_():
        data = np.packbits(data.astype(bool), bitorder="little")
    return pa.Array.from_buffers(kind, len(values), [validity, pa.py_buffer(data)])


def arrow_table(columns: dict):
    """{name: list of values} as a pyarrow Table, column by column with :func:`arrow_column`."""
    return pa.table({name: arrow_column(list(values)) for name, values in columns.items()})


def encode_metrics(metrics: list[dict]) -> bytes:
    """metrics.parquet: one row per trial, a column per key in the order keys first appear."""
    keys = list(dict.fromkeys(key for row in metrics for key in row))
    table = arrow_table({key: [row.get(key) for row in metrics] for key in keys})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return sink.getvalue().to_pybytes()


def encode_summary(summary: dict) -> bytes:
    """summary.json as strict JSON: a non-finite number (a diverged run's error) is written as null
    and its place listed in ``non_finite``."""
    from .folders import strict_json

    data, where = strict_json(summary)
    if where:
        data, _ = strict_json({**summary, "non_finite": where})
    return data


def convergence_figure(metrics: list[dict], title: str, unit=None):
    """A matplotlib Figure (of its own, without pyplot's global state) of the learning (y) and
    controlled (z) error RMS against the iteration k, on a log axis: errors.png's picture.

    One point per iteration, ticked in whole iterations: the current-input trials when the metrics mark
    them (``is_current_input``; model_free's probe experiments are no iterations), at their
    ``iteration``; every trial, at its number, otherwise.  ``unit``, a (factor, label) pair for the
    learning and one for the controlled error, shows them in the unit of the recording's panels
    (:meth:`cosim.log.PlantNames.error_units`)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    from .verdict import iteration_number, iteration_rows

    metrics = iteration_rows(metrics)
    k = [iteration_number(m) for m in metrics]
    fig = Figure(figsize=(6.4, 4.0), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    few = len(k) <= 40
    (e_scale, e_label), (z_scale, z_label) = unit or ((1.0, None), (1.0, None))
    scales = {"e_rms": e_scale, "z_rms": z_scale}
    def shown(key):   # matplotlib's log axis overflows near 1e308: a diverged run's huge errors end at 1e300
        v = np.array([m[key] if m.get(key) is not None else np.nan for m in metrics], dtype=float) * scales[key]
        return np.where(np.isfinite(v), np.clip(v, 1e-300, 1e300), np.nan)

    ax.semilogy(k, shown("e_rms"), "o-" if few else "-", label="learning error (RMS)")
    ax.semilogy(k, shown("z_rms"), "s--" if few else "--", label="controlled error r - z (RMS)")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))     # an iteration is a whole number
    ax.set_xlabel("iteration k")
    if e_label is None:
        ax.set_ylabel("RMS error")
    elif e_label == z_label:
        ax.set_ylabel(f"RMS error [{e_label}]")
    else:       # a robot learns its joints (rad) for a tool point (m): each line in its own unit
        ax.set_ylabel(f"RMS error [learning: {e_label}, controlled: {z_label}]")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    import warnings

    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)   # a diverged run's 1e300 errors still get a plot
        fig.tight_layout()
    return fig


def plot_png(metrics: list[dict], title: str, figure=None, unit=None) -> bytes:
    """errors.png: :func:`convergence_figure` of the metrics (or ``figure``, drawn already) as PNG bytes."""
    # this runs in the run's writer thread: no pyplot
    fig = convergence_figure(metrics, title, unit) if figure is None else figure
    import warnings

    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        buffer = io.BytesIO()
        fig.savefig(buffer, format="png")
    return buffer.getvalue()


def sweep_png(points, stats: list[dict], title: str) -> bytes:
    """sweep.png: the 2-norm (31) of the controlled error against iteration, one line per point, in
    the point's colour in sweep.rrd."""
    from .chart import Series, point_color, semilog_png

    series = []
    for i, p in enumerate(points):
        rows = [row for row in stats if row["point"] == p.index]
        if rows:
            series.append(Series(p.label, [row["trial"] for row in rows], [row["norm2"] for row in rows],
                                 tuple(point_color(i, len(points)))))
    return semilog_png(series, title, "iteration k", "||eps_k||_2 (eq. 31)")


def judged_row(row: dict, z_measured: bool, z_base: bool, flagged: bool) -> dict:
    """A trial's metrics row as recorded: its ``z_*`` metrics None when z was not measured (and
    ``z_V2``/``z_Vinf``, normalized by trial 0's z, None when trial 0's was not), and, in a run where
    some trial lacks z (``flagged``), ``z_measured`` on every row."""
    out = dict(row)
    if not z_measured:
        out.update({key: None for key in row if key.startswith("z_")})
    elif not z_base:
        out.update(z_V2=None, z_Vinf=None)
    if flagged:
        out["z_measured"] = bool(z_measured)
    return out


def null_z(data: bytes, names=("z", "e_z")) -> bytes:
    """A trial file's bytes with its ``z[c]`` and ``e_z[c]`` columns null (not measured): a reader finds
    the same columns in every trial file, and no number where none was measured."""
    table = pq.ParquetFile(pa.BufferReader(data)).read()    # not pq.read_table: its dataset module imports pandas
    for i, name in enumerate(table.column_names):
        if name.partition("[")[0] in names:
            # the column's field kept: its FMU variable and unit say what was not measured
            table = table.set_column(i, table.schema.field(i), pa.nulls(table.num_rows, pa.float64()))
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return sink.getvalue().to_pybytes()


def logged_row(row: dict) -> dict:
    """A metrics row for the recording: not measured is NaN there (a gap in the plot)."""
    return {key: (np.nan if value is None else value) for key, value in row.items() if key != "trial"}
