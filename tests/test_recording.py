"""The run's rerun recording is written by a process of its own (cosim.recording).

Real runs of the real command: the run's process never imports rerun, yet its run.rrd holds every
trial; Ctrl-C to the whole process group (as a terminal sends it) still leaves a recording of the
completed trials; a recording process that dies costs the view, not the run; ``--no-rerun`` gives the
same results without a recording.
"""

import json
import pickle
import re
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


def start(argv: list[str], cwd: Path, env: dict | None = None) -> subprocess.Popen:
    """``python -m cosim ARGV`` in a session of its own, as a terminal would start it."""
    proc = subprocess.Popen([sys.executable, "-m", "cosim", *map(str, argv)], cwd=cwd, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                            env={**os.environ, **(env or {})})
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
    """SIGINT reaches the run (the recording process leads a group of its own); the run tells the
    recording process to close, and it writes every trial the run completed, well within the 1 s a
    stopped run gives it once it has started."""
    recipe = write_recipe(tmp_path, SMALL_RECIPE.format(trials=20_000).replace("samples = 101", "samples = 2001"))
    run_dir = tmp_path / "run"
    proc = start(["run", recipe, "--output", run_dir, "-q"], tmp_path)
    wait_for(run_dir / "run.rrd", proc)          # the recording process has rerun and the first trial
    wait_for(run_dir / "trials" / f"trial_{landed(run_dir) + 30:05d}.parquet", proc)
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert len(err.splitlines()) == 1 and err.startswith("cosim: interrupted; "), err
    done = assert_trials_intact(run_dir)
    assert convergence_rows(run_dir / "run.rrd") == list(range(done))
    assert not _in_group(proc.pid), "a process of the run outlived it"


def landed(run_dir: Path) -> int:
    return len(list((run_dir / "trials").glob("trial_*.parquet")))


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
    assert ": the recording process was killed by signal 9 before it finished; " in lines[0], err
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


# --- the recording process watched like an isolated FMU -------------------------------------------
#
# A recorder that stops, hangs, dies or answers garbage never delays the run nor changes its results:
# it is killed (its whole process group), the run warns once, and run.rrd keeps what was flushed.

LONG_RUN = SMALL_RECIPE.format(trials=20_000).replace("samples = 101", "samples = 2001")
#: the README's promise for Ctrl-C and SIGTERM, and slack for a loaded two-core machine
STOP_BOUND = 2.0 + 0.5


def recorder_of(proc: subprocess.Popen, limit: float = 30.0) -> psutil.Process:
    """The run's recording process (the child of cosim, not its guardian, a child of the recorder)."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        found = [c for c in psutil.Process(proc.pid).children() if "cosim.recording" in " ".join(c.cmdline())]
        if found:
            assert len(found) == 1, [c.cmdline() for c in found]
            return found[0]
        time.sleep(0.01)
    raise AssertionError("no recording process")


def gone(pid: int, limit: float = 3.0) -> bool:
    """Whether the process ``pid`` and every process of its group have ended within ``limit`` s."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        try:
            alive = psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            alive = False
        if not alive and not _in_group(pid):
            return True
        time.sleep(0.02)
    return False


def recording_warning(err: str) -> str:
    lines = [line for line in err.splitlines() if line.startswith("cosim: warning: the rerun recording stopped")]
    assert len(lines) == 1, err
    assert "Traceback" not in err, err
    return lines[0]


def flushed_in(line: str) -> int:
    match = re.search(r"keeps the (\d+) trials? it flushed before", line)
    assert match, line
    return int(match.group(1))


@pytest.mark.parametrize("signum, to_group", [
    (signal.SIGINT, False), (signal.SIGTERM, False),
    # the recorder leads its own group, so a terminal's Ctrl-C is the run's alone (as above)
    pytest.param(signal.SIGINT, True, marks=pytest.mark.slow)], ids=["sigint", "sigterm", "sigint-to-group"])
def test_a_stopped_recorder_never_delays_ctrl_c_or_sigterm(tmp_path, signum, to_group):
    recipe = write_recipe(tmp_path, LONG_RUN)
    run_dir = tmp_path / "run"
    proc = start(["run", recipe, "--output", run_dir, "-q"], tmp_path)
    recorder = recorder_of(proc)
    wait_for(run_dir / "run.rrd", proc)
    recorder.suspend()                                              # SIGSTOP, mid-run
    # the run goes on while its recorder is stopped
    wait_for(run_dir / "trials" / f"trial_{landed(run_dir) + 20:05d}.parquet", proc)
    signalled = time.monotonic()
    (os.killpg if to_group else os.kill)(proc.pid, signum)
    out, err = proc.communicate(timeout=30)     # end of file too: nothing left holds the run's stderr
    took = time.monotonic() - signalled
    assert proc.returncode == (130 if signum == signal.SIGINT else 143), err
    assert took < STOP_BOUND, f"{took:.2f} s from the signal to the end of cosim run"
    assert gone(recorder.pid), "the recording process outlived the run"
    line = recording_warning(err)
    assert line.startswith("cosim: warning: the rerun recording stopped while closing: the recording process did "
                           "not finish its file within 1 s, so it was killed; "), line
    assert str(run_dir / "run.rrd") in line
    last = err.splitlines()[-1]
    assert last.startswith("cosim: interrupted; " if signum == signal.SIGINT else "cosim: terminated; "), err
    assert len(err.splitlines()) == 2, err
    done = assert_trials_intact(run_dir)
    assert done > 20
    # resumable, and its recording whole again: test_a_stopped_run_resumed_has_its_whole_recording_again (slow)


def test_kill_9_of_the_run_takes_its_stopped_recorder_along(tmp_path):
    """The run's process cannot clean up after a SIGKILL: the recorder's guardian sees its lifeline
    close and kills the group, stopped or not (and the kernel's PDEATHSIG kills the recorder)."""
    recipe = write_recipe(tmp_path, LONG_RUN)
    run_dir = tmp_path / "run"
    proc = start(["run", recipe, "--output", run_dir, "-q"], tmp_path)
    recorder = recorder_of(proc)
    wait_for(run_dir / "run.rrd", proc)
    recorder.suspend()
    proc.kill()
    proc.wait(timeout=10)
    assert gone(recorder.pid), "a stopped recording process outlived a kill -9 of its run"


def test_a_recorder_started_from_another_thread_dies_with_its_parent(tmp_path):
    """A recorder started from a thread (an API call from a worker thread), stopped, then its parent
    killed: the guardian and PR_SET_PDEATHSIG both end it."""
    script = ("import threading, time, sys; from cosim.recording import RecordingProcess\n"
              "box = []\n"
              "t = threading.Thread(target=lambda: box.append(RecordingProcess('t', path=sys.argv[1])))\n"
              "t.start(); t.join()\n"
              "while not box[0]._channel.ready: time.sleep(0.01)\n"      # its guardian is forked by then
              "print(box[0].pid, flush=True); time.sleep(600)\n")
    parent = subprocess.Popen([sys.executable, "-c", script, str(tmp_path / "r.rrd")], stdout=subprocess.PIPE,
                              text=True, start_new_session=True)
    _STARTED.append(parent)
    pid = int(parent.stdout.readline())
    os.kill(pid, signal.SIGSTOP)
    parent.kill()
    parent.wait()
    assert gone(pid), "the recording process outlived its parent"


def test_a_recorder_killed_mid_run_leaves_the_trials_it_flushed_readable(tmp_path):
    """SIGKILL of the recorder at trial 60 (batches of 25 to a file): the run completes with one
    warning naming the trials the file keeps, and rerun's reader reads exactly those."""
    trials = 100
    recipe = write_recipe(tmp_path, SMALL_RECIPE.format(trials=trials))
    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "cosim", "run", recipe, "--output", run_dir, "-q"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120, env={**os.environ, "COSIM_TEST_RECORDER": "die@trial:60"})
    assert proc.returncode == 0, proc.stderr
    line = recording_warning(proc.stderr)
    assert len(proc.stderr.splitlines()) == 1, proc.stderr
    # the run may be done before the recorder (importing rerun) reaches trial 60
    assert re.match(r"cosim: warning: the rerun recording stopped (at trial \d+|while closing): the recording "
                    r"process was killed by signal 9 before it finished; ", line), line
    kept = flushed_in(line)
    assert 50 <= kept <= 60, line     # two batches; more only if the run paused and the recorder flushed
    assert convergence_rows(run_dir / "run.rrd") == list(range(kept))
    assert_trials_intact(run_dir, trials)
    metrics = json.loads((run_dir / "summary.json").read_text())["metrics"]
    assert len(metrics) == trials


@pytest.mark.slow    # FINISH_BASE s of waiting; fast variant: test_a_recorder_that_fails_at_the_end_costs_a_bounded_wait
def test_a_recorder_that_hangs_at_the_end_is_killed_after_its_deadline(tmp_path):
    from cosim.recording import FINISH_BASE

    recipe = write_recipe(tmp_path, SMALL_RECIPE.format(trials=10))
    run_dir = tmp_path / "run"
    proc = start(["run", recipe, "--output", run_dir, "-q"], tmp_path, env={"COSIM_TEST_RECORDER": "hang@close"})
    recorder = recorder_of(proc)
    started = time.monotonic()
    out, err = proc.communicate(timeout=60)
    took = time.monotonic() - started
    assert proc.returncode == 0, err
    line = recording_warning(err)
    assert len(err.splitlines()) == 1, err
    assert line.startswith("cosim: warning: the rerun recording stopped while closing: the recording process did not "
                           f"finish its file within {FINISH_BASE:g} s, so it was killed; "), line
    assert FINISH_BASE < took < FINISH_BASE + 15, took
    assert gone(recorder.pid)
    kept = flushed_in(line)
    assert convergence_rows(run_dir / "run.rrd") == list(range(kept)) and kept >= 5
    assert_trials_intact(run_dir, 10)


@pytest.mark.slow    # the run's one-line warning; the reply itself: test_a_pickled_reply_is_never_unpickled
def test_a_pickled_reply_mid_run_costs_one_warning_and_is_never_loaded(tmp_path):
    planted = tmp_path / "planted"
    recipe = write_recipe(tmp_path, SMALL_RECIPE.format(trials=8))
    run_dir = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "cosim", "run", recipe, "--output", run_dir, "-q"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, "COSIM_TEST_RECORDER": f"pickle:{planted}@trial:2"})
    assert done.returncode == 0, done.stderr
    line = recording_warning(done.stderr)
    assert len(done.stderr.splitlines()) == 1, done.stderr
    assert re.match(r"cosim: warning: the rerun recording stopped (at trial \d|while closing): the recording process "
                    r"sent a reply that is not in cosim's format \(it is ignored\), so it was killed; ", line), line
    assert not planted.exists()
    assert_trials_intact(run_dir, 8)
    assert json.loads((run_dir / "summary.json").read_text())["status"] == "completed"


@pytest.mark.slow    # a long run resumed with its recording: 15 s on a loaded machine
def test_a_stopped_run_resumed_has_its_whole_recording_again(tmp_path):
    recipe = write_recipe(tmp_path, LONG_RUN)
    run_dir = tmp_path / "run"
    proc = start(["run", recipe, "--output", run_dir, "-q"], tmp_path)
    recorder = recorder_of(proc)
    wait_for(run_dir / "run.rrd", proc)
    recorder.suspend()
    os.kill(proc.pid, signal.SIGINT)
    proc.communicate(timeout=30)
    assert proc.returncode == 130
    done = assert_trials_intact(run_dir)
    resumed = subprocess.run([sys.executable, "-m", "cosim", "run", "--resume", str(run_dir), "--trials",
                              str(done + 2), "-q"], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert resumed.returncode == 0, resumed.stderr
    assert_trials_intact(run_dir, done + 2)
    assert convergence_rows(run_dir / "run.rrd") == list(range(done + 2))


# --- the recorder driven from this process: hooks and limits --------------------------------------


@pytest.fixture
def recorder_env(monkeypatch):
    """A fresh recording process per test (no spare), with ``COSIM_TEST_RECORDER`` set by ``hook``."""
    from cosim import recording

    monkeypatch.setattr(recording, "_spare", None)

    def make(hook: str | None = None, trials: int = 10, **options):
        if hook is None:
            monkeypatch.delenv("COSIM_TEST_RECORDER", raising=False)
        else:
            monkeypatch.setenv("COSIM_TEST_RECORDER", hook)
        rec = recording.RecordingProcess("test", trials=trials, **options)
        _RECORDERS.append(rec)
        return rec

    yield make
    while _RECORDERS:
        _RECORDERS.pop().abandon()


_RECORDERS: list = []


def send_trial(rec, k: int, samples: int = 101) -> None:
    t = np.arange(samples) * 0.01
    signals = {name: np.sin(t + k + i)[:, None] for i, name in enumerate(("y", "z", "u", "e", "r"))}
    rec.log_trial(k, t, signals, {"e_rms": 1.0 / (k + 1), "z_rms": 2.0 / (k + 1)}, signals["e"])


def until(condition, limit: float = 30.0) -> None:
    deadline = time.monotonic() + limit
    while not condition():
        assert time.monotonic() < deadline, "never happened"
        time.sleep(0.01)


def failure_of(rec) -> str:
    from cosim.recording import RecordingFailed

    with pytest.raises(RecordingFailed) as caught:
        rec.close()
    return caught.value.reason


@pytest.mark.parametrize("hook, reason", [
    ("garbage@start", "the recording process sent a reply that is not in cosim's format (it is ignored), so it was "
                      "killed"),
    ("oversize@start", "the recording process sent a reply of 4097 bytes, over the 4096-byte limit (it is ignored), "
                       "so it was killed"),
    ("badpng@start", "the recording process sent an image that is not a PNG (it is ignored), so it was killed"),
    ("exit@start", "the recording process exited with code 3 before it finished"),
    ("die@start", "the recording process was killed by signal 9 before it finished"),
])
def test_a_recorder_that_answers_wrong_or_ends_early_is_one_reason(recorder_env, tmp_path, hook, reason):
    rec = recorder_env(hook, path=tmp_path / "r.rrd")
    pid = rec.pid
    assert failure_of(rec) == reason
    assert gone(pid)


def test_a_pickled_reply_is_never_unpickled(recorder_env, tmp_path):
    """The old reply format was a pickle: one that creates a file when loaded is refused unread, raw or
    inside a frame of the new format."""
    planted = tmp_path / "planted"
    rec = recorder_env(f"pickle:{planted}@start", path=tmp_path / "r.rrd")
    assert failure_of(rec) == ("the recording process sent a reply that is not in cosim's format (it is ignored), so "
                               "it was killed")
    assert not planted.exists()
    # the payload is live: loaded, it creates the file (so the assertion above could fail)
    from cosim.recording import _Planted

    probe = tmp_path / "probe"
    code = f"import pickle, sys; pickle.loads(sys.stdin.buffer.read())"
    subprocess.run([sys.executable, "-c", code], input=pickle.dumps(_Planted(str(probe))), check=True)
    assert probe.exists()


@pytest.mark.parametrize("payload, failure", [
    ("pickle", "the recording process sent a reply that is not JSON (it is ignored), so it was killed"),
    (b"\xff\xfe not utf-8", "the recording process sent a reply that is not JSON (it is ignored), so it was killed"),
    ([1, 2], "the recording process sent a reply of an unknown kind (it is ignored), so it was killed"),
    ({"reply": "run_this"}, "the recording process sent a reply of an unknown kind (it is ignored), so it was killed"),
    ({"reply": "flushed", "trials": -1}, "the recording process sent a flushed-trials count that is not a whole "
                                         "number (it is ignored), so it was killed"),
    ({"reply": "flushed", "trials": True}, "the recording process sent a flushed-trials count that is not a whole "
                                           "number (it is ignored), so it was killed"),
    ({"reply": "error", "message": 3}, "the recording process sent an error without a message (it is ignored), so "
                                       "it was killed"),
    ({"reply": "error", "message": "bad\x1b[2J\n\tthing" + "x" * 1000}, "bad?[2J thing" + "x" * 487),
], ids=["pickle-in-frame", "not-utf8", "json-list", "unknown-reply", "negative-count", "boolean-count",
        "error-without-message", "error-with-escapes"])
def test_a_well_framed_reply_is_checked_before_use(recorder_env, tmp_path, payload, failure):
    """Each field of a frame is checked; an error's message reaches the warning as one printable line
    of at most 500 characters (an escape sequence from the child is not passed to the terminal)."""
    from cosim.recording import _Channel, _Planted, _frame, _take

    planted = tmp_path / "planted"
    if payload == "pickle":
        payload = pickle.dumps(_Planted(str(planted)))
    elif not isinstance(payload, bytes):
        payload = json.dumps(payload).encode()
    channel = _Channel(_take())
    try:
        channel._frames(bytearray(_frame(b"j", payload)))
        assert channel.failure == failure
    finally:
        channel.abandon()
    assert not planted.exists()


def test_an_error_in_the_recorder_reaches_the_run_as_its_one_line(recorder_env, tmp_path):
    from cosim.recording import RecordingFailed

    rec = recorder_env(path=tmp_path / "r.rrd")
    t = np.arange(11) * 0.1
    rec.log_trial(0, t, {"y": t[:, None]}, {"e_rms": 1.0}, t[:, None])      # no "e": the child cannot draw it
    until(lambda: rec._channel.failure is not None)
    with pytest.raises(RecordingFailed) as caught:
        send_trial(rec, 1)
    assert caught.value.reason == "KeyError: 'e'"


def test_a_recorder_stopped_mid_run_is_dropped_without_waiting(recorder_env, tmp_path, monkeypatch):
    """With its queue not full, the run never waits for a stopped recorder; once data has waited
    unread for STALL_LIMIT s, the recorder is killed and the next trial says so."""
    from cosim import recording

    monkeypatch.setattr(recording, "STALL_LIMIT", 1.0)
    rec = recorder_env(path=tmp_path / "r.rrd", trials=1000)
    until(lambda: rec._channel.ready)
    os.kill(rec.pid, signal.SIGSTOP)
    pid, started, slowest = rec.pid, time.monotonic(), 0.0
    with pytest.raises(recording.RecordingFailed) as caught:
        for k in range(100_000):
            before = time.monotonic()
            send_trial(rec, k, samples=2001)
            slowest = max(slowest, time.monotonic() - before)
            time.sleep(0.005)
    assert slowest < 0.2, f"a trial waited {slowest:.2f} s for a stopped recorder"
    assert 1.0 < time.monotonic() - started < 5.0
    assert re.fullmatch(r"the recording process read nothing for 1\.\d s \(stopped or hung\?\), so it was killed",
                        caught.value.reason), caught.value.reason
    assert gone(pid)


def test_a_full_queue_waits_at_most_full_wait_for_a_recorder_that_reads_nothing(recorder_env, tmp_path, monkeypatch):
    from cosim import recording

    monkeypatch.setattr(recording, "BACKLOG_BYTES", 1 << 20)
    monkeypatch.setattr(recording, "FULL_WAIT", 0.3)
    monkeypatch.setattr(recording, "STALL_LIMIT", 100.0)
    rec = recorder_env(path=tmp_path / "r.rrd", trials=1000)
    until(lambda: rec._channel.ready)
    os.kill(rec.pid, signal.SIGSTOP)
    started = time.monotonic()
    with pytest.raises(recording.RecordingFailed) as caught:
        for k in range(1000):
            send_trial(rec, k, samples=2001)     # 96 kB a trial: the socket's buffer and 1 MiB fill
    assert time.monotonic() - started < 0.3 + 1.0
    assert re.fullmatch(r"the recording process fell more than 1 MiB of trials behind the run and read nothing for "
                        r"\d+\.\d s \(stopped or hung\?\), so it was killed", caught.value.reason), caught.value.reason


def test_a_pending_ctrl_c_never_waits_for_a_full_queue(recorder_env, tmp_path, monkeypatch):
    """Inside watchdog.deferred() a Ctrl-C is held until the section ends: a wait there would hold
    the stop, so with one pending the message is queued past the limit instead."""
    from cosim import recording, watchdog

    monkeypatch.setattr(recording, "BACKLOG_BYTES", 1 << 20)
    monkeypatch.setattr(recording, "FULL_WAIT", 100.0)
    rec = recorder_env(path=tmp_path / "r.rrd", trials=1000)
    until(lambda: rec._channel.ready)
    os.kill(rec.pid, signal.SIGSTOP)
    monkeypatch.setattr(watchdog, "_deferred", KeyboardInterrupt)
    started = time.monotonic()
    for k in range(40):
        send_trial(rec, k, samples=2001)
    assert time.monotonic() - started < 1.0
    assert rec._channel.held > 1 << 20


@pytest.mark.parametrize("hook, reason", [
    ("hang@trial:3", "the recording process did not finish its file within 1 s, so it was killed"),
    ("stop@close", "the recording process did not finish its file within 1 s, so it was killed"),
    ("die@close", "the recording process was killed by signal 9 before it finished"),
])
def test_a_recorder_that_fails_at_the_end_costs_a_bounded_wait(recorder_env, tmp_path, monkeypatch, hook, reason):
    from cosim import recording

    monkeypatch.setattr(recording, "FINISH_BASE", 1.0)
    rec = recorder_env(hook, path=tmp_path / "r.rrd")
    for k in range(10):
        send_trial(rec, k)
    # the hook, not rerun's import, is what the deadline meets: the child has taken the trials it can
    until(lambda: rec.flushed == (0 if hook.startswith("hang@trial") else 10))
    until(lambda: rec._channel.ready)
    pid, started = rec.pid, time.monotonic()
    assert failure_of(rec) == reason
    assert time.monotonic() - started < 1.0 + 2.5
    assert gone(pid)


def test_a_recorder_between_trials_flushes_so_a_kill_keeps_them(recorder_env, tmp_path):
    """Trials held for a batch go to the file once the run has sent nothing for IDLE_FLUSH s; a
    recorder killed then leaves a file (without its footer) that rerun reads to its last message."""
    from rerun.chunk import RrdReader

    path = tmp_path / "r.rrd"
    rec = recorder_env(path=path, trials=100)       # batches of 25
    for k in range(3):
        send_trial(rec, k)
    until(lambda: rec.flushed == 3)
    os.kill(rec.pid, signal.SIGKILL)
    assert convergence_rows(path) == [0, 1, 2]
    metrics = [c for c in RrdReader(path).stream().to_chunks() if c.entity_path == "/metrics" and not c.is_static]
    assert sum(c.num_rows for c in metrics) == 3


def test_the_recording_goes_through_a_passed_descriptor_not_a_name(recorder_env, tmp_path):
    """Given a descriptor, the child writes through /proc/self/fd/N: the same inode, wherever its
    folder is by then (renamed here before the first trial), and nothing appears at the old name."""
    (tmp_path / "a").mkdir()
    fd = os.open(tmp_path / "a" / "run.rrd", os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
    inode = os.fstat(fd).st_ino
    rec = recorder_env(fd=fd, path=tmp_path / "ignored.rrd")
    (tmp_path / "a").rename(tmp_path / "b")
    for k in range(10):
        send_trial(rec, k)
    rec.close()
    assert rec.flushed == 10
    # passed, and closed in this process (the number may hold another file by now, not this one)
    held = f"/proc/self/fd/{fd}"
    assert not os.path.exists(held) or os.readlink(held) != str(tmp_path / "b" / "run.rrd")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b"]
    assert os.stat(tmp_path / "b" / "run.rrd").st_ino == inode
    assert convergence_rows(tmp_path / "b" / "run.rrd") == list(range(10))


def test_a_sweeps_recording_goes_through_a_passed_descriptor(tmp_path, monkeypatch):
    from rerun.chunk import RrdReader

    from cosim import recording
    from cosim.recording import PointLabel, SweepOutputs

    monkeypatch.setattr(recording, "_spare", None)
    fd = os.open(tmp_path / "sweep.rrd", os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
    inode = os.fstat(fd).st_ino
    points = [PointLabel(i, f"case {i}") for i in range(3)]
    stats = [{"point": p.index, "trial": k, "runs": 2, "mean_eps": 0.1 * k, "var_eps": 0.01, "norm2": 1.0 / (k + 1)}
             for p in points for k in range(5)]
    png = SweepOutputs().finish(None, "test", points, stats, "a title", fd=fd)
    assert png.startswith(b"\x89PNG\r\n\x1a\n")
    assert os.stat(tmp_path / "sweep.rrd").st_ino == inode
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.rrd"]
    paths = {c.entity_path for c in RrdReader(tmp_path / "sweep.rrd").stream().to_chunks() if not c.is_static}
    assert {"/norm2/p000", "/norm2/p001", "/norm2/p002"} <= paths
