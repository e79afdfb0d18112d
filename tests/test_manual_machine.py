"""Manual iterations on what a machine measures: files that hold the measured outputs y only (the
controlled outputs z where the machine has them), with the bundled FMU as the machine; the learner's
stored state, checked like every other file, and replay where a folder has none."""

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import cosim
from cosim import manual
from cosim.cli import main

RECIPES = Path(__file__).resolve().parent.parent / "recipes"
TRIALS = 3
Z_GIVEN = (False, True, False)      # the machine measured z in trial 1 only


def measure(run_dir: Path, plant, out: Path, with_z: bool) -> None:
    """The operator: apply next_input on the machine, save what it measures (y, and z if asked)."""
    table = pq.read_table(run_dir / "next_input.parquet").to_pydict()
    trial = plant.run_trial(np.column_stack([np.asarray(table[name], float) for name in plant.input_names]))
    names = [*plant.measured_names, *(plant.controlled_names if with_z else [])]
    pq.write_table(pa.table({"trial": table["trial"], "time": table["time"],
                             **{name: trial.outputs[name] for name in names}}), out)


@pytest.fixture(scope="module")
def stepped(tmp_path_factory):
    """two_mass_heuristic stepped through y-only files (z in trial 1 only) and the same recipe run."""
    root = tmp_path_factory.mktemp("machine")
    recipe = str(RECIPES / "two_mass_heuristic.toml")
    run_dir, lines = root / "manual", []
    assert main(["step", "--init", recipe, "--output", str(run_dir), "--trials", str(TRIALS), "--no-rerun"]) == 0
    with cosim.open_plant("two_mass", inputs=["r"], measured=["motor_angle"], controlled=["arm_angle"]) as plant:
        for k in range(TRIALS):
            measure(run_dir, plant, root / f"m{k}.parquet", Z_GIVEN[k])
            if k == 2:     # the folder as it stood before trial 2, to step again without its stored state
                shutil.copytree(run_dir, root / "before_2", symlinks=True)
            lines.append(manual.step(run_dir, root / f"m{k}.parquet"))
    assert main(["run", recipe, "--trials", str(TRIALS), "--output", str(root / "run"), "--no-rerun", "-q"]) == 0
    return root, run_dir, root / "run", lines


def signals(run_dir: Path, k: int) -> dict:
    return pq.read_table(run_dir / f"trials/trial_{k:05d}.parquet").to_pydict()


def test_y_only_files_give_the_inputs_of_cosim_run(stepped):
    root, run_dir, run, _ = stepped
    for k in range(TRIALS):
        got, want = signals(run_dir, k), signals(run, k)
        np.testing.assert_allclose(got["u[0]"], want["u[0]"], rtol=0, atol=1e-12)    # learning uses y only
        assert got["y[0]"] == want["y[0]"] and got["e[0]"] == want["e[0]"]
        if Z_GIVEN[k]:
            assert got["z[0]"] == want["z[0]"] and got["e_z[0]"] == want["e_z[0]"]
        else:     # not measured: null, never a number
            assert set(got["z[0]"]) == {None} and set(got["e_z[0]"]) == {None}
            assert "out:arm_angle" not in got


def test_z_metrics_where_measured_and_not_measured_elsewhere(stepped):
    root, run_dir, run, lines = stepped
    mine = json.loads((run_dir / "summary.json").read_text())["metrics"]
    theirs = json.loads((run / "summary.json").read_text())["metrics"]
    parquet = pq.read_table(run_dir / "metrics.parquet").to_pylist()
    assert parquet == mine
    for k, (row, want) in enumerate(zip(mine, theirs)):
        assert row["z_measured"] is Z_GIVEN[k]
        for key, value in want.items():
            if key.startswith("e_") or key == "trial":
                assert row[key] == value, (k, key)
            elif not Z_GIVEN[k]:
                assert row[key] is None, (k, key)
            elif key in ("z_V2", "z_Vinf"):    # normalized by trial 0's z, which was not measured
                assert row[key] is None, (k, key)
            else:
                assert row[key] == value, (k, key)
        assert lines[k]["metrics"] == row
    assert "non_finite" not in json.loads((run_dir / "summary.json").read_text())


def test_without_its_stored_state_a_folder_is_replayed_to_the_same_next_input(stepped, tmp_path, monkeypatch,
                                                                              capsys):
    import cosim.loop

    root, run_dir, _, _ = stepped
    replay = cosim.loop._replay
    for name, drop in (("stored", False), ("replayed", True)):
        work = tmp_path / name
        shutil.copytree(root / "before_2", work, symlinks=True)
        # with its state stored, a step reads no earlier trial: replaying is an error there
        monkeypatch.setattr(cosim.loop, "_replay", replay if drop else None)
        if drop:     # a folder of a cosim that stored no state
            manifest = json.loads((work / "cosim-manifest.json").read_text())
            del manifest["files"][manual.STATE_FILE]
            (work / "cosim-manifest.json").write_text(json.dumps(manifest))
            (work / manual.STATE_FILE).unlink()
        if drop:
            assert manual.step(work, root / "m2.parquet")["status"] == "completed"
        else:     # the command, and its line
            capsys.readouterr()
            assert main(["step", str(work), "--measured", str(root / "m2.parquet")]) == 0
            line = capsys.readouterr().out.strip()
            assert line.startswith("trial 2: learning RMS ") and ", controlled RMS not measured; completed: " in line
        for k in range(TRIALS):
            assert signals(work, k) == signals(run_dir, k), (name, k)
        assert (work / "metrics.parquet").read_bytes() == (run_dir / "metrics.parquet").read_bytes(), name
        assert not (work / manual.STATE_FILE).exists()      # the run is done: no state to carry on


def test_the_state_file_holds_the_next_input_in_a_documented_format(stepped):
    root, _, _, _ = stepped
    before = root / "before_2"
    header, learned, loop = manual.decode_state((before / manual.STATE_FILE).read_bytes(), "state")
    manifest = json.loads((before / "cosim-manifest.json").read_text())
    assert header == {"format": manual.STATE_FORMAT, "version": manual.STATE_VERSION, "learner": "heuristic",
                      "trial": 1, "fingerprint": manifest["fingerprint"], "scalars": sorted(
                          f"loop:first{key}" for key in ("_e_norm2", "_e_norminf", "_z_norm2", "_z_norminf"))}
    assert learned == {}                      # heuristic ILC carries nothing but u between trials
    u = pq.read_table(before / "next_input.parquet").to_pydict()
    r = pq.read_table(before / "trials/trial_00000.parquet").to_pydict()["r[0]"]
    np.testing.assert_array_equal(loop["u"][:, 0] + np.asarray(r), u["r"])
    assert np.isnan(loop["first_z_norm2"])    # trial 0's z was not measured
    with np.load(before / manual.STATE_FILE, allow_pickle=False) as archive:    # plain .npz, no pickle
        assert set(archive.files) == {"header", "loop:u", *(f"loop:first{key}" for key in
                                                           ("_e_norm2", "_e_norminf", "_z_norm2", "_z_norminf"))}


@pytest.mark.parametrize("damage", ["byte", "other_trial"])
def test_a_tampered_state_file_is_refused_in_one_line(stepped, damage, tmp_path):
    import hashlib
    import re

    from hostile import TreeGuard, assert_refused, cli

    root, _, _, _ = stepped
    work = tmp_path / "work"
    shutil.copytree(root / "before_2", work, symlinks=True)
    path = work / manual.STATE_FILE
    if damage == "byte":
        data = bytearray(path.read_bytes())
        data[-40] ^= 1
        path.write_bytes(bytes(data))
        expected = f"{path}: its contents changed since cosim wrote it (checksum mismatch)"
    else:     # a well-formed state of trial 0, its checksum entered in the manifest too
        header, learned, loop = manual.decode_state(path.read_bytes(), "state")
        data = manual.encode_state({"learner": header["learner"], "fingerprint": header["fingerprint"], "trial": 0},
                                   learned, loop)
        path.write_bytes(data)
        manifest = json.loads((work / "cosim-manifest.json").read_text())
        manifest["files"][manual.STATE_FILE] = hashlib.sha256(data).hexdigest()
        (work / "cosim-manifest.json").write_text(json.dumps(manifest))
        expected = f"{path}: holds the state of trial 0, but the run's is 1"
    with TreeGuard(work) as guard:
        assert_refused(cli(["step", str(work), "--measured", str(root / "m2.parquet")], cwd=tmp_path), 2,
                       re.escape(expected))
    guard.assert_untouched()


def test_a_file_with_z_but_without_y_is_refused(stepped):
    root, _, _, _ = stepped
    from cosim.loop import prepare

    prepared = prepare(cosim.load_recipe(RECIPES / "two_mass_heuristic.toml"))
    try:
        columns = manual.read_measured(root / "m1.parquet")
        assert manual.z_measured_in(columns, prepared)
        del columns["motor_angle"]
        with pytest.raises(cosim.errors.ResultsError) as refused:
            manual.measured_trial(columns, prepared, 1, "m1.parquet")
        assert str(refused.value) == ("m1.parquet: missing the column 'motor_angle': expected the measured outputs "
                                      "motor_angle (FMU variable names); the controlled outputs arm_angle are optional")
    finally:
        prepared.plant.close()


def test_the_recording_shows_a_gap_where_z_was_not_measured(stepped, tmp_path):
    from rerun.chunk import RrdReader

    root, run_dir, _, _ = stepped
    work = tmp_path / "rrd"
    shutil.copytree(root / "before_2", work, symlinks=True)
    manual.step(work, root / "m2.parquet", rerun=True)    # trials 0 and 1 logged again from their files
    chunks = RrdReader(work / "run.rrd").stream().to_chunks()
    batches = [c.to_record_batch() for c in chunks if not c.is_static and c.entity_path == "/metrics"]
    static = [c.to_record_batch() for c in chunks if c.is_static and c.entity_path == "/metrics"]
    names = pa.Table.from_batches(static).column("SeriesLines:names").to_pylist()[-1]
    logged = np.array(pa.Table.from_batches(batches).sort_by("iteration").column("Scalars:scalars").to_pylist())
    rows = json.loads((run_dir / "summary.json").read_text())["metrics"]
    assert logged.shape[0] == TRIALS
    np.testing.assert_array_equal(logged[:, names.index("e_rms")], [row["e_rms"] for row in rows])
    z = logged[:, names.index("z_rms")]
    assert np.isnan(z[0]) and np.isnan(z[2]) and z[1] == rows[1]["z_rms"]


def test_a_recipe_with_an_evaluate_trial_is_stepped_without_it(tmp_path):
    """[evaluate] is another experiment on another reference: cosim step runs none (the FMU would stand
    in for the machine there), and records the measured trials as ever."""
    text = (RECIPES / "two_mass_heuristic.toml").read_text() + (
        '\n[evaluate]\nduration = 1.0\nkind = "point_to_point"\npositions = [0.0, 0.5, 0.0]\nstart = 0.1\n'
        'move_time = 0.3\ndwell = 0.2\n')
    path = tmp_path / "evaluate.toml"
    path.write_text(text)
    work = tmp_path / "evaluate"
    manual.init(cosim.load_recipe(path), work, trials=2, rerun=False)
    with cosim.open_plant("two_mass", inputs=["r"], measured=["motor_angle"], controlled=["arm_angle"]) as plant:
        measure(work, plant, tmp_path / "m0.parquet", with_z=False)
    out = manual.step(work, tmp_path / "m0.parquet")
    assert out["status"] == "waiting" and out["next_input"] is not None
    assert "evaluation" not in json.loads((work / "summary.json").read_text())
