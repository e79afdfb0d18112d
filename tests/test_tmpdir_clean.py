"""TMPDIR is left as it was found: every run and sweep removes the folders it made there (FMU
extractions, an ``.ssp``'s, an isolated child's, the sweep workers'), whichever way it ends.

Each case runs the real ``python -m cosim`` with TMPDIR set to a fresh empty folder and asserts the
folder is empty afterwards.  (A Ctrl-C'd run, also one stopped hard while an ``isolate = "never"`` FMU
hangs in native code, is checked in test_hostile_fmus.py, whose runs have their own TMPDIR.)
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hostile import SMALL_RECIPE, assert_ok, cosim_process, write_recipe  # noqa: E402

from cosim.fmu import build as fmu_build  # noqa: E402
from cosim.fmu.ssp import system_from_table, write_ssp  # noqa: E402

SYSTEM = """[run]
trials = 2
[plant]
system = "series.ssp"
ilc_input = ["a.u"]
ilc_enters = "input"
isolate = "{isolate}"
step = 0.1
[reference]
samples = 20
kind = "point_to_point"
[learner]
kind = "heuristic"
[log]
rerun = false
"""


def _lti_copy(folder: Path) -> Path:
    copy = folder / "vendor.fmu"
    shutil.copy(fmu_build.build_fmu("lti", 2).path, copy)
    return copy


def _series(folder: Path) -> None:
    spec = system_from_table({"components": {"a": {"fmu": "lti"}, "b": {"fmu": "lti"}},
                              "connections": ["a.y -> b.u"], "inputs": ["a.u"], "outputs": ["b.y"]},
                             "[plant.system]", folder)
    write_ssp(folder / "series.ssp", spec)


CASES = {
    "run": (lambda w: SMALL_RECIPE.format(trials=3) + "[log]\nrerun = false\n", ["run", "{recipe}", "-q"]),
    "run-isolated": (lambda w: SMALL_RECIPE.format(trials=2).replace('fmu = "lti"', f'fmu = "{_lti_copy(w)}"\n'
                                                                     'isolate = "always"') + "[log]\nrerun = false\n",
                     ["run", "{recipe}", "-q"]),
    "system-ssp": (lambda w: _series(w) or SYSTEM.format(isolate="never"), ["run", "{recipe}", "-q"]),
    "system-ssp-isolated": (lambda w: _series(w) or SYSTEM.format(isolate="always"), ["run", "{recipe}", "-q"]),
    "sweep-workers-2": (lambda w: SMALL_RECIPE.format(trials=2) + "[log]\nrerun = false\n",
                        ["sweep", "{recipe}", "--runs", "4", "--workers", "2", "-q"]),
    "sweep-system-workers-2": (lambda w: _series(w) or SYSTEM.format(isolate="never"),
                               ["sweep", "{recipe}", "--runs", "2", "--workers", "2", "-q"]),
}


#: the default run's case (the others, ~4 s each, under the slow marker): a sweep of an .ssp on two workers
#: (the .ssp's folder, the workers' FMU extractions); an isolated child's folder is checked in test_hostile_fmus.py
FAST = ("sweep-system-workers-2",)


@pytest.mark.parametrize("case", [c if c in FAST else pytest.param(c, marks=pytest.mark.slow) for c in sorted(CASES)])
def test_tmpdir_is_empty_after_the_command(case, tmp_path):
    make, argv = CASES[case]
    work = tmp_path / "work"
    work.mkdir()
    recipe = write_recipe(work, make(work))
    tmp = tmp_path / "TMPDIR"
    tmp.mkdir()
    outcome = cosim_process([str(recipe) if a == "{recipe}" else a for a in argv], cwd=work, env={"TMPDIR": str(tmp)})
    assert_ok(outcome)
    assert sorted(p.name for p in tmp.iterdir()) == []


def test_tmpdir_is_empty_after_a_ctrl_c_of_a_sweep(tmp_path):
    """Ctrl-C while the workers run: they are killed without cleaning up; the parent removes their folder."""
    work = tmp_path / "work"
    recipe = write_recipe(work, SMALL_RECIPE.format(trials=200).replace("samples = 101", "samples = 20001")
                          + "[log]\nrerun = false\n")
    tmp = tmp_path / "TMPDIR"
    tmp.mkdir()
    process = subprocess.Popen([sys.executable, "-m", "cosim", "sweep", str(recipe), "--runs", "8", "--workers", "2",
                                "-q"], cwd=work, env={**__import__("os").environ, "TMPDIR": str(tmp)},
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not any(p.name.startswith("cosim-sweep-") and any(p.iterdir()) for p in tmp.iterdir()):
        assert process.poll() is None and time.monotonic() < deadline, process.communicate()
        time.sleep(0.05)
    time.sleep(0.3)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=30)
    assert process.returncode == 130, err
    assert sorted(p.name for p in tmp.iterdir()) == []
