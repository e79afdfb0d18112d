"""Manual iterations: the learner of a recipe driving a machine trial by trial, through files.

``cosim step --init RECIPE --output RUN_DIR`` starts a run folder and writes ``u_0`` as
``next_input.csv`` and ``next_input.parquet``; after each experiment ``cosim step RUN_DIR --measured
FILE`` appends the measured trial to the folder and writes ``u_{k+1}``.  A stepped run folder is
an ordinary run folder: the same trial Parquet files, ``metrics.parquet``, ``summary.json``,
``run.rrd`` and manifest, with the same provenance checks (the recipe as it ran, the FMU's bytes,
the named files, cosim's source) as ``cosim run --resume``.

The files
---------
``next_input.{csv,parquet}``
    One row per sample: ``trial`` (the trial number k the input is for), ``time`` (s) and, per
    ILC input of the recipe's ``[plant]``, a column named as the FMU variable holding what to
    apply to the machine's input: ``r + u_k`` when ``ilc_enters = "reference"``, else ``u_k``.  For a
    system with ``ilc_enters = "connection"``, ``u_k`` is what to add onto the connection its column
    names, and a further column per system input (``[plant.system] inputs``) holds the reference
    ``r`` that input takes, as in ``cosim run``.
    The CSV's numbers are written with 17 significant digits, so they read back bit for bit.
measured ``FILE`` (``.csv`` or ``.parquet``)
    One row per sample (N rows, the recipe's trial length), a column per measured output y of the
    recipe, named as the FMU variable; every value finite.  Optional columns: the controlled outputs
    z (all or none; required when the learner learns from z), ``trial`` (if present, the trial
    number k on every row: a file from another trial is refused), ``time`` (if present, within half
    a step of the trial's time grid) and any further FMU output, which is kept in the trial file as
    ``out:<name>`` like a simulated trial's.  A trial without z is recorded as not measured: null
    ``z``/``e_z`` columns, null ``z_*`` metrics and ``z_measured`` false (:func:`cosim.results.judged_row`).
``learner_state.npz``
    The learner's state after the last recorded trial (:func:`encode_state`), so that a step costs
    the same at any trial: restored, not replayed from every earlier trial; a folder without one (of
    an older cosim) is replayed.

Disturbances
------------
The measured file *replaces the plant*: what the machine measured already holds its own load
disturbances and sensor noise.  A recipe's ``[disturbance]`` models those for a simulated plant,
so manual iterations add nothing to the measured signals (a warning at ``--init`` says so); a
stepped run of a recipe with a ``[disturbance]`` therefore equals ``cosim run`` of the same recipe
without it, when the machine is the FMU.

A step lands whole, once
------------------------
The folder's manifest records its kind (``manual``, or ``machine`` for :class:`cosim.Session`) from
``--init`` on: ``cosim run --resume`` refuses it, and ``cosim step`` refuses a simulated folder.  A
step's files — the trial, metrics, summary, ``u_{k+1}`` and the learner's state — and the measurement's digests (the
SHA-256 of its file, a digest of its numbers) land as one :meth:`cosim.folders.Folder.transaction`:
after a kill anywhere, trial k is recorded and next_input holds ``u_{k+1}``, or neither.  The same
measurement given again (the same file, or its numbers saved anew) is refused, naming its trial.

What cannot be stepped
----------------------
A learner that acts inside the trial (``in_trial``: F-NOILC's state feedback) needs the plant
sample by sample and is refused.  So is a run whose learning error diverged or that reached its
tolerance, and a trial beyond the planned ``[run] trials`` (``--trials`` at ``--init``).
"""

from __future__ import annotations

import dataclasses
import io
import time as wallclock
import warnings
from pathlib import Path

import numpy as np

from .errors import RecipeError, ResultsError

NEXT_CSV, NEXT_PARQUET = "next_input.csv", "next_input.parquet"

#: the learner's state after the last recorded trial (see :func:`encode_state`)
STATE_FILE = "learner_state.npz"
STATE_FORMAT, STATE_VERSION = "cosim learner state", 1


def encode_state(header: dict, learner: dict, loop: dict) -> bytes:
    """A learner state file: NumPy's ``.npz`` (a zip of ``.npy`` arrays, read back with
    ``allow_pickle=False``).  The member ``header`` holds UTF-8 JSON (format, version, learner kind,
    trial, the run's fingerprint and which members are scalars); ``learner:<key>`` the learner's
    :meth:`state`, ``loop:<key>`` the loop's (the next input u and trial 0's norms).  Members are
    stored with a fixed timestamp, so the same state gives the same bytes."""
    import json
    import zipfile

    members, scalars = {}, []
    for prefix, values in (("learner", learner), ("loop", loop)):
        for key, value in values.items():
            array = np.asarray(value)
            if array.dtype.kind not in "biuf":
                raise TypeError(f"learner state {prefix}:{key}: expected numbers but found {array.dtype}")
            if array.ndim == 0:
                scalars.append(f"{prefix}:{key}")
            members[f"{prefix}:{key}"] = array
    head = {**header, "format": STATE_FORMAT, "version": STATE_VERSION, "scalars": sorted(scalars)}
    members = {"header": np.frombuffer(json.dumps(head, sort_keys=True).encode(), dtype=np.uint8), **members}
    sink = io.BytesIO()
    with zipfile.ZipFile(sink, "w", zipfile.ZIP_STORED) as archive:
        for name, array in members.items():
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.ascontiguousarray(array), allow_pickle=False)
            archive.writestr(zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0)), buffer.getvalue())
    return sink.getvalue()


def decode_state(data: bytes, where: str) -> tuple[dict, dict, dict]:
    """(header, learner state, loop state) of a file :func:`encode_state` wrote; ResultsError in one
    line for anything else (no pickle is ever read: object arrays are refused)."""
    import json

    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as archive:
            members = {name: archive[name] for name in archive.files}
        head = json.loads(bytes(members.pop("header")).decode())
        if not isinstance(head, dict):
            raise ValueError("a header that is not a JSON object")
    except Exception as exc:  # noqa: BLE001 - zipfile, numpy and json raise several kinds
        raise ResultsError(f"{where}: not a readable learner state file ({type(exc).__name__}: {exc})") from None
    if head.get("format") != STATE_FORMAT or head.get("version") != STATE_VERSION:
        raise ResultsError(f"{where}: expected a {STATE_FORMAT} file of version {STATE_VERSION} but found "
                           f"{head.get('format')!r} version {head.get('version')!r}")
    scalars = set(head.get("scalars") or [])
    out = {"learner": {}, "loop": {}}
    for name, array in members.items():
        prefix, _, key = name.partition(":")
        if prefix not in out or array.dtype.kind not in "biuf":
            raise ResultsError(f"{where}: member {name!r} ({array.dtype}): expected learner:/loop: arrays of numbers")
        out[prefix][key] = array.item() if name in scalars else array
    return head, out["learner"], out["loop"]


def _no_in_trial(recipe, learner) -> None:
    if hasattr(learner, "in_trial"):
        raise RecipeError(f"{recipe.path}: [learner] kind = \"{recipe.learner.kind}\" acts inside the trial "
                          "(in_trial: feedback sample by sample), which a measured file cannot do: manual "
                          "iterations need a learner that updates between trials")


def _as_run_recipe(recipe, rerun: bool | None):
    """The recipe as stepped: no simulated disturbance (the machine has its own), no [evaluate] trial
    (another experiment, on another reference, which the FMU would run instead of the machine), rerun
    as asked."""
    recipe = dataclasses.replace(recipe, disturbance=None, evaluate=None)
    if rerun is not None:
        recipe = dataclasses.replace(recipe, log=dataclasses.replace(recipe.log, rerun=rerun))
    return recipe


def _offset(recipe, prepared) -> np.ndarray:
    r = prepared.reference
    return r if recipe.plant.ilc_enters == "reference" else np.zeros_like(r)


def _next_input_files(k: int, t: np.ndarray, names: list[str], values: np.ndarray) -> tuple[bytes, bytes]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from .results import arrow_array    # not pa.array: for a NumPy argument it imports pandas

    columns = {"trial": arrow_array(np.full(len(t), k, dtype=np.int32)), "time": arrow_array(np.asarray(t, float))}
    for c, name in enumerate(names):
        columns[name] = arrow_array(np.asarray(values[:, c], dtype=float))
    sink = pa.BufferOutputStream()
    pq.write_table(pa.table(columns), sink)
    text = io.StringIO()
    text.write(",".join(["trial", "time", *names]) + "\n")
    for n in range(len(t)):
        text.write(",".join([str(k), repr(float(t[n])), *(repr(float(v)) for v in values[n])]) + "\n")
    return sink.getvalue().to_pybytes(), text.getvalue().encode()


def _next_columns(prepared, recipe, u: np.ndarray) -> tuple[list[str], np.ndarray]:
    """The next input's columns: what to apply at each ILC input and, for a system whose ILC signal
    rides on connections, the reference each system input takes (as in ``cosim run``)."""
    names, values = list(prepared.plant.input_names), _offset(recipe, prepared) + u
    feeds = list(getattr(prepared.plant, "reference_names", None) or []) if recipe.plant.ilc_enters == "connection" \
        else []
    if feeds:
        names, values = names + feeds, np.hstack([values, prepared.reference])
    return names, values


def _write_next(folder, k: int, prepared, recipe, u: np.ndarray) -> np.ndarray:
    names, values = _next_columns(prepared, recipe, u)
    parquet, csv = _next_input_files(k, prepared.time, names, values)
    folder.write(NEXT_PARQUET, parquet, save=False)
    folder.write(NEXT_CSV, csv)
    return values


def _drop_next(folder) -> None:
    for name in (NEXT_CSV, NEXT_PARQUET, STATE_FILE):
        if name in folder.listed():
            folder.remove(name)
    folder.save()


_FIRST = ("_e_norm2", "_e_norminf", "_z_norm2", "_z_norminf")   # trial 0's norms, which V2 and Vinf divide by


def _write_state(folder, recipe, learner, k: int, u_next: np.ndarray, first: dict) -> None:
    """The learner's state after trial k, and the loop's (u_{k+1}, trial 0's norms), as STATE_FILE; a
    learner without ``state()`` (a plug-in) gets none, and is replayed."""
    if not hasattr(learner, "state") or not hasattr(learner, "restore"):
        return
    header = {"learner": recipe.learner.kind, "trial": k, "fingerprint": folder.manifest["fingerprint"]}
    loop = {"u": np.asarray(u_next, dtype=float), **{f"first{key}": float(first[key]) for key in _FIRST}}
    folder.write(STATE_FILE, encode_state(header, learner.state(), loop), save=False)


def _stored_state(folder, recipe, prepared, done: int):
    """The loop's state (cosim.loop._State) before trial ``done``, the learner restored from STATE_FILE;
    None when the folder holds none (a run folder of an older cosim: then it is replayed).  The file is
    checked against the manifest's checksum and must be of this run, learner and trial."""
    from .loop import _State

    if STATE_FILE not in folder.listed() or not hasattr(prepared.learner, "restore"):
        return None
    where = str(folder.path / STATE_FILE)
    head, learned, loop = decode_state(folder.verified(STATE_FILE), where)
    hint = f"start it afresh with cosim step --init RECIPE --output {folder.path}"
    for key, value in (("learner", recipe.learner.kind), ("trial", done - 1),
                       ("fingerprint", folder.manifest["fingerprint"])):
        if head.get(key) != value:
            raise ResultsError(f"{where}: holds the state of {key} {head.get(key)!r}, but the run's is {value!r}; "
                               f"{hint}")
    u = loop.get("u")
    if not isinstance(u, np.ndarray) or u.shape != prepared.reference.shape or \
            any(f"first{key}" not in loop for key in _FIRST):
        raise ResultsError(f"{where}: lacks the next input u of shape {prepared.reference.shape} or trial 0's norms; "
                           f"{hint}")
    try:
        prepared.learner.restore(learned)
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        raise ResultsError(f"{where}: not a state of learner {recipe.learner.kind} ({type(exc).__name__}: {exc}); "
                           f"{hint}") from None
    metrics = results_summary(folder).get("metrics")
    if not isinstance(metrics, list) or len(metrics) != done:
        raise ResultsError(f"{folder.path / 'summary.json'}: expected the metrics of {done} trial(s); {hint}")
    first = {key: float(loop[f"first{key}"]) for key in _FIRST}
    signals = _stored_signals(folder, prepared, done) if recipe.log.rerun else []
    return _State(k=done, u=np.array(u, dtype=float), metrics=metrics, first=first, signals=signals)


def _stored_signals(folder, prepared, done: int) -> list[dict]:
    """The recorded trials' signals (as :func:`cosim.results.decode_trial` gives them), for run.rrd,
    which each step writes anew: each file checked against its checksum, read without pq.read_table
    (whose dataset module imports pandas, a second of the step)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from . import results

    out = []
    for k in range(done):
        where = str(folder.path / results.trial_file(k))
        table = pq.ParquetFile(pa.BufferReader(folder.verified(results.trial_file(k)))).read()
        if table.num_rows != len(prepared.time) or "time" not in table.column_names:
            raise ResultsError(f"{where}: expected {len(prepared.time)} samples of trial {k} with a 'time' column")
        channels, outputs = {}, {}
        for name, column in zip(table.column_names, table.columns):
            if name.startswith("out:"):
                outputs[name[4:]] = _floats_or_nan(column)
            elif "[" in name:
                signal, c = name[:-1].split("[")
                channels.setdefault(signal, {})[int(c)] = _floats_or_nan(column)
        trial = {name: np.column_stack([cols[c] for c in sorted(cols)]) for name, cols in channels.items()}
        out.append({**trial, "outputs": outputs, "time": _floats_or_nan(table.column("time"))})
    return out


def _floats_or_nan(column) -> np.ndarray:
    """A column of floats as float64, NaN where null (z not measured)."""
    import pyarrow as pa

    if pa.types.is_null(column.type) or column.null_count == len(column):
        return np.full(len(column), np.nan)
    values = _floats(column)
    if column.null_count:
        values[np.asarray(column.is_null().to_pylist())] = np.nan
    return values


#: a measured trial of 10^6 samples and a few channels as CSV is ~100 MB; a larger file is refused unread
MAX_MEASURED_BYTES = 1 << 30


def measurement_digests(columns: dict[str, np.ndarray], file_sha256: str | None) -> dict[str, str]:
    """What identifies a measurement: the SHA-256 of its file's bytes as the one reader read them
    (None for arrays given in Python) and a digest of its numbers (every column but ``trial`` and
    ``time``, by name, as float64), so that the same numbers saved again, as Parquet instead of CSV
    say, are the same measurement."""
    import hashlib

    numbers = hashlib.sha256()
    for name in sorted(c for c in columns if c not in ("trial", "time")):
        numbers.update(name.encode() + b"\0" + np.ascontiguousarray(columns[name], dtype="<f8").tobytes() + b"\0")
    out = {"numbers": numbers.hexdigest()}
    if file_sha256 is not None:
        out["sha256"] = file_sha256
    return out


def _already_recorded(folder, digests: dict[str, str], where: str) -> None:
    """ResultsError when the manifest records this measurement (its file's bytes or its numbers) as a trial."""
    for trial, seen in sorted((folder.manifest.get("measured") or {}).items(), key=lambda item: int(item[0])):
        same = [key for key in ("sha256", "numbers") if key in digests and isinstance(seen, dict)
                and seen.get(key) == digests[key]]
        if same:
            how = "the same file" if "sha256" in same else "the same numbers"
            raise ResultsError(f"{where}: is already recorded as trial {trial} of {folder.path} ({how}); a trial is "
                               "measured with the input next_input holds now: apply it on the machine and pass "
                               "that measurement")


def _read_input_bytes(path: Path, what: str) -> bytes:
    """The measured file's bytes, through the one reader (hashed and listed in the manifest; a folder
    or a FIFO called what it is and never opened, a file over the cap refused unread)."""
    from . import reader

    return reader.read(path, what, limit=MAX_MEASURED_BYTES, error=ResultsError)


def _describe_arrow_type(kind) -> str:
    import pyarrow as pa

    if pa.types.is_boolean(kind):
        return "booleans (true/false)"
    if pa.types.is_string(kind) or pa.types.is_large_string(kind):
        return "text"
    if pa.types.is_null(kind):
        return "no values (every cell empty)"
    return f"values of type {kind}"


def _parse_measured(data: bytes, suffix: str, where: str) -> dict[str, np.ndarray]:
    """The columns of a measured file's bytes (``suffix`` ``.csv`` or ``.parquet``), each checked to
    be integers or floats without an empty cell, with unique names."""
    import pyarrow as pa

    try:
        if suffix == ".parquet":
            import pyarrow.parquet as pq

            parquet = pq.ParquetFile(pa.BufferReader(data))
            _check_unique(parquet.schema_arrow.names, where)   # before reading: the reader refuses them its own way
            table = parquet.read()
        else:
            import pyarrow.csv as pcsv

            # only an empty cell is missing: "nan", "NA" or "null" are what they say (a NaN, text), never a gap
            table = pcsv.read_csv(io.BytesIO(data), convert_options=pcsv.ConvertOptions(null_values=[""]))
    except ResultsError:
        raise
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several kinds for a bad file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ResultsError(f"{where}: not a readable {suffix[1:].upper()} file: {first}") from None
    names = table.column_names
    _check_unique(names, where)
    if table.num_rows == 0:
        raise ResultsError(f"{where}: the file has columns ({', '.join(names[:6])}) but no rows: expected one row "
                           "per sample of the trial")
    out = {}
    for name, column in zip(names, table.columns):
        if not name and pa.types.is_null(column.type):
            raise ResultsError(f"{where}: an unnamed column with no values (a separator at the end of every line?): "
                               "expected only named columns of numbers")
        if not (pa.types.is_integer(column.type) or pa.types.is_floating(column.type)):
            raise ResultsError(f"{where}: column {name!r} holds {_describe_arrow_type(column.type)}: expected numbers "
                               "(integers or floats), one per row")
        if column.null_count:
            row = next(i for i, v in enumerate(column.is_null().to_pylist()) if v)
            raise ResultsError(f"{where}: column {name!r} has an empty cell at row {row}: expected a number on "
                               "every row")
        out[name] = _floats(column)
    return out


def _floats(column) -> np.ndarray:
    """An Arrow column of integers or floats without nulls as float64, read from its buffer: pyarrow's
    own to_numpy imports pandas, a second of a step's start-up."""
    import pyarrow as pa

    array = column.combine_chunks() if hasattr(column, "combine_chunks") else column
    kind = "f" if pa.types.is_floating(array.type) else "i" if pa.types.is_signed_integer(array.type) else "u"
    values = np.frombuffer(array.buffers()[1], dtype=f"<{kind}{array.type.bit_width // 8}")
    return values[array.offset:array.offset + len(array)].astype(float)


def _check_unique(names, where: str) -> None:
    seen = set()
    for name in names:
        if name in seen:
            raise ResultsError(f"{where}: the column {name!r} appears {list(names).count(name)} times: expected each "
                               "column name once (which of them would be the measurement?)")
        seen.add(name)


def _numbers(name, values, where: str) -> np.ndarray:
    """One column of a mapping source as floats: integers and floats only (booleans and text are
    refused, never converted)."""
    array = np.asarray(values)
    if array.dtype == object:
        items = array.ravel().tolist()
        if all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))
               for v in items):
            array = np.asarray(items, dtype=float).reshape(array.shape)
    if array.dtype.kind not in "iuf":
        found = {"b": "booleans", "U": "text", "S": "bytes", "O": "text or other objects", "M": "dates",
                 "m": "durations", "c": "complex numbers"}.get(array.dtype.kind, f"values of type {array.dtype}")
        raise ResultsError(f"{where}: column {name!r} holds {found}: expected numbers (integers or floats), one "
                           "per row")
    if array.ndim != 1:
        raise ResultsError(f"{where}: column {name!r}: expected one value per row but found shape {array.shape}")
    return array.astype(float)


def read_measured(source, where: str | None = None) -> dict[str, np.ndarray]:
    """A measured trial as {column: float array}: a CSV or Parquet file, or a mapping of arrays
    (a dict, a pandas DataFrame).

    Raises
    ------
    cosim.errors.ResultsError
        One line naming the file and the column: no such file, a folder, a named pipe or a device
        (never opened), larger than :data:`MAX_MEASURED_BYTES`, not a readable CSV/Parquet file, a
        column name given twice, a column of booleans, text or another non-numeric type (never
        converted), an empty cell, a column that is not one value per row.
    """
    if isinstance(source, (str, Path)) or hasattr(source, "__fspath__"):
        from .paths import shorten

        path = Path(source)
        where = where or shorten(str(path), 200)
        suffix = path.suffix.lower()
        if suffix not in (".csv", ".parquet"):
            from .paths import require_file

            require_file(path, "measured file", ResultsError)
            raise ResultsError(f"{where}: expected a measured file ending in .csv or .parquet but found "
                               f"'{suffix or path.name}'")
        data = _read_input_bytes(path, "measured file")
        return _parse_measured(data, suffix, where)
    where = where or "measured"
    if not hasattr(source, "keys"):
        raise ResultsError(f"{where}: expected a CSV or Parquet file, a dict of arrays or a DataFrame but found "
                           f"{type(source).__name__}")
    keys = list(source.keys())
    for name in keys:
        if not isinstance(name, str):
            raise ResultsError(f"{where}: column name {name!r} is a {type(name).__name__}: expected the FMU "
                               "variable's name as a string")
    _check_unique(keys, where)
    return {name: _numbers(name, source[name], where) for name in keys}


def measured_trial(columns: dict[str, np.ndarray], prepared, k: int, where: str, learn_from: str = "measured"):
    """The :class:`cosim.plant.Trial` a measured file describes, after every check (length, channels,
    finite values, trial number, time grid), so that a bad file appends nothing.  The controlled
    outputs z are optional (every one or none) unless the learner learns from them (``learn_from``
    ``"controlled"``); without them the trial's ``controlled`` is NaN."""
    from .errors import did_you_mean
    from .plant import Trial

    plant, t = prepared.plant, prepared.time
    n = len(t)
    learns_from_z = learn_from == "controlled"
    needed = list(dict.fromkeys([*plant.measured_names, *(plant.controlled_names if learns_from_z else [])]))
    known = list(dict.fromkeys([*plant.measured_names, *plant.controlled_names]))
    optional = [name for name in plant.controlled_names if name not in needed]
    for name in needed:
        if name not in columns:
            also = f"; the controlled outputs {', '.join(optional)} are optional" if optional else ""
            what = "the measured and controlled outputs (the learner learns from z)" if learns_from_z else \
                "the measured outputs"
            raise ResultsError(f"{where}: missing the column {name!r}"
                               f"{did_you_mean(name, [c for c in columns if c not in known])}: expected {what} "
                               f"{', '.join(needed)} (FMU variable names){also}")
    given = [name for name in plant.controlled_names if name in columns]
    if given and len(given) < len(plant.controlled_names):
        absent = [name for name in plant.controlled_names if name not in columns]
        raise ResultsError(f"{where}: holds the controlled output(s) {', '.join(given)} but not {', '.join(absent)}: "
                           "expected every controlled output or none (not measured)")
    for name, values in columns.items():
        if len(values) != n:
            raise ResultsError(f"{where}: column {name!r} has {len(values)} rows: expected {n} (one per sample of "
                               f"trial {k}, {t[0]:g} to {t[-1]:g} s)")
    if "trial" in columns:
        found = sorted(set(columns["trial"].tolist()))
        if found != [k]:
            shown = ", ".join(f"{v:g}" for v in found[:3])
            raise ResultsError(f"{where}: column 'trial' holds trial {shown}: expected trial {k}, the run's next "
                               "(the input it was measured with is that of next_input's 'trial')")
    if "time" in columns:
        gap = np.abs(columns["time"] - t)
        if not np.all(gap <= plant.step / 2):
            i = int(np.argmax(~(gap <= plant.step / 2)))
            raise ResultsError(f"{where}: column 'time' reads {columns['time'][i]:g} s at row {i}: expected "
                               f"{t[i]:g} s (the trial's grid, step {plant.step:g} s)")
    kept = [name for name in columns if name not in ("trial", "time")]
    for name in kept:
        bad = np.nonzero(~np.isfinite(columns[name]))[0]
        if len(bad):
            raise ResultsError(f"{where}: column {name!r} is {columns[name][bad[0]]} at row {bad[0]} (t = "
                               f"{t[bad[0]]:g} s): expected finite measurements")
    recorded = [name for name in plant.recorded_names if name in columns] + \
        [name for name in kept if name not in plant.recorded_names]
    outputs = {name: columns[name] for name in recorded}
    # z not measured: NaN inside the loop (judged by no tolerance), recorded as null, never as a number
    controlled = np.column_stack([columns[c] for c in plant.controlled_names]) if given else \
        np.full((n, len(plant.controlled_names)), np.nan)
    return Trial(time=t, inputs=np.empty((n, 0)), measured=np.column_stack([columns[c] for c in plant.measured_names]),
                 controlled=controlled, outputs=outputs)


def z_measured_in(columns: dict, prepared) -> bool:
    """Whether a measured file holds the controlled outputs z (all of them: :func:`measured_trial`
    refuses some without the others)."""
    return all(name in columns for name in prepared.plant.controlled_names)


class _MeasuredPlant:
    """Stands in for the plant in the trial loop: its one trial is the measured one; everything else
    (names, step, label, path for the summary) is the recipe's plant's."""

    def __init__(self, plant, trial):
        self._plant, self._trial = plant, trial

    def __getattr__(self, name):
        return getattr(self._plant, name)

    def run_trial(self, u, t0=0.0, feedback=None):
        return dataclasses.replace(self._trial, inputs=np.asarray(u, dtype=float))


def init(recipe, output: str | Path | None = None, *, trials: int | None = None, rerun: bool | None = None,
         kind: str = "manual", fresh: bool = False) -> Path:
    """Start a manual-iterations run folder for ``recipe`` and write ``u_0`` (see the module docstring).

    Returns the run folder.  ``trials`` (default ``[run] trials``) is the number of trials planned;
    ``kind`` the run kind its manifest records: ``manual`` (cosim step) or ``machine`` (cosim.Session).
    Runs are kept as by ``cosim run``: without ``output`` a folder holding a run gives way to the next
    numbered one; an ``output`` holding a run is refused unless ``fresh`` (measured trials never are
    replaced)."""
    from .folders import check_output_path, claim_run
    from .loop import _FileSink, input_listing, note_inputs, prepare, run_provenance

    if recipe.disturbance is not None:
        warnings.warn(f"cosim: {recipe.path}: [disturbance] is not added to measured trials: the machine's "
                      "measurements hold its own disturbances and noise", stacklevel=2)
    recipe = _as_run_recipe(recipe, rerun)
    planned = trials if trials is not None else recipe.run.trials
    if planned < 1:
        raise RecipeError(f"--trials: expected a whole number >= 1 but was {planned}")
    run_dir = check_output_path(output or recipe.run.output or Path("runs") / recipe.run.name, "output folder")
    started = wallclock.perf_counter()
    prepared = prepare(recipe, trials=planned, output=run_dir)
    try:
        _no_in_trial(recipe, prepared.learner)
        folder = claim_run(run_dir, run_provenance(recipe, prepared), numbered_runs=output is None, fresh=fresh,
                           run_kind=kind)
        run_dir = folder.path
        note_inputs(folder, input_listing(recipe, prepared))
        try:
            u = prepared.learner.initial_input()
            # one step: a kill leaves the folder as claimed (no next input: step refuses it) or ready
            with folder.transaction():
                sink = _FileSink(recipe, prepared, folder, planned, False, None)
                sink.finish([], "waiting", "waiting for measured trial 0 (cosim step)", started, final=True)
                _write_next(folder, 0, prepared, recipe, u)
                folder.manifest["status"] = "waiting"
                folder.manifest["measured"] = {}
        finally:
            folder.release()
    finally:
        prepared.plant.close()
    return run_dir


def step(run_dir: str | Path, measured, *, rerun: bool | None = None, trial: int | None = None) -> dict:
    """Append the measured trial to the manual-iterations run ``run_dir`` and write ``u_{k+1}``.

    ``measured``: a CSV/Parquet path or a mapping of column arrays (see the module docstring).
    ``trial``: the trial number the caller means (refused unless it is the run's next).
    Returns ``{"trial": k, "status": ..., "message": ..., "metrics": row, "next_input": u or None,
    "verdict": ..., "verdict_message": ...}`` (the verdict of the trials so far, cosim.verdict),
    ``u`` the (N, inputs) array to apply next.  A bad file raises before anything is written."""
    from .folders import MEASURED_KINDS, Folder
    from .loop import (PROVENANCE_LABELS, Progress, _check_shape, _FileSink, _replay, _State, _trials,
                       input_listing, note_inputs, prepare, recipe_of_run, run_provenance, trial_metrics)
    from . import results

    run_dir = Path(run_dir)
    where = str(measured) if isinstance(measured, (str, Path)) else "measured"
    started = wallclock.perf_counter()
    folder = Folder.reopen(run_dir, "run")
    try:
        if folder.run_kind == "opcua":
            raise ResultsError(f"{run_dir}: holds trials read from a machine over OPC UA (a recipe's [machine]): "
                               f"continue it with cosim run --resume {run_dir}; cosim step records measurements only "
                               "in a folder started with cosim step --init RECIPE --output RUN_DIR")
        if folder.run_kind not in MEASURED_KINDS:
            raise ResultsError(f"{run_dir}: holds simulated trials (cosim run), not a machine's: continue it with "
                               f"cosim run --resume {run_dir}; cosim step records measurements only in a folder "
                               "started with cosim step --init RECIPE --output RUN_DIR")
        if NEXT_CSV not in folder.listed() and folder.manifest.get("status") not in ("diverged", "converged") and \
                not folder.listed("trials/"):
            raise ResultsError(f"{run_dir}: its first input was never written (cosim step --init was stopped); "
                               f"start it again with cosim step --init RECIPE --output {run_dir}")
        recipe, planned = recipe_of_run(folder)
        recipe = _as_run_recipe(recipe, rerun)
        status = folder.manifest.get("status")
        listed = folder.listed("trials/")
        done = 0
        while results.trial_file(done) in listed:
            done += 1
        if status in ("diverged", "converged"):
            raise ResultsError(f"{run_dir}: the run ended {status} at trial {done - 1}: no further trial to record")
        if done >= planned:
            raise ResultsError(f"{run_dir}: all {planned} planned trials are recorded already")
        if trial is not None and trial != done:
            raise ResultsError(f"{where}: given as trial {trial} but the run's next trial is {done}")
        from . import reader

        with reader.recording() as measured_reads:
            columns = read_measured(measured, where)
        read = [e.sha256 for e in measured_reads.entries.values() if e.role == "measured file"]
        digests = measurement_digests(columns, read[0] if read else None)
        _already_recorded(folder, digests, where)
        prepared = prepare(recipe, trials=planned, output=run_dir)
        try:
            _no_in_trial(recipe, prepared.learner)
            folder.check_provenance(run_provenance(recipe, prepared),
                                    f"start it afresh with cosim step --init RECIPE --output {run_dir}",
                                    PROVENANCE_LABELS)
            measured_k = measured_trial(columns, prepared, done, where, recipe.plant.learn_from)
            z_measured = z_measured_in(columns, prepared)
            note_inputs(folder, input_listing(recipe, prepared) + measured_reads.listing(recipe.base))
            # the learner as it stood after trial done - 1: from its stored state (O(1)), else replayed
            state = (_stored_state(folder, recipe, prepared, done) or _replay(recipe, prepared, folder, planned)) \
                if done else _State(k=0, u=prepared.learner.initial_input(), metrics=[], first=None)
        finally:
            prepared.plant.close()
        folder.remove_unlisted()
        stand_in = dataclasses.replace(prepared, plant=_MeasuredPlant(prepared.plant, measured_k))
        flagged = not z_measured or any("z_measured" in row for row in state.metrics)
        kept = [{**row, "z_measured": row.get("z_measured", True)} if flagged else row for row in state.metrics]
        state = dataclasses.replace(state, metrics=kept)
        z_base = z_measured if state.first is None else bool(np.isfinite(state.first["_z_norm2"]))
        # the trial, its metrics and summary, the measurement's digests, u_{k+1} and the learner's state
        # land as one step: after a kill anywhere, trial k is recorded with u_{k+1} written, or neither
        # (Folder.transaction)
        with folder.transaction():
            sink = _FileSink(recipe, stand_in, folder, planned, False, None, keep=done, kept_rows=kept,
                             z_measured=z_measured, z_base=z_base, flagged=flagged)
            sink.relog(state)
            seen = {}
            result = _trials(recipe, stand_in, done + 1, 0, sink, Progress(1, enabled=False),
                             lambda k, signals: seen.update(signals), started, state)
            if not folder.listed(results.trial_file(done)):
                raise ResultsError(f"{where}: trial {done} was not recorded: {result.message}")
            folder.manifest.setdefault("measured", {})[str(done)] = {**digests, **({} if z_measured else
                                                                                  {"z_measured": False})}
            u_next = None
            if result.status == "completed" and done + 1 < planned:
                with np.errstate(over="ignore", invalid="ignore"):
                    u_next = prepared.learner.update(done, seen["u"], seen["e"],
                                                     stand_in.plant.run_trial(_offset(recipe, prepared) + seen["u"]))
                _check_shape(u_next, prepared.reference, recipe)
                message = f"{done + 1} of {planned} trials recorded; waiting for measured trial {done + 1}"
                applied = _write_next(folder, done + 1, prepared, recipe, u_next)
                first = state.first or trial_metrics(seen["e"], seen["e_z"], None)
                _write_state(folder, recipe, prepared.learner, done, u_next, first)
                folder.manifest["status"] = "waiting"
                summary = results_summary(folder)
                summary.update(status="waiting", message=message)
                folder.write("summary.json", results.encode_summary(summary), save=False)
                status, message = "waiting", message
            else:
                _drop_next(folder)
                status, message, applied = result.status, result.message, None
        row = results.judged_row(result.metrics[-1], z_measured, z_base, flagged)
        return {"trial": done, "status": status, "message": message, "metrics": row, "next_input": applied,
                "verdict": result.verdict.verdict if result.verdict is not None else None,
                "verdict_message": result.verdict.message if result.verdict is not None else None}
    finally:
        folder.release()


def exit_code(out: dict) -> int:
    """What ``cosim step`` exits with after recording trial ``out["trial"]`` (:func:`step`'s answer): 3 for
    a diverged run, 5 when the run's last planned trial is in and its learning is not converging
    (cosim.verdict), else 0 (a run still waiting for trials is judged when it ends)."""
    from .loop import exit_code_of

    if out["status"] == "waiting":
        return 0
    return exit_code_of(out["status"], out.get("verdict"))


def results_summary(folder) -> dict:
    import json

    return json.loads(folder.verified("summary.json"))
