"""Proof that the one reader is complete: one recipe of every kind runs under an audit hook
(``sys.addaudithook``) that sees every file Python opens, and every file opened for reading outside
the Python installation, cosim's own code and cache, and the kernel's files must be in that run's
manifest — an input listed in ``inputs`` (read through :mod:`cosim.reader`, hashed), a file in an
extraction folder listed there (the members of a hashed archive), or a result file of the folder's
own that its manifest lists with its checksum.  A new surface that reads a file around the reader
fails here.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import threading
import zipfile
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim.cli import main
from cosim.fmu import build as fmu_build

HERE = Path(__file__).resolve().parent
_OPENED: list[tuple[str, bool]] | None = None
_LOCK = threading.Lock()


def _hook(event: str, args) -> None:
    if event != "open" or _OPENED is None:
        return
    path, mode, flags = args
    if not isinstance(path, (str, bytes, os.PathLike)):
        return                                   # an open of a descriptor: its path was opened before
    if mode is not None:
        reading = "r" in mode and "+" not in mode
    else:
        reading = (flags or 0) & os.O_ACCMODE == os.O_RDONLY
    if _in_rmtree():
        return                                   # shutil.rmtree opens each folder it empties (by dir_fd)
    if _importing():
        return                                   # the import system probing sys.path (code, not input)
    if os.path.isdir(path):
        return                                   # opening a folder reads no file's contents
    path = os.fsdecode(path)
    if not os.path.isabs(path):                  # cosim.writer opens relative to a run folder's descriptor
        path = _writer_where() or path
    with _LOCK:
        _OPENED.append((path, reading))


def _writer_where() -> str | None:
    """The full path cosim.writer names a file it opens by ``dir_fd`` (its ``where`` argument)."""
    frame = sys._getframe(1)
    while frame is not None:
        if frame.f_code.co_filename.endswith(os.path.join("cosim", "writer.py")) and "where" in frame.f_locals:
            return os.fspath(frame.f_locals["where"])
        frame = frame.f_back
    return None


def _importing() -> bool:
    """Whether the open is the import system's or importlib.metadata's (cosim's version): they try
    each sys.path entry as an archive, and a PythonFMU run in an earlier test leaves its resources
    folder there, removed since."""
    frame = sys._getframe(2)
    while frame is not None:
        name = frame.f_code.co_filename
        if name in ("<frozen zipimport>", "<frozen importlib._bootstrap_external>", "<frozen importlib._bootstrap>") \
                or f"importlib{os.sep}metadata{os.sep}" in name:
            return True
        frame = frame.f_back
    return False


def _in_rmtree() -> bool:
    frame = sys._getframe(2)
    while frame is not None:
        if frame.f_code.co_name in ("_rmtree_safe_fd", "rmtree") and frame.f_code.co_filename.endswith("shutil.py"):
            return True
        frame = frame.f_back
    return False


sys.addaudithook(_hook)      # hooks cannot be removed: it records only while _OPENED is a list


class Audit:
    def __enter__(self):
        global _OPENED
        _OPENED = []
        return self

    def __exit__(self, *exc):
        global _OPENED
        self.opened, _OPENED = _OPENED, None

    def read(self) -> set[str]:
        return {os.path.realpath(p) for p, reading in self.opened if reading}


def _roots() -> list[str]:
    """Where reads need not be in a manifest, each for its reason."""
    from importlib.metadata import distribution

    import matplotlib

    package = Path(cosim.__file__).resolve().parent
    return [os.path.realpath(p) + os.sep for p in {
        sys.prefix, sys.base_prefix, sys.exec_prefix, sys.base_exec_prefix,   # Python and its packages
        str(package),                      # cosim's own code: hashed into every provenance (cosim.source)
        str(Path(distribution("cosim")._path)),   # cosim's metadata: its version, in every provenance
        str(fmu_build.source_root()),      # the bundled plants' sources: hashed into each build in the cache
        str(fmu_build.cache_root()),       # the cache: built FMUs are hashed at use, like any FMU
        matplotlib.get_cachedir(),         # matplotlib's font list, for errors.png's labels
        "/proc", "/sys", "/dev",           # the kernel's files (CPU counts, /dev/null)
        "/usr/share/zoneinfo",             # the time zone of the timestamps written (no number depends on it)
    }]


def _excused(path: str, roots: list[str]) -> bool:
    import tempfile

    if any(path.startswith(r) for r in roots) or os.path.isdir(path):
        return True                        # opening a folder reads no file's contents
    inside = Path(path).relative_to(tempfile.gettempdir()).parts[:1] \
        if path.startswith(tempfile.gettempdir() + os.sep) else ()
    # a bundled plant or the native stepper compiled in a folder of its own, then copied to the cache
    return bool(inside) and inside[0].startswith(("cosim-build-", "cosim-native-"))


def assert_all_read_is_listed(audit: Audit, *folders: Path) -> None:
    listed, extracted = set(), []
    for folder in folders:
        manifest = json.loads((folder / "cosim-manifest.json").read_text())
        for entry in manifest["inputs"]:
            if entry["role"] == "extraction folder":
                extracted.append(os.path.realpath(entry["path"]) + os.sep)
            else:
                listed.add(os.path.realpath(entry["path"]))
                assert entry["sha256"] and len(entry["sha256"]) == 64, entry
        for relative, digest in manifest["files"].items():
            if digest is not None:
                listed.add(os.path.realpath(folder / relative))
        listed.add(os.path.realpath(folder / "cosim-manifest.json"))   # checked against its own fingerprint
    roots = _roots() + extracted
    unlisted = sorted(p for p in audit.read() if p not in listed and not _excused(p, roots))
    assert not unlisted, f"read around cosim.reader (not in the manifest): {unlisted}"


RUN = """[run]
trials = 3
[plant]
{plant}
[reference]
{reference}
[learner]
kind = "heuristic"
"""
P2P = 'kind = "point_to_point"\nsamples = 40'
LTI = 'fmu = "lti"\nstep = 0.1'
SYSTEM = 'ilc_input = ["a.u"]\nilc_enters = "input"\nisolate = "never"\nstep = 0.1\n'
INLINE = """ilc_input = ["a.u"]
ilc_enters = "input"
step = 0.1
[plant.system]
connections = ["a.y -> b.u"]
outputs = ["b.y"]
[plant.system.components.a]
fmu = "lti"
parameters = { "num[0]" = 0.5, "num[1]" = 0.1, "den[1]" = -0.8 }
[plant.system.components.b]
fmu = "lti"
"""


def _series_spec():
    from cosim.fmu.ssp import system_from_table

    return system_from_table({"components": {"a": {"fmu": "lti", "parameters": {"num[0]": 0.5, "den[1]": -0.8}},
                                             "b": {"fmu": "lti"}},
                              "connections": ["a.y -> b.u"], "inputs": ["a.u"], "outputs": ["b.y"]},
                             "[plant.system]", HERE)


def _bare_ssd_with_ssv(tmp_path: Path) -> Path:
    """An .ssd beside its FMUs whose component a takes its parameters from resources/a.ssv."""
    from test_system_ssv import from_file, variant

    with zipfile.ZipFile(variant(tmp_path, "from_file", from_file)) as z:
        z.extractall(tmp_path / "bare")
    assert (tmp_path / "bare" / "resources" / "a.ssv").is_file()
    return tmp_path / "bare" / "SystemStructure.ssd"


def _array_fmu(tmp_path: Path) -> Path:
    root = tmp_path / "array-sources"
    shutil.copytree(fmu_build.source_root() / "common", root / "common")
    shutil.copytree(HERE / "array_fmus" / "gain_array", root / "gain_array")
    old = os.environ.get("COSIM_FMU_SOURCES")
    os.environ["COSIM_FMU_SOURCES"] = str(root)
    try:
        built = fmu_build.build_fmu("gain_array", 3)
    finally:
        os.environ.pop("COSIM_FMU_SOURCES") if old is None else os.environ.__setitem__("COSIM_FMU_SOURCES", old)
    shutil.copyfile(built.path, tmp_path / "gain_array.fmu")
    return tmp_path / "gain_array.fmu"


def _vendor(tmp_path: Path) -> Path:
    shutil.copyfile(fmu_build.build_fmu("lti", 2).path, tmp_path / "vendor.fmu")
    return tmp_path / "vendor.fmu"


def _case(kind: str, tmp_path: Path) -> str:
    """The recipe text of one kind of run, its files made in ``tmp_path``."""
    text = _plain_case(kind, tmp_path)
    # the series systems' gain is 3 at DC: kappa = 1 (and 0.3) would not learn (exit 5), and the run must end well
    return text + "kappa = 0.1\n" if kind in (".ssp", ".ssd with .ssv", "inline system") else text


def _plain_case(kind: str, tmp_path: Path) -> str:
    if kind == "bundled FMU":
        return RUN.format(plant=LTI, reference=P2P)
    if kind == "vendor FMU in process":
        return RUN.format(plant=f'fmu = "{_vendor(tmp_path).name}"\nisolate = "never"', reference=P2P)
    if kind == "vendor FMU isolated":
        return RUN.format(plant=f'fmu = "{_vendor(tmp_path).name}"', reference=P2P)
    if kind == "FMI 3 arrays":
        fmu = _array_fmu(tmp_path)
        return RUN.format(plant=f'fmu = "{fmu.name}"\nisolate = "never"\nilc_input = ["u[0]"]\n'
                                'measured = ["y[0]"]\ncontrolled = ["y[0]"]\nstep = 0.1', reference=P2P)
    if kind == ".ssp":
        from cosim.fmu.ssp import write_ssp

        write_ssp(tmp_path / "series.ssp", _series_spec())
        return RUN.format(plant=SYSTEM + 'system = "series.ssp"', reference=P2P)
    if kind == ".ssd with .ssv":
        ssd = _bare_ssd_with_ssv(tmp_path)
        return RUN.format(plant=SYSTEM + f'system = "{ssd.relative_to(tmp_path).as_posix()}"', reference=P2P)
    if kind == "inline system":
        return RUN.format(plant=INLINE, reference=P2P)
    if kind == "CSV reference":
        np.savetxt(tmp_path / "ref.csv", np.sin(np.linspace(0, 3, 40)), delimiter=",")
        return RUN.format(plant=LTI, reference='kind = "csv"\nfile = "ref.csv"\nsamples = 40')
    raise AssertionError(kind)


KINDS = ["bundled FMU", "vendor FMU in process", "vendor FMU isolated", "FMI 3 arrays", ".ssp", ".ssd with .ssv",
         "inline system", "CSV reference"]


@pytest.mark.parametrize("kind", KINDS)
def test_every_file_a_run_reads_is_in_its_manifest(kind, tmp_path):
    (tmp_path / "r.toml").write_text(_case(kind, tmp_path))
    with Audit() as audit:
        assert main(["run", str(tmp_path / "r.toml"), "--output", str(tmp_path / "run"), "--no-rerun", "-q"]) == 0
    assert_all_read_is_listed(audit, tmp_path / "run")
    # the resume reads every input again (and the trials, checked against the manifest)
    with Audit() as audit:
        assert main(["run", "--resume", str(tmp_path / "run"), "--trials", "4", "-q"]) == 0
    assert_all_read_is_listed(audit, tmp_path / "run")
    roles = {e["role"] for e in json.loads((tmp_path / "run" / "cosim-manifest.json").read_text())["inputs"]}
    assert "recipe file" in roles and "FMU" in roles, roles


def test_manual_iterations_list_the_recipe_and_every_measured_file(tmp_path):
    (tmp_path / "r.toml").write_text(_case("CSV reference", tmp_path))
    run = tmp_path / "machine"
    with Audit() as audit:
        assert main(["step", "--init", str(tmp_path / "r.toml"), "--output", str(run), "--no-rerun"]) == 0
        for k in range(2):
            measured = tmp_path / f"measured_{k}.csv"
            measured.write_text("y\n" + "\n".join(str(0.01 * (k + 1) * n) for n in range(40)) + "\n")
            assert main(["step", str(run), "--measured", str(measured)]) == 0
    assert_all_read_is_listed(audit, run)
    inputs = json.loads((run / "cosim-manifest.json").read_text())["inputs"]
    measured = sorted(Path(e["path"]).name for e in inputs if e["role"] == "measured file")
    assert measured == ["measured_0.csv", "measured_1.csv"]


def test_a_sweep_and_the_python_api_list_every_file_they_read(tmp_path):
    (tmp_path / "r.toml").write_text(_case(".ssd with .ssv", tmp_path))
    with Audit() as audit:
        cosim.sweep(str(tmp_path / "r.toml"), runs=1, grid={"learner.kappa": [0.5, 1.0]}, trials=2,
                    output=tmp_path / "sweep", quiet=True)
        recipe = cosim.load_recipe(tmp_path / "r.toml")
        cosim.run(recipe, trials=2, output=tmp_path / "api")
    assert_all_read_is_listed(audit, tmp_path / "sweep", tmp_path / "api")
    names = {e["name"] for e in json.loads((tmp_path / "sweep" / "cosim-manifest.json").read_text())["inputs"]}
    assert "parameter set bare/resources/a.ssv" in names, names


def test_the_audit_sees_a_read_around_the_reader(tmp_path):
    """The check can fail: a file read with open() during a run is reported."""
    (tmp_path / "r.toml").write_text(_case("bundled FMU", tmp_path))
    (tmp_path / "stray.txt").write_text("read behind cosim.reader's back")
    with Audit() as audit:
        assert main(["run", str(tmp_path / "r.toml"), "--output", str(tmp_path / "run"), "--no-rerun", "-q"]) == 0
        (tmp_path / "stray.txt").read_text()
    with pytest.raises(AssertionError, match="stray.txt"):
        assert_all_read_is_listed(audit, tmp_path / "run")
