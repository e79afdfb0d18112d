"""The hostile-input corpus, round 2: the inputs added since round 1 (issue #25, "bounds and messages").

Measured files of manual iterations (``cosim step RUN_DIR --measured FILE``), SSP systems (``.ssd``
and ``.ssp``: escaping sources, entity expansion, sizes, component counts), paths the operating system
cannot take, inputs that are folders, named pipes or devices, and misuse of the Python API.  Every
case asserts, with tests/hostile.py's harness: the exit code (or the :mod:`cosim.errors` class), one
``cosim: `` line on stderr without a traceback, nothing touched outside the run folder (TreeGuard, by
content hash) and, where trials were recorded before, those trials intact.
"""

from __future__ import annotations

import os
import shutil
import sys
import zipfile
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hostile import SMALL_RECIPE, TreeGuard, assert_refused, assert_trials_intact, cli, write_recipe  # noqa: E402

import cosim  # noqa: E402
from cosim.errors import CosimError, RecipeError, ResultsError  # noqa: E402
from cosim.fmu import build as fmu_build  # noqa: E402
from cosim.fmu.ssp import MAX_COMPONENTS, MAX_XML_BYTES, read_system_file, system_from_table  # noqa: E402

N = 101      # SMALL_RECIPE's samples


# --- measured files -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def stepped(tmp_path_factory):
    """A manual run of the small lti recipe with trial 0 recorded: (template run folder, good trial-1 columns)."""
    root = tmp_path_factory.mktemp("stepped")
    recipe = write_recipe(root, SMALL_RECIPE.format(trials=4) + "[log]\nrerun = false\n")
    run_dir = root / "run"
    assert cli(["step", "--init", recipe, "--output", run_dir]).code == 0
    t = np.arange(N) * 0.1
    good = {"trial": np.zeros(N, dtype=np.int64), "time": t, "y": np.sin(t)}
    pq.write_table(pa.table(good), root / "m0.parquet")
    assert cli(["step", run_dir, "--measured", root / "m0.parquet"]).code == 0
    return run_dir, {"trial": np.ones(N, dtype=np.int64), "time": t, "y": np.cos(t)}


def _csv(columns: list[str], rows: list[list]) -> str:
    return ",".join(columns) + "\n" + "".join(",".join(str(v) for v in row) + "\n" for row in rows)


def _good_rows(good) -> list[list]:
    return [[1, repr(float(good["time"][n])), repr(float(good["y"][n]))] for n in range(N)]


def _measured_cases():
    """(id, make(folder, good) -> path, what the line says)."""
    def text(name, body):
        def make(folder, good):
            path = folder / name
            path.write_text(body(good) if callable(body) else body)
            return path
        return make

    def table(name, columns):
        def make(folder, good):
            path = folder / name
            pq.write_table(pa.table(columns(good)), path)
            return path
        return make

    def dup_parquet(folder, good):
        path = folder / "dup.parquet"
        schema_table = pa.Table.from_arrays([pa.array(good["trial"]), pa.array(good["time"]), pa.array(good["y"]),
                                             pa.array(good["y"])], names=["trial", "time", "y", "y"])
        pq.write_table(schema_table, path)
        return path

    def fifo(folder, good):
        path = folder / "pipe.csv"
        os.mkfifo(path)
        return path

    def folder_named(name):
        def make(folder, good):
            path = folder / name
            path.mkdir()
            return path
        return make

    def link_to_fifo(folder, good):
        os.mkfifo(folder / "real_pipe")
        (folder / "link.csv").symlink_to(folder / "real_pipe")
        return folder / "link.csv"

    def dangling(folder, good):
        (folder / "gone.csv").symlink_to(folder / "nowhere.csv")
        return folder / "gone.csv"

    def huge(folder, good):
        path = folder / "huge.csv"
        with open(path, "wb") as fh:        # sparse: 1.2 GiB on paper, nothing on disk
            fh.truncate(1200 * 2**20)
        return path

    rows = lambda good: _good_rows(good)   # noqa: E731
    return [
        ("dup-column-csv", text("dup.csv", lambda g: _csv(["trial", "time", "y", "y"], [r + [r[2]] for r in rows(g)])),
         r"dup\.csv: the column 'y' appears 2 times: expected each column name once"),
        ("dup-column-parquet", dup_parquet, r"the column 'y' appears 2 times"),
        ("dup-trial-column-csv", text("dup2.csv", lambda g: _csv(["trial", "trial", "time", "y"],
                                                                 [[r[0]] + r for r in rows(g)])),
         r"the column 'trial' appears 2 times"),
        ("string-column-csv", text("s.csv", lambda g: _csv(["trial", "time", "y"],
                                                           [[1, r[1], "high"] for r in rows(g)])),
         r"column 'y' holds text: expected numbers"),
        ("bool-column-csv", text("b.csv", lambda g: _csv(["trial", "time", "y"],
                                                         [[1, r[1], "true" if n % 2 else "false"]
                                                          for n, r in enumerate(rows(g))])),
         r"column 'y' holds booleans \(true/false\): expected numbers"),
        ("bool-column-parquet", table("b.parquet", lambda g: {**g, "y": g["y"] > 0}),
         r"column 'y' holds booleans \(true/false\)"),
        ("string-column-parquet", table("s.parquet", lambda g: {**g, "y": [f"{v:.3f}" for v in g["y"]]}),
         r"column 'y' holds text: expected numbers"),
        ("string-trial-parquet", table("st.parquet", lambda g: {**g, "trial": ["1"] * N}),
         r"column 'trial' holds text"),
        ("bool-time-parquet", table("bt.parquet", lambda g: {**g, "time": [True] * N}),
         r"column 'time' holds booleans"),
        ("date-column-parquet", table("d.parquet", lambda g: {**g, "y": pa.array(np.arange(N).astype("datetime64[s]"))}),
         r"column 'y' holds values of type timestamp\[\w+\]: expected numbers"),
        ("list-column-parquet", table("l.parquet", lambda g: {**g, "y": [[1.0, 2.0]] * N}),
         r"column 'y' holds values of type list<"),
        ("empty-cell-csv", text("e.csv", lambda g: _csv(["trial", "time", "y"],
                                                        [r if n != 7 else [1, r[1], ""] for n, r in enumerate(rows(g))])),
         r"column 'y' has an empty cell at row 7: expected a number on every row"),
        ("all-empty-column-csv", text("ae.csv", lambda g: _csv(["trial", "time", "y"], [[1, r[1], ""] for r in rows(g)])),
         r"column 'y' holds no values \(every cell empty\)"),
        ("header-only-csv", text("h.csv", "trial,time,y\n"), r"the file has columns \(trial, time, y\) but no rows"),
        ("empty-csv", text("empty.csv", ""), r"empty\.csv: not a readable CSV file: Empty CSV file"),
        ("ragged-csv", text("r.csv", "trial,time,y\n1,0.0,1.0\n1,0.1\n"), r"not a readable CSV file: CSV parse error"),
        ("binary-parquet", text("junk.parquet", "this is not parquet at all"), r"junk\.parquet: not a readable PARQUET file"),
        ("csv-named-parquet", text("c.parquet", lambda g: _csv(["trial", "time", "y"], rows(g))),
         r"not a readable PARQUET file"),
        ("nan-text-csv", text("nan.csv", lambda g: _csv(["trial", "time", "y"],
                                                        [r if n != 3 else [1, r[1], "nan"] for n, r in enumerate(rows(g))])),
         r"column 'y' is nan at row 3 .*: expected finite measurements"),
        ("inf-text-csv", text("inf.csv", lambda g: _csv(["trial", "time", "y"],
                                                        [r if n != 4 else [1, r[1], "-inf"] for n, r in enumerate(rows(g))])),
         r"column 'y' is -inf at row 4"),
        ("other-trial", text("o.csv", lambda g: _csv(["trial", "time", "y"], [[2, r[1], r[2]] for r in rows(g)])),
         r"column 'trial' holds trial 2: expected trial 1"),
        ("short-file", text("short.csv", lambda g: _csv(["trial", "time", "y"], rows(g)[:50])),
         r"column 'trial' has 50 rows: expected 101"),
        ("missing-y", text("noy.csv", lambda g: _csv(["trial", "time", "Y"], rows(g))),
         r"missing the column 'y' \(did you mean 'Y'\?\)"),
        ("fifo", fifo, r"pipe\.csv: is a named pipe \(FIFO\), expected a regular measured file"),
        ("symlink-to-fifo", link_to_fifo, r"link\.csv: is a named pipe \(FIFO\)"),
        ("folder-named-csv", folder_named("dir.csv"), r"dir\.csv: is a folder, expected a measured file"),
        ("folder-named-parquet", folder_named("dir.parquet"), r"dir\.parquet: is a folder, expected a measured file"),
        ("dangling-symlink", dangling, r"gone\.csv: no such measured file"),
        ("missing", lambda folder, good: folder / "absent.csv", r"absent\.csv: no such measured file"),
        ("device", lambda folder, good: Path("/dev/null"), r"/dev/null: is a device, expected a regular measured file"),
        ("wrong-suffix", text("m.txt", "trial,time,y\n"), r"expected a measured file ending in \.csv or \.parquet but found '\.txt'"),
        ("huge-sparse", huge, r"huge\.csv: the measured file is 1200 MiB: expected at most 1024 MiB"),
        ("name-too-long", lambda folder, good: folder / ("m" * 300 + ".csv"),
         r"component is 304 bytes long; the system's limit is NAME_MAX = 255 bytes"),
        ("path-too-long", lambda folder, good: folder / "/".join(["d" * 200] * 25) / "m.csv",
         r"the path is \d+ bytes long; the system's limit is PATH_MAX = 4096 bytes"),
    ]


MEASURED = _measured_cases()


@pytest.mark.parametrize("make, says", [c[1:] for c in MEASURED], ids=[c[0] for c in MEASURED])
def test_a_bad_measured_file_is_one_line_and_appends_nothing(stepped, make, says, tmp_path):
    template, good = stepped
    run_dir = tmp_path / "run"
    shutil.copytree(template, run_dir, symlinks=True)
    inputs = tmp_path / "in"
    inputs.mkdir()
    path = make(inputs, good)
    with TreeGuard(tmp_path, allowed=[run_dir]) as guard:
        outcome = cli(["step", run_dir, "--measured", path])
    line = assert_refused(outcome, 2, says)
    assert "Traceback" not in line and "Errno" not in line
    guard.assert_untouched()
    assert_trials_intact(run_dir, 1)
    assert (run_dir / "next_input.csv").read_bytes() == (template / "next_input.csv").read_bytes()


@pytest.mark.parametrize("source, says", [
    ({"y": np.array([True] * N)}, r"column 'y' holds booleans"),
    ({"y": np.array(["0.5"] * N)}, r"column 'y' holds text"),
    ({"y": [0.5] * (N - 1) + ["x"]}, r"column 'y' holds text"),
    ({1: np.zeros(N)}, r"column name 1 is a int: expected the FMU variable's name as a string"),
    ({"y": np.zeros((N, 2))}, r"column 'y': expected one value per row but found shape \(101, 2\)"),
    ([1.0, 2.0], r"expected a CSV or Parquet file, a dict of arrays or a DataFrame but found list"),
], ids=["bool-array", "numeric-strings", "mixed-list", "int-key", "2d", "a-list"])
def test_a_bad_measured_mapping_is_refused_by_the_session(stepped, source, says, tmp_path):
    template, _ = stepped
    run_dir = tmp_path / "run"
    shutil.copytree(template, run_dir)
    session = cosim.Session(run_dir)
    with TreeGuard(tmp_path, allowed=[]) as guard, pytest.raises(ResultsError, match=says) as caught:
        session.record(source)
    assert "\n" not in str(caught.value)
    guard.assert_untouched()
    assert_trials_intact(run_dir, 1)


def test_a_dataframe_with_a_duplicated_column_is_refused(stepped, tmp_path):
    import pandas as pd

    template, good = stepped
    run_dir = tmp_path / "run"
    shutil.copytree(template, run_dir)
    frame = pd.DataFrame(np.column_stack([good["trial"], good["time"], good["y"], good["y"]]),
                         columns=["trial", "time", "y", "y"])
    with pytest.raises(ResultsError, match=r"the column 'y' appears 2 times"):
        cosim.Session(run_dir).record(frame)
    assert_trials_intact(run_dir, 1)


# --- SSP systems ----------------------------------------------------------------------------------

SSD_NS = 'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" ' \
         'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"'


def ssd(a_source: str = "resources/a.fmu", b_source: str = "resources/b.fmu", a_binding: str = "",
        prolog: str = "", more: str = "") -> str:
    """Two lti components in series, a.u the system input and b.y its output."""
    return f"""<?xml version="1.0" encoding="UTF-8"?>
{prolog}<ssd:SystemStructureDescription {SSD_NS} version="1.0" name="series">
  <ssd:System name="series">
    <ssd:Connectors><ssd:Connector name="in" kind="input"/><ssd:Connector name="out" kind="output"/></ssd:Connectors>
    <ssd:Elements>
      <ssd:Component name="a" source="{a_source}" type="application/x-fmu-sharedlibrary">{a_binding}</ssd:Component>
      <ssd:Component name="b" source="{b_source}" type="application/x-fmu-sharedlibrary"/>{more}
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startConnector="in" endElement="a" endConnector="u"/>
      <ssd:Connection startElement="a" startConnector="y" endElement="b" endConnector="u"/>
      <ssd:Connection startElement="b" startConnector="y" endConnector="out"/>
    </ssd:Connections>
  </ssd:System>
</ssd:SystemStructureDescription>
"""


def binding(source: str, tag: str = "ParameterValues") -> str:
    return f'<ssd:ParameterBindings><ssd:ParameterBinding source="{source}"/></ssd:ParameterBindings>'


SYSTEM_RECIPE = """[run]
trials = 2
[plant]
system = "{system}"
ilc_input = ["a.u"]
ilc_enters = "input"
isolate = "never"
step = 0.1
[reference]
samples = 20
kind = "point_to_point"
[learner]
kind = "heuristic"
[log]
rerun = false
"""

SSV = """<?xml version="1.0" encoding="UTF-8"?>
<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="p">
  <ssv:Parameters><ssv:Parameter name="num[0]"><ssv:Real value="0.5"/></ssv:Parameter></ssv:Parameters>
</ssv:ParameterSet>
"""

LAUGHS = """<!DOCTYPE lolz [<!ENTITY lol "lol"><!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">
<!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">
<!ENTITY lol4 "&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;">]>
"""
XXE = '<!DOCTYPE x [<!ENTITY xxe SYSTEM "file:///etc/hostname">]>\n'


@pytest.fixture(scope="module")
def lti_fmu():
    return fmu_build.build_fmu("lti", 2).path


def _system_folder(tmp_path: Path, lti_fmu: Path) -> Path:
    folder = tmp_path / "work" / "sys"
    (folder / "resources").mkdir(parents=True)
    for name in ("a", "b"):
        shutil.copy(lti_fmu, folder / "resources" / f"{name}.fmu")
    return folder


def _ssp(path: Path, text: str, lti_fmu: Path, members: dict | None = None) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("SystemStructure.ssd", text)
        z.write(lti_fmu, "resources/a.fmu")
        z.write(lti_fmu, "resources/b.fmu")
        for name, data in (members or {}).items():
            z.writestr(name, data)
    return path


def _ssd_cases():
    """(id, make(folder, outside_fmu, lti_fmu) -> the system file, what the line says)."""
    def bare(**kwargs):
        def make(folder, outside, lti):
            path = folder / "sys.ssd"
            path.write_text(ssd(**{k: (v(outside) if callable(v) else v) for k, v in kwargs.items()}))
            return path
        return make

    def linked(target_of):
        def make(folder, outside, lti):
            (folder / "resources" / "a.fmu").unlink()
            (folder / "resources" / "a.fmu").symlink_to(target_of(folder, outside))
            path = folder / "sys.ssd"
            path.write_text(ssd())
            return path
        return make

    def linked_ssv(folder, outside, lti):
        (outside.parent / "p.ssv").write_text(SSV)
        (folder / "resources" / "p.ssv").symlink_to(outside.parent / "p.ssv")
        path = folder / "sys.ssd"
        path.write_text(ssd(a_binding=binding("resources/p.ssv")))
        return path

    def archive(**kwargs):
        def make(folder, outside, lti):
            text = ssd(**{k: (v(outside) if callable(v) else v) for k, v in kwargs.items()})
            return _ssp(folder / "sys.ssp", text, lti)
        return make

    def with_ssv(ssv_text, source="resources/p.ssv"):
        def make(folder, outside, lti):
            (folder / "resources" / "p.ssv").write_text(ssv_text)
            path = folder / "sys.ssd"
            path.write_text(ssd(a_binding=binding(source)))
            return path
        return make

    def sparse(name, size):
        def make(folder, outside, lti):
            path = folder / name
            with open(path, "wb") as fh:
                fh.write(b"<?xml version='1.0'?>")
                fh.truncate(size)
            return path
        return make

    def sparse_ssv(folder, outside, lti):
        with open(folder / "resources" / "p.ssv", "wb") as fh:
            fh.truncate(MAX_XML_BYTES + 1)
        path = folder / "sys.ssd"
        path.write_text(ssd(a_binding=binding("resources/p.ssv")))
        return path

    def huge_member(folder, outside, lti):
        path = folder / "sys.ssp"
        with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("SystemStructure.ssd", ssd() + " " * (MAX_XML_BYTES + 10))
        return path

    many = "".join(f'\n      <ssd:Component name="c{i}" source="resources/b.fmu"/>' for i in range(10_000))

    def fifo(folder, outside, lti):
        os.mkfifo(folder / "pipe.ssd")
        return folder / "pipe.ssd"

    def fifo_fmu(folder, outside, lti):
        (folder / "resources" / "a.fmu").unlink()
        os.mkfifo(folder / "resources" / "a.fmu")
        path = folder / "sys.ssd"
        path.write_text(ssd())
        return path

    def folder_fmu(folder, outside, lti):
        (folder / "resources" / "a.fmu").unlink()
        (folder / "resources" / "a.fmu").mkdir()
        path = folder / "sys.ssd"
        path.write_text(ssd())
        return path

    def folder_ssd(folder, outside, lti):
        (folder / "dir.ssd").mkdir()
        return folder / "dir.ssd"

    def utf16_doctype(folder, outside, lti):
        path = folder / "sys.ssd"
        text = ssd(prolog=LAUGHS).replace('encoding="UTF-8"', 'encoding="UTF-16"')
        path.write_bytes(text.encode("utf-16"))
        return path

    rule = r"sources must be paths inside the system's folder or archive"
    return [
        ("component-absolute", bare(a_source=lambda outside: str(outside)),
         rf"component 'a' source '/.*outside/lti\.fmu' is an absolute path; {rule}"),
        ("component-dotdot", bare(a_source="../../outside/lti.fmu"),
         rf"component 'a' source '\.\./\.\./outside/lti\.fmu' climbs out with '\.\.'; {rule}"),
        ("component-dotdot-inside", bare(a_source="resources/../../../outside/lti.fmu"), r"climbs out with '\.\.'"),
        ("component-backslash-dotdot", bare(a_source="..\\..\\outside\\lti.fmu"), r"climbs out with '\.\.'"),
        ("component-file-uri", bare(a_source=lambda outside: f"file://{outside}"), r"is a URI with a scheme"),
        ("component-drive", bare(a_source="C:/outside/lti.fmu"), r"is a URI with a scheme|is an absolute path"),
        ("component-symlink-out", linked(lambda folder, outside: outside),
         rf"component 'a' source 'resources/a\.fmu' is a symbolic link leading out of the system's folder"),
        ("component-symlink-dir-out", None, r"is a symbolic link leading out of the system's folder"),
        ("ssp-component-absolute", archive(a_source=lambda outside: str(outside)), r"is an absolute path"),
        ("ssp-component-dotdot", archive(a_source="../outside.fmu"), r"climbs out with '\.\.'"),
        ("ssv-absolute", with_ssv(SSV, source="/etc/hostname"), r"parameter set '/etc/hostname' is an absolute path"),
        ("ssv-dotdot", with_ssv(SSV, source="../p.ssv"), r"parameter set '\.\./p\.ssv' climbs out with '\.\.'"),
        ("ssv-symlink-out", linked_ssv, r"parameter set 'resources/p\.ssv' is a symbolic link leading out"),
        ("ssv-doctype", with_ssv(LAUGHS + SSV.split("\n", 1)[1]),
         r"the XML declares a document type \(<!DOCTYPE \.\.\.>\); SSP files declare none"),
        ("ssv-huge", sparse_ssv, r"p\.ssv: the parameter set is 16\.0 MiB|the parameter set is larger than 16 MiB"),
        ("ssv-missing", with_ssv(SSV, source="resources/none.ssv"), r"parameter set 'resources/none\.ssv': no such file"),
        ("ssd-billion-laughs", bare(prolog=LAUGHS), r"declares a document type .* cosim expands no entities"),
        ("ssd-external-entity", bare(prolog=XXE), r"declares a document type"),
        ("ssd-utf16-doctype", utf16_doctype, r"declares a document type"),
        ("ssp-billion-laughs", archive(prolog=LAUGHS), r"declares a document type"),
        ("ssd-malformed", lambda folder, outside, lti: (folder / "sys.ssd").write_text("<ssd:Sys") and folder / "sys.ssd",
         r"not a well-formed XML file"),
        ("ssd-binary", lambda folder, outside, lti: (folder / "sys.ssd").write_bytes(b"\x00\xff" * 64) and folder / "sys.ssd",
         r"not a well-formed XML file"),
        ("ssd-huge", sparse("big.ssd", 200 * 2**20), r"big\.ssd: the system file is 200 MiB: expected at most 16 MiB"),
        ("ssp-huge-member", huge_member, r"SystemStructure\.ssd is 16\.0 MiB: expected at most 16 MiB"),
        ("ssd-10000-components", bare(more=many), rf"the system has 10002 components: cosim runs at most {MAX_COMPONENTS}"),
        ("ssp-10000-components", archive(more=many), r"the system has 10002 components"),
        ("ssd-fifo", fifo, r"pipe\.ssd: is a named pipe \(FIFO\), expected a regular system file"),
        ("ssd-folder", folder_ssd, r"dir\.ssd: is a folder, expected a system file"),
        ("component-fifo", fifo_fmu, r"a\.fmu: is a named pipe \(FIFO\), expected a regular FMU file"),
        ("component-folder", folder_fmu, r"a\.fmu: is a folder, expected an FMU file \(an FMU is a zip archive"),
        ("ssd-missing", lambda folder, outside, lti: folder / "none.ssd", r"none\.ssd: no such system file"),
    ]


SSD_CASES = _ssd_cases()


def _symlinked_resources(folder: Path, outside: Path) -> None:
    """resources/ itself a link to a folder outside, holding a.fmu and b.fmu."""
    elsewhere = outside.parent / "elsewhere"
    shutil.copytree(folder / "resources", elsewhere)
    shutil.rmtree(folder / "resources")
    (folder / "resources").symlink_to(elsewhere)
    (folder / "sys.ssd").write_text(ssd())


@pytest.mark.parametrize("make, says", [c[1:] for c in SSD_CASES], ids=[c[0] for c in SSD_CASES])
def test_a_hostile_system_is_refused_in_one_line(make, says, tmp_path, lti_fmu, monkeypatch):
    folder = _system_folder(tmp_path, lti_fmu)
    outside = tmp_path / "outside" / "lti.fmu"
    outside.parent.mkdir()
    shutil.copy(lti_fmu, outside)        # a valid FMU: an escaping source would run, silently
    if make is None:
        _symlinked_resources(folder, outside)
        system = folder / "sys.ssd"
    else:
        system = make(folder, outside, lti_fmu)
    recipe = write_recipe(tmp_path / "work", SYSTEM_RECIPE.format(system=system))
    scratch = tmp_path / "TMPDIR"
    scratch.mkdir()
    monkeypatch.setenv("TMPDIR", str(scratch))
    monkeypatch.setattr("tempfile.tempdir", None)
    runs = tmp_path / "work" / "runs"
    with TreeGuard(tmp_path, allowed=[runs, scratch]) as guard:
        outcome = cli(["run", recipe, "--output", runs / "r", "-q"])
    assert_refused(outcome, 2, says)
    guard.assert_untouched()
    assert not (runs / "r" / "trials").exists()
    # refused before anything was extracted (an .ssp's own folder at most, never a component's FMU)
    assert not [p for p in scratch.iterdir() if p.name.startswith("cosim-fmu-")]


def test_the_component_limit_is_checked_before_any_extraction(tmp_path, lti_fmu, monkeypatch):
    """An .ssp of 10 000 components: refused before the archive is unpacked at all."""
    many = "".join(f'\n      <ssd:Component name="c{i}" source="resources/b.fmu"/>' for i in range(10_000))
    path = _ssp(tmp_path / "many.ssp", ssd(more=many), lti_fmu)
    scratch = tmp_path / "TMPDIR"
    scratch.mkdir()
    monkeypatch.setattr("tempfile.tempdir", str(scratch))
    with pytest.raises(RecipeError, match=r"many\.ssp\): the system has 10002 components: cosim runs at most 256"):
        read_system_file(str(path), tmp_path, "[plant] system")
    assert list(scratch.iterdir()) == []


def test_an_inline_system_of_too_many_components_is_refused(tmp_path):
    components = {f"c{i}": {"fmu": "lti"} for i in range(MAX_COMPONENTS + 1)}
    with pytest.raises(RecipeError, match=rf"the system has {MAX_COMPONENTS + 1} components: cosim runs at most "
                                          rf"{MAX_COMPONENTS}"):
        system_from_table({"components": components}, "[plant.system]", tmp_path)


def test_a_system_with_sources_inside_its_folder_still_runs(tmp_path, lti_fmu):
    """The rule refuses escapes only: a source in a subfolder, a link that stays inside, an .ssv beside."""
    folder = _system_folder(tmp_path, lti_fmu)
    (folder / "resources" / "p.ssv").write_text(SSV)
    (folder / "resources" / "b.fmu").unlink()
    (folder / "resources" / "b.fmu").symlink_to(folder / "resources" / "a.fmu")
    (folder / "sys.ssd").write_text(ssd(a_binding=binding("resources/p.ssv"), b_source="./resources/b.fmu"))
    recipe = write_recipe(tmp_path / "work", SYSTEM_RECIPE.format(system=folder / "sys.ssd"))
    outcome = cli(["run", recipe, "--output", tmp_path / "work" / "runs" / "r", "-q"])
    # it runs: both trials, and the verdict of a design whose error grows in them (exit 5)
    assert outcome.code == 5 and "not converging" in outcome.err, outcome.err
    assert_trials_intact(tmp_path / "work" / "runs" / "r", 2)


# --- FMUs, recipes and references that are not files ---------------------------------------------

FMU_RECIPE = """[run]
trials = 2
[plant]
fmu = "{fmu}"
ilc_enters = "input"
[reference]
samples = 11
kind = "one_minus_cosine"
[learner]
kind = "heuristic"
[log]
rerun = false
"""


def _fmu_cases():
    def folder_fmu(work):
        (work / "x.fmu").mkdir()
        (work / "x.fmu" / "modelDescription.xml").write_text("<fmiModelDescription/>")
        return "x.fmu"

    def fifo_fmu(work):
        os.mkfifo(work / "p.fmu")
        return "p.fmu"

    def upper(work):
        return "plant.FMU"

    def upper_existing(work):
        (work / "junk.FMU").write_bytes(b"not a zip")
        return "junk.FMU"

    return [
        ("fmu-folder", folder_fmu, r"x\.fmu: is a folder, expected an FMU file \(an FMU is a zip archive; an extracted "
                                   r"FMU folder is not run"),
        ("fmu-fifo", fifo_fmu, r"p\.fmu: is a named pipe \(FIFO\), expected a regular FMU file"),
        ("fmu-upper-case-missing", upper, r"plant\.FMU: no such FMU file"),
        ("fmu-upper-case-not-zip", upper_existing, r"junk\.FMU.*not a valid FMU archive"),
        ("fmu-device", lambda work: "/dev/zero.fmu" if False else "/dev/null", r"/dev/null: is a device, expected a regular FMU file"),
        ("fmu-path-no-suffix-folder", lambda work: (work / "plantdir").mkdir() or "./plantdir",
         r"plantdir: is a folder, expected an FMU file"),
        ("fmu-name-too-long", lambda work: "f" * 300 + ".fmu", r"NAME_MAX = 255 bytes"),
    ]


FMU_CASES = _fmu_cases()


@pytest.mark.parametrize("make, says", [c[1:] for c in FMU_CASES], ids=[c[0] for c in FMU_CASES])
def test_an_fmu_that_is_not_a_file_is_called_what_it_is(make, says, tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    recipe = write_recipe(work, FMU_RECIPE.format(fmu=make(work)))
    with TreeGuard(tmp_path, allowed=[work / "runs"]) as guard:
        outcome = cli(["run", recipe, "-q"], cwd=work)
    assert_refused(outcome, 2, says)
    guard.assert_untouched()


def test_inspect_calls_a_folder_named_fmu_a_folder(tmp_path):
    (tmp_path / "x.fmu").mkdir()
    assert_refused(cli(["inspect", tmp_path / "x.fmu"]), 2, r"x\.fmu: is a folder, expected an FMU file")
    assert_refused(cli(["inspect", tmp_path / "y.FMU"]), 2, r"y\.FMU: no such FMU file")


def test_open_plant_takes_an_upper_case_suffix_as_a_file(lti_fmu, tmp_path):
    copy = tmp_path / "LTI.FMU"
    shutil.copy(lti_fmu, copy)
    with cosim.open_plant(copy, isolate="never") as plant:
        assert plant.run_trial(np.ones((5, 1))).measured.shape == (5, 1)


# --- paths the operating system cannot take ---------------------------------------------------------

LONG_COMPONENT = "n" * 300
LONG_PATH = "/".join(["p" * 200] * 25)


@pytest.mark.parametrize("argv, says", [
    (["run", "{recipe}", "--output", LONG_COMPONENT], r"--output: n+\.\.\.n+ \(300 characters\): its 1st "
                                                       r"component is 300 bytes long; the system's limit is NAME_MAX = 255"),
    (["run", "{recipe}", "--output", LONG_PATH], r"--output: .*the path is 5024 bytes long; the system's limit is "
                                                 r"PATH_MAX = 4096 bytes"),
    (["run", LONG_PATH + "/r.toml"], r"RECIPE: .*PATH_MAX = 4096"),
    (["run", LONG_COMPONENT + ".toml"], r"RECIPE: .*NAME_MAX = 255"),
    (["run", "ü" * 130 + ".toml"], r"RECIPE: .*its 1st component is 265 bytes long"),
    (["analyze", LONG_COMPONENT + ".toml"], r"RECIPE: .*NAME_MAX = 255"),
    (["sweep", "{recipe}", "--output", LONG_COMPONENT], r"NAME_MAX = 255"),
    (["step", LONG_COMPONENT, "--measured", "m.csv"], r"RUN_DIR: .*NAME_MAX = 255"),
    (["step", "--init", "{recipe}", "--output", LONG_PATH], r"--output: .*PATH_MAX = 4096"),
    (["run", "--resume", LONG_PATH], r"--resume: .*PATH_MAX = 4096"),
    (["inspect", LONG_COMPONENT + ".fmu"], r"FMU: .*NAME_MAX = 255"),
    (["view", LONG_PATH], r"RUN: .*PATH_MAX = 4096"),
    (["run", "{recipe}", "--output", "{nearly-4000-bytes}"],
     r"with the files cosim writes inside it the path would be \d+ bytes long; the system's limit is PATH_MAX"),
], ids=["output-name-300", "output-path-5000", "recipe-path-5000", "recipe-name-300", "recipe-name-multibyte",
        "analyze-name", "sweep-output-name", "step-run-dir", "step-init-output", "resume-path", "inspect-name",
        "view-path", "output-no-room-inside"])
def test_a_path_too_long_for_the_system_is_one_line_naming_the_limit(argv, says, tmp_path):
    recipe = write_recipe(tmp_path / "work", SMALL_RECIPE.format(trials=2))
    nearly = str(tmp_path / "w")
    while len(nearly) + 251 < 4000:
        nearly += "/" + "q" * 250
    nearly += "/" + "q" * (4000 - len(nearly) - 1)         # 4000 bytes: fits PATH_MAX, but not with the files inside
    argv = [{"{recipe}": str(recipe), "{nearly-4000-bytes}": nearly}.get(a, a) for a in argv]
    with TreeGuard(tmp_path) as guard:
        outcome = cli(argv, cwd=tmp_path / "work")
    line = assert_refused(outcome, 2, says)
    assert "Errno" not in line and len(line) < 400, line       # the limit named, not the path echoed
    guard.assert_untouched()


@pytest.mark.parametrize("changes, says", [
    ('[run]\nname = "' + "x" * 101 + '"', r"\[run\] name: expected a folder name .* it has 101 characters"),
    ('[run]\nname = "' + "ü" * 101 + '"', r"\[run\] name: .* it has 101 characters"),
    ('[run]\nname = "' + "😀" * 60 + '"', r"\[run\] name: .* it is 240 bytes in UTF-8 \(at most 200"),
    ('[run]\noutput = "' + LONG_PATH + '"', r"\[run\] output: .*PATH_MAX = 4096"),
    ('[run]\noutput = "' + LONG_COMPONENT + '"', r"\[run\] output: .*NAME_MAX = 255"),
], ids=["name-101", "name-multibyte-101", "name-emoji-240-bytes", "output-path", "output-component"])
def test_a_recipe_naming_a_path_too_long_is_refused(changes, says, tmp_path):
    text = SMALL_RECIPE.format(trials=2).replace("[run]\n", changes + "\n", 1)
    recipe = write_recipe(tmp_path / "work", text)
    with TreeGuard(tmp_path) as guard:
        outcome = cli(["run", recipe], cwd=tmp_path / "work")
    assert_refused(outcome, 2, says)
    guard.assert_untouched()


def test_a_csv_reference_path_too_long_is_refused(tmp_path):
    text = SMALL_RECIPE.format(trials=2).replace('kind = "point_to_point"\npositions = [0.0, 1.0, 0.0]\nstart = 0.5\n'
                                                 'move_time = 3.0\ndwell = 2.0\n', f'kind = "csv"\nfile = "{LONG_PATH}"\n')
    recipe = write_recipe(tmp_path / "work", text)
    with TreeGuard(tmp_path) as guard:
        outcome = cli(["run", recipe], cwd=tmp_path / "work")
    assert_refused(outcome, 2, r"csv reference: .*PATH_MAX = 4096")
    guard.assert_untouched()


# --- the Python API: misuse is one cosim.errors line, raised before anything is created -------------

DICT = {"run": {"trials": 2}, "plant": {"fmu": "lti", "ilc_enters": "input"},
        "reference": {"samples": 11, "kind": "one_minus_cosine"}, "learner": {"kind": "heuristic"},
        "log": {"rerun": False}}


def _with(path: tuple, value, key=None):
    import copy

    raw = copy.deepcopy(DICT)
    table = raw
    for step in path[:-1]:
        table = table[step]
    if key is not None:
        table[path[-1]][key] = value
    else:
        table[path[-1]] = value
    return raw


API = [
    ("run-trials-float", lambda: cosim.run(DICT, trials=1.5, output="out"), r"trials: expected a whole number \(an int\) "
                                                                           r"but was 1\.5 \(float\)"),
    ("run-trials-bool", lambda: cosim.run(DICT, trials=True, output="out"), r"trials: .* but was True \(bool\)"),
    ("run-trials-str", lambda: cosim.run(DICT, trials="3", output="out"), r"trials: .* but was '3' \(str\)"),
    ("run-trials-zero", lambda: cosim.run(DICT, trials=0, output="out"), r"trials: expected a whole number >= 1 but was 0"),
    ("run-trials-numpy-float", lambda: cosim.run(DICT, trials=np.float64(2.0), output="out"), r"trials: .*\(float64\)"),
    ("run-output-int", lambda: cosim.run(DICT, output=5), r"output: expected a folder path .* but was 5 \(int\)"),
    ("run-output-bytes", lambda: cosim.run(DICT, output=b"out"), r"output: expected a folder path .*\(bytes\)"),
    ("run-output-list", lambda: cosim.run(DICT, output=["out"]), r"output: expected a folder path"),
    ("run-output-too-long", lambda: cosim.run(DICT, output=LONG_COMPONENT), r"output: .*NAME_MAX = 255"),
    ("run-rerun-str", lambda: cosim.run(DICT, rerun="no", output="out"), r"rerun: expected True or False but was 'no'"),
    ("run-quiet-int", lambda: cosim.run(DICT, quiet=0, output="out"), r"quiet: expected True or False"),
    ("run-int-key-top", lambda: cosim.run({**DICT, 1: {}}, output="out"), r"<dict>: key 1 \(int\): expected a string key"),
    ("run-int-key-plant", lambda: cosim.run(_with(("plant", 3), 1.0), output="out"),
     r"<dict>: \[plant\]: key 3 \(int\): expected a string key"),
    ("run-int-key-deep", lambda: cosim.run(_with(("plant", "parameters"), {"a": {2: 1}}), output="out"),
     r"<dict>: \[plant\]\.parameters\.a: key 2 \(int\)"),
    ("run-tuple-key", lambda: cosim.run(_with(("learner", ("kappa",)), 1.0), output="out"), r"key \('kappa',\) \(tuple\)"),
    ("sweep-grid-scalar", lambda: cosim.sweep(DICT, grid={"learner.kappa": 0.5}, output="out"),
     r"grid\['learner\.kappa'\]: expected a non-empty list of values but was 0\.5 \(float\) \(a single value: give \[0\.5\]\)"),
    ("sweep-grid-empty", lambda: cosim.sweep(DICT, grid={"learner.kappa": []}, output="out"),
     r"grid\['learner\.kappa'\]: expected a non-empty list of values but the list is empty"),
    ("sweep-grid-int-key", lambda: cosim.sweep(DICT, grid={1: [0.5]}, output="out"), r"grid: key 1 \(int\): expected a dotted"),
    ("sweep-grid-not-dict", lambda: cosim.sweep(DICT, grid=[("learner.kappa", [1])], output="out"), r"grid: expected a dict"),
    ("sweep-grid-str-values", lambda: cosim.sweep(DICT, grid={"learner.kappa": "0.5"}, output="out"),
     r"grid\['learner\.kappa'\]: expected a non-empty list"),
    ("sweep-runs-float", lambda: cosim.sweep(DICT, runs=2.5, output="out"), r"runs: expected a whole number"),
    ("sweep-runs-zero", lambda: cosim.sweep(DICT, runs=0, output="out"), r"runs: expected a whole number in \[1, 1000000\]"),
    ("sweep-workers-str", lambda: cosim.sweep(DICT, workers="2", output="out"), r"workers: expected a whole number"),
    ("sweep-workers-huge", lambda: cosim.sweep(DICT, workers=10**6, output="out"), r"workers: expected a whole number in \[1, 1024\]"),
    ("sweep-trials-bool", lambda: cosim.sweep(DICT, trials=False, output="out"), r"trials: .*\(bool\)"),
    ("sweep-output-int", lambda: cosim.sweep(DICT, output=3), r"output: expected a folder path"),
    ("sweep-scheduler-int", lambda: cosim.sweep(DICT, scheduler=8786, output="out"), r"scheduler: expected a string"),
    ("analyze-n-freq-float", lambda: cosim.analyze(DICT, n_freq=100.0), r"n_freq: expected a whole number"),
    ("analyze-n-freq-one", lambda: cosim.analyze(DICT, n_freq=1), r"n_freq: expected a whole number in \[2, 16777216\]"),
    ("load-recipe-int", lambda: cosim.load_recipe(42), r"recipe: expected a file path, a dict of tables or a Recipe"),
    ("load-recipe-int-key", lambda: cosim.load_recipe({**DICT, 0: 1}), r"<dict>: key 0 \(int\)"),
    ("load-recipe-base-int", lambda: cosim.load_recipe(DICT, base=3), r"base: expected a folder path"),
    ("open-plant-int", lambda: cosim.open_plant(3), r"plant: expected a bundled plant's name or a \.fmu path but was 3"),
    ("open-plant-isolate", lambda: cosim.open_plant("lti", isolate="sometimes"), r"isolate: expected 'auto', 'always' or "
                                                                                 r"'never' but was 'sometimes'"),
    ("open-plant-step-str", lambda: cosim.open_plant("lti", step="0.1"), r"step: expected a finite number > 0"),
    ("open-plant-step-negative", lambda: cosim.open_plant("lti", step=-0.1), r"step: expected a finite number > 0"),
    ("open-plant-timeout-nan", lambda: cosim.open_plant("lti", timeout=float("nan")), r"timeout: expected a finite"),
    ("open-plant-inputs-str", lambda: cosim.open_plant("lti", inputs="u"), r"inputs: expected a list of FMU variable names"),
    ("open-plant-parameters-list", lambda: cosim.open_plant("lti", parameters=[1.0]), r"parameters: expected a mapping"),
    ("open-plant-fmi-4", lambda: cosim.open_plant("lti", fmi_version=4), r"fmi_version: expected 2 or 3 but was 4"),
    ("open-plant-fmi-bool", lambda: cosim.open_plant("lti", fmi_version=True), r"fmi_version: expected 2 or 3"),
    ("session-trials-float", lambda: cosim.Session(DICT, "out", trials=2.0), r"trials: expected a whole number"),
    ("session-output-int", lambda: cosim.Session(DICT, 7), r"output: expected a folder path"),
    ("session-rerun-int", lambda: cosim.Session(DICT, "out", rerun=1), r"rerun: expected True or False"),
    ("run-folder-missing", lambda: cosim.Run("no-such-run"), r"no-such-run: no such run folder"),
]


@pytest.mark.parametrize("call, says", [c[1:] for c in API], ids=[c[0] for c in API])
def test_api_misuse_raises_one_cosim_line_before_anything_is_created(call, says, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with TreeGuard(tmp_path) as guard, pytest.raises(CosimError, match=says) as caught:
        call()
    assert "\n" not in str(caught.value)
    guard.assert_untouched()
    assert list(tmp_path.iterdir()) == [], "created: " + ", ".join(p.name for p in tmp_path.iterdir())


def test_a_numpy_integer_is_a_whole_number(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run = cosim.run(DICT, trials=np.int64(2), output="out")
    assert run.status == "completed" and run.trials == 2
