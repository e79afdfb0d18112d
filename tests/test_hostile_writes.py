"""Hostile cases on the one writer and on a run's kind (issue #25, items 3 and 4).

- A symbolic link at every file and folder cosim writes or reads back (the folder itself, the lock,
  the manifest, trials/ and a trial, metrics, summary, plot, recording, next input, a sweep's jobs/
  and its files, the statistics), as a link to a user's file, a dangling one and one to a folder:
  ``cosim run``, ``cosim run --resume``, ``cosim step`` and ``cosim sweep`` each refuse it in one
  line (exit 2) and the user's files are unchanged byte for byte.
- A run's kind: a machine's run is never resumed on the FMU, a simulated one never stepped, and an
  edited kind is refused.
- Repeated and forged steps: the same measurement (the same file, or the same numbers saved again)
  is refused naming the trial it already is.
- Edited manifests and lock files: nothing outside the folder is touched, a file cosim did not write
  is never truncated.
"""

import json
import os
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.csv as pcsv
import pyarrow.parquet as pq
import pytest

from cosim.folders import LOCK, MANIFEST
from hostile import SMALL_RECIPE, TreeGuard, assert_ok, assert_refused, assert_trials_intact, cli, write_recipe
from test_kill_injection import measured_for

LINK = "is a symbolic link; cosim never writes through one"
RECIPE = SMALL_RECIPE.format(trials=3) + "\n[log]\nrerun = true\nplot = true\n"
SWEEP_ARGS = ["--grid", "learner.kappa=0.5,1.0", "--runs", "1", "--trials", "2", "-q"]


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """Template folders, made once: a run of 2 of 3 trials (with plot and recording), a manual run
    with trial 0 recorded (and the measurement for trial 1), and a sweep."""
    root = tmp_path_factory.mktemp("writes")
    recipe = write_recipe(root, RECIPE)
    assert_ok(cli(["run", recipe, "--output", root / "run", "--trials", "2", "-q"], cwd=root))
    assert (root / "run" / "run.rrd").is_file() and (root / "run" / "errors.png").is_file()
    assert_ok(cli(["step", "--init", recipe, "--output", root / "manual", "--no-rerun"], cwd=root))
    measured_for(root / "manual", root / "m0.parquet")
    assert_ok(cli(["step", root / "manual", "--measured", root / "m0.parquet"], cwd=root))
    measured_for(root / "manual", root / "m1.parquet")
    assert_ok(cli(["sweep", recipe, *SWEEP_ARGS, "--output", root / "sweep"], cwd=root))
    return root, recipe


def copy_of(made, name: str, tmp_path: Path) -> Path:
    root, _ = made
    target = tmp_path / name
    shutil.copytree(root / name, target, symlinks=True)
    return target


def victims(tmp_path: Path) -> tuple[Path, Path]:
    """A user's file and a user's folder (with a file in it), to be pointed at."""
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("my notes\n")
    victim = tmp_path / "victim.txt"
    victim.write_text("my data, not cosim's\n")
    return victim, mine


def plant_link(folder: Path, relative: str, mode: str, victim: Path, mine: Path) -> None:
    target = folder / relative
    if target.is_dir() and not target.is_symlink():
        shutil.rmtree(target)
    elif target.exists() or target.is_symlink():
        target.unlink()
    target.parent.mkdir(parents=True, exist_ok=True)
    if mode == "file":
        target.symlink_to(victim)
    elif mode == "dangling":
        target.symlink_to(folder.parent / "nowhere" / "gone.txt")
    else:
        target.symlink_to(mine, target_is_directory=True)


def assert_refused_untouched(argv, folder: Path, tmp_path: Path, name: str) -> None:
    with TreeGuard(tmp_path, allowed=[folder]) as guard:
        outcome = cli(argv, cwd=tmp_path)
    line = assert_refused(outcome, 2, LINK)
    assert name in line, line
    guard.assert_untouched()
    assert not (tmp_path / "nowhere").exists()


# --- links in a run folder: cosim run (fresh over it) and cosim run --resume ---------------------------

RUN_FILES = [LOCK, MANIFEST, "trials", "trials/trial_00000.parquet", "trials/trial_00001.parquet", "metrics.parquet",
             "summary.json", "errors.png", "run.rrd"]


@pytest.mark.parametrize("relative, mode", [(r, m) for r in RUN_FILES for m in ("file", "dangling")] +
                         [(r, "folder") for r in ("trials", "run.rrd", MANIFEST)])
def test_a_link_in_a_run_folder_is_refused_by_a_fresh_run(made, relative, mode, tmp_path):
    _, recipe = made
    run = copy_of(made, "run", tmp_path)
    victim, mine = victims(tmp_path)
    plant_link(run, relative, mode, victim, mine)
    assert_refused_untouched(["run", recipe, "--output", run, "--fresh", "-q"], run, tmp_path, Path(relative).name)


@pytest.mark.parametrize("mode", ["file", "dangling"])
@pytest.mark.parametrize("relative", RUN_FILES)
def test_a_link_in_a_run_folder_is_refused_by_resume(made, relative, mode, tmp_path):
    run = copy_of(made, "run", tmp_path)
    victim, mine = victims(tmp_path)
    plant_link(run, relative, mode, victim, mine)
    assert_refused_untouched(["run", "--resume", run, "--trials", "3", "-q"], run, tmp_path, Path(relative).name)


@pytest.mark.parametrize("how", ["fresh", "resume"])
def test_the_run_folder_itself_a_link_is_refused(made, how, tmp_path):
    _, recipe = made
    real = copy_of(made, "run", tmp_path)
    link = tmp_path / "link"
    link.symlink_to(real, target_is_directory=True)
    argv = ["run", recipe, "--output", link, "--fresh", "-q"] if how == "fresh" else ["run", "--resume", link, "--trials", "3", "-q"]
    with TreeGuard(tmp_path) as guard:
        assert_refused(cli(argv, cwd=tmp_path), 2, f"{link}: {LINK}")
    guard.assert_untouched()


def test_a_link_above_the_run_folder_is_allowed(made, tmp_path):
    """/home -> /data: links outside the folder are the user's layout, not cosim's business."""
    _, recipe = made
    (tmp_path / "data").mkdir()
    (tmp_path / "home").symlink_to(tmp_path / "data", target_is_directory=True)
    assert_ok(cli(["run", recipe, "--output", tmp_path / "home" / "run", "--no-rerun", "-q"], cwd=tmp_path))
    assert_trials_intact(tmp_path / "data" / "run", 3)


def test_a_lock_file_of_the_users_is_never_truncated(made, tmp_path):
    _, recipe = made
    run = tmp_path / "run"
    run.mkdir()
    (run / LOCK).write_text("my own file that happens to be called .cosim.lock\n")
    with TreeGuard(tmp_path) as guard:
        assert_refused(cli(["run", recipe, "--output", run, "-q"], cwd=tmp_path), 2, "other than cosim's lock")
    guard.assert_untouched()


def test_a_lock_file_of_a_dead_cosim_is_taken_over(made, tmp_path):
    _, recipe = made
    run = tmp_path / "run"
    run.mkdir()
    (run / LOCK).write_text("999999999\n")
    assert_ok(cli(["run", recipe, "--output", run, "--no-rerun", "-q"], cwd=tmp_path))
    assert (run / LOCK).read_text() != "999999999\n"


def test_a_fifo_as_the_lock_is_one_line(made, tmp_path):
    _, recipe = made
    run = tmp_path / "run"
    run.mkdir()
    os.mkfifo(run / LOCK)
    assert_refused(cli(["run", recipe, "--output", run, "-q"], cwd=tmp_path), 2, "a FIFO")


@pytest.mark.parametrize("listed", ["../victim.txt", "/tmp/../victim.txt", "trials/../../victim.txt", ""])
def test_a_manifest_listing_files_outside_never_leads_a_fresh_run_out(made, listed, tmp_path):
    _, recipe = made
    run = copy_of(made, "run", tmp_path)
    victim, _ = victims(tmp_path)
    manifest = json.loads((run / MANIFEST).read_text())
    manifest["files"][listed.replace("/tmp/..", str(tmp_path)) if listed.startswith("/tmp") else listed] = None
    (run / MANIFEST).write_text(json.dumps(manifest))
    with TreeGuard(tmp_path, allowed=[run]) as guard:
        assert_ok(cli(["run", recipe, "--output", run, "--fresh", "--no-rerun", "-q"], cwd=tmp_path))
    guard.assert_untouched()
    assert victim.read_text() == "my data, not cosim's\n"


# --- links in a manual run folder: cosim step ------------------------------------------------------------

STEP_FILES = [LOCK, MANIFEST, "trials", "trials/trial_00000.parquet", "metrics.parquet", "summary.json",
              "next_input.csv", "next_input.parquet"]


@pytest.mark.parametrize("mode", ["file", "dangling"])
@pytest.mark.parametrize("relative", STEP_FILES)
def test_a_link_in_a_manual_run_folder_is_refused_by_step(made, relative, mode, tmp_path):
    root, _ = made
    manual = copy_of(made, "manual", tmp_path)
    victim, mine = victims(tmp_path)
    plant_link(manual, relative, mode, victim, mine)
    assert_refused_untouched(["step", manual, "--measured", root / "m1.parquet"], manual, tmp_path,
                             Path(relative).name)


def test_a_link_as_a_trials_folder_is_refused_by_step(made, tmp_path):
    root, _ = made
    manual = copy_of(made, "manual", tmp_path)
    victim, mine = victims(tmp_path)
    plant_link(manual, "trials", "folder", victim, mine)
    assert_refused_untouched(["step", manual, "--measured", root / "m1.parquet"], manual, tmp_path, "trials")


# --- links in a sweep folder: cosim sweep (reusing its runs, and --fresh) --------------------------------

SWEEP_FILES = [LOCK, MANIFEST, "jobs", "jobs/p000_r00000-00000.parquet", "jobs/p001_r00000-00000.parquet",
               "stats.csv", "stats.parquet", "sweep.png", "sweep.rrd"]


@pytest.mark.parametrize("fresh", [False, True], ids=["reuse", "fresh"])
@pytest.mark.parametrize("relative", SWEEP_FILES)
def test_a_link_in_a_sweep_folder_is_refused(made, relative, fresh, tmp_path):
    _, recipe = made
    sweep = copy_of(made, "sweep", tmp_path)
    victim, mine = victims(tmp_path)
    plant_link(sweep, relative, "file" if relative != "jobs" else "folder", victim, mine)
    argv = ["sweep", recipe, *SWEEP_ARGS, "--output", sweep] + (["--fresh"] if fresh else [])
    assert_refused_untouched(argv, sweep, tmp_path, Path(relative).name)


# --- a run's kind --------------------------------------------------------------------------------------


def edit_manifest(folder: Path, change) -> None:
    manifest = json.loads((folder / MANIFEST).read_text())
    change(manifest)
    (folder / MANIFEST).write_text(json.dumps(manifest))


def test_resume_of_a_manual_run_is_refused(made, tmp_path):
    manual = copy_of(made, "manual", tmp_path)
    with TreeGuard(tmp_path) as guard:
        assert_refused(cli(["run", "--resume", manual, "-q"], cwd=tmp_path), 2,
                       "holds trials measured on a machine \\(cosim step\\): continue it with cosim step")
    guard.assert_untouched()


def test_resume_of_a_machine_run_is_refused(made, tmp_path):
    import cosim

    root, recipe = made
    session = cosim.Session(recipe, tmp_path / "machine", rerun=False)
    session.record(pq.read_table(root / "m0.parquet").to_pydict())
    assert json.loads((tmp_path / "machine" / MANIFEST).read_text())["kind"] == "machine"
    assert_refused(cli(["run", "--resume", tmp_path / "machine", "-q"], cwd=tmp_path), 2, "measured on a machine")
    assert_trials_intact(tmp_path / "machine", 1)


def test_step_of_a_simulated_run_is_refused(made, tmp_path):
    root, _ = made
    run = copy_of(made, "run", tmp_path)
    with TreeGuard(tmp_path) as guard:
        assert_refused(cli(["step", run, "--measured", root / "m1.parquet"], cwd=tmp_path), 2,
                       "holds simulated trials \\(cosim run\\)")
    guard.assert_untouched()


@pytest.mark.parametrize("argv", [["run", "{recipe}", "--output", "{folder}", "--fresh", "-q"],
                                  ["run", "{recipe}", "--output", "{folder}", "-q"],
                                  ["step", "--init", "{recipe}", "--output", "{folder}"]], ids=["run", "run-unasked", "init"])
def test_a_fresh_start_over_measured_trials_is_refused(made, argv, tmp_path):
    _, recipe = made
    manual = copy_of(made, "manual", tmp_path)
    with TreeGuard(tmp_path) as guard:
        assert_refused(cli([a.format(recipe=recipe, folder=manual) for a in argv], cwd=tmp_path), 2,
                       "cosim never deletes measurements")
    guard.assert_untouched()


@pytest.mark.parametrize("kind, match", [("simulated", "records measured trials"), ("bogus", "'kind' is 'bogus'"),
                                         (7, "'kind' is '7'")])
def test_an_edited_kind_is_refused(made, kind, match, tmp_path):
    manual = copy_of(made, "manual", tmp_path)
    edit_manifest(manual, lambda m: m.update(kind=kind))
    assert_refused(cli(["run", "--resume", manual, "-q"], cwd=tmp_path), 2, match)


def test_a_kind_removed_from_a_manual_run_is_still_manual(made, tmp_path):
    manual = copy_of(made, "manual", tmp_path)
    edit_manifest(manual, lambda m: m.pop("kind"))
    assert_refused(cli(["run", "--resume", manual, "-q"], cwd=tmp_path), 2, "measured on a machine")


@pytest.mark.parametrize("manual_flag", [True, False], ids=["manual", "simulated"])
def test_a_folder_of_an_older_cosim_takes_its_kind_from_the_manual_flag(made, manual_flag, tmp_path):
    """Before kinds, a manual run said run.manual = true (and lost it on a kill: the issue's bug)."""
    root, _ = made
    folder = copy_of(made, "manual" if manual_flag else "run", tmp_path)

    def older(m):
        m.pop("kind")
        m.pop("measured", None)
        if manual_flag:
            m["run"]["manual"] = True
    edit_manifest(folder, older)
    if manual_flag:
        assert_refused(cli(["run", "--resume", folder, "-q"], cwd=tmp_path), 2, "measured on a machine")
    else:
        assert_refused(cli(["step", folder, "--measured", root / "m1.parquet"], cwd=tmp_path), 2, "simulated trials")


def test_the_kind_survives_every_save_of_a_step(made, tmp_path):
    root, _ = made
    manual = copy_of(made, "manual", tmp_path)
    assert_ok(cli(["step", manual, "--measured", root / "m1.parquet"], cwd=tmp_path))
    manifest = json.loads((manual / MANIFEST).read_text())
    assert manifest["kind"] == "manual" and sorted(manifest["measured"]) == ["0", "1"]


# --- repeated and forged steps -------------------------------------------------------------------------


def resaved(source: Path, out: Path, change=None) -> Path:
    table = pq.read_table(source).to_pydict()
    if change:
        change(table)
    if out.suffix == ".csv":
        pcsv.write_csv(pa.table(table), out)
    else:
        pq.write_table(pa.table(table), out)
    return out


FORGED = {
    "same_file": lambda root, tmp: root / "m0.parquet",
    "same_bytes_copied": lambda root, tmp: Path(shutil.copy(root / "m0.parquet", tmp / "copy.parquet")),
    "as_csv": lambda root, tmp: resaved(root / "m0.parquet", tmp / "again.csv"),
    "parquet_resaved": lambda root, tmp: resaved(root / "m0.parquet", tmp / "again.parquet",
                                                 lambda t: t.update(extra_ignored=None) or t.pop("extra_ignored")),
    "trial_column_forged": lambda root, tmp: resaved(root / "m0.parquet", tmp / "forged.parquet",
                                                     lambda t: t.update(trial=[1] * len(t["trial"]))),
    "no_trial_column": lambda root, tmp: resaved(root / "m0.parquet", tmp / "bare.csv", lambda t: t.pop("trial")),
    "no_trial_no_time": lambda root, tmp: resaved(root / "m0.parquet", tmp / "bare.parquet",
                                                  lambda t: (t.pop("trial"), t.pop("time"))),
    "columns_reordered": lambda root, tmp: resaved(root / "m0.parquet", tmp / "order.parquet",
                                                   lambda t: [t.update({k: t.pop(k)}) for k in sorted(t, reverse=True)]),
}


@pytest.mark.parametrize("forge", list(FORGED), ids=list(FORGED))
def test_the_same_measurement_again_is_refused_naming_its_trial(made, forge, tmp_path):
    root, _ = made
    manual = copy_of(made, "manual", tmp_path)
    measured = FORGED[forge](root, tmp_path)
    before = {p.name: p.read_bytes() for p in manual.rglob("*") if p.is_file()}
    assert_refused(cli(["step", manual, "--measured", measured], cwd=tmp_path), 2,
                   "is already recorded as trial 0 of ")
    after = {p.name: p.read_bytes() for p in manual.rglob("*") if p.is_file()}
    assert before == after        # nothing appended, next_input still u_1


def test_a_new_measurement_is_recorded_and_then_refused_as_its_own_trial(made, tmp_path):
    root, _ = made
    manual = copy_of(made, "manual", tmp_path)
    assert_ok(cli(["step", manual, "--measured", root / "m1.parquet"], cwd=tmp_path))
    assert_refused(cli(["step", manual, "--measured", root / "m1.parquet"], cwd=tmp_path), 2,
                   "already recorded as trial 1 ")
    assert_refused(cli(["step", manual, "--measured", root / "m0.parquet"], cwd=tmp_path), 2,
                   "already recorded as trial 0 ")
    assert_trials_intact(manual, 2)


def test_step_of_a_folder_whose_init_was_cut_short_is_refused(made, tmp_path):
    root, _ = made
    manual = copy_of(made, "manual", tmp_path)
    shutil.rmtree(manual / "trials")
    for name in ("next_input.csv", "next_input.parquet", "metrics.parquet"):
        (manual / name).unlink(missing_ok=True)
    edit_manifest(manual, lambda m: (m.update(files={}, measured={}, status="running")))
    assert_refused(cli(["step", manual, "--measured", root / "m0.parquet"], cwd=tmp_path), 2,
                   "its first input was never written")


# --- edited transactions ---------------------------------------------------------------------------------


@pytest.mark.parametrize("pending", ["a string", {"files": "x", "removed": []}, {"files": {}, "removed": "x"}, [1]],
                         ids=["string", "files_not_a_table", "removed_not_a_list", "list"])
def test_an_edited_pending_entry_is_refused(made, pending, tmp_path):
    manual = copy_of(made, "manual", tmp_path)
    edit_manifest(manual, lambda m: m.update(pending=pending))
    assert_refused(cli(["run", "--resume", manual, "-q"], cwd=tmp_path), 2, "'pending' entry is not cosim's")


def test_a_pending_file_whose_bytes_changed_is_refused(made, tmp_path):
    root, _ = made
    manual = copy_of(made, "manual", tmp_path)
    (manual / "next_input.csv.pending").write_text("trial,time\n")
    edit_manifest(manual, lambda m: m.update(pending={"files": {"next_input.csv": "0" * 64}, "removed": []}))
    assert_refused(cli(["step", manual, "--measured", root / "m1.parquet"], cwd=tmp_path), 2,
                   "next_input.csv.pending: its contents changed")


def test_a_pending_file_listed_but_gone_is_refused(made, tmp_path):
    root, _ = made
    manual = copy_of(made, "manual", tmp_path)
    edit_manifest(manual, lambda m: m.update(pending={"files": {"trials/trial_00001.parquet": "0" * 64},
                                                      "removed": []}))
    assert_refused(cli(["step", manual, "--measured", root / "m1.parquet"], cwd=tmp_path), 2,
                   "missing or changed, but cosim-manifest.json lists it")


def test_a_pending_file_never_committed_is_removed_and_never_read(made, tmp_path):
    root, _ = made
    manual = copy_of(made, "manual", tmp_path)
    (manual / "trials" / "trial_00001.parquet.pending").write_bytes(b"not committed")
    (manual / "next_input.csv.pending").write_bytes(b"not committed")
    assert_ok(cli(["step", manual, "--measured", root / "m1.parquet"], cwd=tmp_path))
    assert not list(manual.rglob("*.pending"))
    assert_trials_intact(manual, 2)


# --- readers: cosim.Run and cosim.Session read no link either -----------------------------------------


@pytest.mark.parametrize("name", ["summary.json", "next_input.parquet", MANIFEST])
def test_the_python_readers_refuse_a_link(made, name, tmp_path):
    import cosim
    from cosim.errors import ResultsError

    manual = copy_of(made, "manual", tmp_path)
    victim, mine = victims(tmp_path)
    plant_link(manual, name, "file", victim, mine)
    with TreeGuard(tmp_path, allowed=[manual]) as guard, pytest.raises(ResultsError, match=LINK):
        session = cosim.Session(manual)
        session.trial if name != "next_input.parquet" else session.next_input()
    guard.assert_untouched()
