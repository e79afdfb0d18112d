"""Runs are kept (issue #28, item 2): a recipe's second run goes to a numbered folder beside the
first, an explicit --output over a run is refused unless --fresh, and two runs started together
never share a folder."""

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.errors import ResultsError
from cosim.folders import MANIFEST, Folder, fingerprint, latest_run
from hostile import TreeGuard, assert_ok, assert_refused, assert_trials_intact, cli, write_recipe, SMALL_RECIPE

QUIET_LOG = "\n[log]\nrerun = false\nplot = false\n"


def recipe_file(folder: Path, trials: int = 3, name: str | None = None) -> Path:
    text = SMALL_RECIPE.format(trials=trials) + QUIET_LOG
    if name is not None:
        text = text.replace("[run]\n", f'[run]\nname = "{name}"\n', 1)
    return write_recipe(folder, text)


def assert_complete(run_dir: Path, trials: int, series: str | None) -> dict:
    """The run's manifest is whole: completed, its own fingerprint, every result file it lists
    on disk with the SHA-256 it records, exactly ``trials`` trial files."""
    manifest = json.loads((run_dir / MANIFEST).read_text())
    assert manifest["status"] == "completed" and manifest["kind"] == "simulated"
    assert manifest["fingerprint"] == fingerprint(manifest["provenance"])
    assert manifest.get("series") == series
    listed_trials = sorted(k for k in manifest["files"] if k.startswith("trials/"))
    assert listed_trials == [f"trials/trial_{k:05d}.parquet" for k in range(trials)]
    for relative, digest in manifest["files"].items():
        assert (run_dir / relative).is_file(), relative
        if digest is not None:
            assert hashlib.sha256((run_dir / relative).read_bytes()).hexdigest() == digest, relative
    assert_trials_intact(run_dir, trials)
    assert json.loads((run_dir / "summary.json").read_text())["trials_done"] == trials
    return manifest


def test_two_runs_of_one_recipe_leave_both_and_the_latest_is_the_highest_numbered(tmp_path, monkeypatch):
    recipe = recipe_file(tmp_path, trials=3)
    base = tmp_path / "runs" / "recipe"
    first = cli(["run", recipe, "-q"], cwd=tmp_path)
    assert_ok(first)
    assert first.out.strip().endswith("results in runs/recipe"), first.out
    second = cli(["run", recipe, "--trials", "2", "-q"], cwd=tmp_path)
    assert_ok(second)
    assert second.out.strip().endswith("results in runs/recipe-2 (runs/recipe holds an earlier run)"), second.out
    one, two = assert_complete(base, 3, "recipe"), assert_complete(tmp_path / "runs" / "recipe-2", 2, "recipe")
    assert one["provenance"] == two["provenance"]          # the same recipe, kept twice
    assert (base / "trials" / "trial_00000.parquet").read_bytes() != b""
    assert latest_run(base) == tmp_path / "runs" / "recipe-2"

    # the next number is one past the highest, so that the highest is always the latest
    import shutil

    shutil.rmtree(tmp_path / "runs" / "recipe-2")
    (tmp_path / "runs" / "recipe-3").mkdir()
    (tmp_path / "runs" / "recipe-3" / "notes.txt").write_text("a folder of mine\n")   # passed over, untouched
    other = recipe_file(tmp_path / "other", trials=1, name="recipe-7")     # another recipe's base folder
    assert_ok(cli(["run", other, "-q", "--output", tmp_path / "runs" / "recipe-7"], cwd=tmp_path))
    third = cli(["run", recipe, "--trials", "1", "-q"], cwd=tmp_path)
    assert_ok(third)
    assert "results in runs/recipe-8 (runs/recipe holds an earlier run)" in third.out, third.out
    assert (tmp_path / "runs" / "recipe-3" / "notes.txt").read_text() == "a folder of mine\n"
    assert latest_run(base) == tmp_path / "runs" / "recipe-8"
    (tmp_path / "runs" / "recipe-8" / MANIFEST).unlink()     # not a run of this series any more
    assert latest_run(base) == base                           # recipe-7 is another recipe's

    # RECIPE --resume continues the latest run, and says which
    assert_ok(cli(["run", recipe, "--trials", "1", "-q"], cwd=tmp_path))     # runs/recipe-9
    resumed = cli(["run", recipe, "--resume", "--trials", "2", "-q"], cwd=tmp_path)
    assert_ok(resumed)
    assert resumed.err.strip() == f"cosim: resuming runs/recipe-9, the latest run of {recipe}", resumed.err
    assert_complete(tmp_path / "runs" / "recipe-9", 2, "recipe")

    # the Python API follows the same rule
    import cosim

    monkeypatch.chdir(tmp_path)
    assert cosim.run(recipe, trials=1).output == Path("runs") / "recipe-10"
    # a numbered run replaced with --fresh stays in its series
    assert_ok(cli(["run", recipe, "--trials", "1", "--output", "runs/recipe-10", "--fresh", "-q"], cwd=tmp_path))
    assert_complete(tmp_path / "runs" / "recipe-10", 1, "recipe")
    assert latest_run(base) == tmp_path / "runs" / "recipe-10"


def test_an_explicit_output_over_a_run_is_refused_and_fresh_replaces_it(tmp_path):
    recipe = recipe_file(tmp_path, trials=3)
    out = tmp_path / "out"
    assert_ok(cli(["run", recipe, "--output", out, "-q"], cwd=tmp_path))
    with TreeGuard(tmp_path) as guard:
        again = cli(["run", recipe, "--output", out, "--trials", "2", "-q"], cwd=tmp_path)
    guard.assert_untouched()
    assert_refused(again, 2, rf"^cosim: error: {out}: holds an earlier run \(3 trials, completed\); cosim never "
                             r"replaces a run unasked: add --fresh .* cosim run --resume ")
    assert_complete(out, 3, None)

    # a run that never finished (claimed, then cut off before its first trial) is kept too
    partial = tmp_path / "partial"
    Folder.claim(partial, "run", {"a": 1}).release()
    assert_refused(cli(["run", recipe, "--output", partial, "-q"], cwd=tmp_path), 2,
                   r"holds an earlier run \(0 trials, not finished\).*--fresh")

    fresh = cli(["run", recipe, "--output", out, "--trials", "2", "--fresh", "-q"], cwd=tmp_path)
    assert_ok(fresh)
    assert fresh.out.strip().endswith(f"results in {out}"), fresh.out
    assert_complete(out, 2, None)                     # trial 2 of the first run is gone with it
    assert not (out / "trials" / "trial_00002.parquet").exists()
    assert_refused(cli(["run", recipe, "--fresh", "-q"], cwd=tmp_path), 2, r"--fresh: expected RECIPE --output")

    import cosim

    with pytest.raises(ResultsError, match="holds an earlier run") as refused:
        cosim.run(recipe, trials=1, output=out)
    assert refused.value.exit_code == 2
    assert cosim.run(recipe, trials=1, output=out, fresh=True).trials == 1


def test_two_runs_started_together_claim_distinct_numbers(tmp_path):
    recipe = recipe_file(tmp_path, trials=2)
    running = Folder.claim(tmp_path / "runs" / "recipe", "run", {"a": 1})    # a run still going: locked
    try:
        beside = cli(["run", recipe, "--trials", "1", "-q"], cwd=tmp_path)
    finally:
        running.release()
    assert_ok(beside)
    assert beside.out.strip().endswith("results in runs/recipe-2 (runs/recipe holds an earlier run)"), beside.out
    started = [subprocess.Popen([sys.executable, "-m", "cosim", "run", str(recipe), "-q"], cwd=tmp_path,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outputs = []
    for process in started:
        out, err = process.communicate(timeout=120)
        assert process.returncode == 0, err
        outputs.append(out.strip().rsplit("results in ", 1)[1])
    assert sorted(outputs) == ["runs/recipe-3 (runs/recipe holds an earlier run)",
                               "runs/recipe-4 (runs/recipe holds an earlier run)"], outputs
    assert_complete(tmp_path / "runs" / "recipe-2", 1, "recipe")
    for name in ("recipe-3", "recipe-4"):
        assert_complete(tmp_path / "runs" / name, 2, "recipe")
