"""The live machine over OPC UA (cosim.machine): a recipe's [machine] table runs its trials on a real
asyncua server on loopback — ``cosim machine serve`` in its own process, and :class:`Rig`, a machine
written here with other node names that steps the lti FMU itself — and a machine run is an ordinary
run: the same applied inputs as ``cosim run`` on the FMU, every trial on disk, resumable.
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

pytest.importorskip("asyncua")

from hostile import ROOT, assert_refused, assert_trials_intact, cli, write_recipe  # noqa: E402

N, TRIALS = 200, 3

PLANT = """\
[run]
trials = {trials}
seed = 7

[plant]
fmu = "lti"
ilc_enters = "input"
measured = ["y"]
controlled = ["y"]
{units}
[reference]
samples = {samples}
kind = "point_to_point"
positions = [0.0, 1.0, 0.0]
start = 0.5
move_time = 6.0
dwell = 4.0

[learner]
kind = "heuristic"
kappa = 1.0
delta = 1
{extra}
[log]
rerun = false
plot = false
"""

#: the flexible two-mass joint, measured at the motor; its arm angle (controlled) is not served by the
#: machine, so a machine run records z as not measured
TWO_MASS = """\
[run]
trials = 3
seed = 7

[plant]
fmu = "two_mass"
ilc_input = ["r"]
measured = ["motor_angle"]
controlled = ["arm_angle"]
ilc_enters = "reference"

[reference]
samples = 200
kind = "point_to_point"
positions = [0.0, 0.5]
start = 0.02
move_time = 0.1
dwell = 0.05

[learner]
kind = "heuristic"
kappa = 1.0
delta = 10

[disturbance]
load = { variance = 1e-8 }
measurement = { variance = 1e-10 }

[log]
rerun = false
plot = false
"""

#: the nodes of the served machine (cosim machine serve takes them from the recipe)
SERVED = """
[machine]
kind = "opcua"
endpoint = "{endpoint}"
namespace = "urn:example:rig"
input = {{ r = "Rig.Axis.FeedforwardTable" }}
measured = {{ motor_angle = "Rig.Axis.MeasuredTable" }}
start = "Rig.Axis.StartTrial"
ready = "Rig.Axis.TrialReady"
counter = "Rig.Axis.TrialCounter"
timeout = 10
"""

#: the nodes of the Rig below: a PLC's data block, full node ids for some, other names throughout
RIG = """
[machine]
kind = "opcua"
endpoint = "{endpoint}"
namespace = "urn:test:plc"
input = {{ u = "{input}" }}
measured = {{ y = "{measured}" }}
start = "{start}"
ready = "{ready}"
{counter}
timeout = {timeout}
{more}
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rig_recipe(folder: Path, endpoint: str, *, name="rig.toml", trials=TRIALS, samples=N, timeout=5,
               input="PLC1.DB10.Feedforward", measured="PLC1.DB10.Position", start="PLC1.DB10.Go",
               ready="PLC1.DB10.Done", counter='counter = "ns=2;s=PLC1.DB10.Cycles"', more="", units="",
               extra="") -> Path:
    text = PLANT.format(trials=trials, samples=samples, units=units, extra=extra) + RIG.format(
        endpoint=endpoint, input=input, measured=measured, start=start, ready=ready, counter=counter,
        timeout=timeout, more=more)
    return write_recipe(folder, text, name)


# --- a machine written here: the lti FMU behind a PLC's nodes ---------------------------------------


class Rig:
    """An asyncua server in a thread of its own, with the start/ready/counter handshake, stepping the lti
    FMU (cosim.plant) for each repetition.  ``runs`` holds each repetition's input table, ``writes``
    every value a client wrote (node id, value), ``plan`` the drops to stage: {(when, repetition)}
    with when one of "after" (listener dropped once ready is set), "during" (dropped while running,
    results written while it is down), "lose" (the start is dropped with the connection, not run)."""

    def __init__(self, samples: int = N, uri: str = "urn:test:rig", users: dict | None = None,
                 certificate: tuple[bytes, bytes] | None = None, port: int | None = None):
        from cosim.plant import open_plant

        self.samples, self.uri, self.users, self.certificate = samples, uri, users, certificate
        self.plant = open_plant("lti", inputs=["u"], measured=["y"], controlled=["y"])
        self.port = port or free_port()
        self.endpoint = f"opc.tcp://127.0.0.1:{self.port}/plc"
        self.runs: list[np.ndarray] = []
        self.writes: list[tuple[str, object]] = []
        self.plan: set[tuple[str, int]] = set()
        self.hang = False
        self.drops = 0
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()
        self.call(self._start())

    def call(self, coroutine, timeout: float = 60):
        return asyncio.run_coroutine_threadsafe(coroutine, self.loop).result(timeout)

    async def _start(self):
        from asyncua import Server, ua
        from asyncua.common.callback import CallbackType
        from asyncua.server.user_managers import UserManager
        from asyncua.crypto.permission_rules import User, UserRole

        users = self.users

        class Passwords(UserManager):
            def get_user(self, iserver, username=None, password=None, certificate=None):
                if users is None or username is None or users.get(username) == password:
                    return User(role=UserRole.User)
                return None

        server = Server(user_manager=Passwords())
        await server.init()
        server.set_endpoint(self.endpoint)
        await server.set_application_uri(self.uri)
        if self.certificate is not None:
            await server.load_certificate(self.certificate[0], format="der")
            await server.load_private_key(self.certificate[1], format="pem")
            server.set_security_policy([ua.SecurityPolicyType.NoSecurity,
                                        ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt])
        ns = await server.register_namespace("urn:test:plc")
        assert ns == 2
        db = await server.nodes.objects.add_object(ua.NodeId("PLC1.DB10", ns), "DB10")
        self.nodes = {}

        async def variable(name, value, kind, writable=False, unit=None):
            node = await db.add_variable(ua.NodeId(name, ns), name, ua.Variant(value, kind))
            if unit:
                info = ua.EUInformation()
                info.DisplayName = ua.LocalizedText(unit)
                await node.add_property(0, "EngineeringUnits", ua.Variant(info, ua.VariantType.ExtensionObject))
            if writable:
                await node.set_writable()
            self.nodes[name] = node

        double = ua.VariantType.Double
        await variable("PLC1.DB10.Feedforward", [0.0] * self.samples, double, writable=True)
        await variable("PLC1.DB10.Position", [0.0] * self.samples, double)
        await variable("PLC1.DB10.PositionDeg", [0.0] * self.samples, double, unit="deg")
        await variable("PLC1.DB10.Short", [0.0] * (self.samples - 50), double, writable=True)
        await variable("PLC1.DB10.Go", False, ua.VariantType.Boolean, writable=True)
        await variable("PLC1.DB10.Done", False, ua.VariantType.Boolean)
        await variable("PLC1.DB10.Cycles", 0, ua.VariantType.Int32)
        await variable("PLC1.DB10.Speed", 0.0, ua.VariantType.Float)
        await variable("PLC1.Idle.Go", False, ua.VariantType.Boolean, writable=True)   # nobody serves it
        await variable("PLC1.Idle.Done", False, ua.VariantType.Boolean)

        def written(event, dispatcher):
            if not event.is_external:       # the server's own writes (its status, this machine's results)
                return
            for item in event.request_params.NodesToWrite:
                self.writes.append((item.NodeId.to_string(), item.Value.Value.Value))

        server.subscribe_server_callback(CallbackType.PostWrite, written)
        await server.start()
        self.server = server
        self.task = asyncio.ensure_future(self._serve())

    async def _drop(self, then=None, down: float = 0.3):
        """The network goes: every connection and the listener closed, back after ``down`` seconds."""
        self.drops += 1
        listener = self.server.bserver
        for transport in list(self.server.iserver.asyncio_transports):
            transport.close()
        listener._server.close()        # no wait_closed: a half-open connection must not hold the drop
        listener.cleanup_task.cancel()
        await asyncio.sleep(down)
        if then is not None:
            await then()
        await listener.start()

    async def _serve(self):
        try:
            await self._repetitions()
        except BaseException as exc:       # a case's failure says why the machine stopped answering
            import traceback

            self.failure = "".join(traceback.format_exception(exc))
            raise

    failure = None

    async def _repetitions(self):
        from asyncua import ua

        go, done, cycles = (self.nodes[n] for n in ("PLC1.DB10.Go", "PLC1.DB10.Done", "PLC1.DB10.Cycles"))
        while True:
            await asyncio.sleep(0.001)
            if self.hang or not await go.read_value():
                continue
            k = await cycles.read_value()
            if ("lose", k) in self.plan:
                self.plan.discard(("lose", k))
                await go.write_value(False)     # the start never happened: gone with the connection
                await self._drop()
                continue
            await done.write_value(False)
            table = np.asarray(await self.nodes["PLC1.DB10.Feedforward"].read_value())
            self.runs.append(table)
            y = self.plant.run_trial(table[:, None], t0=0.0).measured[:, 0]

            async def finish():
                await self.nodes["PLC1.DB10.Position"].write_value(ua.Variant(list(map(float, y)),
                                                                              ua.VariantType.Double))
                await cycles.write_value(ua.Variant(k + 1, ua.VariantType.Int32))
                await go.write_value(False)
                await done.write_value(True)

            if ("during", k) in self.plan:
                await self._drop(then=finish)
            else:
                await finish()
            if ("after", k) in self.plan:
                await self._drop()

    def rename(self, uri: str):
        """Answer as another server would: another ApplicationUri at the same endpoint."""
        from asyncua import ua

        async def rename():
            await self.server.set_application_uri(uri)
            await self.server.get_node(ua.NodeId(ua.ObjectIds.Server_ServerArray)).write_value([uri])
        self.call(rename())
        self.uri = uri

    def reset(self):
        """A fresh machine state between cases (counter kept: a PLC's counts on)."""
        async def clear():
            await self.nodes["PLC1.DB10.Go"].write_value(False)
            await self.nodes["PLC1.DB10.Done"].write_value(False)
        self.call(clear())
        self.runs.clear()
        self.writes.clear()
        self.plan.clear()
        self.hang = False

    def close(self):
        async def stop():
            self.task.cancel()
            await self.server.stop()
        self.call(stop())
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(5)
        self.plant.close()


def key_and_certificate(uri: str, server: bool) -> tuple[bytes, bytes]:
    """A self-signed application certificate (DER) naming ``uri``, and its private key (PEM)."""
    import ipaddress

    from asyncua.crypto import cert_gen
    from cryptography import x509
    from cryptography.hazmat.primitives.serialization import Encoding
    from cryptography.x509.oid import ExtendedKeyUsageOID

    key = cert_gen.generate_private_key()
    names = [x509.UniformResourceIdentifier(uri), x509.DNSName("localhost"),
             x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    usage = [ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH]
    cert = cert_gen.generate_self_signed_app_certificate(key, uri, {}, names, usage)
    return cert.public_bytes(Encoding.DER), cert_gen.dump_private_key_as_pem(key)


@pytest.fixture(scope="module")
def rig():
    """One Rig for every case: anonymous or user "ilc" (password "s3cret"), in clear or Basic256Sha256."""
    machine = Rig(users={"ilc": "s3cret"}, certificate=key_and_certificate("urn:test:rig", server=True))
    yield machine
    machine.close()


# --- helpers ---------------------------------------------------------------------------------------


def trial_columns(run_dir: Path, k: int, *names: str) -> dict[str, np.ndarray]:
    table = pq.read_table(Path(run_dir) / "trials" / f"trial_{k:05d}.parquet")
    return {name: np.asarray(table.column(name).to_numpy(zero_copy_only=False), dtype=float) for name in names}


def fmu_reference(tmp_path: Path, text: str, name: str) -> Path:
    """``cosim run`` of the recipe text on the FMU (no [machine]): the run folder."""
    recipe = write_recipe(tmp_path, text, name)
    out = tmp_path / f"runs-{name}"
    outcome = cli(["run", "-q", recipe, "--output", out], cwd=tmp_path)
    assert outcome.code == 0, outcome.err
    return out


def manifest(run_dir: Path) -> dict:
    return json.loads((Path(run_dir) / "cosim-manifest.json").read_text())


# --- cosim machine serve, a real process ---------------------------------------------------------


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """``cosim machine serve`` of a recipe with disturbances, its endpoint on a free port; the recipe."""
    folder = tmp_path_factory.mktemp("served")
    endpoint = f"opc.tcp://127.0.0.1:{free_port()}/rig"
    recipe = write_recipe(folder, TWO_MASS + SERVED.format(endpoint=endpoint), "served.toml")
    process = subprocess.Popen([sys.executable, "-m", "cosim", "machine", "serve", str(recipe)], cwd=folder,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env={**os.environ, "PYTHONPATH": str(ROOT)})
    line = process.stdout.readline()
    assert line.startswith("serving plant 'two_mass'"), (line, process.stderr.read() if process.poll() else "")
    assert endpoint in line and "200 samples" in line
    yield recipe
    process.terminate()
    process.wait(10)


def test_served_machine_run_equals_the_fmu_run(served, tmp_path):
    """A machine run of the recipe against ``cosim machine serve`` (which adds the recipe's disturbances
    as cosim run does) applies the inputs cosim run applies on the FMU, to 1e-12, and measures what
    it measures; the arm angle it does not serve is recorded as not measured; its manifest names the
    server and the nodes; compare and export read it like any run."""
    out = tmp_path / "machine"
    outcome = cli(["run", "-q", served, "--output", out], cwd=tmp_path)
    assert outcome.code == 0, outcome.err
    assert "[disturbance] is not added to the machine's trials" in outcome.err
    text = served.read_text()
    simulated = fmu_reference(tmp_path, text[: text.index("\n[machine]")], "fmu.toml")
    assert assert_trials_intact(out) == 3
    for k in range(3):
        machine = trial_columns(out, k, "u[0]", "y[0]", "e[0]", "z[0]")
        fmu = trial_columns(simulated, k, "u[0]", "y[0]", "e[0]")
        for name in fmu:
            assert np.max(np.abs(machine[name] - fmu[name])) <= 1e-12, (k, name)
        assert np.isnan(machine["z[0]"]).all()          # null in the file: not measured
    assert np.max(np.abs(trial_columns(out, 2, "u[0]")["u[0]"])) > 1e-3    # it learned: not zeros alike
    listed = manifest(out)
    assert listed["kind"] == "opcua"
    # its trials are a controller's: cosim step (a person's measurements) never appends to them
    assert_refused(cli(["step", out, "--measured", out / "trials" / "trial_00000.parquet"]), 2, "over OPC UA")
    recorded = listed["provenance"]["machine"]
    assert recorded["endpoint"] == text.split('endpoint = "')[1].split('"')[0]
    assert recorded["application_uri"] == "urn:cosim:machine:plant 'two_mass' (FMI 2.0)"
    assert recorded["nodes"] == {"input.r": "ns=2;s=Rig.Axis.FeedforwardTable",
                                 "measured.motor_angle": "ns=2;s=Rig.Axis.MeasuredTable",
                                 "start": "ns=2;s=Rig.Axis.StartTrial", "ready": "ns=2;s=Rig.Axis.TrialReady",
                                 "counter": "ns=2;s=Rig.Axis.TrialCounter"}
    assert listed["measured"] == {str(k): {"source": "machine", "z_measured": False} for k in range(3)}
    summary = json.loads((out / "summary.json").read_text())
    fmu_summary = json.loads((simulated / "summary.json").read_text())
    assert [row["e_rms"] for row in summary["metrics"]] == pytest.approx(
        [row["e_rms"] for row in fmu_summary["metrics"]], rel=1e-12, abs=0)
    assert all(row["z_rms"] is None and row["z_measured"] is False for row in summary["metrics"])
    assert summary["verdict"] == fmu_summary["verdict"]
    exported = cli(["export", out, "--format", "csv", "--output", tmp_path / "export"], cwd=tmp_path)
    assert exported.code == 0, exported.err
    compared = cli(["compare", out, simulated, "--output", tmp_path / "compare"], cwd=tmp_path)
    assert compared.code == 0, compared.err


# --- the Rig: restarts, refusals, security ------------------------------------------------------


def test_dropped_and_restarted_machine_runs_each_trial_once(rig, tmp_path):
    """The network drops after trial 0 is ready, during trial 1, and with trial 2's start (which the
    machine never took): all trials complete, each run on the machine exactly once, with the input
    cosim run applies on the FMU (1e-12), and every trial on disk."""
    rig.reset()
    rig.plan |= {("after", 0), ("during", 1), ("lose", 2)}
    before = rig.drops
    recipe = rig_recipe(tmp_path, rig.endpoint, timeout=5)
    # the Rig counts on from earlier cases: its counter is read, not assumed
    out = tmp_path / "run"
    outcome = cli(["run", "-q", recipe, "--output", out], cwd=tmp_path)
    assert outcome.code == 0, (outcome.err, rig.failure)
    assert rig.drops - before == 3
    assert len(rig.runs) == TRIALS         # none started twice
    starts = [w for w in rig.writes if w == ("ns=2;s=PLC1.DB10.Go", True)]
    assert len(starts) == TRIALS + 1       # trial 2's lost start was given again, once
    text = recipe.read_text()
    simulated = fmu_reference(tmp_path, text[: text.index("\n[machine]")], "fmu.toml")
    for k in range(TRIALS):
        applied = trial_columns(out, k, "u[0]", "y[0]")
        np.testing.assert_array_equal(applied["u[0]"], rig.runs[k])
        fmu = trial_columns(simulated, k, "u[0]", "y[0]")
        assert np.max(np.abs(applied["u[0]"] - fmu["u[0]"])) <= 1e-12
        assert np.max(np.abs(applied["y[0]"] - fmu["y[0]"])) <= 1e-12


def test_nodes_that_do_not_match_are_one_line_each(rig, tmp_path):
    """Before trial 0: a wrong array length, a unit the recipe does not declare, a Float counter and
    a misspelt node are each one line, exit 2, and nothing is written to the machine."""
    rig.reset()
    recipe = rig_recipe(tmp_path, rig.endpoint, input="PLC1.DB10.Short", measured="PLC1.DB10.PositionDeg",
                        start="PLC1.DB10.Goo", counter='counter = "PLC1.DB10.Speed"', units='units = { y = "rad" }')
    outcome = cli(["run", "-q", recipe, "--output", tmp_path / "run"], cwd=tmp_path)
    lines = outcome.err_lines
    assert outcome.code == 2, outcome.err
    assert all(line.startswith("cosim: error: ") for line in lines) and len(lines) == 4, outcome.err
    where = f"{recipe}: [machine]"
    assert lines[0] == f"cosim: error: {where} input.u: the node ns=2;s=PLC1.DB10.Short holds 150 values: " \
                       f"expected {N} (one per sample of the trial)"
    assert lines[1] == f"cosim: error: {where} measured.y: the node ns=2;s=PLC1.DB10.PositionDeg is in 'deg' " \
                       "(EngineeringUnits): expected 'rad', the unit of y"
    assert lines[2].startswith(f"cosim: error: {where} start: the node ns=2;s=PLC1.DB10.Goo is not on the server")
    assert "did you mean 'ns=2;s=PLC1.DB10.Go'" in lines[2]
    assert lines[3].startswith(f"cosim: error: {where} counter: the node ns=2;s=PLC1.DB10.Speed is a Float: "
                               "expected an integer")
    assert rig.writes == [] and rig.runs == []
    assert not (tmp_path / "run").exists()


def test_a_machine_that_never_sets_ready_times_out_and_keeps_its_trials(rig, tmp_path):
    """Trial 1 never gets ready: exit 4 past timeout, trial 0 kept, no write after trial 1's start;
    then cosim run --resume runs trials 1 and 2 on the machine."""
    rig.reset()
    recipe = rig_recipe(tmp_path, rig.endpoint, timeout=0.5)
    out = tmp_path / "run"
    seen = []
    from cosim.loop import run_recipe
    from cosim.recipe import load_recipe

    def hang_after(k, signals):
        seen.append(k)
        rig.hang = True
    with pytest.raises(Exception) as caught:
        run_recipe(load_recipe(recipe), output=out, on_trial=hang_after)
    assert caught.value.exit_code == 4 and caught.value.trials_done == 1
    assert "trial 1" in str(caught.value) and "timeout = 0.5 s" in str(caught.value)
    assert rig.writes[-1] == ("ns=2;s=PLC1.DB10.Go", True)      # nothing after the start it never answered
    assert assert_trials_intact(out) == 1
    # the machine comes back: the run goes on from trial 1, the hung start taken as it ran
    rig.hang = False
    time.sleep(0.05)
    rig.reset()
    outcome = cli(["run", "-q", "--resume", out], cwd=tmp_path)
    assert outcome.code == 0, outcome.err
    assert assert_trials_intact(out) == TRIALS


def test_a_cli_timeout_is_one_line_with_exit_4(rig, tmp_path):
    """Start and ready nodes nobody serves: one line, exit 4, naming the trial and the timeout."""
    rig.reset()
    recipe = rig_recipe(tmp_path, rig.endpoint, start="PLC1.Idle.Go", ready="PLC1.Idle.Done", counter="",
                        timeout=0.3)
    assert_refused(cli(["run", "-q", recipe, "--output", tmp_path / "run"], cwd=tmp_path), code=4,
                   match=r"^cosim: error: trial 0: .*\[machine\] ready: the machine did not set ns=2;s=PLC1.Idle.Done within "
                         r"timeout = 0.3 s")
    assert rig.writes[-1] == ("ns=2;s=PLC1.Idle.Go", True)
    assert_trials_intact(tmp_path / "run", 0)


def test_an_unreachable_endpoint_is_one_line_with_exit_4(tmp_path):
    endpoint = f"opc.tcp://127.0.0.1:{free_port()}/nobody"
    recipe = rig_recipe(tmp_path, endpoint, timeout=0.4)
    started = time.perf_counter()
    assert_refused(cli(["run", "-q", recipe, "--output", tmp_path / "run"], cwd=tmp_path), code=4,
                   match=f"endpoint: {endpoint} could not be reached within timeout = 0.4 s: ")
    assert time.perf_counter() - started < 5
    assert not (tmp_path / "run").exists()


def test_a_table_past_the_limits_is_refused_before_it_is_written(rig, tmp_path):
    """u_max below what the learner asks for at trial 1: trial 0 runs, trial 1's table is refused naming
    the first sample and the channel that break it (computed here from cosim run on the FMU), exit 2,
    and nothing of it reaches the machine."""
    rig.reset()
    recipe = rig_recipe(tmp_path, rig.endpoint, more="u_max = 0.05")
    text = recipe.read_text()
    simulated = fmu_reference(tmp_path, text[: text.index("\n[machine]")], "fmu.toml")
    u1 = trial_columns(simulated, 1, "u[0]")["u[0]"]
    first = int(np.argmax(u1 > 0.05))
    assert u1[first] > 0.05 and np.all(u1[:first] <= 0.05)
    line = assert_refused(cli(["run", "-q", recipe, "--output", tmp_path / "run"], cwd=tmp_path), code=2)
    assert f"[machine]: trial 1's table for u is above u_max = 0.05 at sample {first} (t = {first * 0.1:g} s) " \
           f"({u1[first]:.6g}): refused before it was written to the machine" in line
    assert len(rig.runs) == 1 and not any(node.endswith("Feedforward") for node, _ in rig.writes[2:])
    assert assert_trials_intact(tmp_path / "run") == 1


def test_a_resume_against_another_server_is_refused(rig, tmp_path):
    """The manifest records the server: the endpoint answered by another machine (another
    ApplicationUri) on resume is a changed input, refused with exit 2 before anything is written."""
    rig.reset()
    recipe = rig_recipe(tmp_path, rig.endpoint, trials=2)
    out = tmp_path / "run"
    assert cli(["run", "-q", recipe, "--output", out, "--trials", "1"], cwd=tmp_path).code == 0
    assert manifest(out)["provenance"]["machine"]["application_uri"] == "urn:test:rig"
    rig.rename("urn:test:another-rig")
    try:
        rig.reset()
        line = assert_refused(cli(["run", "-q", "--resume", out, "--trials", "2"], cwd=tmp_path), code=2)
        assert "application_uri" in line and "urn:test:rig" in line, line
        assert rig.writes == [] and rig.runs == []
    finally:
        rig.rename("urn:test:rig")
    assert assert_trials_intact(out) == 1


def test_user_name_and_certificate_security(rig, tmp_path):
    """User "ilc" over Basic256Sha256 (SignAndEncrypt), the client's certificate and key and the server's
    certificate pinned: a trial runs, and the manifest names the server certificate's thumbprint.  A
    wrong password is refused (exit 2), and so is a pinned certificate the server does not have."""
    import hashlib

    rig.reset()
    certificate, key = key_and_certificate("urn:test:ilc-client", server=False)
    (tmp_path / "client.der").write_bytes(certificate)
    (tmp_path / "client.pem").write_bytes(key)
    (tmp_path / "password").write_text("s3cret\n")
    (tmp_path / "wrong").write_text("guess\n")
    server_der = rig.certificate[0]
    (tmp_path / "server.der").write_bytes(server_der)
    (tmp_path / "other.der").write_bytes(key_and_certificate("urn:test:impostor", server=True)[0])
    secure = ('username = "ilc"\npassword_file = "{password}"\nsecurity = "Basic256Sha256"\n'
              'certificate = "client.der"\nprivate_key = "client.pem"\nserver_certificate = "{server}"')
    recipe = rig_recipe(tmp_path, rig.endpoint, trials=1, more=secure.format(password="password", server="server.der"))
    out = tmp_path / "run"
    outcome = cli(["run", "-q", recipe, "--output", out], cwd=tmp_path)
    assert outcome.code == 0, outcome.err
    recorded = manifest(out)["provenance"]["machine"]
    assert recorded["certificate_thumbprint"] == hashlib.sha1(server_der).hexdigest()
    inputs = {Path(entry["path"]).name for entry in manifest(out)["inputs"]}
    assert {"client.der", "client.pem", "password", "server.der"} <= inputs     # read through cosim.reader
    assert len(rig.runs) == 1
    wrong = rig_recipe(tmp_path, rig.endpoint, trials=1, name="wrong.toml",
                       more=secure.format(password="wrong", server="server.der"))
    assert_refused(cli(["run", "-q", wrong, "--output", tmp_path / "wrong"], cwd=tmp_path), code=2,
                   match=r"\[machine\] endpoint: opc.tcp://127.0.0.1:\d+/plc refused the client: .*BadUserAccessDenied")
    impostor = rig_recipe(tmp_path, rig.endpoint, trials=1, name="impostor.toml",
                          more=secure.format(password="password", server="other.der"))
    line = assert_refused(cli(["run", "-q", impostor, "--output", tmp_path / "impostor"], cwd=tmp_path), code=2)
    assert f"[machine] server_certificate: {rig.endpoint} presents the certificate with thumbprint " \
           f"{hashlib.sha1(server_der).hexdigest()}, not the pinned other.der " \
           f"({hashlib.sha1((tmp_path / 'other.der').read_bytes()).hexdigest()})" in line
    assert len(rig.runs) == 1


def test_without_a_counter_a_start_of_unknown_fate_is_not_given_again(rig, tmp_path):
    """No counter, and the connection drops while trial 1 runs: back, the machine shows start false, which
    a repetition that ran and a start that never arrived both leave; cosim does not guess: exit 4, trial
    0 kept, and no second start."""
    rig.reset()
    rig.plan.add(("during", rig_cycles(rig) + 1))
    drops_before = rig.drops
    recipe = rig_recipe(tmp_path, rig.endpoint, counter="")
    line = assert_refused(cli(["run", "-q", recipe, "--output", tmp_path / "run"], cwd=tmp_path), code=4)
    assert "trial 1: " in line and rig.drops == 1 + drops_before and "without [machine] counter it cannot be told whether the repetition ran; " \
                                   "not started again" in line, (line, rig.drops - drops_before, rig.runs, rig.writes)
    starts = [w for w in rig.writes if w[0] == "ns=2;s=PLC1.DB10.Go"]
    assert len(starts) == 2 and len(rig.runs) == 2
    assert assert_trials_intact(tmp_path / "run") == 1


def rig_cycles(rig) -> int:
    async def read():
        return await rig.nodes["PLC1.DB10.Cycles"].read_value()
    return rig.call(read())


def test_a_misspelt_machine_key_is_refused_with_a_hint(tmp_path):
    """The [machine] table is checked as every table (cosim.tables): no server is asked."""
    recipe = rig_recipe(tmp_path, "opc.tcp://127.0.0.1:9/none", more="u_maxx = 1.0")
    assert_refused(cli(["run", "-q", recipe, "--output", tmp_path / "run"], cwd=tmp_path), code=2,
                   match=r"\[machine\]: unknown key 'u_maxx' \(did you mean 'u_max'\?\)")
    assert not (tmp_path / "run").exists()


def _without_a_server(text: str) -> str:
    """A [machine] table whose endpoint nothing listens on: a refusal that came after connecting would
    be exit 4 ("could not be reached"), so exit 2 says the recipe was refused before any connection."""
    return text + RIG.format(endpoint="opc.tcp://127.0.0.1:9/none", input="A", measured="B", start="C",
                             ready="D", counter="", timeout=2, more="")


FNOILC = PLANT.format(trials=TRIALS, samples=N, units="", extra="").replace(
    'kind = "heuristic"\nkappa = 1.0\ndelta = 1',
    'kind = "fnoilc"\nq = 100.0\nr = 0.01') + '\n[model]\nkind = "tf"\nnum = [0.09516]\nden = [1.0, -0.9048]\n'
EVALUATE = PLANT.format(trials=TRIALS, samples=N, units="", extra="") + \
    '\n[evaluate]\nkind = "point_to_point"\nsamples = 150\npositions = [0.0, 0.5]\nstart = 0.5\nmove_time = 5.0\n' \
    'dwell = 4.0\n'


@pytest.mark.parametrize("text, command, match", [
    (FNOILC, "run", r"\[machine\]: learner 'fnoilc' acts inside the trial, sample by sample .*expected a learner "
                    r"that updates between trials"),
    (EVALUATE, "run", r"\[machine\]: \[evaluate\] runs three more trials on another reference"),
    (PLANT.format(trials=TRIALS, samples=N, units="", extra=""), "sweep",
     r"\[machine\]: a sweep runs the FMU many times, never the machine: expected cosim run"),
], ids=["fnoilc", "evaluate", "sweep"])
def test_what_a_machine_cannot_run_is_refused_before_connecting(text, command, match, tmp_path):
    """Learners that act inside a trial, an [evaluate] of other lengths and a sweep are refused in one
    line, exit 2, before a connection is tried and before any folder is made."""
    recipe = write_recipe(tmp_path, _without_a_server(text), "m.toml")
    assert_refused(cli([command, recipe, "--output", tmp_path / "out"], cwd=tmp_path), code=2, match=match)
    assert not (tmp_path / "out").exists()


def test_a_system_whose_ilc_signal_enters_a_connection_is_refused_before_connecting(tmp_path):
    text = (ROOT / "recipes" / "lti_prefiltered_system.toml").read_text() + RIG.format(
        endpoint="opc.tcp://127.0.0.1:9/none", input="A", measured="B", start="C", ready="D", counter="",
        timeout=2, more="").replace("{ u = ", '{ "plant.u" = ').replace("{ y = ", '{ "plant.y" = ')
    recipe = write_recipe(tmp_path, text, "m.toml")
    assert_refused(cli(["run", "-q", recipe, "--output", tmp_path / "out", "--no-rerun"], cwd=tmp_path), code=2,
                   match=r"\[machine\]: \[plant\] ilc_enters = 'connection' adds u_k inside a system of FMUs")
    assert not (tmp_path / "out").exists()
