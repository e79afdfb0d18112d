"""The run's rerun recording is written by a process of its own (cosim.recording).

Real runs of the real command: the run's process never imports rerun, yet its run.rrd holds every
trial; Ctrl-C to the whole process group (as a terminal sends it) still leaves a recording of the
completed trials; a recording process that dies costs the view, not the run; ``--no-rerun`` gives the
same results without a recording.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from hostile import SMALL_RECIPE, assert_trials_intact, write_recipe

psutil = pytest.importorskip("psutil")


def convergence_rows(rrd: Path) -> list[int]:
    from rerun.chunk import RrdReader

    chunks = [c.to_record_batch() for c in RrdReader(rrd).stream().to_chunks()
              if c.entity_path == "/convergence/learning" and not c.is_static]
    if not chunks:
        return []
    return sorted(pa.Table.from_batches(chunks).column("iteration").to_pylist())


_STARTED: list[subprocess.Popen] = []


def start(argv: list[str], cwd: Path) -> subprocess.Popen:
    """``python -m cosim ARGV`` in a session of its own, as a terminal would start it."""
    proc = subprocess.Popen([sys.executable, "-m", "cosim", *map(str, argv)], cwd=cwd, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    _STARTED.append(proc)
    return proc


@pytest.fixture(autouse=True)
def _no_run_left_behind():
    """A failed assertion must not leave a 20 000-trial run (and its recording) going on."""
    yield
    while _STARTED:
        proc = _STARTED.pop()
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()


def wait_for(path: Path, proc: subprocess.Popen, limit: float = 60.0) -> None:
    deadline = time.monotonic() + limit
    while not path.exists():
        assert proc.poll() is None, f"cosim ended early: {proc.communicate()}"
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.01)


def test_the_run_process_never_imports_rerun_and_its_recording_holds_every_trial(tmp_path):
    recipe = write_recipe(tmp_path, SMALL_RECIPE.format(trials=7))
    script = ("import sys; from cosim.cli import main; code = main(sys.argv[1:]); "
              "print('rerun imported:', 'rerun' in sys.modules); sys.exit(code)")
    done = subprocess.run([sys.executable, "-c", script, "run", str(recipe), "--output", str(tmp_path / "run"), "-q"],
                          capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "rerun imported: False" in done.stdout
    assert convergence_rows(tmp_path / "run" / "run.rrd") == list(range(7))
    metrics = json.loads((tmp_path / "run" / "summary.json").read_text())["metrics"]
    assert len(metrics) == 7


def test_no_rerun_gives_the_same_results_without_a_recording(tmp_path):
    recipe = write_recipe(tmp_path, SMALL_RECIPE.format(trials=4))
    for name, extra in (("with", []), ("without", ["--no-rerun"])):
        done = subprocess.run([sys.executable, "-m", "cosim", "run", str(recipe), "--output", str(tmp_path / name),
                               "-q", *extra], capture_output=True, text=True, cwd=tmp_path)
        assert done.returncode == 0, done.stderr
    assert (tmp_path / "with" / "run.rrd").exists() and not (tmp_path / "without" / "run.rrd").exists()
    for k in range(4):
        a, b = (pq.read_table(tmp_path / d / "trials" / f"trial_{k:05d}.parquet") for d in ("with", "without"))
        assert a.equals(b)


def test_ctrl_c_to_the_process_group_leaves_a_recording_of_the_completed_trials(tmp_path):
    """SIGINT reaches the run and its recording process alike; the recording process ignores it,
    is told to close by the run, and writes every trial the run completed."""
    recipe = write_recipe(tmp_path, SMALL_RECIPE.format(trials=20_000).replace("samples = 101", "samples = 2001"))
    run_dir = tmp_path / "run"
    proc = start(["run", recipe, "--output", run_dir, "-q"], tmp_path)
    wait_for(run_dir / "trials" / "trial_00020.parquet", proc)
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    done = assert_trials_intact(run_dir)
    assert done >= 21
    assert convergence_rows(run_dir / "run.rrd") == list(range(done))
    assert not _in_group(proc.pid), "a process of the run outlived it"


def test_a_recording_process_that_dies_costs_the_view_not_the_run(tmp_path):
    trials = 400
    recipe = write_recipe(tmp_path, SMALL_RECIPE.format(trials=trials).replace("samples = 101", "samples = 2001"))
    run_dir = tmp_path / "run"
    proc = start(["run", recipe, "--output", run_dir, "-q"], tmp_path)
    wait_for(run_dir / "trials" / "trial_00002.parquet", proc)
    children = [c for c in psutil.Process(proc.pid).children() if "cosim.recording" in " ".join(c.cmdline())]
    assert len(children) == 1, [c.cmdline() for c in psutil.Process(proc.pid).children()]
    children[0].kill()
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("cosim: warning: the rerun recording stopped at trial "), err
    assert str(run_dir / "run.rrd") in lines[0] and "the run goes on" in lines[0]
    assert_trials_intact(run_dir, trials)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "completed" and len(summary["metrics"]) == trials
    assert np.isfinite([m["e_rms"] for m in summary["metrics"]]).all()


def _in_group(pgid: int) -> list[int]:
    left = []
    for p in psutil.process_iter():
        try:
            if os.getpgid(p.pid) == pgid and p.status() != psutil.STATUS_ZOMBIE:
                left.append(p.pid)
        except (psutil.Error, ProcessLookupError):
            pass
    return left


def test_a_sweeps_outputs_come_back_whole_from_the_recording_process(tmp_path):
    """sweep.rrd and sweep.png are made by the recording process; the PNG comes back through its pipe,
    so one larger than a pipe's buffer (64 KiB) must arrive whole, not deadlock the sweep's end."""
    import io

    from matplotlib.image import imread

    from cosim.recording import PointLabel, SweepOutputs

    points = [PointLabel(i, f"case {i} with a long label") for i in range(12)]
    rng = np.random.default_rng(0)
    stats = [{"point": p.index, "trial": k, "runs": 5, "mean_eps": float(rng.normal()), "var_eps": 0.01 * (k + 1),
              "norm2": float(np.exp(-0.1 * k - 0.01 * p.index + 0.5 * rng.normal()))}
             for p in points for k in range(60)]
    png = SweepOutputs().finish(tmp_path / "sweep.rrd", "test", points, stats, "a title")
    assert len(png) > 1 << 16, "the test needs a PNG larger than a pipe buffer"
    image = imread(io.BytesIO(png), format="png")
    assert image.shape[:2] == (420, 700)            # 7 x 4.2 in at 100 dpi
    assert (tmp_path / "sweep.rrd").stat().st_size > 0
