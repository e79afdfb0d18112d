"""Sweeps on a real multi-process Dask cluster: ``dask scheduler`` and two ``dask worker`` processes
on the loopback address, as a user runs them on other hosts.

Each worker has a cache of its own (``COSIM_CACHE_DIR``), as a worker on another host would: the FMU
reaches it as bytes from the sweep, not from a shared disk.  The cluster's ``stats.csv`` is
byte-identical to the one of the same sweep run locally, also when a worker is killed mid-sweep.
"""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from cosim.fmu.build import build_fmu
from cosim.folders import sha256_file
from cosim.recipe import load_recipe
from cosim.sweep import run_sweep

DASK = shutil.which("dask", path=str(Path(sys.executable).parent))
pytestmark = pytest.mark.skipif(DASK is None, reason="the dask command line (pip install 'cosim[dask]') is missing")

RECIPE = """[run]
trials = {trials}
seed = 11
[plant]
fmu = "lti"
ilc_enters = "input"
[reference]
samples = {samples}
kind = "point_to_point"
positions = [0.0, 1.0, 0.0]
[learner]
kind = "heuristic"
[disturbance]
load = {{ variance = 1e-4 }}
measurement = {{ variance = 1e-4 }}
[log]
rerun = false
plot = false
[sweep]
runs = {runs}
time = 0.5
grid = {{ "learner.kappa" = [0.5, 1.0, 1.5] }}
"""


class Cluster:
    """A scheduler and ``n`` workers (no nanny: a killed worker stays dead, like a lost host)."""

    def __init__(self, tmp: Path, n: int = 2):
        self.tmp = tmp
        self.file = tmp / "scheduler.json"
        self.logs = []
        self.scheduler = self._start(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                      "--scheduler-file", str(self.file)], "scheduler")
        deadline = time.monotonic() + 60
        while not self.file.exists():
            assert self.scheduler.poll() is None, self.log("scheduler")
            assert time.monotonic() < deadline, "the scheduler never wrote its address"
            time.sleep(0.1)
        import json

        time.sleep(0.2)
        self.address = json.loads(self.file.read_text())["address"]
        self.workers = []
        for i in range(n):
            self.add_worker(f"w{i}", tmp / f"cache-w{i}")
        from distributed import Client

        with Client(self.address, timeout="30s") as client:
            client.wait_for_workers(n, timeout=60)

    def add_worker(self, name: str, cache: Path) -> None:
        """One more single-threaded worker, logging to ``worker-<name>.log``, its FMU cache ``cache``."""
        self.workers.append(self._start(["worker", self.address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                         "--host", "127.0.0.1", "--name", name], f"worker-{name}",
                                        COSIM_CACHE_DIR=str(cache)))

    def _start(self, argv, name, **env):
        log = open(self.tmp / f"{name}.log", "w")
        self.logs.append(log)
        return subprocess.Popen([DASK, *argv], stdout=log, stderr=subprocess.STDOUT, env={**os.environ, **env},
                                start_new_session=True)

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text()

    def close(self):
        for proc in [*self.workers, self.scheduler]:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        for log in self.logs:
            log.close()


@pytest.fixture
def cluster(tmp_path):
    c = Cluster(tmp_path)
    try:
        yield c
    finally:
        c.close()


def _recipe(tmp_path: Path, **sizes) -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(RECIPE.format(**sizes))
    return path


def test_a_cluster_sweep_equals_the_local_one_and_its_workers_receive_the_fmu(cluster, tmp_path):
    recipe = load_recipe(_recipe(tmp_path, trials=5, samples=201, runs=24))
    local = run_sweep(recipe, output=tmp_path / "local", chunk=4)
    remote = run_sweep(recipe, output=tmp_path / "cluster", scheduler=cluster.address, chunk=4)
    assert not local.failures and not remote.failures
    assert (tmp_path / "cluster" / "stats.csv").read_bytes() == (tmp_path / "local" / "stats.csv").read_bytes()
    # each worker got the FMU the sweep built, by its SHA-256, in its own cache: no shared disk needed
    sha = sha256_file(build_fmu("lti", 2).path)
    received = [tmp_path / f"cache-w{i}" / "shipped" / sha for i in range(2)]
    assert any(folder.is_dir() for folder in received), list((tmp_path).glob("cache-w*/**"))
    for folder in received:
        if folder.is_dir():
            assert sha256_file(next(folder.iterdir())) == sha
        assert not (folder.parent.parent / "fmus").exists()          # nothing was built on the worker


def test_a_worker_killed_mid_sweep_changes_nothing(cluster, tmp_path):
    path = _recipe(tmp_path, trials=8, samples=2001, runs=60)
    local = run_sweep(load_recipe(path), output=tmp_path / "local", chunk=2, workers=2)
    assert not local.failures
    sweep = subprocess.Popen([sys.executable, "-m", "cosim", "sweep", str(path), "--scheduler", cluster.address,
                              "--output", str(tmp_path / "cluster"), "-q"], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    jobs = tmp_path / "cluster" / "jobs"
    deadline = time.monotonic() + 120
    while not (jobs.is_dir() and len(list(jobs.glob("*.parquet"))) >= 3):
        assert sweep.poll() is None, sweep.communicate()
        assert time.monotonic() < deadline, "no job finished"
        time.sleep(0.02)
    victim = cluster.workers[0]
    os.killpg(victim.pid, signal.SIGKILL)
    victim.wait()
    at_kill = len(list(jobs.glob("*.parquet")))
    out, err = sweep.communicate(timeout=300)
    assert sweep.returncode == 0, err
    files = sorted(jobs.glob("*.parquet"))
    ran = sorted((point, run) for f in files for point, run in
                 zip(*(pq.read_table(f, columns=["point", "run", "trial"]).filter(
                     pc.equal(pc.field("trial"), 0)).column(c).to_pylist() for c in ("point", "run"))))
    assert ran == [(p, r) for p in range(3) for r in range(60)]     # every run of the 3 points, once
    assert at_kill <= len(files) - 3, f"the sweep was almost done ({at_kill} of {len(files)} chunks) when the worker died"
    assert (tmp_path / "cluster" / "stats.csv").read_bytes() == (tmp_path / "local" / "stats.csv").read_bytes()


SYSTEM = """[run]
trials = 2
seed = 5
[plant]
{system}
ilc_input = ["a.u"]
measured = ["b.y"]
controlled = ["b.y"]
ilc_enters = "input"
step = 0.1
[reference]
samples = 101
kind = "point_to_point"
positions = [0.0, 1.0, 0.0]
[learner]
kind = "heuristic"
[disturbance]
load = {{ variance = 1e-4 }}
measurement = {{ variance = 1e-4 }}
[log]
rerun = false
plot = false
[sweep]
runs = 4
grid = {{ "learner.kappa" = [0.5, 1.0] }}
"""

INLINE = """[plant.system]
connections = ["a.y -> b.u"]
[plant.system.components.a]
fmu = "lti"
fmi_version = 2
parameters = {{ "num[0]" = 0.5, "num[1]" = 0.1, "den[1]" = -0.8 }}
[plant.system.components.b]
fmu = "{b}"
"""


@pytest.mark.slow   # 16 s; what a sweep ships is checked without a cluster (tests/test_reader.py, test_system_sweep.py)
def test_a_systems_component_fmus_and_its_ssd_are_shipped_to_the_workers(cluster, tmp_path):
    """An inline system (a bundled component and one given as a .fmu in a temp folder) and the same
    system as a bare .ssd with its FMUs beside it: each worker receives what it needs as bytes (the
    component FMUs; the .ssd packed into an .ssp with them), builds nothing, and the cluster's
    statistics are byte-identical to the local sweep's."""
    import zipfile

    from cosim.fmu.ssp import system_from_table, write_ssp

    vendor = tmp_path / "vendor" / "b.fmu"
    vendor.parent.mkdir()
    shutil.copy(build_fmu("lti", 2).path, vendor)
    with open(vendor, "ab") as f:          # other bytes than the bundled build's: its own SHA-256, a file of its own
        f.write(b"\0")
    inline = tmp_path / "inline.toml"
    inline.write_text(SYSTEM.format(system="") + INLINE.format(b=vendor))
    spec = system_from_table(load_recipe(inline).plant.system, "[plant.system]", tmp_path)
    write_ssp(tmp_path / "series.ssp", spec)
    with zipfile.ZipFile(tmp_path / "series.ssp") as z:
        z.extractall(tmp_path / "ssd")
    ssd = tmp_path / "ssd.toml"
    ssd.write_text(SYSTEM.format(system='system = "ssd/SystemStructure.ssd"'))
    ssv = tmp_path / "ssv.toml"       # component a's parameters in resources/a.ssv, which the .ssd names
    ssv.write_text(SYSTEM.format(system='system = "ssv/SystemStructure.ssd"'))
    _move_parameters_to_an_ssv(tmp_path / "ssd", tmp_path / "ssv", "a")
    for name, path in (("inline", inline), ("ssd", ssd), ("ssv", ssv)):
        recipe = load_recipe(path)
        local = run_sweep(recipe, output=tmp_path / f"{name}-local", chunk=2)
        remote = run_sweep(recipe, output=tmp_path / f"{name}-cluster", scheduler=cluster.address, chunk=2)
        assert not local.failures and not remote.failures, (local.failures, remote.failures)
        assert len(local.stats) == 2 * 2
        assert (tmp_path / f"{name}-cluster" / "stats.csv").read_bytes() == \
            (tmp_path / f"{name}-local" / "stats.csv").read_bytes()
    # the parameters from the .ssv reached the workers: the same numbers as the inline values
    assert (tmp_path / "ssv-cluster" / "stats.csv").read_bytes() == (tmp_path / "inline-local" / "stats.csv").read_bytes()
    caches = [tmp_path / f"cache-w{i}" for i in range(2)]
    received = {p.name: sha256_file(p) for c in caches for p in (c / "shipped").glob("*/*")}
    assert received.get("b.fmu") == sha256_file(vendor)
    assert received.get(build_fmu("lti", 2).path.name) == sha256_file(build_fmu("lti", 2).path)
    packed = {tuple(sorted(zipfile.ZipFile(p).namelist())) for c in caches for p in (c / "shipped").glob("*/*.ssp")}
    assert packed == {("SystemStructure.ssd", "resources/a.fmu", "resources/b.fmu"),
                      ("SystemStructure.ssd", "resources/a.fmu", "resources/a.ssv", "resources/b.fmu")}, packed
    assert not any((c / "fmus").exists() for c in caches)        # nothing was built on a worker


def _move_parameters_to_an_ssv(source: Path, target: Path, component: str) -> None:
    """A copy of the bare .ssd folder ``source`` in which ``component``'s inline parameter set is a
    file, resources/<component>.ssv, that its binding names."""
    import xml.etree.ElementTree as ET

    ssd_ns, ssv_ns = "http://ssp-standard.org/SSP1/SystemStructureDescription", \
        "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
    shutil.copytree(source, target)
    ET.register_namespace("ssd", ssd_ns)
    ET.register_namespace("ssv", ssv_ns)
    tree = ET.parse(target / "SystemStructure.ssd")
    element = next(c for c in tree.iter(f"{{{ssd_ns}}}Component") if c.get("name") == component)
    binding = element.find(f"{{{ssd_ns}}}ParameterBindings/{{{ssd_ns}}}ParameterBinding")
    values = binding.find(f"{{{ssd_ns}}}ParameterValues")
    binding.remove(values)
    binding.set("source", f"resources/{component}.ssv")
    ET.ElementTree(values.find(f"{{{ssv_ns}}}ParameterSet")).write(target / "resources" / f"{component}.ssv",
                                                                   encoding="utf-8", xml_declaration=True)
    tree.write(target / "SystemStructure.ssd", encoding="utf-8", xml_declaration=True)


@pytest.mark.slow     # over 8 s on two cores; run with -m slow
def test_a_worker_that_joins_mid_sweep_gets_chunks(tmp_path):
    """Chunks are handed out as results land (two per worker thread the cluster has then): a worker
    started after the sweep began computes some of them (its cache receives the FMU), and the
    statistics are the local sweep's, byte for byte."""
    cluster = Cluster(tmp_path, n=1)
    try:
        path = _recipe(tmp_path, trials=8, samples=2001, runs=60)
        sweep = subprocess.Popen([sys.executable, "-m", "cosim", "sweep", str(path), "--scheduler", cluster.address,
                                  "--output", str(tmp_path / "cluster"), "-q"], stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        jobs = tmp_path / "cluster" / "jobs"
        deadline = time.monotonic() + 120
        while not (jobs.is_dir() and any(jobs.glob("*.parquet"))):
            assert sweep.poll() is None, sweep.communicate()
            assert time.monotonic() < deadline, "no job finished"
            time.sleep(0.02)
        cluster.add_worker("late", tmp_path / "cache-late")
        out, err = sweep.communicate(timeout=300)
        assert sweep.returncode == 0, err
        assert at_least_one_file(tmp_path / "cache-late"), cluster.log("worker-late")
        local = run_sweep(load_recipe(path), output=tmp_path / "local", workers=1)
        assert (tmp_path / "cluster" / "stats.csv").read_bytes() == (tmp_path / "local" / "stats.csv").read_bytes()
    finally:
        cluster.close()


def at_least_one_file(folder: Path) -> bool:
    return folder.is_dir() and any(p.is_file() for p in folder.rglob("*"))
