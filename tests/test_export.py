"""cosim export (issue #28): a real two_mass run out as CSV, MATLAB and Parquet, read back with
pandas, scipy.io.loadmat and pyarrow and compared with the run's own trial files bit for bit; every
column named by its FMU variable with the unit the FMU's modelDescription declares (read here with
fmpy, not with cosim)."""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from scipy.io import loadmat

import cosim
from cosim import results
from hostile import ROOT, TreeGuard, assert_ok, assert_refused, cli

TRIALS = 3
#: pandas 3 reads a float's shortest repr back exactly by default; pandas 2 needs to be asked
EXACT = {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}
#: the run's columns -> what export calls them (the FMU's variables of two_mass, by role)
NAMES = {"trial": "trial", "sample": "sample", "time": "time", "r[0]": "r:motor_angle", "u[0]": "u:r",
         "y[0]": "y:motor_angle", "z[0]": "z:arm_angle", "e[0]": "e:motor_angle", "z_d[0]": "z_d:arm_angle",
         "e_z[0]": "e_z:arm_angle", "out:motor_angle": "motor_angle", "out:arm_angle": "arm_angle",
         "out:arm_acceleration": "arm_acceleration", "out:motor_torque": "motor_torque"}
#: each exported column's FMU variable (None: a bookkeeping column)
VARIABLE = {"trial": None, "sample": None, "time": None, "r[0]": "motor_angle", "u[0]": "r", "y[0]": "motor_angle",
            "z[0]": "arm_angle", "e[0]": "motor_angle", "z_d[0]": "arm_angle", "e_z[0]": "arm_angle",
            "out:motor_angle": "motor_angle", "out:arm_angle": "arm_angle",
            "out:arm_acceleration": "arm_acceleration", "out:motor_torque": "motor_torque"}


def _recipe(trials: int) -> dict:
    raw = tomllib.loads((ROOT / "recipes" / "two_mass_heuristic.toml").read_text())
    raw["run"]["trials"] = trials
    return raw


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export") / "two_mass"
    cosim.run(_recipe(TRIALS), output=out, rerun=False)
    return out


@pytest.fixture(scope="module")
def fmu_units(run_dir) -> dict:
    """Unit per variable, from the FMU's own modelDescription.xml (fmpy's reader, not cosim's)."""
    from fmpy import read_model_description

    md = read_model_description(json.loads((run_dir / "summary.json").read_text())["plant"]["fmu"])
    units = {}
    for v in md.modelVariables:
        unit = v.unit or (v.declaredType.unit if v.declaredType is not None else None)
        units[v.name] = unit
    return units


def _unit(column: str, units: dict) -> str | None:
    if column == "time":
        return "s"
    return units.get(VARIABLE[column]) if VARIABLE[column] else None


def _flat(value, key=""):
    if isinstance(value, dict) and value:
        return {k2: v2 for k, v in value.items() for k2, v2 in _flat(v, f"{key}.{k}" if key else k).items()}
    return {key: value}


def _text(value):
    """A MATLAB char array as loadmat gives it: '' comes back as an empty array."""
    return "" if isinstance(value, np.ndarray) and value.size == 0 else value


def _trial(run_dir: Path, k: int):
    return pq.read_table(run_dir / results.trial_file(k))


def test_the_run_s_own_trial_files_carry_names_and_units(run_dir, fmu_units):
    schema = pq.read_schema(run_dir / results.trial_file(1))
    described = results.column_descriptions(schema)
    assert set(described) == set(NAMES) - {"trial", "sample"}
    for column, meta in described.items():
        expected_unit = _unit(column, fmu_units)
        assert meta.get("unit") == expected_unit, column
        assert meta["variable"] == (VARIABLE[column] or "time"), column
    assert described["y[0]"] == {"variable": "motor_angle", "unit": "rad", "signal": "measured output y"}
    assert described["out:motor_torque"] == {"variable": "motor_torque", "unit": "N.m", "signal": "FMU output"}
    # the readers that rely on the column names still read it
    assert cosim.Run(run_dir).trial(1).columns.tolist() == list(NAMES)
    assert cosim.Run(run_dir).arrays(1)["y"].shape == (2001, 1)


def test_csv_round_trips_bit_for_bit_with_units_in_the_header(run_dir, fmu_units, tmp_path):
    out = tmp_path / "csv"
    outcome = cli(["export", str(run_dir), "--format", "csv", "--output", str(out)])
    assert_ok(outcome)
    assert outcome.err == ""
    assert outcome.out == f"{run_dir}: {TRIALS + 2} csv file(s) in {out}\n"
    for k in range(TRIALS):
        trial = _trial(run_dir, k)
        frame = pd.read_csv(out / "trials" / f"trial_{k:05d}.csv", **EXACT)
        header = [NAMES[c] + (f" [{u}]" if (u := _unit(c, fmu_units)) else "") for c in trial.column_names]
        assert frame.columns.tolist() == header
        assert "motor_angle [rad]" in header and "y:motor_angle [rad]" in header
        for column, label in zip(trial.column_names, header):
            expected = trial.column(column).to_numpy()
            got = frame[label].to_numpy()
            assert got.dtype == (np.float64 if expected.dtype == np.float64 else np.int64), label
            assert np.array_equal(got, expected), label          # bit for bit, not to a tolerance
    metrics = pd.read_csv(out / "metrics.csv", **EXACT)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert metrics.to_dict("records") == summary["metrics"]
    rows = pd.read_csv(out / "summary.csv", keep_default_na=False)
    assert rows.values.tolist()[:4] == [["run", "two_mass"], ["status", "completed"],
                                        ["message", f"{TRIALS} trials completed"], ["trials", str(TRIALS)]]
    verdict = summary.get("verdict")
    if isinstance(verdict, dict):       # flattened, a row per key
        assert rows["key"].tolist()[4:] == [f"verdict.{k}" for k in _flat(verdict)]
    else:
        assert rows.values.tolist()[4:] == [["verdict", "" if verdict is None else str(verdict)]]


def test_mat_holds_a_struct_with_units_as_fields(run_dir, fmu_units, tmp_path):
    out = tmp_path / "mat"
    assert_ok(cli(["export", str(run_dir), "--format", "mat", "--output", str(out)]))
    run = loadmat(out / "two_mass.mat", simplify_cells=True)["run"]
    assert run["name"] == "two_mass" and run["status"] == "completed"
    fields = ["trial", "sample", "time", "r_motor_angle", "u_r", "y_motor_angle", "z_arm_angle", "e_motor_angle",
              "z_d_arm_angle", "e_z_arm_angle", "motor_angle", "arm_angle", "arm_acceleration", "motor_torque"]
    columns = dict(zip(fields, NAMES))
    assert list(run["units"]) == fields
    for field, column in columns.items():
        assert _text(run["units"][field]) == (_unit(column, fmu_units) or ""), field
        assert run["variables"][field] == NAMES[column]
    assert len(run["trials"]) == TRIALS
    for k in range(TRIALS):
        trial = _trial(run_dir, k)
        for field, column in columns.items():
            assert np.array_equal(np.atleast_1d(run["trials"][k][field]), trial.column(column).to_numpy()), field
    summary = json.loads((run_dir / "summary.json").read_text())
    for key in ("e_rms", "z_rms", "e_V2"):
        assert np.array_equal(run["metrics"][key], [m[key] for m in summary["metrics"]])
    verdict = summary.get("verdict")
    if verdict is None:
        assert _text(run["verdict"]) == ""
    elif isinstance(verdict, str):
        assert run["verdict"] == verdict
    else:
        assert isinstance(run["verdict"], dict)


def test_parquet_names_and_units_in_the_field_metadata(run_dir, fmu_units, tmp_path):
    out = tmp_path / "pq"
    assert_ok(cli(["export", str(run_dir), "--format", "parquet", "--output", str(out)]))
    for k in range(TRIALS):
        trial = _trial(run_dir, k)
        exported = pq.read_table(out / "trials" / f"trial_{k:05d}.parquet")
        assert exported.column_names == [NAMES[c] for c in trial.column_names]
        for column in trial.column_names:
            field = exported.schema.field(NAMES[column])
            meta = {a.decode(): b.decode() for a, b in (field.metadata or {}).items()}
            assert meta.get("unit") == _unit(column, fmu_units)
            assert meta["column"] == column
            assert exported.column(NAMES[column]).equals(trial.column(column))
    metrics = pq.read_table(out / "metrics.parquet")
    summary = json.loads((run_dir / "summary.json").read_text())
    assert metrics.to_pylist() == summary["metrics"]
    assert json.loads(metrics.schema.metadata[b"verdict"]) == summary.get("verdict")
    assert json.loads(metrics.schema.metadata[b"status"]) == "completed"


def test_an_old_run_without_metadata_exports_with_a_note(tmp_path, monkeypatch):
    """A run folder as a cosim before #28 wrote it (no field metadata) still exports: named from its
    summary.json, without units, and says so."""
    monkeypatch.setattr(results.ColumnNames, "from_plant", classmethod(lambda cls, plant, learn_from="measured": None))
    old = tmp_path / "old"
    cosim.run(_recipe(2), output=old, rerun=False)
    monkeypatch.undo()
    assert results.column_descriptions(pq.read_schema(old / results.trial_file(0))) == {}
    outcome = cli(["export", str(old), "--format", "csv", "--output", str(tmp_path / "csv")])
    assert_ok(outcome)
    assert outcome.err == (f"cosim: note: {old}: its trial files carry no FMU names or units (written by an older "
                           "cosim): the columns are named from its summary.json, without units\n")
    frame = pd.read_csv(tmp_path / "csv" / "trials" / "trial_00001.csv", **EXACT)
    assert frame.columns.tolist() == [NAMES[c] if c != "time" else "time [s]" for c in NAMES]
    assert np.array_equal(frame["y:motor_angle"].to_numpy(), _trial(old, 1).column("y[0]").to_numpy())


def test_a_changed_or_missing_trial_file_is_one_line_and_nothing_is_written(run_dir, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    target = copy / results.trial_file(1)
    data = bytearray(target.read_bytes())
    data[len(data) // 2] ^= 0x01
    target.write_bytes(bytes(data))
    for fmt in ("csv", "mat"):      # csv: checked before trial 0 is written, though it is written trial by trial
        with TreeGuard(tmp_path) as guard:
            outcome = cli(["export", str(copy), "--format", fmt, "--output", str(tmp_path / "out")])
        assert_refused(outcome, 2, r"trial_00001\.parquet: its contents changed since cosim wrote it")
        assert not (tmp_path / "out").exists()
        assert guard.changes() == []
    target.unlink()
    assert_refused(cli(["export", str(copy), "--format", "csv", "--output", str(tmp_path / "out")]), 2,
                   r"trial_00001\.parquet: missing, but cosim-manifest\.json lists it")
    (copy / "summary.json").write_text("{}")
    assert_refused(cli(["compare", str(copy), str(run_dir), "--output", str(tmp_path / "cmp")]), 2,
                   r"summary\.json: its contents changed since cosim wrote it")


def test_an_output_file_cosim_did_not_write_is_never_replaced(run_dir, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.csv").write_text("mine\n")
    assert_refused(cli(["export", str(run_dir), "--format", "csv", "--output", str(out)]), 2,
                   r"metrics\.csv: exists and cosim did not write it")
    assert (out / "metrics.csv").read_text() == "mine\n"
    (out / "metrics.csv").unlink()
    assert_ok(cli(["export", str(run_dir), "--format", "csv", "--output", str(out)]))
    assert_ok(cli(["export", str(run_dir), "--format", "csv", "--output", str(out)]))     # its own: replaced
    assert sorted(json.loads((out / "cosim-outputs.json").read_text())["files"]) == [
        "metrics.csv", "summary.csv", *(f"trials/trial_{k:05d}.csv" for k in range(TRIALS))]
    # never into a run folder, nor inside one: what is there is what its manifest lists
    for inside in (run_dir, run_dir / "exported"):
        assert_refused(cli(["export", str(run_dir), "--format", "csv", "--output", str(inside)]), 2,
                       "a cosim run or sweep folder")
    assert not (run_dir / "exported").exists() and not (run_dir / "metrics.csv").exists()
    # an output folder that is a link is refused, and nothing is written through it
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "elsewhere")
    assert_refused(cli(["export", str(run_dir), "--format", "mat", "--output", str(tmp_path / "link")]), 2,
                   "is a symbolic link")
    assert list((tmp_path / "elsewhere").iterdir()) == []
    # the Python API writes the same
    exported = cosim.export(cosim.Run(run_dir), "parquet", output=tmp_path / "api")
    assert [p.name for p in exported.files] == [f"trial_{k:05d}.parquet" for k in range(TRIALS)] + ["metrics.parquet"]
    assert exported.note is None
