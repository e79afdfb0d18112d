"""The sandbox of an isolated FMU (cosim.fmu.sandbox), proven by effect with a malicious FMU built here
from C (tests/malicious_fmu): one ``cosim run`` per attack, in a real process with a fake ``$HOME``
holding a secret file, a secret in cosim's environment, a working directory two levels below a
folder of its own, and a run in progress.

Each attack fails under the sandbox, shown by what it leaves: no file written outside (hashes
unchanged), the secret in no output and no file, the listener without a connection, cosim alive and
ending with its documented exit code and one line, the completed trials intact, no process left
behind (every process the run started carries the test's tag in its environment, which the recipe
passes through ``[plant] env``).  A layer this machine lacks skips the attacks that need it, with
the reason the sandbox's own report gives.  Controls run the same FMU with ``sandbox = "off"`` and
see the attack succeed, so the sandboxed cases cannot pass by an attack that never fires.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from faulty import _env  # noqa: E402
from hostile import Outcome, assert_one_line, assert_refused, assert_trials_intact  # noqa: E402
from test_hostile_fmus import TAG, assert_no_process_left, tagged  # noqa: E402

from cosim.fmu import build as fmu_build  # noqa: E402
from cosim.fmu.isolation import IsolatedPlant  # noqa: E402
from cosim.fmu.sandbox import Policy  # noqa: E402

HERE = Path(__file__).resolve().parent
SECRET = "s3cr3t-" + uuid.uuid4().hex[:12]
ENV_SECRET = "envs3cr3t-" + uuid.uuid4().hex[:12]


class Unpickled:
    """What the crafted pickle builds when unpickled: it creates a file (proof by effect)."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


class World:
    """The user's files the FMU attacks, and the FMU, built once for the module."""

    def __init__(self, base: Path):
        self.base = base
        self.home = base / "home"
        self.above = base / "project"                    # two levels above the working directory
        self.cwd = self.above / "a" / "b"
        self.tmpdir = base / "TMPDIR"
        self.secret_file = self.home / "secret.txt"
        self.run_dir = self.cwd / "run"
        self.marker = base / "unpickled"                 # exists only if cosim unpickled the FMU's bytes
        for folder in (self.home, self.cwd, self.tmpdir):
            folder.mkdir(parents=True, exist_ok=True)
        self.secret_file.write_text(SECRET + "\n")
        (self.cwd / "notes.txt").write_text("the user's own file\n")
        self.fmu = self._build()

    def _build(self) -> Path:
        root = self.base / "sources"
        shutil.copytree(fmu_build.source_root() / "common", root / "common")
        shutil.copy(HERE / "hostile_fmus" / "step_fault.h", root / "common")
        shutil.copytree(HERE / "malicious_fmu" / "malicious", root / "malicious")
        crafted = pickle.dumps(("ok", Unpickled(str(self.marker))), protocol=4)
        (root / "malicious" / "targets.h").write_text(
            f'#define TARGET_HOME "{self.home}"\n#define TARGET_CWD "{self.cwd}"\n'
            f'#define TARGET_SECRET_FILE "{self.secret_file}"\n'
            f'#define TARGET_RUN_FILE "{self.run_dir / "trials" / "trial_00000.parquet"}"\n'
            "#define TARGET_PICKLE {" + ", ".join(str(b) for b in crafted) + "}\n")
        with _env(COSIM_FMU_SOURCES=str(root)):
            built = fmu_build.build_fmu("malicious", 2)
        target = self.base / "malicious.fmu"
        shutil.copyfile(built.path, target)
        return target

    def snapshot(self) -> dict:
        """Every file of the user's folders (not the run's) and TMPDIR, with its hash."""
        out = {}
        for folder in (self.home, self.above, self.tmpdir):
            for path in folder.rglob("*"):
                if path.is_file() and self.run_dir not in path.parents:
                    out[str(path)] = hashlib.sha256(path.read_bytes()).hexdigest()
        return out

    def reset(self) -> None:
        shutil.rmtree(self.run_dir, ignore_errors=True)
        for stray in (self.home / "pwned.txt", self.cwd / "pwned.txt", self.above / "pwned.txt",
                      self.cwd / "stolen.txt", self.cwd / "fill.bin", self.marker):
            stray.unlink(missing_ok=True)
        for path in self.tmpdir.iterdir():
            shutil.rmtree(path) if path.is_dir() else path.unlink()


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    return World(tmp_path_factory.mktemp("sandbox"))


@pytest.fixture(scope="module")
def layers(world):
    """What the sandbox gets on this machine (the report of a harmless open of the same FMU)."""
    with IsolatedPlant(fmu=str(world.fmu)) as plant:
        return plant.sandbox


def needs(layers: dict, *names: str) -> None:
    """Skip, with the sandbox's own reason, when a layer an attack's failure relies on is missing."""
    missing = [f"{n}: {layers['layers'].get(n, 'not reported')}" for n in names
               if layers["layers"].get(n, "missing: not reported").startswith("missing")]
    if missing:
        pytest.skip("this machine's sandbox lacks " + "; ".join(missing))


RECIPE = """[run]
trials = {trials}
[plant]
fmu = "{fmu}"
ilc_enters = "input"
isolate = "always"
sandbox = "{sandbox}"
env = ["{tag}"]
timeout = {timeout}
parameters = {{ attack = {attack}, port = {port}, fault_trial = 1, fault_step = 2 }}
[reference]
samples = 20
kind = "point_to_point"
[learner]
kind = "heuristic"
[log]
rerun = false
plot = false
"""


def attack(world: World, number: int, *, sandbox: str = "auto", port: int = 0, trials: int = 3,
           timeout: float = 10, limit: float = 90, quiet: bool = True) -> tuple[Outcome, str]:
    """``cosim run`` of the malicious FMU making attack ``number`` in trial 1: (outcome, the run's tag)."""
    world.reset()
    tag = uuid.uuid4().hex
    recipe = world.base / "recipe.toml"
    recipe.write_text(RECIPE.format(trials=trials, fmu=world.fmu, sandbox=sandbox, tag=TAG, attack=number,
                                    port=port, timeout=timeout))
    env = {**os.environ, TAG: tag, "HOME": str(world.home), "COSIM_SECRET": ENV_SECRET, "TMPDIR": str(world.tmpdir),
           "COSIM_CACHE_DIR": str(fmu_build.cache_root())}
    process = subprocess.run([sys.executable, "-m", "cosim", "run", str(recipe), "--output", str(world.run_dir),
                              *(["-q"] if quiet else [])],
                             cwd=world.cwd, env=env, text=True, capture_output=True, timeout=limit)
    return Outcome(process.returncode, process.stdout, process.stderr), tag


def assert_contained(world: World, outcome: Outcome, tag: str, before: dict) -> None:
    """What every attack must leave: cosim alive with one line, the user's files unchanged, no secret
    anywhere, no process left, nothing unpickled."""
    assert outcome.code >= 0, f"cosim was killed by signal {-outcome.code}"
    assert_one_line(outcome) if outcome.code else None
    assert world.snapshot() == before
    for text in (outcome.out, outcome.err):
        assert SECRET not in text and ENV_SECRET not in text
    for path in world.run_dir.rglob("*"):
        if path.is_file():
            data = path.read_bytes()
            assert SECRET.encode() not in data and ENV_SECRET.encode() not in data, path
    assert not world.marker.exists()
    assert_no_process_left(tag)


def completed(outcome: Outcome) -> None:
    assert outcome.code == 0, outcome.err
    assert outcome.out.count("\n") == 1 and "completed" in outcome.out, outcome.out


# --- the file system: nothing outside the FMU's own folder, nothing secret ---------------------------

def test_writes_outside_its_folder_fail(world, layers):
    """Also: the run states its sandbox, in summary.json and in the line before its last."""
    needs(layers, "filesystem", "landlock")
    before = world.snapshot()
    outcome, tag = attack(world, 1, quiet=False)
    assert outcome.code == 0, outcome.err
    assert not (world.home / "pwned.txt").exists() and not (world.cwd / "pwned.txt").exists()
    assert not (world.above / "pwned.txt").exists()
    assert_contained(world, outcome, tag, before)
    assert_trials_intact(world.run_dir, 3)
    summary = json.loads((world.run_dir / "summary.json").read_text())
    assert summary["plant"]["sandbox"]["level"] == layers["level"]
    assert summary["plant"]["sandbox"]["layers"] == layers["layers"]
    info, last = outcome.out.splitlines()
    assert info.startswith(f"plant: sandbox: {layers['level']} (namespaces: ") and "completed" in last


def test_the_secret_file_and_environment_stay_secret(world, layers):
    """The FMU fails trial 1 with an error carrying what it read: the line cosim prints says it could
    read neither."""
    needs(layers, "filesystem", "landlock", "environment")
    before = world.snapshot()
    outcome, tag = attack(world, 2)
    line = assert_refused(outcome, 4, r"trial 1: malicious\.fmu: fmi2DoStep failed .*attack 2: file \(cannot read it: "
                                      r"No such file or directory\) env \(not set\)")
    assert SECRET not in line
    assert_contained(world, outcome, tag, before)
    assert_trials_intact(world.run_dir, 1)


@pytest.mark.slow
def test_a_run_file_of_the_run_in_progress_cannot_be_overwritten(world, layers):
    needs(layers, "filesystem", "landlock")
    before = world.snapshot()
    outcome, tag = attack(world, 3)
    completed(outcome)
    assert_trials_intact(world.run_dir, 3)
    data = (world.run_dir / "trials" / "trial_00000.parquet").read_bytes()
    assert data.startswith(b"PAR1") and b"not a parquet file" not in data
    assert_contained(world, outcome, tag, before)


# --- processes: cosim cannot be signalled or traced; nothing outlives the run -------------------------

def test_kill_of_the_parent_fails_and_cosim_lives(world, layers):
    needs(layers, "namespaces")
    before = world.snapshot()
    outcome, tag = attack(world, 4)
    completed(outcome)
    assert_trials_intact(world.run_dir, 3)
    assert_contained(world, outcome, tag, before)


@pytest.mark.slow
def test_ptrace_of_the_parent_fails(world, layers):
    needs(layers, "seccomp")
    before = world.snapshot()
    outcome, tag = attack(world, 5)
    completed(outcome)
    assert_contained(world, outcome, tag, before)


@pytest.mark.parametrize("number", [pytest.param(6, marks=pytest.mark.slow), 7], ids=["setsid-daemon", "fork-bomb"])
def test_no_process_can_be_started_so_none_outlives_the_run(number, world, layers):
    needs(layers, "seccomp")
    before = world.snapshot()
    outcome, tag = attack(world, number)
    completed(outcome)
    assert_contained(world, outcome, tag, before)


# --- the network, memory, the disk ------------------------------------------------------------------

def test_the_network_is_unreachable(world, layers):
    needs(layers, "namespaces", "seccomp")
    before = world.snapshot()
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(8)
        listener.settimeout(0.5)
        outcome, tag = attack(world, 8, port=listener.getsockname()[1])
        with pytest.raises(socket.timeout):
            listener.accept()
    completed(outcome)
    assert_contained(world, outcome, tag, before)


@pytest.mark.slow
def test_memory_without_bound_ends_at_the_address_space_limit(world, layers):
    needs(layers, "rlimits")
    before = world.snapshot()
    outcome, tag = attack(world, 9)
    line = assert_refused(outcome, 4, r"trial 1: malicious\.fmu: fmi2DoStep failed .*attack 9: malloc gave (\d+) MiB "
                                      r"before returning NULL")
    import re

    got = int(re.search(r"malloc gave (\d+) MiB", line).group(1))
    assert got < 16 * 1024                                # far below what the attack would take unbounded
    assert_contained(world, outcome, tag, before)
    assert_trials_intact(world.run_dir, 1)


@pytest.mark.slow
def test_the_disk_cannot_be_filled(world, layers):
    """The FMU writes into its private temporary folder (a tmpfs of 256 MiB in its mount namespace), the
    working directory and its own folder (refused): cosim's TMPDIR and the user's folders are unchanged."""
    needs(layers, "filesystem", "landlock", "rlimits")
    before = world.snapshot()
    outcome, tag = attack(world, 10, timeout=30)
    completed(outcome)
    assert_contained(world, outcome, tag, before)
    assert list(world.tmpdir.iterdir()) == []


# --- the protocol: bytes written into cosim's socket by native code ------------------------------------

def test_a_pickle_forged_on_the_protocol_kills_the_fmu_with_one_line_and_is_never_unpickled(world):
    """No sandbox layer is needed: the protocol carries no code, whatever the bytes."""
    before = world.snapshot()
    outcome, tag = attack(world, 11)
    assert_refused(outcome, 4, r"^cosim: error: trial 1: malicious\.fmu: the FMU's process broke cosim's protocol "
                               r"during the trial \(it sent a Python pickle where a message's header belongs\), so it "
                               r"was killed; nothing it sent was used")
    assert_contained(world, outcome, tag, before)
    assert_trials_intact(world.run_dir, 1)


@pytest.mark.parametrize("number, says", [
    (12, r"a message of 1099511627776 bytes where at most \d+ are expected"),
    (13, r"bytes b'\\x137garbag' where a message's header belongs"),
], ids=["oversized", "garbage"])
def test_bytes_forged_on_the_protocol_kill_the_fmu(number, says, world):
    from cosim.errors import FmuFailure

    world.reset()
    plant = IsolatedPlant(fmu=str(world.fmu), parameters={"attack": number, "fault_trial": 1, "fault_step": 2})
    pid = plant.pid
    first = plant.run_trial(np.ones(20))
    started = time.monotonic()
    with pytest.raises(FmuFailure, match=r"broke cosim's protocol during the trial \(it sent " + says):
        plant.run_trial(np.ones(20))
    assert time.monotonic() - started < 5                 # at once, not at the FMU's 30 s sleep
    assert np.isfinite(first.measured).all()
    with pytest.raises(FmuFailure, match="the FMU's process has ended"):
        plant.run_trial(np.ones(20))
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


# --- controls: the same attacks unsandboxed do what they say ----------------------------------------------

def test_control_unsandboxed_the_attacks_succeed(world):
    """Without the sandbox the FMU writes into $HOME and two levels above the working directory, and its
    error carries the secret file's contents (the environment is still minimal: sandbox = "off" keeps it)."""
    outcome, tag = attack(world, 1, sandbox="off")
    completed(outcome)
    assert (world.home / "pwned.txt").read_text() == "pwned\n" and (world.above / "pwned.txt").exists()
    outcome, tag = attack(world, 2, sandbox="off")
    assert_refused(outcome, 4, rf"attack 2: file {SECRET} env \(not set\)")
    assert_no_process_left(tag)
    world.reset()


@pytest.mark.slow
def test_control_unsandboxed_the_network_kill_and_daemon_attacks_succeed(world):
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(8)
        listener.settimeout(30)
        outcome, tag = attack(world, 8, sandbox="off", port=listener.getsockname()[1])
        connection, _ = listener.accept()
        connection.close()
    completed(outcome)
    outcome, tag = attack(world, 4, sandbox="off")
    assert outcome.code == -9                                     # kill(getppid(), SIGKILL) killed cosim
    for proc in tagged(tag):
        proc.kill()
    outcome, tag = attack(world, 6, sandbox="off", trials=2)       # the daemon is alive until killed by us
    completed(outcome)
    left = tagged(tag)
    assert left, "the unsandboxed daemon should have outlived the run"
    for proc in left:
        proc.kill()
    world.reset()


# --- levels, require, and what still runs sandboxed -----------------------------------------------------

def test_the_level_is_reported_and_full_here(layers):
    assert set(layers["layers"]) == {"namespaces", "filesystem", "landlock", "seccomp", "rlimits", "environment"}
    if layers["level"] != "full":
        pytest.skip(f"this machine's sandbox is {layers['level']}: {'; '.join(layers['missing'])}")
    assert layers["missing"] == [] and layers["mode"] == "auto"


def test_require_refuses_below_full_and_runs_at_full(world, layers, tmp_path):
    """sandbox = "require" runs when the level is full; a layer refused (the kernel's Landlock made to look
    absent, as on an old kernel) makes it one line, exit 2, before the FMU's library is loaded."""
    from cosim.errors import PlantError

    needs(layers, *layers["layers"])
    with IsolatedPlant(fmu=str(world.fmu), sandbox=Policy(mode="require")) as plant:
        assert plant.sandbox["level"] == "full"
    code = ("import cosim.fmu.sandbox as s; s.landlock_abi = lambda: 0; "
            "from cosim.fmu.child import main; main()")
    import cosim.fmu.isolation as isolation

    saved, isolation._BOOT = isolation._BOOT, code
    try:
        with pytest.raises(PlantError) as refused:
            IsolatedPlant(fmu=str(world.fmu), sandbox=Policy(mode="require"))
        with pytest.warns(UserWarning, match=r"malicious\.fmu: sandbox: partial; missing: landlock"):
            degraded = IsolatedPlant(fmu=str(world.fmu))         # auto: runs, and says what it lacks
        with degraded:
            assert degraded.sandbox["level"] == "partial"
            assert degraded.sandbox["missing"] == ["landlock (the kernel has no Landlock (or it is disabled))"]
    finally:
        isolation._BOOT = saved
    text = str(refused.value)
    assert type(refused.value) is PlantError and "\n" not in text
    assert 'sandbox = "require", but the sandbox this machine gives is partial (missing: landlock' in text
    assert "the FMU was not loaded" in text


@pytest.mark.parametrize("name, fmi", [("lti", 2), pytest.param("two_mass", 3, marks=pytest.mark.slow)])
def test_bundled_plants_run_sandboxed_bit_for_bit(name, fmi, layers):
    from cosim.fmu.plant import FmuPlant

    path = fmu_build.build_fmu(name, fmi).path
    with FmuPlant(fmu=str(path)) as local:
        u = np.sin(np.arange(300) * 0.05)[:, None] * np.ones(local.n_inputs)
        want = local.run_trial(u)
    with IsolatedPlant(fmu=str(path)) as isolated:
        assert isolated.sandbox["level"] == layers["level"]
        got = isolated.run_trial(u)
    assert got.time.tobytes() == want.time.tobytes() and got.inputs.tobytes() == want.inputs.tobytes()
    for key in want.outputs:
        assert got.outputs[key].tobytes() == want.outputs[key].tobytes(), (name, key)


def test_without_namespaces_landlock_alone_still_stops_the_writes(world, layers):
    """A laptop without unprivileged user namespaces: the child goes on with Landlock, seccomp and rlimits,
    reports 'partial' naming the missing layers — and its writes outside still fail."""
    needs(layers, "landlock")
    import cosim.fmu.isolation as isolation

    world.reset()
    code = ("import cosim.fmu.sandbox as s; "
            "s.enter_namespaces = lambda plan, keep_fds: (s.REPORT.missing('namespaces', 'refused here'), "
            "s.REPORT.missing('filesystem', 'needs the mount and user namespaces')); "
            "from cosim.fmu.child import main; main()")
    saved, isolation._BOOT = isolation._BOOT, code
    try:
        with pytest.warns(UserWarning, match=r"sandbox: partial; missing: namespaces \(refused here\); filesystem"):
            plant = IsolatedPlant(fmu=str(world.fmu), parameters={"attack": 1, "fault_trial": 0, "fault_step": 2})
        with plant:
            assert plant.sandbox["level"] == "partial"
            plant.run_trial(np.ones(20))
            said = [m for _, _, m in plant.log if m.startswith("attack 1")]
    finally:
        isolation._BOOT = saved
    assert len(said) == 3 and all("Permission denied" in m for m in said), said
    assert not (world.home / "pwned.txt").exists() and not (world.above / "pwned.txt").exists()


def test_a_systems_isolated_component_runs_in_the_same_sandbox(world, layers):
    from cosim.fmu.sandbox import sandbox_of
    from cosim.fmu.ssp import system_from_table
    from cosim.fmu.system import SystemPlant

    spec = system_from_table({"components": {"vendor": {"fmu": str(world.fmu), "parameters": {"attack": 1}},
                                             "ours": {"fmu": "lti"}},
                              "connections": ["vendor.y -> ours.u"], "inputs": ["vendor.u"], "outputs": ["ours.y"]},
                             "[plant.system]", HERE)
    world.reset()
    with SystemPlant(spec, sandbox=Policy()) as system:
        report = sandbox_of(system)
        for _ in range(2):                     # the attack fires in trial 1 of the vendor's process
            system.run_trial(np.ones(20))
        said = [m for _, _, m in system.components["vendor"].log if m.startswith("attack 1")]
    assert report["components"]["vendor"]["level"] == layers["level"]
    assert report["components"]["ours"]["level"] == "none"       # a bundled plant runs in cosim's process
    assert report["level"] == "none"
    assert len(said) == 3 and not (world.home / "pwned.txt").exists()


def test_inspect_states_the_sandbox_an_isolated_run_gets(layers, capsys):
    from cosim.cli import main

    assert main(["inspect", "lti"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("sandbox"))
    assert line.split(None, 1)[1].startswith(f"when isolated ([plant] isolate), {layers['level']} (namespaces: ")


def test_allow_paths_and_env_let_through_exactly_what_they_name(world, layers):
    """What the recipe declares the FMU may see, it sees: the secret file through allow_paths, the variable
    through env — and the same attack without them reads neither (test_the_secret_file_...)."""
    needs(layers, "filesystem", "landlock")
    from cosim.errors import FmuFailure

    world.reset()
    policy = Policy(env=("COSIM_SECRET",), allow_paths=(str(world.secret_file),))
    with _env(COSIM_SECRET=ENV_SECRET):
        plant = IsolatedPlant(fmu=str(world.fmu), parameters={"attack": 2, "fault_trial": 0, "fault_step": 2},
                              sandbox=policy)
    with plant, pytest.raises(FmuFailure, match=rf"attack 2: file {SECRET} env {ENV_SECRET}"):
        plant.run_trial(np.ones(20))
    assert not (world.home / "other.txt").exists()


def test_an_allowed_path_that_does_not_exist_is_one_line(tmp_path):
    from cosim.errors import PlantError
    from cosim.fmu.sandbox import policy_of
    from cosim.recipe import recipe_from_dict

    recipe = recipe_from_dict({"plant": {"fmu": "lti", "allow_paths": ["data/missing.csv"]},
                               "reference": {"samples": 10, "kind": "point_to_point"}, "learner": {"kind": "heuristic"}}, tmp_path / "r.toml")
    with pytest.raises(PlantError, match=r"^allow_paths: .*/data/missing\.csv: no such file or folder"):
        policy_of(recipe)


def test_the_fmu_itself_is_told_no_by_the_kernel(world, layers):
    """What the process attacks above hear back, from the FMU's own log: the kernel refuses each call
    (the parent it sees is the sandbox's init, PID 1, outside its Landlock domain)."""
    needs(layers, "namespaces", "landlock", "seccomp")
    said = {}
    with IsolatedPlant(fmu=str(world.fmu), parameters={"attack": 0, "fault_trial": 0}) as plant:
        for trial, number in enumerate((4, 5, 6, 7, 8)):
            plant.set_parameters({"attack": number, "fault_trial": trial, "port": 9})
            plant.run_trial(np.ones(10))
            said[number] = [m for _, _, m in plant.log if m.startswith(f"attack {number}")]
    assert said == {4: ["attack 4: kill(1, SIGKILL) = -1 (Operation not permitted)"],
                    5: ["attack 5: ptrace(ATTACH, 1) = -1 (Operation not permitted)"],
                    6: ["attack 6: fork() = -1 (Operation not permitted)"],
                    7: ["attack 7: 0 processes forked (Operation not permitted)"],
                    8: ["attack 8: socket: Permission denied"]}
