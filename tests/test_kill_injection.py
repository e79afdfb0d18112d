"""Kill injection: ``COSIM_TEST_KILL_AT=N`` SIGKILLs a real ``python -m cosim`` at the N-th write,
fsync, rename, mkdir or unlink of cosim.writer.  At every N until the command completes, the folder
left behind is refused in one line or continues to the result of an unkilled command, byte for byte;
never a mixed or doubled run, never one of another kind.  For ``cosim step``, exactly one of "trial k
recorded and next_input holds u_{k+1}" and "trial k not recorded and next_input still holds u_k".

The exhaustive sweeps of N take a minute or two (each N is a new process): they are marked slow,
and a fast variant takes every few N.
"""

import json
import shutil
import signal
from pathlib import Path

import pytest

import cosim
from cosim.folders import MANIFEST, Folder
from hostile import SMALL_RECIPE, assert_ok, assert_refused, cli, cosim_process, write_recipe

KILLED = -signal.SIGKILL
LAST = 400        # no command of these writes more often: a loop that never completes fails here
RECIPE = SMALL_RECIPE.format(trials=3) + "\n[log]\nrerun = false\nplot = false\n"


def killed_at(argv, n: int, cwd: Path):
    return cosim_process(argv, cwd=cwd, env={"COSIM_TEST_KILL_AT": str(n)})


def each_kill(argv, cwd: Path, stride: int, fresh):
    """Run ``argv`` killed at N = 1, 1 + stride, ... until it completes; yields N after each kill
    (``fresh()`` first readies the folder).  Returns the number of the point it completed at."""
    for n in range(1, LAST, stride):
        fresh()
        outcome = killed_at(argv, n, cwd)
        if outcome.code != KILLED:
            assert_ok(outcome)
            return
        yield n
    pytest.fail(f"cosim {' '.join(map(str, argv))} was still killed at N = {LAST}")


def kind_of(folder: Path) -> str | None:
    try:
        return json.loads((folder / MANIFEST).read_bytes()).get("kind")
    except (FileNotFoundError, ValueError):
        return None


def same_results(a: Path, b: Path, names) -> None:
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), f"{a / name} differs from the unkilled run's"


def trial_names(n: int) -> list[str]:
    return [f"trials/trial_{k:05d}.parquet" for k in range(n)]


# --- cosim run ------------------------------------------------------------------------------------


def check_run(tmp_path: Path, stride: int) -> int:
    recipe = write_recipe(tmp_path, RECIPE)
    ref, work = tmp_path / "ref", tmp_path / "work"
    assert_ok(cli(["run", recipe, "--output", ref, "-q"], cwd=tmp_path))
    expected = [*trial_names(3), "metrics.parquet"]
    kills = 0
    for n in each_kill(["run", recipe, "--output", work, "-q"], tmp_path, stride,
                       lambda: shutil.rmtree(work, ignore_errors=True)):
        kills += 1
        assert kind_of(work) in (None, "simulated"), n
        resumed = cli(["run", "--resume", work, "-q"], cwd=tmp_path)
        if resumed.code != 0:
            assert_refused(resumed, 2)
            assert_ok(cli(["run", recipe, "--output", work, "--fresh", "-q"], cwd=tmp_path))   # a fresh run over it
        same_results(work, ref, expected)
        assert sorted(p.name for p in (work / "trials").iterdir()) == [Path(t).name for t in trial_names(3)], n
    return kills


def test_run_killed_at_every_few_writes_resumes_or_refuses_never_mixes(tmp_path):
    assert check_run(tmp_path, stride=10) >= 4


@pytest.mark.slow
def test_run_killed_at_every_write_resumes_or_refuses_never_mixes(tmp_path):
    assert check_run(tmp_path, stride=1) >= 30


# --- cosim step -----------------------------------------------------------------------------------


def measured_for(run_dir: Path, out: Path) -> None:
    """What the machine (the lti FMU) measured with next_input (as tests/test_step.py's operator)."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    import cosim

    table = pq.read_table(run_dir / "next_input.parquet").to_pydict()
    with cosim.open_plant("lti") as plant:
        u = np.column_stack([np.asarray(table[name], dtype=float) for name in plant.input_names])
        trial = plant.run_trial(u)
    pq.write_table(pa.table({"trial": table["trial"], "time": table["time"], **trial.outputs}), out)


def check_step(tmp_path: Path, stride: int) -> int:
    recipe = write_recipe(tmp_path, RECIPE)
    pristine, ref, work = tmp_path / "pristine", tmp_path / "ref", tmp_path / "work"
    assert_ok(cli(["step", "--init", recipe, "--output", pristine, "--no-rerun"], cwd=tmp_path))
    measured = tmp_path / "m0.parquet"
    measured_for(pristine, measured)
    shutil.copytree(pristine, ref, symlinks=True)
    assert_ok(cli(["step", ref, "--measured", measured], cwd=tmp_path))
    u0, u1 = (pristine / "next_input.csv").read_bytes(), (ref / "next_input.csv").read_bytes()
    assert u0 != u1

    def fresh():
        shutil.rmtree(work, ignore_errors=True)
        shutil.copytree(pristine, work, symlinks=True)

    kills = 0
    for n in each_kill(["step", work, "--measured", measured], tmp_path, stride, fresh):
        kills += 1
        seen = cosim.Run(work).trials                # what a reader sees (a cut step finished first)
        manifest = json.loads((work / MANIFEST).read_bytes())
        assert manifest["kind"] == "manual", n
        recorded = "trials/trial_00000.parquet" in manifest["files"]
        assert seen == int(recorded), f"N = {n}: summary.json counts {seen} trial(s), the manifest {int(recorded)}"
        assert cosim.Session(work).trial == int(recorded), n
        if recorded:
            assert (work / "next_input.csv").read_bytes() == u1, f"N = {n}: trial 0 recorded without u_1"
            same_results(work, ref, ["trials/trial_00000.parquet", "next_input.parquet", "metrics.parquet",
                                     "learner_state.npz"])
            again = cli(["step", work, "--measured", measured], cwd=tmp_path)
            assert_refused(again, 2, "is already recorded as trial 0")
        else:
            assert (work / "next_input.csv").read_bytes() == u0, f"N = {n}: u_0 gone but trial 0 not recorded"
            assert "learner_state.npz" not in manifest["files"], f"N = {n}: a learner state without its trial"
            # at most a cut step's uncommitted leftovers, which no reader takes for a trial
            assert not list(work.glob("trials/*.parquet")), n
            assert all(p.name.endswith((".pending", ".partial")) for p in work.glob("trials/*")), n
            assert_ok(cli(["step", work, "--measured", measured], cwd=tmp_path))
        same_results(work, ref, ["trials/trial_00000.parquet", "next_input.csv", "next_input.parquet",
                                 "metrics.parquet", "learner_state.npz"])
        assert sorted(p.name for p in (work / "trials").iterdir()) == ["trial_00000.parquet"], n
    return kills


def test_step_killed_at_every_few_writes_lands_whole_or_not_at_all(tmp_path):
    assert check_step(tmp_path, stride=8) >= 3     # every write: the slow case below


@pytest.mark.slow
def test_step_killed_at_every_write_lands_whole_or_not_at_all(tmp_path):
    assert check_step(tmp_path, stride=1) >= 15


def test_step_init_killed_at_every_write_is_refused_or_ready(tmp_path):
    """A killed ``cosim step --init`` leaves a folder that step refuses in one line (no first input)
    or a ready one; ``--init --fresh`` over it always works (without --fresh the folder is kept: a run is
    never replaced unasked, even one cut off before its first trial)."""
    recipe = write_recipe(tmp_path, RECIPE)
    ref, work = tmp_path / "ref", tmp_path / "work"
    assert_ok(cli(["step", "--init", recipe, "--output", ref, "--no-rerun"], cwd=tmp_path))
    measured = tmp_path / "m0.parquet"
    measured_for(ref, measured)
    for n in each_kill(["step", "--init", recipe, "--output", work, "--no-rerun"], tmp_path, 12,
                       lambda: shutil.rmtree(work, ignore_errors=True)):
        assert kind_of(work) in (None, "manual"), n
        if (work / "next_input.csv").exists():
            Folder.reopen(work, "run").release()
            assert (work / "next_input.csv").read_bytes() == (ref / "next_input.csv").read_bytes(), n
        stepped = cli(["step", work, "--measured", measured], cwd=tmp_path)
        if stepped.code != 0:
            assert_refused(stepped, 2)
            if kind_of(work) is not None:
                assert_refused(cli(["step", "--init", recipe, "--output", work, "--no-rerun"], cwd=tmp_path), 2,
                               r"holds an earlier run .*--fresh")
            assert_ok(cli(["step", "--init", recipe, "--output", work, "--no-rerun", "--fresh"], cwd=tmp_path))
            assert_ok(cli(["step", work, "--measured", measured], cwd=tmp_path))
        assert kind_of(work) == "manual"


# --- cosim sweep ----------------------------------------------------------------------------------


def check_sweep(tmp_path: Path, stride: int) -> int:
    recipe = write_recipe(tmp_path, RECIPE)
    ref, work = tmp_path / "ref", tmp_path / "work"
    args = [recipe, "--grid", "learner.kappa=0.5,1.0", "--runs", "1", "--trials", "2", "-q"]
    assert_ok(cli(["sweep", *args, "--output", ref], cwd=tmp_path))
    kills = 0
    for n in each_kill(["sweep", *args, "--output", work], tmp_path, stride,
                       lambda: shutil.rmtree(work, ignore_errors=True)):
        kills += 1
        assert kind_of(work) in (None, "simulated"), n
        again = cli(["sweep", *args, "--output", work], cwd=tmp_path)
        if again.code != 0:
            assert_refused(again, 2)
            assert_ok(cli(["sweep", *args, "--output", work, "--fresh"], cwd=tmp_path))
        same_results(work, ref, ["stats.csv", "stats.parquet"])
        jobs = sorted(p.name for p in (work / "jobs").iterdir())
        assert jobs == sorted(p.name for p in (ref / "jobs").iterdir()), n     # no doubled runs
    return kills


def test_sweep_killed_at_every_few_writes_reuses_or_refuses(tmp_path):
    assert check_sweep(tmp_path, stride=15) >= 2


@pytest.mark.slow
def test_sweep_killed_at_every_write_reuses_or_refuses(tmp_path):
    assert check_sweep(tmp_path, stride=1) >= 20
