"""A system's isolated components hosted in ONE child process (cosim.fmu.isolation.SystemHost): the
isolation boundary is the system, a whole trial is one request, and the child steps it with the
native system loop (or the Python master).

The hosted ``.ssp`` two_mass split gives the in-process system's values bit for bit, with either
master and with the Python master; a crash or a hang in one hosted component ends ``cosim run``
with one line and exit 4, the trials before it kept and no process left behind; ``isolate =
"separate"`` keeps a process per component, with the same values.  Timings are scripts/bench_system.py's.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import psutil
import pytest

from cosim.bench import SPLIT_SYSTEM
from cosim.fmu.isolation import HostedPlant, IsolatedPlant
from cosim.fmu.ssp import read_system_file, system_from_table, write_ssp
from cosim.fmu.system import SystemPlant

sys.path.insert(0, str(Path(__file__).resolve().parent))
from faulty import build_faulty  # noqa: E402
from hostile import Outcome, assert_refused, assert_trials_intact  # noqa: E402
from hostile_fmus import build_hostile  # noqa: E402
from system_fmus import strictly_proper  # noqa: E402
from test_hostile_fmus import TAG, assert_no_process_left  # noqa: E402

HERE = Path(__file__).resolve().parent


def split_ssp(tmp_path: Path):
    """two_mass split (controller and mechanics, a feedback loop) as an .ssp: both components are FMU files
    inside the archive, so both are isolated under [plant] isolate = "auto"."""
    spec = system_from_table(SPLIT_SYSTEM, "[plant.system]", HERE)
    archive = write_ssp(tmp_path / "split.ssp", spec, name="split")
    return read_system_file(str(archive), tmp_path, "[plant] system")


def group_alive(pgid: int, within: float = 2.0) -> bool:
    """Whether a live (not zombie) process of group ``pgid`` remains ``within`` s (SIGKILL is asynchronous)."""
    deadline = time.monotonic() + within
    while True:
        alive = []
        for proc in psutil.process_iter():
            try:
                if proc.status() != psutil.STATUS_ZOMBIE and os.getpgid(proc.pid) == pgid:
                    alive.append(proc.pid)
            except (psutil.NoSuchProcess, psutil.AccessDenied, ProcessLookupError):
                continue
        if not alive or time.monotonic() > deadline:
            return bool(alive)
        time.sleep(0.05)


class Echo:
    """An in-trial learner: each sample's input from the last measured output."""

    def __init__(self):
        self.last = 0.0

    def input(self, n):
        return np.array([0.05 + 0.01 * self.last])

    def observe(self, n, y):
        self.last = float(y[0])


def test_the_hosted_ssp_system_equals_the_in_process_system_bit_for_bit(tmp_path):
    spec = split_ssp(tmp_path)
    u = 0.05 * np.sin(np.arange(300) * 0.02)
    with SystemPlant(spec) as hosted, SystemPlant(spec, isolate="never") as local:
        ctrl, mech = hosted.components["ctrl"], hosted.components["mech"]
        assert isinstance(ctrl, HostedPlant) and isinstance(mech, HostedPlant)
        assert ctrl.pid == mech.pid and hosted._whole_host is not None     # one child, whole trials
        assert ctrl.sandbox is mech.sandbox and ctrl.sandbox["level"] in ("full", "partial")
        pid = ctrl.pid
        assert group_alive(pid, within=0)
        for master, native in (("gauss-seidel", True), ("jacobi", True), ("gauss-seidel", False)):
            hosted.master = local.master = master
            hosted.native = local.native = native
            a, b = hosted.run_trial(u), local.run_trial(u)
            assert list(a.outputs) == list(b.outputs)
            for name in b.outputs:
                assert np.max(np.abs(b.outputs[name])) > 0, name
                assert np.array_equal(a.outputs[name], b.outputs[name]), (master, native, name)
            assert np.array_equal(a.measured, b.measured) and np.array_equal(a.controlled, b.controlled)
        hosted.master = local.master = "gauss-seidel"
        hosted.native = local.native = True
        # an in-trial learner: sample by sample, each component's calls over the one socket
        a, b = hosted.run_trial(u[:40], feedback=Echo()), local.run_trial(u[:40], feedback=Echo())
        assert all(np.array_equal(a.outputs[n], b.outputs[n]) for n in b.outputs)
        # a parameter goes to its component in the shared child, and takes effect from the next trial
        hosted.set_parameters({"mech.J_m": 0.08})
        local.set_parameters({"mech.J_m": 0.08})
        assert hosted.parameters["mech.J_m"] == 0.08
        a, b = hosted.run_trial(u), local.run_trial(u)
        assert all(np.array_equal(a.outputs[n], b.outputs[n]) for n in b.outputs)
    assert not group_alive(pid)


def test_isolate_separate_keeps_a_process_per_component_with_the_same_values(tmp_path):
    spec = split_ssp(tmp_path)
    u = 0.05 * np.sin(np.arange(60) * 0.1)
    with SystemPlant(spec, isolate="separate") as separate, SystemPlant(spec, isolate="never") as local:
        ctrl, mech = separate.components["ctrl"], separate.components["mech"]
        assert type(ctrl) is IsolatedPlant and type(mech) is IsolatedPlant and ctrl.pid != mech.pid
        assert separate._whole_host is None
        a, b = separate.run_trial(u), local.run_trial(u)
    assert all(np.array_equal(a.outputs[n], b.outputs[n]) for n in b.outputs)


def test_a_system_mixing_hosted_and_in_process_components_steps_the_hosted_ones_through_the_shared_child(tmp_path):
    fmu = strictly_proper(tmp_path)
    other = tmp_path / "other.fmu"
    other.write_bytes(fmu.read_bytes())

    def spec(isolate, master):
        return system_from_table({"components": {"a": {"fmu": str(fmu), "isolate": isolate},
                                                 "b": {"fmu": "lti"}, "c": {"fmu": str(other), "isolate": isolate}},
                                  "connections": ["a.y -> b.u", "b.y -> c.u"], "inputs": ["a.u"], "outputs": ["c.y"],
                                  "master": master}, "[plant.system]", HERE)

    u = np.sin(np.arange(40) * 0.17)
    for master in ("gauss-seidel", "jacobi"):    # whole trials per component / sample by sample
        with SystemPlant(spec("auto", master)) as mixed, SystemPlant(spec("never", master)) as local:
            a, b, c = (mixed.components[n] for n in "abc")
            assert isinstance(a, HostedPlant) and isinstance(c, HostedPlant) and a.pid == c.pid
            assert not isinstance(b, IsolatedPlant) and mixed._whole_host is None
            x, y = mixed.run_trial(u), local.run_trial(u)
        assert all(np.array_equal(x.outputs[n], y.outputs[n]) for n in y.outputs)


RECIPE = """[run]
trials = 4
[plant]
ilc_input = ["vendor.u"]
ilc_enters = "input"
measured = ["other.y"]
controlled = ["other.y"]
env = ["{tag_name}"]
timeout = 3
[plant.system]
connections = ["vendor.y -> other.u"]
components = {{ vendor = {{ fmu = "{fault}", parameters = {{ {parameters} }} }}, other = {{ fmu = "{other}" }} }}
[reference]
samples = 50
kind = "point_to_point"
[learner]
kind = "heuristic"
[log]
rerun = false
"""

FAULTS = {   # name: (how it is built, its parameters, what the one line says)
    "native_crash": (build_faulty, "crash_trial = 1, crash_step = 20",
                     r"the FMU's process killed by SIGSEGV during the trial .*the trials already done are intact"),
    "busy_hang": (build_hostile, "fault_trial = 1, fault_step = 20",
                  r"did not finish the trial within 3 s \(\[plant\] timeout = 3\), so its process was killed; its "
                  r"last log line: injected fault: a busy loop"),
}


@pytest.mark.crashes_natively
@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_a_crash_or_a_hang_in_one_hosted_component_ends_the_run_with_exit_4_and_nothing_left(fault, tmp_path):
    build, parameters, says = FAULTS[fault]
    tag = uuid.uuid4().hex
    recipe = tmp_path / "recipe.toml"
    recipe.write_text(RECIPE.format(tag_name=TAG, fault=build(fault, tmp_path), parameters=parameters,
                                    other=strictly_proper(tmp_path)))
    run = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "cosim", "run", str(recipe), "--output", str(run), "-q"],
                          cwd=tmp_path, env={**os.environ, TAG: tag}, capture_output=True, text=True, timeout=120)
    assert_refused(Outcome(done.returncode, done.stdout, done.stderr), 4,
                   r"^cosim: error: trial 1: the isolated components vendor, other \(one process\): .*" + says)
    assert_trials_intact(run, 1)
    assert_no_process_left(tag)


def test_isolate_separate_is_for_systems_only(tmp_path):
    from cosim.errors import RecipeError
    from cosim.recipe import load_recipe

    recipe = tmp_path / "one.toml"
    recipe.write_text('[plant]\nfmu = "lti"\nisolate = "separate"\n[reference]\nkind = "point_to_point"\n'
                      'samples = 20\n[learner]\nkind = "heuristic"\n')
    with pytest.raises(RecipeError, match=r"\[plant\] isolate: 'separate' gives each isolated component of a "
                                          r"system a process of its own; .*expected 'auto', 'always' or 'never'$"):
        load_recipe(recipe)
