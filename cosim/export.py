"""``cosim export``: a run's trials, metrics and verdict as CSV, MATLAB or Parquet files for other tools.

Every column is named by what it is on the plant, with the FMU's unit (see
:class:`cosim.results.ColumnNames`): the signals of the loop as ``<signal>:<FMU variable>`` (``y:motor_angle``
the measured output y, ``r:motor_angle`` its reference, ``u:r`` the ILC input added to the FMU input
``r``, ``e:motor_angle`` the learning error, ``z:arm_angle``, ``z_d:arm_angle``, ``e_z:arm_angle``,
``d:``/``n:`` a disturbance and noise), the FMU's raw outputs by their bare names (``motor_angle``),
``time`` in s, and ``trial`` and ``sample``.

- ``csv``: ``trials/trial_<k>.csv`` (one row per sample; the header holds the unit in brackets,
  ``y:motor_angle [rad]``, and no brackets where the FMU declares no unit; every number is written
  with Python's ``repr``, the shortest text that reads back as the same float64), ``metrics.csv``
  (one row per trial) and ``summary.csv`` (``key,value`` rows: run, status, message, trials, and the
  verdict, flattened to ``verdict.<key>``).
- ``mat``: ``<run>.mat`` (``scipy.io.savemat``) holding the struct ``run``: ``run.trials{k+1}`` a
  struct of column vectors per trial (field names made MATLAB identifiers: ``y_motor_angle``),
  ``run.units.<field>`` the unit (``''`` where none), ``run.variables.<field>`` the column's name
  above, ``run.signals.<field>`` what it is, ``run.metrics.<key>`` one value per trial,
  ``run.verdict`` (a struct, or ``''`` when the run has none), ``run.name``, ``run.status``.
- ``parquet``: ``trials/trial_<k>.parquet`` with the columns named as above and each field's Arrow
  metadata holding ``variable``, ``unit``, ``signal`` and ``column`` (the run's own column name),
  and ``metrics.parquet`` whose schema metadata holds ``verdict`` and ``status`` (JSON).

Everything is read from the run folder checked against its manifest's checksums; a file that is
missing or changed is one line (exit 2).  A run folder written before trial files carried their
names and units is exported with the names its ``summary.json`` records and no units, and a note
saying so.

The output folder is written through :mod:`cosim.writer`; ``cosim-outputs.json`` in it lists what
cosim wrote there (with checksums), and cosim never replaces a file that it does not list, or that
was changed since.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ResultsError

FORMATS = ("csv", "mat", "parquet")
#: the list of what cosim wrote into an output folder of ``export`` or ``compare``
OUTPUTS = "cosim-outputs.json"
#: MATLAB's namelengthmax
MATLAB_NAME_MAX = 63


# --- an output folder: written by cosim.writer, owned file by file ---------------------------------


class OutputFolder:
    """An output folder of ``cosim export`` or ``cosim compare``, held by a descriptor.

    It is created if missing (its parents too); it may hold other files, which are never touched.
    A file is written only if it is new, or if ``cosim-outputs.json`` lists it with the checksum of
    what is there now (cosim wrote it and no one changed it since); :meth:`close` removes files of
    an earlier export that this one did not write again (when unchanged), and saves the list.
    """

    def __init__(self, path):
        from . import writer
        from .folders import check_output_path

        self.path = check_output_path(path, "--output")
        _refuse_run_folders(self.path)
        self._fd = _open_or_create(self.path)
        self._subfolders: dict[str, int] = {}
        try:
            listed = json.loads(writer.read_file(self._fd, OUTPUTS, self.path / OUTPUTS))
        except FileNotFoundError:
            listed = {"cosim": "outputs", "files": {}}
        except (OSError, ValueError):
            self.close(save=False)
            raise ResultsError(f"{self.path / OUTPUTS}: not cosim's list of the files it wrote here (unreadable "
                               "or not JSON); remove it or choose another --output") from None
        if not isinstance(listed, dict) or listed.get("cosim") != "outputs" or not isinstance(listed.get("files"), dict):
            self.close(save=False)
            raise ResultsError(f"{self.path / OUTPUTS}: not cosim's list of the files it wrote here; remove it or "
                               "choose another --output")
        self.earlier: dict[str, str] = {str(k): str(v) for k, v in listed["files"].items()}
        self.files: dict[str, str] = {}

    def _place(self, relative: str) -> tuple[int, str]:
        from . import writer

        parts = relative.split("/")
        fd = self._fd
        for depth, part in enumerate(parts[:-1]):
            key = "/".join(parts[:depth + 1])
            if key not in self._subfolders:
                self._subfolders[key] = writer.open_subfolder(fd, part, self.path / key, create=True)
            fd = self._subfolders[key]
        return fd, parts[-1]

    def _ours(self, fd: int, name: str, relative: str) -> bool | None:
        """None: nothing there; True: cosim's unchanged file; False: someone else's (or changed)."""
        from . import writer
        from .folders import sha256_bytes

        try:
            data = writer.read_file(fd, name, self.path / relative)
        except FileNotFoundError:
            return None
        except OSError:
            return False
        return self.earlier.get(relative) == sha256_bytes(data)

    def write(self, relative: str, data: bytes) -> Path:
        """Land ``data`` as ``relative`` (atomically, no link followed); its path."""
        from . import writer
        from .folders import sha256_bytes

        fd, name = self._place(relative)
        if self._ours(fd, name, relative) is False:
            raise ResultsError(f"{self.path / relative}: exists and cosim did not write it there (or it changed "
                               f"since; {OUTPUTS} lists what cosim wrote); cosim never overwrites it: remove it or "
                               "choose another --output")
        writer.write_file(fd, name, data, self.path / relative)
        self.files[relative] = sha256_bytes(data)
        return self.path / relative

    def close(self, save: bool = True, prune: bool = True) -> None:
        """Save the list of cosim's files here (``prune``: first removing an earlier export's files that
        this one did not write again, when unchanged), and let the folder go."""
        from . import writer
        from .folders import strict_json

        try:
            if save:
                keep = dict(self.files) if prune else {**self.earlier, **self.files}
                for relative in sorted(set(self.earlier) - set(keep)):
                    parts = relative.split("/")
                    if relative.startswith("/") or any(p in ("", ".", "..") for p in parts):
                        continue        # not a name cosim wrote (the list was edited): left alone
                    fd, name = self._place(relative)
                    if self._ours(fd, name, relative):
                        writer.remove(fd, name, self.path / relative)     # a stale file of an earlier export
                data, _ = strict_json({"cosim": "outputs", "files": dict(sorted(keep.items()))})
                writer.write_file(self._fd, OUTPUTS, data, self.path / OUTPUTS)
        finally:
            for fd in self._subfolders.values():
                os.close(fd)
            self._subfolders = {}
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None


def _refuse_run_folders(path: Path) -> None:
    """ResultsError if ``path`` is, or is inside, a run or sweep folder: those hold only what their
    manifest lists, written by :class:`cosim.folders.Folder`."""
    from .folders import MANIFEST

    here = Path(os.path.abspath(path))
    for folder in (here, *here.parents):
        if os.path.lexists(folder / MANIFEST):
            raise ResultsError(f"{path}: {'is' if folder == here else 'is inside'} a cosim run or sweep folder "
                               f"({folder}), which holds only the files its {MANIFEST} lists: choose an --output "
                               "outside it")


def _open_or_create(path: Path) -> int:
    """A descriptor of the folder ``path`` (not itself a link), made with its missing parents by
    :mod:`cosim.writer` from the deepest existing one (which may be reached through links)."""
    from . import writer

    path = Path(os.path.abspath(path))
    missing = []
    base = path
    while not os.path.lexists(base):
        missing.append(base.name)
        base = base.parent
    if not missing:
        return writer.open_folder(path)
    try:
        fd = os.open(base, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except NotADirectoryError:
        raise ResultsError(f"{base}: expected a folder for --output but it is a file") from None
    except OSError as exc:
        raise ResultsError(f"{base}: cannot open the folder: {exc.strerror or exc}") from None
    where = base
    try:
        for name in reversed(missing):
            where = where / name
            sub = writer.open_subfolder(fd, name, where, create=True)
            os.close(fd)
            fd = sub
    except BaseException:
        os.close(fd)
        raise
    return fd


def write_file(path, data: bytes) -> Path:
    """Land ``data`` as the file ``path`` a user named (``Run.plot(path)``): atomically, its folder
    made if missing, a link at ``path`` refused, an earlier regular file of that name replaced."""
    from . import writer
    from .folders import check_output_path

    path = check_output_path(path, "path")
    _refuse_run_folders(Path(os.path.abspath(path)).parent)
    fd = _open_or_create(Path(os.path.abspath(path)).parent)
    try:
        writer.write_file(fd, path.name, data, path)
    finally:
        os.close(fd)
    return path


# --- a run folder, read back verified --------------------------------------------------------------


@dataclass
class RunData:
    """A run folder's summary, metrics and trial files, each checked against the manifest."""

    path: Path
    summary: dict
    trials: list = field(default_factory=list)       # pyarrow Tables, trial by trial

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def metrics(self) -> list[dict]:
        return list(self.summary.get("metrics") or [])


class OpenRun:
    """A run folder held (its lock taken) while its files are read, each checked against the
    manifest: :attr:`run` (summary.json), :meth:`check` and :meth:`trial`."""

    def __init__(self, path):
        from .folders import Folder

        self.path = Path(path)
        self._folder = Folder.reopen(self.path, "run")
        try:
            where = self.path / "summary.json"
            try:
                summary = json.loads(self._folder.verified("summary.json"))
            except ValueError:
                raise ResultsError(f"{where}: not valid JSON") from None
            if not isinstance(summary, dict):
                raise ResultsError(f"{where}: expected a JSON object")
            done = summary.get("trials_done", 0)
            if isinstance(done, bool) or not isinstance(done, int) or done < 0:
                raise ResultsError(f"{where}: 'trials_done' is {str(done)[:40]!r}: expected a whole number")
        except BaseException:
            self._folder.release()
            raise
        self.run, self.trials = RunData(self.path, summary), done

    def __enter__(self) -> OpenRun:
        return self

    def __exit__(self, *exc) -> None:
        self._folder.release()

    def check(self) -> None:
        """Every trial file checked against its checksum (read and let go: a long run is not held in
        memory), so that an export refuses before it writes anything."""
        from .results import trial_file

        for k in range(self.trials):
            self._folder.verified(trial_file(k))

    def trial(self, k: int):
        """Trial ``k``'s file as a pyarrow Table, checked against its checksum."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        from .results import trial_file

        data = self._folder.verified(trial_file(k))
        try:
            return pq.read_table(pa.BufferReader(data))
        except Exception as exc:  # noqa: BLE001 - pyarrow raises several kinds for damaged files
            raise ResultsError(f"{self.path / trial_file(k)}: not a readable Parquet trial file "
                               f"({type(exc).__name__})") from None


def read_run(path, *, trials: bool = True) -> RunData:
    """Read the run folder ``path``: ``summary.json`` and (``trials``) every trial file, each
    checked against the folder's manifest; ResultsError (one line) for anything missing or changed."""
    with OpenRun(path) as opened:
        if trials:
            opened.run.trials = [opened.trial(k) for k in range(opened.trials)]
        return opened.run


# --- naming ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Column:
    """One exported column: the run's own name, the exported one, its unit, variable and signal."""

    column: str
    name: str
    unit: str | None
    variable: str | None
    signal: str | None


def export_name(column: str, described: dict | None) -> str:
    """``y[0]`` of two_mass -> ``y:motor_angle``; ``out:motor_angle`` -> ``motor_angle``."""
    if described is None or "variable" not in described:
        return column
    if column.startswith("out:") or column == "time":
        return described["variable"]
    return f"{column.partition('[')[0]}:{described['variable']}"


def columns_of(run: RunData, table) -> tuple[list[Column], bool]:
    """The exported columns of a trial table, and whether its names came from its own metadata
    (False: a file of an older cosim, named from summary.json, without units)."""
    from .results import ColumnNames, column_descriptions

    described = column_descriptions(table.schema)
    own = bool(described)
    if not own:
        plant = run.summary.get("plant") if isinstance(run.summary.get("plant"), dict) else {}

        def names(key):
            value = plant.get(key)
            return [str(v) for v in value] if isinstance(value, list) else []

        fallback = ColumnNames(names("inputs"), names("measured"), names("controlled"),
                               str(plant.get("learn_from", "measured")))
        described = {c: d for c in table.column_names if (d := fallback.describe(c)) is not None}
        if "time" in described:
            described["time"] = {"variable": "time", "unit": "s", "signal": "time"}
    out, seen = [], set()
    for column in table.column_names:
        d = described.get(column)
        name = export_name(column, d)
        while name in seen:            # two columns named alike by the plant: keep both, told apart
            name = f"{name}'"
        seen.add(name)
        out.append(Column(column, name, (d or {}).get("unit"), (d or {}).get("variable"), (d or {}).get("signal")))
    return out, own


def matlab_names(names: list[str]) -> list[str]:
    """Each name made a MATLAB identifier (letters, digits, ``_``; a letter first; at most 63
    characters), distinct from the others."""
    out, seen = [], set()
    for name in names:
        ident = re.sub(r"[^0-9A-Za-z_]+", "_", name).strip("_") or "x"
        if not ident[0].isalpha():
            ident = "x_" + ident
        ident = ident[:MATLAB_NAME_MAX]
        base, i = ident, 2
        while ident in seen:
            suffix = f"_{i}"
            ident = base[:MATLAB_NAME_MAX - len(suffix)] + suffix
            i += 1
        seen.add(ident)
        out.append(ident)
    return out


def _flat(value, key: str = "", out: dict | None = None) -> dict:
    out = {} if out is None else out
    if isinstance(value, dict) and value:
        for k, v in value.items():
            _flat(v, f"{key}.{k}" if key else str(k), out)
    else:
        out[key] = value
    return out


# --- encoders ------------------------------------------------------------------------------------


def _text(value) -> str:
    """A cell: float64 by ``repr`` (it reads back bit for bit), None as empty, lists as JSON."""
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, dict)):
        return json.dumps(value)
    return str(value)


def _csv(header: list[str], columns: list[list]) -> bytes:
    out = io.StringIO()
    sheet = csv.writer(out, lineterminator="\n")
    sheet.writerow(header)
    sheet.writerows(zip(*([_text(v) for v in col] for col in columns)))
    return out.getvalue().encode()


def trial_csv(columns: list[Column], table) -> bytes:
    header = [f"{c.name} [{c.unit}]" if c.unit else c.name for c in columns]
    return _csv(header, [table.column(c.column).to_pylist() for c in columns])


def metrics_keys(metrics: list[dict]) -> list[str]:
    return list(dict.fromkeys(key for row in metrics for key in row))


def metrics_csv(metrics: list[dict]) -> bytes:
    keys = metrics_keys(metrics)
    return _csv(keys, [[row.get(key) for row in metrics] for key in keys])


def summary_rows(run: RunData) -> list[tuple[str, object]]:
    s = run.summary
    rows = [("run", run.name), ("status", s.get("status")), ("message", s.get("message")),
            ("trials", s.get("trials_done"))]
    verdict = s.get("verdict")
    if verdict is None:
        rows.append(("verdict", None))
    elif isinstance(verdict, dict):
        rows += [(f"verdict.{k}", v) for k, v in _flat(verdict).items()]
    else:
        rows.append(("verdict", verdict))
    return rows


def summary_csv(run: RunData) -> bytes:
    rows = summary_rows(run)
    return _csv(["key", "value"], [[k for k, _ in rows], [v for _, v in rows]])


def trial_parquet(columns: list[Column], table) -> bytes:
    import pyarrow as pa
    import pyarrow.parquet as pq

    fields = []
    for c in columns:
        meta = {"column": c.column}
        meta |= {k: v for k, v in (("variable", c.variable), ("unit", c.unit), ("signal", c.signal)) if v}
        fields.append(pa.field(c.name, table.schema.field(c.column).type, metadata=meta))
    out = pa.Table.from_arrays([table.column(c.column) for c in columns], schema=pa.schema(fields))
    sink = pa.BufferOutputStream()
    pq.write_table(out, sink)
    return sink.getvalue().to_pybytes()


def metrics_parquet(run: RunData) -> bytes:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from .folders import strict_json
    from .results import arrow_table

    metrics = run.metrics
    table = arrow_table({key: [row.get(key) for row in metrics] for key in metrics_keys(metrics)})
    meta = {"verdict": strict_json(run.summary.get("verdict"))[0], "status": strict_json(run.summary.get("status"))[0]}
    sink = pa.BufferOutputStream()
    pq.write_table(table.replace_schema_metadata(meta), sink)
    return sink.getvalue().to_pybytes()


def _matlab_value(value):
    """A JSON value as savemat stores it: None as [] (MATLAB's empty), a dict as a struct."""
    if value is None:
        return np.zeros((0, 0))
    if isinstance(value, dict):
        keys = matlab_names(list(value))
        return {k: _matlab_value(v) for k, v in zip(keys, value.values())}
    if isinstance(value, list):
        if value and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            return np.asarray(value, dtype=float)
        cell = np.empty(len(value), dtype=object)
        for i, v in enumerate(value):
            cell[i] = _matlab_value(v)
        return cell
    return value


def run_mat(run: RunData, per_trial: list[list[Column]]) -> bytes:
    from scipy.io import savemat

    trials = np.empty(len(run.trials), dtype=object)
    units, variables, signals = {}, {}, {}
    for k, (table, columns) in enumerate(zip(run.trials, per_trial)):
        fields = matlab_names([c.name for c in columns])
        struct = {}
        for ident, c in zip(fields, columns):
            values = table.column(c.column).to_numpy()
            struct[ident] = values.astype(float) if values.dtype.kind == "f" else values.astype(np.int64)
            units.setdefault(ident, c.unit or "")
            variables.setdefault(ident, c.name)
            signals.setdefault(ident, c.signal or "")
        trials[k] = struct
    metrics = run.metrics
    keys = metrics_keys(metrics)
    metric_struct = {}
    for ident, key in zip(matlab_names(keys), keys):
        values = [row.get(key) for row in metrics]
        if all(isinstance(v, bool) for v in values if v is not None):
            metric_struct[ident] = np.array([np.nan if v is None else float(v) for v in values])
        elif all(isinstance(v, (int, float)) for v in values if v is not None):
            metric_struct[ident] = np.array([np.nan if v is None else float(v) for v in values])
        else:
            metric_struct[ident] = _matlab_value([_text(v) for v in values])
    verdict = run.summary.get("verdict")
    content = {"name": run.name, "status": str(run.summary.get("status") or ""),
               "message": str(run.summary.get("message") or ""), "trials": trials, "units": units,
               "variables": variables, "signals": signals, "metrics": metric_struct,
               "verdict": "" if verdict is None else _matlab_value(verdict)}
    buffer = io.BytesIO()
    savemat(buffer, {"run": content}, long_field_names=True, do_compression=True, oned_as="column")
    return buffer.getvalue()


# --- the command ------------------------------------------------------------------------------------


@dataclass
class Exported:
    """What an export wrote: its folder, its files and a note (an older run's missing units)."""

    output: Path
    files: list[Path]
    note: str | None = None


def default_output(run_dir, fmt: str) -> Path:
    """``runs/NAME`` -> ``runs/NAME-csv`` (beside the run, never inside it)."""
    run_dir = Path(os.path.abspath(run_dir))
    return run_dir.with_name(f"{run_dir.name}-{fmt}")


def export_run(run_dir, fmt: str, output=None) -> Exported:
    """Export the run folder ``run_dir`` as ``fmt`` (csv, mat or parquet) into ``output``."""
    from .errors import RecipeError

    if fmt not in FORMATS:
        from .errors import did_you_mean

        raise RecipeError(f"--format: expected one of {', '.join(FORMATS)} but was {fmt!r}"
                          f"{did_you_mean(str(fmt), FORMATS)}")
    from .results import trial_file

    with OpenRun(run_dir) as opened:
        run = opened.run
        if fmt == "mat":                  # one file of every trial: all of them in memory
            run.trials = [opened.trial(k) for k in range(opened.trials)]
        else:                             # a file per trial: read again one at a time as it is written
            opened.check()
        target = OutputFolder(output if output is not None else default_output(run_dir, fmt))
        written, own = [], True
        try:
            if fmt == "mat":
                per_trial = []
                for table in run.trials:
                    columns, named = columns_of(run, table)
                    per_trial.append(columns)
                    own = own and named
                written.append(target.write(f"{run.name}.mat", run_mat(run, per_trial)))
            else:
                for k in range(opened.trials):
                    table = opened.trial(k)
                    columns, named = columns_of(run, table)
                    own = own and named
                    if fmt == "csv":
                        data, name = trial_csv(columns, table), trial_file(k).replace(".parquet", ".csv")
                    else:
                        data, name = trial_parquet(columns, table), trial_file(k)
                    written.append(target.write(name, data))
                if fmt == "csv":
                    written.append(target.write("metrics.csv", metrics_csv(run.metrics)))
                    written.append(target.write("summary.csv", summary_csv(run)))
                else:
                    written.append(target.write("metrics.parquet", metrics_parquet(run)))
        except BaseException:
            target.close(prune=False)      # what landed is listed as cosim's; nothing earlier is removed
            raise
        target.close()
    note = None
    if opened.trials and not own:
        note = (f"{run.path}: its trial files carry no FMU names or units (written by an older cosim): the columns "
                "are named from its summary.json, without units")
    return Exported(target.path, written, note)
