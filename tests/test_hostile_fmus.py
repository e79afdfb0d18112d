"""Hostile FMUs (tests/hostile_fmus) and signals, through the real ``python -m cosim run``.

Every case asserts what a trustworthy tool owes its user whatever the FMU does: the exit code
(4 the FMU failed, 130 Ctrl-C, 143 SIGTERM), one line on stderr without a traceback, the trials
completed before the fault intact on disk, a bounded time from the fault to the end of the run, and
no process left behind — every process the run started (the isolated child, its guardian, the FMU's
own forks) carries the test's unique environment variable, and none may remain.

Time bounds: a hang must end the run within ``timeout + 2 s`` of the hang's start (the start is the
modification time of the last completed trial's file: the faulty trial begins right after it is
written).  The 2 s cover killing and reaping the child's group, writing the run's summary and plot,
and a loaded 2-core machine.  Signals must end a run within 2 s of being sent (README's promise).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import psutil
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hostile import Outcome, assert_refused, assert_trials_intact  # noqa: E402
from hostile_fmus import build_hostile  # noqa: E402

from cosim.fmu import log as fmulog  # noqa: E402
from cosim.fmu.isolation import FACTOR, FIRST_LIMIT, FLOOR, IsolatedPlant, trial_limit  # noqa: E402

TIMEOUT = 2.0          # [plant] timeout of the hang cases: small, so the file stays fast
SLACK = 2.0            # from the limit (or the signal) to the end of the run, see the module docstring
TAG = "COSIM_HOSTILE_TAG"

RECIPE = """[run]
trials = {trials}
[plant]
fmu = "{fmu}"
ilc_enters = "input"
isolate = "{isolate}"
env = ["COSIM_HOSTILE_TAG"]
sandbox = "{sandbox}"
{timeout}parameters = {{ {parameters} }}
[reference]
samples = {samples}
kind = "point_to_point"
[learner]
kind = "heuristic"
[log]
rerun = false
"""


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    folder = tmp_path_factory.mktemp("hostile")
    names = ("busy_hang", "sleep_hang", "self_stop", "fork_abort", "log_flood", "huge_alloc", "close_fds",
             "init_hang", "open_hang")
    return {name: build_hostile(name, folder) for name in names}


def tagged(tag: str) -> list[psutil.Process]:
    """Every live process whose environment carries ``TAG=tag`` (zombies are dead: they hold nothing)."""
    found = []
    for proc in psutil.process_iter():
        try:
            if proc.status() == psutil.STATUS_ZOMBIE:
                continue
            if proc.environ().get(TAG) == tag:
                found.append(proc)
        except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
            continue
    return found


def assert_no_process_left(tag: str, within: float = 2.0) -> None:
    """None of the run's processes remains (the group's SIGKILL is asynchronous: allow ``within`` s)."""
    deadline = time.monotonic() + within
    while (left := tagged(tag)) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not left, "left behind: " + "; ".join(f"{p.pid} {p.cmdline()[:4]}" for p in left)


class Run:
    """``python -m cosim run RECIPE`` started in the background, with its own tag and TMPDIR."""

    def __init__(self, tmp_path: Path, fmu: Path | str, parameters: str, *, trials: int = 6, samples: int = 50,
                 isolate: str = "always", timeout: float | None = TIMEOUT, sandbox: str = "auto"):
        self.tag = uuid.uuid4().hex
        self.run_dir = tmp_path / "run"
        self.tmpdir = tmp_path / "TMPDIR"
        self.tmpdir.mkdir(exist_ok=True)
        recipe = tmp_path / "recipe.toml"
        recipe.write_text(RECIPE.format(trials=trials, fmu=fmu, isolate=isolate, parameters=parameters,
                                        samples=samples, sandbox=sandbox,
                                        timeout="" if timeout is None else f"timeout = {timeout}\n"))
        env = {**os.environ, TAG: self.tag, "TMPDIR": str(self.tmpdir)}
        self.started = time.time()
        self.process = subprocess.Popen([sys.executable, "-m", "cosim", "run", str(recipe), "--output",
                                         str(self.run_dir), "-q"], cwd=tmp_path, env=env, text=True,
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE)

    def trial_file(self, k: int) -> Path:
        return self.run_dir / "trials" / f"trial_{k:05d}.parquet"

    def wait_for_trial(self, k: int, limit: float = 60.0) -> None:
        deadline = time.monotonic() + limit
        while not self.trial_file(k).exists():
            assert self.process.poll() is None, f"cosim ended early: {self.process.communicate()}"
            assert time.monotonic() < deadline, f"trial {k} never finished"
            time.sleep(0.02)

    def finish(self, limit: float = 120.0) -> Outcome:
        out, err = self.process.communicate(timeout=limit)
        self.ended = time.time()
        return Outcome(self.process.returncode, out, err)

    def since_trial(self, k: int) -> float:
        """Seconds from trial k's file being written to the end of the run."""
        return self.ended - self.trial_file(k).stat().st_mtime


# --- hangs and crashes of an isolated FMU: exit 4, the trials before kept, nothing left ------------

HANGS = {   # fault: (parameters, what the one line says)
    "busy_hang": ("fault_trial = 3, fault_step = 20", r"did not finish the trial within 2 s \(\[plant\] timeout = 2\)"
                                                      r".*its last log line: injected fault: a busy loop"),
    "sleep_hang": ("fault_trial = 3, fault_step = 20", r"did not finish the trial within 2 s.*injected fault: pause"),
    "self_stop": ("fault_trial = 3, fault_step = 20", r"did not finish the trial within 2 s.*raise\(SIGSTOP\)"),
    "init_hang": ("fault_trial = 3", r"did not finish the trial within 2 s.*in exitInitializationMode of trial 3"),
}


@pytest.mark.parametrize("fault", sorted(HANGS))
def test_a_hung_isolated_fmu_is_killed_at_its_timeout_and_the_run_fails_with_exit_4(fault, tmp_path, corpus):
    parameters, says = HANGS[fault]
    run = Run(tmp_path, corpus[fault], parameters)
    outcome = run.finish()
    line = assert_refused(outcome, 4, r"^cosim: error: trial 3: " + fault + r"\.fmu: the FMU " + says)
    assert "the 3 completed trial(s) are in" in line
    assert_trials_intact(run.run_dir, 3)
    assert run.since_trial(2) <= TIMEOUT + SLACK, f"{run.since_trial(2):.2f} s from the hang to the end"
    assert_no_process_left(run.tag)
    assert list(run.tmpdir.iterdir()) == []          # the child's folder (FMU extraction, log) is gone


def test_the_fmus_forked_grandchild_dies_with_the_crashed_child(tmp_path, corpus):
    """Unsandboxed (a sandboxed FMU cannot fork at all: tests/test_sandbox.py), the process group's kill
    takes the FMU's own child along."""
    run = Run(tmp_path, corpus["fork_abort"], "fault_trial = 2, fault_step = 10", sandbox="off")
    line = assert_refused(run.finish(), 4, r"^cosim: error: trial 2: fork_abort\.fmu: the FMU's process killed by "
                                           r"SIGABRT during the trial")
    grandchild = int(re.search(r"forked process (\d+) sleeps forever", line).group(1))
    assert_trials_intact(run.run_dir, 2)
    assert_no_process_left(run.tag)
    try:
        assert psutil.Process(grandchild).status() == psutil.STATUS_ZOMBIE   # dead, not yet reaped by init
    except psutil.NoSuchProcess:
        pass


def test_an_fmu_that_cannot_even_be_opened_is_killed_at_its_timeout(tmp_path, corpus):
    """The library's constructor never returns: opening has the trial's limit; nothing ran, nothing is kept."""
    run = Run(tmp_path, corpus["open_hang"], "")
    outcome = run.finish()
    assert_refused(outcome, 4, r"^cosim: error: .*open_hang\.fmu: the FMU did not finish opening it .* within 2 s")
    assert time.time() - run.started <= TIMEOUT + 8.0    # two interpreters' start (~1 s each, more under load)
    assert_no_process_left(run.tag)


def test_a_failed_huge_allocation_is_an_fmu_failure(tmp_path, corpus):
    run = Run(tmp_path, corpus["huge_alloc"], "fault_trial = 1, fault_step = 5")
    assert_refused(run.finish(), 4, r"trial 1: huge_alloc\.fmu: fmi2DoStep failed with status 3 \(error\) .*"
                                    r"the FMU says: out of memory: calloc of 2\^60 bytes returned NULL")
    assert_trials_intact(run.run_dir, 1)
    assert_no_process_left(run.tag)


def test_an_fmu_that_closes_its_file_descriptors_gives_one_line_and_no_traceback(tmp_path, corpus):
    run = Run(tmp_path, corpus["close_fds"], "fault_trial = 2, fault_step = 5")
    outcome = run.finish()
    assert_refused(outcome, 4, r"trial 2: close_fds\.fmu: the FMU broke its process's connection to cosim during "
                               r"the trial .*injected fault: close file descriptors")
    assert outcome.out == ""
    assert_trials_intact(run.run_dir, 2)
    assert_no_process_left(run.tag)


@pytest.mark.parametrize("fault", ["sleep_hang", "self_stop"])
def test_kill_9_of_cosim_takes_the_isolated_fmus_process_group_along(fault, tmp_path, corpus):
    """The parent cannot clean up after SIGKILL: the child's guardian sees the lifeline close and kills
    the group — also when the child is stopped (SIGSTOP), where nothing in it can run."""
    run = Run(tmp_path, corpus[fault], "fault_trial = 2, fault_step = 5", timeout=60)
    run.wait_for_trial(1)
    time.sleep(0.5)                                          # inside the hang
    assert len(tagged(run.tag)) >= 3                         # cosim, the isolated child, its guardian
    run.process.kill()
    run.finish()
    assert_no_process_left(run.tag)
    assert_trials_intact(run.run_dir, 2)


# --- the user's mistakes stay user errors (exit 2), isolated or not --------------------------------


@pytest.mark.parametrize("isolate", ["always", "never"])
@pytest.mark.parametrize("parameters, says", [
    ("no_such_parameter = 1", r"no variable 'no_such_parameter' to use as parameter"),
    ("fault_trial = -1", r"parameter 'fault_trial': expected a value >= 0 \(the FMU's declared min/max\) but was -1"),
], ids=["unknown", "out-of-range"])
def test_a_configuration_mistake_is_exit_2_not_an_fmu_failure(parameters, says, isolate, tmp_path, corpus):
    """The FMU did nothing wrong: it was asked for a variable it lacks, or refused a value outside its
    declared range (fault_trial has min = 0) when the trial set it."""
    run = Run(tmp_path, corpus["busy_hang"], parameters, isolate=isolate)
    assert_refused(run.finish(), 2, says)
    assert_no_process_left(run.tag)


# --- a log flood: bounded and quick -------------------------------------------------------------

FLOOD = 300_000


def test_a_log_flood_keeps_the_first_and_last_100_lines_of_the_trial_and_counts_the_rest(corpus):
    with IsolatedPlant(fmu=str(corpus["log_flood"]), parameters={"fault_trial": 1, "fault_step": 3,
                                                                 "flood_lines": FLOOD}) as plant:
        plant.run_trial(np.ones(20))
        assert plant.log == []                               # logging is off: a quiet trial says nothing
        started = time.monotonic()
        plant.run_trial(np.ones(20))
        flood_seconds = time.monotonic() - started
        log = plant.log
        assert os.path.getsize(plant._ring_path) == fmulog._RING_SIZE     # the child's log file: fixed size
        plant.run_trial(np.ones(20))
        after = plant.log
    messages = [m for _, _, m in log]
    total = FLOOD + 1                                        # the announcement, then the flood
    assert len(log) == fmulog.HEAD + 1 + fmulog.TAIL
    assert messages[0].startswith("injected fault: 300000 log lines at doStep 3 of trial 1")
    assert messages[fmulog.HEAD - 1] == f"flood line {fmulog.HEAD - 1} of {FLOOD}"
    assert messages[fmulog.HEAD] == f"… {total - fmulog.HEAD - fmulog.TAIL:,} lines not kept …".replace(",", " ")
    assert messages[-1] == f"flood line {FLOOD} of {FLOOD}"
    assert after == []                                       # the bound is per trial
    # measured 1.7 µs a line on the 2-core test machine (0.5 s for this trial); 10 µs a line is a bound
    # that only a per-line write or flush would break
    assert flood_seconds < 10e-6 * FLOOD + 0.5, f"{flood_seconds:.2f} s for {FLOOD} lines"


def test_a_log_flood_in_a_run_completes_it(tmp_path, corpus):
    run = Run(tmp_path, corpus["log_flood"], f"fault_trial = 1, fault_step = 3, flood_lines = {FLOOD}", trials=3,
              timeout=None)
    outcome = run.finish()
    assert outcome.code == 0, outcome.err
    assert "Traceback" not in outcome.err
    assert_trials_intact(run.run_dir, 3)
    assert_no_process_left(run.tag)


# --- the default limit ------------------------------------------------------------------------


def test_the_default_limit_is_derived_from_the_first_trial(corpus):
    assert trial_limit(None, None) == FIRST_LIMIT
    assert trial_limit(None, 0.01) == FLOOR                  # short trials: the floor
    assert trial_limit(None, 3.0) == FACTOR * 3.0
    assert trial_limit(2.5, 100.0) == 2.5                    # [plant] timeout wins
    with IsolatedPlant(fmu=str(corpus["busy_hang"]), parameters={"fault_trial": 99}) as plant:
        assert plant.next_limit() == FIRST_LIMIT
        plant.run_trial(np.ones(20))
        assert plant.first_trial_seconds is not None and plant.next_limit() == max(
            FLOOR, FACTOR * plant.first_trial_seconds)


# --- signals: Ctrl-C and SIGTERM end a run within 2 s, the completed trials kept ---------------------

SIGNALS = [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")]


def _stop(run: Run, sig: int, after_trial: int, settle: float = 0.3) -> tuple[Outcome, float]:
    run.wait_for_trial(after_trial)
    time.sleep(settle)                                       # well inside the next (hung or long) trial
    sent = time.monotonic()
    run.process.send_signal(sig)
    outcome = run.finish(limit=30)
    return outcome, time.monotonic() - sent


@pytest.mark.parametrize("sig, code, word", SIGNALS, ids=["SIGINT", "SIGTERM"])
def test_a_signal_ends_a_run_hung_in_an_isolated_fmu_at_once(sig, code, word, tmp_path, corpus):
    run = Run(tmp_path, corpus["sleep_hang"], "fault_trial = 2, fault_step = 5", timeout=60)
    outcome, took = _stop(run, sig, after_trial=1)
    assert_refused(outcome, code, rf"^cosim: {word}; the 2 completed trial\(s\) are in .*; continue with: "
                                  r"cosim run --resume ")
    assert took <= 2.0, f"{took:.2f} s after the signal"
    assert_trials_intact(run.run_dir, 2)
    assert_no_process_left(run.tag)


@pytest.mark.parametrize("sig, code, word", SIGNALS, ids=["SIGINT", "SIGTERM"])
def test_a_signal_ends_a_long_native_trial_in_process(sig, code, word, tmp_path):
    """lti in this process (isolate = "never"): 3 M samples a trial, stepped natively in chunks."""
    run = Run(tmp_path, "lti", "", trials=50, samples=3_000_000, isolate="never", timeout=None)
    outcome, took = _stop(run, sig, after_trial=0, settle=0.0)
    line = assert_refused(outcome, code, rf"^cosim: {word}; the \d+ completed trial\(s\) are in ")
    assert "stopped hard" not in line                        # it got back to Python: a clean stop
    assert took <= 2.0, f"{took:.2f} s after the signal"
    done = int(re.search(r"the (\d+) completed", line).group(1))
    assert done >= 1 and assert_trials_intact(run.run_dir) == done
    assert list(run.tmpdir.iterdir()) == []          # the extraction folder is gone after the clean stop


@pytest.mark.parametrize("sig, code, word", SIGNALS, ids=["SIGINT", "SIGTERM"])
def test_a_signal_ends_a_run_stuck_in_one_fmi_call_in_process(sig, code, word, tmp_path, corpus):
    """A doStep that never returns, in this process: nothing can unwind it; the watchdog thread exits
    for it after 1.5 s with the same line, and the completed trials are on disk already."""
    run = Run(tmp_path, corpus["busy_hang"], "fault_trial = 2, fault_step = 5", isolate="never", timeout=None)
    outcome, took = _stop(run, sig, after_trial=1)
    line = assert_refused(outcome, code, rf"^cosim: {word}; the 2 completed trial\(s\) are in ")
    assert "stopped hard" in line
    assert took <= 2.0 + 0.5, f"{took:.2f} s after the signal"   # the 1.5 s grace, then the exit
    assert_trials_intact(run.run_dir, 2)
    assert_no_process_left(run.tag)
    assert list(run.tmpdir.iterdir()) == []          # the hard exit removed the FMU's extraction folder too
    import json

    listed = json.loads((run.run_dir / "cosim-manifest.json").read_text())["files"]
    assert {f"trials/trial_{k:05d}.parquet" for k in range(2)} <= set(listed)   # what --resume keeps


# --- sweeps: workers die with the sweep; a scheduler address is checked and has a deadline ------------

SWEEP = """[run]
trials = 20
[plant]
fmu = "lti"
ilc_enters = "input"
[reference]
samples = 200000
kind = "point_to_point"
[learner]
kind = "heuristic"
[log]
rerun = false
plot = false
[sweep]
runs = 8
"""


def _running(processes: list[psutil.Process]) -> list[psutil.Process]:
    alive = []
    for proc in processes:
        try:
            if proc.status() != psutil.STATUS_ZOMBIE:
                alive.append(proc)
        except psutil.NoSuchProcess:
            pass
    return alive


def test_kill_9_of_a_sweep_takes_its_workers_along(tmp_path):
    """Without PR_SET_PDEATHSIG the two workers went on computing (still running 10 s later, measured);
    with it they are gone in milliseconds (measured 0.02 s; 3 s allowed for a loaded machine)."""
    recipe = tmp_path / "sweep.toml"
    recipe.write_text(SWEEP)
    tag = uuid.uuid4().hex
    process = subprocess.Popen([sys.executable, "-m", "cosim", "sweep", str(recipe), "--workers", "2", "--output",
                                str(tmp_path / "sweep"), "-q"], env={**os.environ, TAG: tag}, cwd=tmp_path,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    parent = psutil.Process(process.pid)
    deadline = time.monotonic() + 60
    while len(parent.children()) < 2:
        assert process.poll() is None and time.monotonic() < deadline, "the sweep started no workers"
        time.sleep(0.05)
    time.sleep(0.5)                                          # the workers are inside their first chunks
    workers = parent.children(recursive=True)
    process.kill()
    process.wait()
    killed = time.monotonic()
    while _running(workers) and time.monotonic() - killed < 3.0:
        time.sleep(0.02)
    assert not _running(workers), f"workers alive {time.monotonic() - killed:.1f} s after kill -9 of the sweep"
    assert_no_process_left(tag)


@pytest.mark.parametrize("sig, code, word", SIGNALS, ids=["SIGINT", "SIGTERM"])
def test_a_signal_ends_a_sweep_and_its_workers_at_once(sig, code, word, tmp_path):
    """The workers are killed, not waited for: their chunks take seconds (measured 0.26 s to exit)."""
    recipe = tmp_path / "sweep.toml"
    recipe.write_text(SWEEP)
    tag = uuid.uuid4().hex
    process = subprocess.Popen([sys.executable, "-m", "cosim", "sweep", str(recipe), "--workers", "2", "--output",
                                str(tmp_path / "sweep"), "-q"], env={**os.environ, TAG: tag}, cwd=tmp_path,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    parent = psutil.Process(process.pid)
    deadline = time.monotonic() + 60
    while len(parent.children()) < 2:
        assert process.poll() is None and time.monotonic() < deadline, "the sweep started no workers"
        time.sleep(0.05)
    time.sleep(0.5)
    sent = time.monotonic()
    process.send_signal(sig)
    out, err = process.communicate(timeout=30)
    took = time.monotonic() - sent
    assert_refused(Outcome(process.returncode, out, err), code, rf"^cosim: {word}$")
    assert took <= 2.0, f"{took:.2f} s after the signal"
    assert_no_process_left(tag)


@pytest.mark.parametrize("address", ["not-a-url", "http://localhost:8786", "tcp://host", "tcp://host:99999",
                                     "localhost", "tcp://:8786"])
def test_a_scheduler_address_that_is_not_one_is_a_user_error(address, tmp_path):
    from hostile import cli

    recipe = tmp_path / "sweep.toml"
    recipe.write_text(SWEEP)
    assert_refused(cli(["sweep", recipe, "--scheduler", address], cwd=tmp_path), 2,
                   r"^cosim: error: --scheduler .*(not a Dask scheduler address|out of range)")
    assert not (tmp_path / "runs").exists()                  # refused before anything was written


@pytest.mark.slow     # over 8 s on two cores; run with -m slow
def test_a_scheduler_port_that_never_answers_gives_up_within_its_deadline(tmp_path):
    """A socket that listens and never accepts: the kernel completes the TCP handshake (backlog), then
    nothing.  Dask's own timeout bounded only the connection (54 s measured); cosim's deadline is
    sweep.CONNECT_LIMIT = 10 s all in, plus the interpreter's start."""
    import socket

    from hostile import cosim_process

    recipe = tmp_path / "sweep.toml"
    recipe.write_text(SWEEP)
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(16)
        port = silent.getsockname()[1]
        started = time.monotonic()
        outcome = cosim_process(["sweep", recipe, "--scheduler", f"tcp://127.0.0.1:{port}", "--output",
                                 tmp_path / "out"], cwd=tmp_path, timeout=60)
        took = time.monotonic() - started
    assert_refused(outcome, 2, rf"^cosim: error: --scheduler tcp://127\.0\.0\.1:{port}: no answer from a Dask "
                               r"scheduler there within 10 s")
    assert took <= 15.0, f"{took:.1f} s"


def test_a_sweep_reopens_a_plant_whose_process_crashed(tmp_path):
    """Run 1 of a sweep crashes its isolated FMU (trial 3 of that child process): that run is a failure,
    and the next run gets a fresh child instead of the dead one."""
    from faulty import build_faulty

    from cosim.recipe import recipe_from_dict
    from cosim.sweep import run_sweep

    fmu = build_faulty("native_crash", tmp_path)
    raw = {"run": {"trials": 2}, "plant": {"fmu": str(fmu), "ilc_enters": "input",
                                           "parameters": {"crash_trial": 3, "crash_step": 5}},
           "reference": {"samples": 50, "kind": "point_to_point"}, "learner": {"kind": "heuristic"}}
    result = run_sweep(recipe_from_dict(raw, tmp_path / "crash.toml"), runs=3, output=tmp_path / "sw")
    assert len(result.failures) == 1 and "run 1" in result.failures[0], result.failures
    assert "killed by SIGSEGV" in result.failures[0]
    assert [row["runs"] for row in result.stats if row["trial"] == 1] == [2]     # runs 0 and 2 are done
