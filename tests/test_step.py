"""Manual iterations (cosim step, cosim.Session): a bundled FMU driven through the files only, as a
machine would be, gives bit for bit what `cosim run` gives; a bad measured file appends nothing."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pcsv
import pyarrow.parquet as pq
import pytest

import cosim
from cosim.cli import main

RECIPES = Path(__file__).resolve().parent.parent / "recipes"

def machine_trial(run_dir: Path, plant, out: Path, fmt: str) -> None:
    """What the operator of a machine does: read next_input, run the trial, write what was measured."""
    if fmt == "csv":
        table = pcsv.read_csv(run_dir / "next_input.csv").to_pydict()
    else:
        table = pq.read_table(run_dir / "next_input.parquet").to_pydict()
    u = np.column_stack([np.asarray(table[name], dtype=float) for name in plant.input_names])
    trial = plant.run_trial(u)
    columns = {"trial": table["trial"], "time": table["time"], **trial.outputs}
    if fmt == "csv":
        lines = [",".join(columns)] + [",".join(repr(float(columns[c][n])) if c != "trial" else str(columns[c][n])
                                                for c in columns) for n in range(len(u))]
        out.write_text("\n".join(lines) + "\n")
    else:
        pq.write_table(pa.table(columns), out)


def same_files(a: Path, b: Path, trials: int) -> None:
    for k in range(trials):
        name = f"trials/trial_{k:05d}.parquet"
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert (a / "metrics.parquet").read_bytes() == (b / "metrics.parquet").read_bytes()
    sa, sb = (json.loads((p / "summary.json").read_text()) for p in (a, b))
    for key in ("status", "message", "metrics", "plant", "learner", "samples", "trials_planned", "trials_done"):
        assert sa[key] == sb[key], key


@pytest.mark.parametrize("name, plant_kwargs, fmt, TRIALS", [
    ("two_mass_heuristic", dict(plant="two_mass", inputs=["r"], measured=["motor_angle"], controlled=["arm_angle"]),
     "parquet", 3),
    # 2 trials: each step builds the lifted N = 2000 NOILC learner again (some 8 s here)
    pytest.param("gantry_noilc", dict(plant="gantry"), "csv", 2, marks=pytest.mark.slow),   # 18 s; MIMO steps:
    # tests/test_system_connection.py's manual iterations, and test_manual_machine's y-only files
])
def test_files_only_manual_iterations_equal_cosim_run(name, plant_kwargs, fmt, TRIALS, tmp_path, capsys):
    recipe = str(RECIPES / f"{name}.toml")
    manual = tmp_path / "manual"
    assert main(["step", "--init", recipe, "--output", str(manual), "--trials", str(TRIALS), "--no-rerun"]) == 0
    with cosim.open_plant(**plant_kwargs) as plant:
        for k in range(TRIALS):
            assert "next_input.csv" in {p.name for p in manual.iterdir()}
            machine_trial(manual, plant, tmp_path / f"measured_{k}.{fmt}", fmt)
            assert main(["step", str(manual), "--measured", str(tmp_path / f"measured_{k}.{fmt}")]) == 0
    assert not (manual / "next_input.csv").exists()      # the planned trials are done
    assert main(["run", recipe, "--trials", str(TRIALS), "--output", str(tmp_path / "run"), "--no-rerun", "-q"]) == 0
    same_files(manual, tmp_path / "run", TRIALS)
    assert main(["step", str(manual), "--measured", str(tmp_path / f"measured_0.{fmt}")]) == 2
    assert capsys.readouterr().err.splitlines()[-1] == \
        f"cosim: error: {manual}: all {TRIALS} planned trials are recorded already"


@pytest.fixture(scope="module")
def one_trial_in(tmp_path_factory):
    """A two_mass manual run with trial 0 recorded, and a good measured file for trial 1."""
    root = tmp_path_factory.mktemp("step")
    run_dir = root / "run"
    assert main(["step", "--init", str(RECIPES / "two_mass_heuristic.toml"), "--output", str(run_dir),
                 "--trials", "4", "--no-rerun"]) == 0
    with cosim.open_plant("two_mass", inputs=["r"], measured=["motor_angle"], controlled=["arm_angle"]) as plant:
        machine_trial(run_dir, plant, root / "m0.parquet", "parquet")
        assert main(["step", str(run_dir), "--measured", str(root / "m0.parquet")]) == 0
        machine_trial(run_dir, plant, root / "m1.parquet", "parquet")
    return run_dir, pq.read_table(root / "m1.parquet").to_pydict()


def _state(run_dir: Path) -> dict:
    return {p.relative_to(run_dir).as_posix(): p.read_bytes() for p in run_dir.rglob("*") if p.is_file()
            and p.name != ".cosim.lock"}


@pytest.mark.parametrize("damage, message", [
    (lambda t: {k: v[:-1] for k, v in t.items()}, "column 'trial' has 2000 rows: expected 2001 (one per sample of "
     "trial 1, 0 to 2 s)"),
    (lambda t: {k: v for k, v in t.items() if k != "motor_angle"}, "missing the column 'motor_angle' (did you mean "
     "'motor_torque'?): expected the measured outputs motor_angle (FMU variable names); the controlled outputs "
     "arm_angle are optional"),
    (lambda t: {**t, "motor_angle": t["motor_angle"][:7] + [float("nan")] + t["motor_angle"][8:]},
     "column 'motor_angle' is nan at row 7 (t = 0.007 s): expected finite measurements"),
    (lambda t: {**t, "trial": [0] * len(t["trial"])}, "column 'trial' holds trial 0: expected trial 1, the run's "
     "next (the input it was measured with is that of next_input's 'trial')"),
    (lambda t: {**t, "time": [x + 0.01 for x in t["time"]]}, "column 'time' reads 0.01 s at row 0: expected 0 s "
     "(the trial's grid, step 0.001 s)"),
], ids=["length", "channel", "nan", "trial", "time"])
def test_a_bad_measured_file_gets_one_line_and_nothing_is_appended(one_trial_in, damage, message, tmp_path):
    run_dir, good = one_trial_in
    bad = tmp_path / "bad.parquet"
    pq.write_table(pa.table(damage(good)), bad)
    before = _state(run_dir)
    result = subprocess.run([sys.executable, "-m", "cosim", "step", str(run_dir), "--measured", str(bad)],
                            capture_output=True, text=True)
    assert result.returncode == 2
    assert result.stderr == f"cosim: error: {bad}: {message}\n"
    assert _state(run_dir) == before


def test_step_refuses_an_in_trial_learner_and_a_wrong_trial_number(one_trial_in, tmp_path, capsys):
    recipe = RECIPES / "gantry_fnoilc.toml"
    assert main(["step", "--init", str(recipe), "--output", str(tmp_path / "f"), "--trials", "2"]) == 2
    assert capsys.readouterr().err == (
        f"cosim: error: {recipe}: [learner] kind = \"fnoilc\" acts inside the trial (in_trial: feedback sample by "
        "sample), which a measured file cannot do: manual iterations need a learner that updates between trials\n")
    assert not (tmp_path / "f" / "cosim-manifest.json").exists()
    run_dir, _ = one_trial_in
    before = _state(run_dir)
    assert main(["step", str(run_dir), "--measured", "whatever.csv", "--trial", "3"]) == 2
    assert capsys.readouterr().err == "cosim: error: whatever.csv: given as trial 3 but the run's next trial is 1\n"
    assert _state(run_dir) == before


def test_session_drives_the_learner_from_python(tmp_path):
    recipe = RECIPES / "norrlof_example1.toml"
    session = cosim.Session(recipe, tmp_path / "session", trials=3, rerun=False)
    spec = cosim.load_recipe(recipe).plant
    with cosim.open_plant(spec.fmu if not spec.fmu.endswith(".fmu") else str(RECIPES / spec.fmu),
                          inputs=spec.ilc_input, measured=spec.measured, controlled=spec.controlled,
                          parameters=spec.parameters, step=spec.step) as plant:
        for k in range(3):
            assert session.trial == k
            u = session.next_input()
            assert u.shape == (len(session.time), len(session.input_names))
            out = session.record(plant.run_trial(u).outputs)
            assert out["trial"] == k
            assert (out["next_input"] is None) == (k == 2)
    reference = cosim.run(recipe, trials=3, output=tmp_path / "run", rerun=False)
    same_files(tmp_path / "session", reference.output, 3)
    assert session.run().metrics.equals(reference.metrics)


def test_a_stepped_run_is_logged_to_run_rrd_like_a_simulated_one(tmp_path):
    from rerun.chunk import RrdReader

    recipe = RECIPES / "norrlof_example1.toml"
    session = cosim.Session(recipe, tmp_path / "session", trials=2)
    with cosim.open_plant("lti") as plant:
        for _ in range(2):
            session.record(plant.run_trial(session.next_input()).outputs)
    chunks = RrdReader(tmp_path / "session" / "run.rrd").stream().to_chunks()
    batches = [c.to_record_batch() for c in chunks if not c.is_static and c.entity_path == "/metrics"]
    static = [c.to_record_batch() for c in chunks if c.is_static and c.entity_path == "/metrics"]
    names = pa.Table.from_batches(static).column("SeriesLines:names").to_pylist()[-1]
    logged = np.array(pa.Table.from_batches(batches).sort_by("iteration").column("Scalars:scalars").to_pylist())
    metrics = session.run().metrics
    assert logged.shape[0] == 2       # trial 0, logged again by the second step's replay, only once
    np.testing.assert_array_equal(logged[:, names.index("e_rms")], metrics["e_rms"])
