"""The hostile-input corpus, results part: run folders that escape, belong to the user or to another
process; result files corrupted, truncated, swapped or stale; sweeps reused after their recipe
changed; a full disk.  Each case asserts the exit code, one clean line on stderr, nothing touched
outside the run folders, and the completed trials intact (tests/hostile.py)."""

from __future__ import annotations

import errno
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from cosim.errors import ResultsError
from cosim.folders import LOCK, MANIFEST, Folder
from hostile import (SMALL_RECIPE, Outcome, TreeGuard, assert_ok, assert_refused, assert_trials_intact, cli, cosim_process,
                     write_recipe)

RECIPES = Path(__file__).resolve().parent.parent / "recipes"


def small(folder: Path, trials: int = 4, extra: str = "", name: str = "recipe.toml", **replace) -> Path:
    text = SMALL_RECIPE.format(trials=trials)
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    return write_recipe(folder, text + extra, name)


def user_files(folder: Path) -> dict[str, bytes]:
    """A user's own files, to check they survive."""
    folder.mkdir(parents=True, exist_ok=True)
    files = {"summary.json": b'{"mine": true}\n', "notes.txt": b"my notes\n", "trials/trial_00000.parquet": b"mine"}
    for name, data in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(data)
    return files


def assert_user_files(folder: Path, files: dict[str, bytes]) -> None:
    for name, data in files.items():
        assert (folder / name).read_bytes() == data, f"{folder / name} was changed"


# --- run names and folders ---------------------------------------------------------------------------

BAD_NAMES = {
    "dotdot": '".."', "dot": '"."', "climb": '"../../x"', "slash": '"a/b"', "absolute": '"/tmp/x"',
    "backslash": '"a\\\\b"', "nul": '"a\\u0000b"', "newline": '"a\\nb"', "tab": '"a\\tb"', "escape": '"a\\u001bb"',
    "del": '"a\\u007fb"', "long": '"' + "x" * 300 + '"', "101": '"' + "y" * 101 + '"', "spaces": '" padded "',
}


@pytest.mark.parametrize("name", list(BAD_NAMES), ids=list(BAD_NAMES))
def test_a_run_name_that_is_not_one_safe_folder_name_is_refused(name, tmp_path):
    # the run starts two levels down, so a name climbing out ('../../x') lands in the guarded tree
    work = tmp_path / "home" / "work"
    recipe = small(work, extra="", **{"[run]\n": f"[run]\nname = {BAD_NAMES[name]}\n"})
    mine = user_files(work)
    outside = Path("/tmp/x").exists()
    with TreeGuard(tmp_path) as guard:
        outcome = cli(["run", recipe, "-q"], cwd=work)
    assert_refused(outcome, 2, r"\[run\] name: expected a (folder name|string without NUL characters)")
    guard.assert_untouched()
    assert Path("/tmp/x").exists() == outside
    assert_user_files(work, mine)


def test_a_name_of_one_hundred_characters_is_fine(tmp_path):
    recipe = small(tmp_path, **{"[run]\n": f"[run]\nname = \"{'z' * 100}\"\n"})
    assert_ok(cli(["run", recipe, "-q"], cwd=tmp_path))
    assert_trials_intact(tmp_path / "runs" / ("z" * 100), 4)


def test_a_recipe_file_whose_name_is_no_folder_name_needs_a_run_name(tmp_path):
    recipe = small(tmp_path, name="..toml")
    with TreeGuard(tmp_path) as guard:
        outcome = cli(["run", recipe, "-q"], cwd=tmp_path)
    assert_refused(outcome, 2, r"set \[run\] name")
    guard.assert_untouched()


@pytest.mark.parametrize("where", ["cwd", "user_folder", "user_subfolder_via_key"])
def test_an_output_folder_holding_the_users_files_is_refused_and_left_alone(where, tmp_path):
    target = {"cwd": tmp_path, "user_folder": tmp_path / "mine", "user_subfolder_via_key": tmp_path / "data"}[where]
    mine = user_files(target)
    if where == "user_subfolder_via_key":
        recipe = small(tmp_path / "recipes", **{"[run]\n": f"[run]\noutput = \"{target}\"\n"})
        argv = ["run", recipe, "-q"]
    else:
        recipe = small(tmp_path / "recipes")
        argv = ["run", recipe, "--output", target, "-q"]
    with TreeGuard(tmp_path) as guard:
        outcome = cli(argv, cwd=tmp_path)
    assert_refused(outcome, 2, "files cosim did not write .*cosim never overwrites them")
    guard.assert_untouched()
    assert_user_files(target, mine)


def test_an_output_that_is_a_file_or_lies_under_one_is_refused(tmp_path):
    recipe = small(tmp_path)
    (tmp_path / "a_file").write_text("mine\n")
    with TreeGuard(tmp_path) as guard:
        first = cli(["run", recipe, "--output", tmp_path / "a_file", "-q"], cwd=tmp_path)
        second = cli(["run", recipe, "--output", tmp_path / "a_file" / "sub", "-q"], cwd=tmp_path)
    assert_refused(first, 2, "expected a folder for the run's results but it is a file")
    assert_refused(second, 2, "cannot create the run folder")
    guard.assert_untouched()


def test_an_empty_existing_folder_is_taken(tmp_path):
    (tmp_path / "empty").mkdir()
    assert_ok(cli(["run", small(tmp_path), "--output", tmp_path / "empty", "-q"], cwd=tmp_path))
    assert_trials_intact(tmp_path / "empty", 4)


def test_a_fresh_run_over_its_own_earlier_run_replaces_only_what_cosim_wrote(tmp_path):
    recipe = small(tmp_path, trials=6)
    out = tmp_path / "runs" / "recipe"
    assert_ok(cli(["run", recipe, "-q"], cwd=tmp_path))
    (out / "my_notes.txt").write_text("kept\n")
    (out / "trials" / "trial_00099.parquet.partial").write_bytes(b"half a file of an earlier crash")
    assert_ok(cli(["run", recipe, "--trials", "3", "--output", out, "--fresh", "-q"], cwd=tmp_path))
    assert (out / "my_notes.txt").read_text() == "kept\n"
    assert_trials_intact(out, 3)                                   # trials 3..5 of the first run are gone
    assert not list(out.rglob("*.partial"))
    assert json.loads((out / "summary.json").read_text())["trials_done"] == 3


def test_a_folder_from_before_manifests_is_not_overwritten(tmp_path):
    out = tmp_path / "old"
    mine = user_files(out)
    recipe = small(tmp_path)
    with TreeGuard(tmp_path) as guard:
        fresh = cli(["run", recipe, "--output", out, "-q"], cwd=tmp_path)
        resumed = cli(["run", "--resume", out, "-q"], cwd=tmp_path)
    assert_refused(fresh, 2, "no cosim-manifest.json")
    assert_refused(resumed, 2, "not a cosim run folder")
    guard.assert_untouched()
    assert_user_files(out, mine)


def test_run_and_sweep_folders_are_not_mistaken_for_each_other(tmp_path):
    recipe = small(tmp_path, trials=2)
    assert_ok(cli(["run", recipe, "--output", tmp_path / "r", "-q"], cwd=tmp_path))
    assert_ok(cli(["sweep", recipe, "--runs", "2", "--output", tmp_path / "s", "-q"], cwd=tmp_path))
    with TreeGuard(tmp_path) as guard:
        as_sweep = cli(["sweep", recipe, "--runs", "2", "--output", tmp_path / "r", "-q"], cwd=tmp_path)
        as_run = cli(["run", recipe, "--output", tmp_path / "s", "-q"], cwd=tmp_path)
        resume_sweep = cli(["run", "--resume", tmp_path / "s", "-q"], cwd=tmp_path)
    assert_refused(as_sweep, 2, "expected a sweep folder but it is a cosim run folder")
    assert_refused(as_run, 2, "expected a run folder but it is a cosim sweep folder")
    assert_refused(resume_sweep, 2, "expected a run folder but it is a cosim sweep folder")
    guard.assert_untouched()


# --- resume: what is read back is checked against what produced it --------------------------------


@pytest.fixture
def finished(tmp_path):
    """A 6-trial run interrupted after 4 trials' worth (run 4, then resumed to 6 in the tests), and
    the uninterrupted 6-trial run beside it."""
    recipe = small(tmp_path / "recipes", trials=6)
    assert_ok(cli(["run", recipe, "--output", tmp_path / "whole", "-q"], cwd=tmp_path))
    assert_ok(cli(["run", recipe, "--output", tmp_path / "cut", "--trials", "4", "-q"], cwd=tmp_path))
    return tmp_path / "cut", tmp_path / "whole", recipe


def trials_of(folder: Path) -> pd.DataFrame:
    return pd.read_parquet(folder / "trials")


def test_an_untouched_run_resumes_to_the_uninterrupted_result(finished, tmp_path):
    cut, whole, _ = finished
    assert_ok(cli(["run", "--resume", cut, "--trials", "6", "-q"], cwd=tmp_path))
    assert trials_of(cut).equals(trials_of(whole))
    assert pd.read_parquet(cut / "metrics.parquet").equals(pd.read_parquet(whole / "metrics.parquet"))


def _flip_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 3])


DAMAGE = {
    "flipped_byte": lambda cut: _flip_byte(cut / "trials" / "trial_00002.parquet"),
    "swapped_trial": lambda cut: shutil.copyfile(cut / "trials" / "trial_00001.parquet",
                                                 cut / "trials" / "trial_00003.parquet"),
    "truncated_trial": lambda cut: _truncate(cut / "trials" / "trial_00000.parquet"),
    "empty_trial": lambda cut: (cut / "trials" / "trial_00003.parquet").write_bytes(b""),
    "deleted_trial": lambda cut: (cut / "trials" / "trial_00002.parquet").unlink(),
    "trial_is_a_folder": lambda cut: ((cut / "trials" / "trial_00001.parquet").unlink(),
                                      (cut / "trials" / "trial_00001.parquet").mkdir()),
    "deleted_manifest": lambda cut: (cut / MANIFEST).unlink(),
    "truncated_manifest": lambda cut: _truncate(cut / MANIFEST),
    "empty_manifest": lambda cut: (cut / MANIFEST).write_bytes(b""),
    "binary_manifest": lambda cut: (cut / MANIFEST).write_bytes(bytes(range(256))),
    "manifest_not_an_object": lambda cut: (cut / MANIFEST).write_text("[1, 2, 3]"),
    "manifest_recipe_edited": lambda cut: _edit_manifest(cut, lambda m: m["provenance"]["recipe"]["learner"].update(
        kappa=0.5)),
    "manifest_checksum_edited": lambda cut: _edit_manifest(cut, lambda m: m["files"].update(
        {"trials/trial_00001.parquet": "0" * 64})),
    "manifest_without_recipe": lambda cut: _edit_manifest(cut, lambda m: m.pop("run")),
    "manifest_other_format": lambda cut: _edit_manifest(cut, lambda m: m.update(format=99)),
}


def _edit_manifest(cut: Path, change) -> None:
    manifest = json.loads((cut / MANIFEST).read_text())
    change(manifest)
    (cut / MANIFEST).write_text(json.dumps(manifest))


EXPECTED = {
    "flipped_byte": r"trial_00002\.parquet: its contents changed since cosim wrote it \(checksum mismatch\)",
    "swapped_trial": r"trial_00003\.parquet: its contents changed",
    "truncated_trial": r"trial_00000\.parquet: its contents changed",
    "empty_trial": r"trial_00003\.parquet: its contents changed",
    "deleted_trial": r"trial_00002\.parquet: missing, but cosim-manifest\.json lists it",
    "trial_is_a_folder": r"trial_00001\.parquet: cannot read",
    "deleted_manifest": r"not a cosim run folder \(it has no cosim-manifest\.json",
    "truncated_manifest": r"cannot read the manifest \(not valid JSON\)",
    "empty_manifest": r"cannot read the manifest \(not valid JSON\)",
    "binary_manifest": r"cannot read the manifest \(not valid JSON\)",
    "manifest_not_an_object": r"not a cosim manifest of format 1",
    "manifest_recipe_edited": r"its fingerprint does not match its own provenance",
    "manifest_checksum_edited": r"trial_00001\.parquet: its contents changed",
    "manifest_without_recipe": r"does not record the recipe it ran",
    "manifest_other_format": r"not a cosim manifest of format 1",
}


@pytest.fixture(scope="module")
def cut_template(tmp_path_factory):
    """A 6-trial run stopped after 4, made once: each damage case damages a copy of it."""
    root = tmp_path_factory.mktemp("cut")
    recipe = small(root / "recipes", trials=6)
    assert_ok(cli(["run", recipe, "--output", root / "cut", "--trials", "4", "-q"], cwd=root))
    return root / "cut"


@pytest.mark.parametrize("damage", list(DAMAGE), ids=list(DAMAGE))
def test_resume_refuses_a_run_folder_whose_files_do_not_match_their_manifest(damage, cut_template, tmp_path):
    cut = tmp_path / "cut"
    shutil.copytree(cut_template, cut, symlinks=True)
    DAMAGE[damage](cut)
    with TreeGuard(tmp_path) as guard:
        outcome = cli(["run", "--resume", cut, "--trials", "6", "-q"], cwd=tmp_path)
    line = assert_refused(outcome, 2, EXPECTED[damage])
    assert "afresh" in line or "delete the folder" in line or "choose another" in line, line
    guard.assert_untouched()          # a refused resume writes nothing, not even into the run folder


def test_a_damaged_summary_does_not_matter_the_manifest_is_the_record(finished, tmp_path):
    cut, whole, _ = finished
    (cut / "summary.json").write_bytes(b'{"status": "compl')
    (cut / "metrics.parquet").write_bytes(b"")
    assert_ok(cli(["run", "--resume", cut, "--trials", "6", "-q"], cwd=tmp_path))
    assert trials_of(cut).equals(trials_of(whole))
    assert json.loads((cut / "summary.json").read_text())["trials_done"] == 6


def test_resume_refuses_a_changed_fmu(tmp_path, monkeypatch):
    """The plant's sources edited (other dynamics: a pole moved) after the run: the FMU rebuilt from
    them has other bytes, and the run is not continued on it."""
    from cosim.fmu import build as fmu_build

    sources = tmp_path / "sources"
    shutil.copytree(fmu_build.source_root(), sources, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setenv("COSIM_FMU_SOURCES", str(sources))
    recipe = small(tmp_path / "recipes", trials=6)
    assert_ok(cli(["run", recipe, "--output", tmp_path / "cut", "--trials", "3", "-q"], cwd=tmp_path))
    table = sources / "lti" / "variables.toml"
    text = table.read_text()
    assert "start = [1.0, -0.9048]" in text
    table.write_text(text.replace("start = [1.0, -0.9048]", "start = [1.0, -0.95]", 1))
    with TreeGuard(tmp_path, allowed=[tmp_path / "sources"]) as guard:
        outcome = cli(["run", "--resume", tmp_path / "cut", "-q"], cwd=tmp_path)
    assert_refused(outcome, 2, r"the SHA-256 of the FMU bundled plant 'lti' \(FMI 2\.0\) changed: \w+… -> \w+… since these results "
                               r"were computed; "
                               "start it afresh")
    guard.assert_untouched()
    assert_trials_intact(tmp_path / "cut", 3)


def test_resume_refuses_a_changed_csv_reference(tmp_path):
    import numpy as np

    folder = tmp_path / "recipes"
    folder.mkdir()
    np.savetxt(folder / "ref.csv", np.sin(np.linspace(0, 3, 101)), delimiter=",")
    recipe = small(folder, trials=6, **{'kind = "point_to_point"\npositions = [0.0, 1.0, 0.0]\nstart = 0.5\n'
                                        'move_time = 3.0\ndwell = 2.0\n': 'kind = "csv"\nfile = "ref.csv"\n'})
    assert_ok(cli(["run", recipe, "--output", tmp_path / "cut", "--trials", "3", "-q"], cwd=tmp_path))
    np.savetxt(folder / "ref.csv", np.cos(np.linspace(0, 3, 101)), delimiter=",")
    outcome = cli(["run", "--resume", tmp_path / "cut", "-q"], cwd=tmp_path)
    assert_refused(outcome, 2, r"the SHA-256 of the CSV reference ref\.csv changed")


def test_resume_of_a_diverged_run_runs_no_more_trials(tmp_path):
    recipe = small(tmp_path, trials=30, **{"kappa = 1.0": "kappa = 30.0"})
    out = tmp_path / "runs" / "recipe"
    diverged = cli(["run", recipe, "-q"], cwd=tmp_path)
    assert diverged.code == 3, diverged.err
    done = assert_trials_intact(out)
    outcome = cli(["run", "--resume", out, "-q"], cwd=tmp_path)
    assert_refused(outcome, 2, "the run ended diverged .* nothing to resume")
    assert_trials_intact(out, done)


def test_resume_takes_no_recipe_or_output_beside_it(finished, tmp_path):
    cut, _, recipe = finished
    assert_refused(cli(["run", recipe, "--resume", cut, "-q"], cwd=tmp_path), 2, "expected no RECIPE or --output")
    assert_refused(cli(["run", "--resume", cut, "--output", tmp_path / "x", "-q"], cwd=tmp_path), 2,
                   "expected no RECIPE or --output")


def test_a_trial_that_landed_but_was_never_entered_is_run_again(finished, tmp_path):
    """A kill between a trial file's rename and its manifest entry: the file is not trusted, and the
    resumed run computes that trial again, to the same result."""
    cut, whole, _ = finished
    shutil.copyfile(whole / "trials" / "trial_00005.parquet", cut / "trials" / "trial_00005.parquet")
    (cut / "trials" / "trial_00004.parquet").write_bytes(b"garbage that was never entered")
    assert_ok(cli(["run", "--resume", cut, "--trials", "6", "-q"], cwd=tmp_path))
    assert trials_of(cut).equals(trials_of(whole))


# --- summary.json is strict JSON -------------------------------------------------------------------------


def test_summary_is_strict_json_when_the_fmu_gives_nan(tmp_path):
    """An FMU that returns NaN without saying so (tests/faulty_fmus/silent_nan): the run stops at that
    trial (exit 3) and summary.json stays JSON that strict parsers read, the NaN a null."""
    from faulty import build_faulty

    fmu = build_faulty("silent_nan", tmp_path)
    recipe = small(tmp_path, trials=6, **{'fmu = "lti"\n': f'fmu = "{fmu}"\nparameters = {{ nan_trial = 2, nan_time = 1.5 }}\n'})
    out = tmp_path / "run"
    outcome = cosim_process(["run", recipe, "--output", out, "-q"], cwd=tmp_path)
    assert_refused(outcome, 3, "trial 2: the learning error is not finite")

    def refuse(constant):
        raise AssertionError(f"summary.json holds {constant}, which is not JSON")

    summary = json.loads((out / "summary.json").read_text(), parse_constant=refuse)
    assert summary["status"] == "diverged" and summary["trials_done"] == 3
    assert "metrics[2].e_rms" in summary["non_finite"]
    assert summary["metrics"][2]["e_rms"] is None and summary["metrics"][1]["e_rms"] > 0
    assert_trials_intact(out, 3)


# --- one process at a time ----------------------------------------------------------------------------


def test_a_folder_held_by_another_process_is_refused_naming_its_pid(tmp_path):
    out = tmp_path / "held"
    holder = Folder.claim(out, "run", {"test": 1})
    recipe = small(tmp_path)
    try:
        with TreeGuard(tmp_path) as guard:
            run = cli(["run", recipe, "--output", out, "-q"], cwd=tmp_path)
            resume = cli(["run", "--resume", out, "-q"], cwd=tmp_path)
        import os

        assert_refused(run, 2, rf"in use by cosim process {os.getpid()}, which holds its lock")
        assert_refused(resume, 2, rf"in use by cosim process {os.getpid()}")
        guard.assert_untouched()
    finally:
        holder.release()
    with pytest.raises(ResultsError, match="expected a sweep folder"):
        Folder.claim(out, "sweep", {})


@pytest.mark.slow     # over 8 s on two cores; run with -m slow
def test_two_real_runs_into_one_folder_one_runs_the_other_is_refused(tmp_path):
    recipe = small(tmp_path, trials=1500)   # a few seconds: the second run starts well within them
    out = tmp_path / "shared"
    first = subprocess.Popen([sys.executable, "-m", "cosim", "run", str(recipe), "--output", str(out), "-q"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out / "trials" / "trial_00002.parquet").exists():
        time.sleep(0.01)
    second = cosim_process(["run", recipe, "--output", out, "-q"], cwd=tmp_path)
    _, err = first.communicate(timeout=120)
    if second.code == 0:
        pytest.skip("the first run ended before the second started")
    assert_refused(second, 2, rf"in use by cosim process {first.pid}")
    assert first.returncode == 0, err
    assert_trials_intact(out, 1500)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["trials_done"] == 1500


def test_two_sweeps_into_one_folder(tmp_path):
    recipe = small(tmp_path, trials=3)
    out = tmp_path / "sw"
    holder = Folder.claim(out, "sweep", {"other": "sweep"})
    try:
        outcome = cli(["sweep", recipe, "--runs", "2", "--output", out, "-q"], cwd=tmp_path)
        assert_refused(outcome, 2, "in use by cosim process")
    finally:
        holder.release()


# --- sweeps: reuse only what the same sweep computed ---------------------------------------------------

SWEEP = """
[sweep]
runs = 3
grid = {{ "learner.kappa" = [{kappas}] }}

[disturbance]
measurement = {{ variance = {variance} }}
"""


def sweep_recipe(folder: Path, kappas="0.3, 0.6, 0.9", variance="1e-4", trials=4) -> Path:
    return small(folder, trials=trials, extra=SWEEP.format(kappas=kappas, variance=variance))


@pytest.fixture
def swept(tmp_path):
    recipe = sweep_recipe(tmp_path / "recipes")
    assert_ok(cli(["sweep", recipe, "--output", tmp_path / "sw", "-q"], cwd=tmp_path))
    return tmp_path / "sw", recipe


STALE = {
    "grid_value": (dict(kappas="1.9, 0.6, 0.9"), [],
                   r"point 0 \(learner\.kappa=0\.3\): grid value learner\.kappa changed: 0\.3 -> 1\.9"),
    "grid_extended": (dict(kappas="0.3, 0.6, 0.9, 1.2"), [], "the sweep has 4 points now but had 3"),
    "variance": (dict(variance="4e-4"), [], r"disturbance\.measurement\.variance changed: 0\.0001 -> 0\.0004"),
    "trials_flag": ({}, ["--trials", "6"], r"--trials / \[run\] trials changed: 4 -> 6"),
    "trials_key": (dict(trials=5), [], r"--trials / \[run\] trials changed: 4 -> 5"),
    "command_line_grid": ({}, ["--grid", "learner.delta=1,2"], "the sweep has 6 points now but had 3"),
}


@pytest.mark.parametrize("change", list(STALE), ids=list(STALE))
def test_a_sweep_folder_is_not_reused_after_its_recipe_changed(change, swept, tmp_path):
    out, _ = swept
    edits, flags, expected = STALE[change]
    recipe = sweep_recipe(tmp_path / "changed", **edits)
    before = (out / "stats.csv").read_bytes()
    with TreeGuard(tmp_path) as guard:
        outcome = cli(["sweep", recipe, "--output", out, "-q", *flags], cwd=tmp_path)
    line = assert_refused(outcome, 2, expected)
    assert "--fresh" in line
    guard.assert_untouched()
    assert (out / "stats.csv").read_bytes() == before


def test_a_fresh_sweep_over_a_stale_folder_equals_a_sweep_into_a_new_one(swept, tmp_path):
    out, _ = swept
    recipe = sweep_recipe(tmp_path / "changed", kappas="1.9, 0.6, 0.9")
    assert_ok(cli(["sweep", recipe, "--output", out, "--fresh", "-q"], cwd=tmp_path))
    assert_ok(cli(["sweep", recipe, "--output", tmp_path / "new", "-q"], cwd=tmp_path))
    assert (out / "stats.csv").read_bytes() == (tmp_path / "new" / "stats.csv").read_bytes()
    assert "kappa=1.9" in (out / "stats.csv").read_text()


def test_an_unchanged_sweep_reuses_every_run_to_a_byte_identical_table(swept, tmp_path):
    out, recipe = swept
    before = (out / "stats.csv").read_bytes()
    jobs = {p.name: p.stat().st_mtime_ns for p in (out / "jobs").iterdir()}
    assert_ok(cli(["sweep", recipe, "--output", out, "-q"], cwd=tmp_path))
    assert (out / "stats.csv").read_bytes() == before
    assert {p.name: p.stat().st_mtime_ns for p in (out / "jobs").iterdir()} == jobs      # nothing recomputed
    more = cli(["sweep", recipe, "--output", out, "--runs", "5", "-q"], cwd=tmp_path)   # more runs: reuse + add
    assert_ok(more)
    assert pd.read_csv(out / "stats.csv")["runs"].eq(5).all()


@pytest.mark.parametrize("damage", ["flipped_byte", "deleted", "swapped"])
def test_a_sweep_with_a_damaged_job_file_is_refused(damage, swept, tmp_path):
    out, recipe = swept
    jobs = sorted((out / "jobs").glob("*.parquet"))
    if damage == "flipped_byte":
        _flip_byte(jobs[0])
    elif damage == "deleted":
        jobs[1].unlink()
    else:
        shutil.copyfile(jobs[0], jobs[2])
    outcome = cli(["sweep", recipe, "--output", out, "-q"], cwd=tmp_path)
    assert_refused(outcome, 2, r"jobs/p00\d_r\d+-\d+\.parquet: (its contents changed|missing)")


def test_a_sweep_into_the_users_folder_is_refused(tmp_path):
    mine = user_files(tmp_path / "mine")
    recipe = sweep_recipe(tmp_path / "r")
    with TreeGuard(tmp_path) as guard:
        outcome = cli(["sweep", recipe, "--output", tmp_path / "mine", "-q"], cwd=tmp_path)
    assert_refused(outcome, 2, "files cosim did not write")
    guard.assert_untouched()
    assert_user_files(tmp_path / "mine", mine)


# --- a full disk -------------------------------------------------------------------------------------


def _tmpfs(tmp_path: Path, size: str, options: str = ""):
    """A tmpfs of ``size`` mounted under tmp_path, unmounted after the test (root only; else skipped)."""
    mount = tmp_path / f"tmpfs-{size}"
    mount.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}{options}", "tmpfs", str(mount)],
                          capture_output=True)
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {made.stderr.decode().strip()}")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], capture_output=True)


@pytest.fixture
def small_disk(tmp_path):
    """160 KiB: room for a few small trials and not for more."""
    yield from _tmpfs(tmp_path, "160k")


def test_a_disk_too_small_for_the_run_is_refused_before_the_first_trial(small_disk, tmp_path):
    recipe = small(tmp_path, trials=200, extra="\n[log]\nrerun = false\nplot = false\n")
    outcome = cli(["run", recipe, "--output", small_disk / "run", "-q"], cwd=tmp_path)
    assert_refused(outcome, 2, r"the run would write ~[\d.]+ MiB but only \d+ KiB are free")


@pytest.fixture
def disk(tmp_path):
    yield from _tmpfs(tmp_path, "4m")


def test_a_disk_that_fills_during_the_run_ends_it_with_one_line_and_counts_only_landed_trials(disk, tmp_path):
    """Room for the run when it starts; then another program fills the disk: the run ends with one line
    (exit 2), and the manifest, summary.json and metrics.parquet count only the trials that landed."""
    recipe = small(tmp_path, trials=300, extra="\n[log]\nrerun = false\nplot = false\n")
    out = disk / "run"
    process = subprocess.Popen([sys.executable, "-m", "cosim", "run", str(recipe), "--output", str(out), "-q"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out / "trials" / "trial_00005.parquet").exists():
        time.sleep(0.002)
    filler = disk / "filler"
    try:
        with open(filler, "wb") as fh:        # another program takes what is left
            while True:
                fh.write(bytes(64 * 1024))
                fh.flush()
    except OSError as exc:                    # full: by the filler, or by the run itself already
        assert exc.errno == errno.ENOSPC, exc
    _, err = process.communicate(timeout=120)
    outcome = Outcome(process.returncode, "", err)
    if outcome.code == 0:
        pytest.skip("the run finished before the disk filled")
    line = assert_refused(outcome, 2, r"cannot write: No space left on device")
    done = assert_trials_intact(out)
    assert 5 <= done < 300
    assert f"the {done} completed trial(s) are in {out}" in line
    manifest = json.loads((out / MANIFEST).read_text())
    listed = [k for k in manifest["files"] if k.startswith("trials/")]
    assert len(listed) <= done                      # never a trial that is not there
    summary_path = out / "summary.json"
    if summary_path.exists():          # written before the disk filled: it never claims more than landed
        summary = json.loads(summary_path.read_text())
        assert summary["trials_done"] <= done and len(summary["metrics"]) == summary["trials_done"]
    if (out / "metrics.parquet").exists():
        assert len(pd.read_parquet(out / "metrics.parquet")) <= done


def test_a_full_disk_ends_a_sweep_with_one_line(small_disk, tmp_path):
    recipe = sweep_recipe(tmp_path, kappas=", ".join(str(0.05 * k) for k in range(1, 40)), trials=4)  # none diverges
    outcome = cli(["sweep", recipe, "--output", small_disk / "sw", "-q"], cwd=tmp_path)
    assert_refused(outcome, 2, r"cannot write: No space left on device")


def test_a_read_only_file_system_is_one_line(tmp_path):
    mounted = _tmpfs(tmp_path, "64k", ",ro")
    mount = next(mounted)
    recipe = small(tmp_path)
    try:
        run = cli(["run", recipe, "--output", mount / "run", "-q"], cwd=tmp_path)
        sweep = cli(["sweep", recipe, "--runs", "2", "--output", mount / "sw", "-q"], cwd=tmp_path)
    finally:
        next(mounted, None)
    assert_refused(run, 2, r"cannot create the run folder: Read-only file system")
    assert_refused(sweep, 2, r"cannot create the sweep folder: Read-only file system")


def test_a_damaged_fmu_or_native_library_in_the_cache_is_built_again_not_run(tmp_path, monkeypatch):
    """The cache is checked against the SHA-256 recorded when each file was built: a flipped byte in the
    cached FMU or in the native stepper is rebuilt, and the run gives the numbers of an intact cache.
    (The runs are processes of their own: this one must not map the library that the test damages.)"""
    from cosim.fmu import build as fmu_build, native

    cache = tmp_path / "cache"
    monkeypatch.setenv("COSIM_CACHE_DIR", str(cache))
    recipe = small(tmp_path, trials=3)
    assert_ok(cosim_process(["run", recipe, "--output", tmp_path / "before", "-q"], cwd=tmp_path))
    fmu = fmu_build.build_fmu("lti", 2).path
    library = next((cache / "native").glob("stepper-*" + native._SUFFIX))
    good = fmu.read_bytes(), library.read_bytes()
    _flip_byte(fmu)
    _flip_byte(library)
    assert not fmu_build.sealed(fmu) and not fmu_build.sealed(library)
    assert fmu_build.build_fmu("lti", 2).compiled
    assert native._artifact("stepper", native._SUFFIX, shared=True) == library
    assert (fmu.read_bytes(), library.read_bytes()) == good      # reproducible builds: the same bytes again
    assert fmu_build.sealed(fmu) and fmu_build.sealed(library)
    assert_ok(cosim_process(["run", recipe, "--output", tmp_path / "after", "-q"], cwd=tmp_path))
    assert trials_of(tmp_path / "after").equals(trials_of(tmp_path / "before"))


def _replace_with_dir(path: Path) -> None:
    if path.is_dir():
        shutil.rmtree(path)
    else:
        path.unlink()
    path.mkdir()


def _replace_with_file(path: Path) -> None:
    shutil.rmtree(path) if path.is_dir() else path.unlink()
    path.write_text("not what cosim wrote\n")


ODD = {
    "trials_is_a_file": (lambda out: _replace_with_file(out / "trials"), "Not a directory"),
    "lock_is_a_folder": (lambda out: _replace_with_dir(out / LOCK), "cannot create the folder's lock: Is a directory"),
    "manifest_is_a_folder": (lambda out: _replace_with_dir(out / MANIFEST), r"cannot read the manifest \(Is a directory\)"),
    "summary_is_a_folder": (lambda out: _replace_with_dir(out / "summary.json"),
                            "summary.json: cannot remove the earlier result: Is a directory"),
}


@pytest.fixture(scope="module")
def two_trial_run(tmp_path_factory):
    """A 3-trial recipe's run stopped after 2, made once; each odd state is made in a copy of it."""
    root = tmp_path_factory.mktemp("odd")
    recipe = small(root, trials=3)
    assert_ok(cli(["run", recipe, "--output", root / "out", "--trials", "2", "-q"], cwd=root))
    return root / "out", recipe


@pytest.mark.parametrize("again", ["fresh", "resume"])
@pytest.mark.parametrize("odd", list(ODD), ids=list(ODD))
def test_a_run_folder_in_an_odd_state_is_one_line(odd, again, two_trial_run, tmp_path):
    template, recipe = two_trial_run
    out = tmp_path / "out"
    shutil.copytree(template, out, symlinks=True)
    damage, expected = ODD[odd]
    damage(out)
    argv = ["run", recipe, "--output", out, "--fresh", "-q"] if again == "fresh" else ["run", "--resume", out, "--trials", "3", "-q"]
    outcome = cli(argv, cwd=tmp_path)
    if again == "resume" and odd == "summary_is_a_folder":   # it resumes (the manifest is the record) ...
        assert_refused(outcome, 2, "summary.json: cannot write: Is a directory — the 3 completed trial")
        assert_trials_intact(out, 3)                           # ... and says that it cannot write the summary
        return
    assert_refused(outcome, 2, expected if again == "fresh" or odd != "trials_is_a_file" else "cannot read")


def test_a_symlink_in_a_run_folder_never_leads_cosim_to_the_users_file(tmp_path):
    recipe = small(tmp_path, trials=2)
    out = tmp_path / "out"
    assert_ok(cli(["run", recipe, "--output", out, "-q"], cwd=tmp_path))
    victim = tmp_path / "victim.txt"
    victim.write_text("mine\n")
    (out / "summary.json").unlink()
    (out / "summary.json").symlink_to(victim)
    (out / "metrics.parquet").unlink()
    (out / "metrics.parquet").symlink_to(victim)
    # issue #25: a link inside a run folder is refused in one line (cosim writes through none)
    assert_refused(cli(["run", recipe, "--output", out, "--fresh", "-q"], cwd=tmp_path), 2,
                   "metrics.parquet: is a symbolic link")
    assert victim.read_text() == "mine\n"


def test_a_sweep_whose_jobs_folder_is_a_file_is_one_line(swept, tmp_path):
    out, recipe = swept
    _replace_with_file(out / "jobs")
    assert_refused(cli(["sweep", recipe, "--output", out, "--fresh", "-q"], cwd=tmp_path), 2, "Not a directory")


@pytest.mark.slow   # 10 s; the sampled kills of tests/test_kill_injection.py resume the same way by default
def test_kill_9_mid_run_then_resume_gives_the_uninterrupted_result(tmp_path):
    """SIGKILL gives cosim no chance to tidy up: whatever the manifest lists is intact, a trial file that
    landed after the manifest's last save is not trusted, and the resumed run equals an unbroken one."""
    import signal

    recipe = small(tmp_path, trials=300)
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    assert_ok(cli(["run", recipe, "--output", whole, "-q"], cwd=tmp_path))
    process = subprocess.Popen([sys.executable, "-m", "cosim", "run", str(recipe), "--output", str(cut), "-q"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (cut / "trials" / "trial_00060.parquet").exists():
        time.sleep(0.002)
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=30)
    manifest = json.loads((cut / MANIFEST).read_text())
    listed = sorted(k for k in manifest["files"] if k.startswith("trials/"))
    if len(listed) >= 300:
        pytest.skip("the run finished before the kill arrived")
    resumed = cli(["run", "--resume", cut, "-q"], cwd=tmp_path)
    if not listed:
        assert_refused(resumed, 2, "no completed trial to resume from")
        return
    assert_ok(resumed)
    assert trials_of(cut).equals(trials_of(whole))
    assert pd.read_parquet(cut / "metrics.parquet").equals(pd.read_parquet(whole / "metrics.parquet"))
