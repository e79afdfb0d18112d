"""Property-based fuzzing of the inputs added since round 1: ``.ssd`` system files and measured files.

Property: whatever the file holds, cosim either uses it or refuses it with one ``cosim: `` line
(exit 2; a :class:`cosim.errors.CosimError` of one line in Python) -- never an internal error, a
traceback, or a file written outside the run folder.

``.ssd`` files are random structures (components with sources inside, outside and beside the
system's folder, bundled ``cosim:`` plants, connections between random connectors, parameter bindings
inline and in ``.ssv`` files, random attributes), some then damaged (cut short, bytes flipped, a
document type with entities prepended: the billion laughs, an external entity).  Measured files are
random tables (names from the plant's and others, duplicated names, integer, float, boolean, text,
empty and date columns, NaN and infinities, lengths around the trial's) written as Parquet or as CSV
with its quirks (quoting, white space, a byte-order mark, CRLF, a trailing comma, semicolons).

Each property is checked twice: many examples on the parsers alone (``read_system_file``,
``read_measured`` + ``measured_trial``: milliseconds each), and a few through the real command
(``cosim run`` of the system, ``cosim step`` of the measured file) under a TreeGuard.  The default
run takes a few seconds per test; ``-m slow`` runs ten times as many examples.
"""

from __future__ import annotations

import math
import shutil
import sys
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hostile import SMALL_RECIPE, TreeGuard, assert_one_line, cli, write_recipe  # noqa: E402

from cosim.errors import CosimError  # noqa: E402
from cosim.fmu import build as fmu_build  # noqa: E402
from cosim.fmu.ssp import read_system_file  # noqa: E402

FAST = dict(max_examples=60, deadline=None, derandomize=True, print_blob=True,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                   HealthCheck.function_scoped_fixture])
THROUGH_CLI = {**FAST, "max_examples": 8}
SLOW = {**FAST, "max_examples": 600, "derandomize": False}
SLOW_CLI = {**FAST, "max_examples": 120, "derandomize": False}


def assert_one_cosim_line(exc: CosimError) -> None:
    text = str(exc)
    assert text and "\n" not in text and "Traceback" not in text, text


# --- .ssd XML ------------------------------------------------------------------------------------

SSD_NS = ('xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
          'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
          'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"')
LAUGHS = ('<!DOCTYPE lolz [<!ENTITY lol "lol"><!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">'
          '<!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">]>')
XXE = '<!DOCTYPE x [<!ENTITY e SYSTEM "file:///etc/hostname">]>'

# each a mix of the names a valid series system uses (often, so that examples get deep) and others
names = st.sampled_from(["a", "b"]) | st.sampled_from(["a", "b", "c", "", "a.b", "ä", "x" * 300, "in", "out"]) | \
    st.text(max_size=6)
connectors = st.sampled_from(["u", "y"]) | st.sampled_from(["u", "y", "in", "out", "r", "", "u[0]"]) | \
    st.text(max_size=4)
sources = st.sampled_from(["resources/a.fmu", "resources/b.fmu"]) | st.sampled_from([
    "resources/a.fmu", "resources/b.fmu", "./resources/a.fmu", "cosim:lti", "cosim:nope", "cosim:",
    "{outside}", "../outside/lti.fmu", "resources/../../outside/lti.fmu", "file:///etc/hostname",
    "resources/none.fmu", "resources", "resources/p.ssv", "", "C:\\x.fmu", "/dev/null", "resources/link.fmu",
]) | st.text(max_size=10)
values = st.one_of(st.floats(-10, 10).map(repr), st.floats(-10, 10).map(repr), st.floats().map(repr), st.integers(-2**70, 2**70).map(str), st.sampled_from(
    ["true", "false", "1", "0", "nan", "inf", "", "0x10", "1e999", "-0.0"]), st.text(max_size=5))


def _attr(name: str, value: str | None) -> str:
    return "" if value is None else f" {name}={quoteattr(value)}"


@st.composite
def parameter_binding(draw, parameter_names=("num[0]", "den[1]", "k", "", "x y")) -> str:
    kind = draw(st.sampled_from(["inline", "inline", "source", "none", "none", "none"]))
    prefix = _attr("prefix", draw(st.none() | st.sampled_from(["", "a.", "num"])))
    if kind == "source":
        src = draw(st.sampled_from(["resources/p.ssv"] * 6 + ["../p.ssv", "/etc/hostname", "resources/none.ssv",
                                    "resources/bad.ssv", "resources/laughs.ssv", "resources/a.fmu"]))
        return f'<ssd:ParameterBindings><ssd:ParameterBinding source="{src}"{prefix}/></ssd:ParameterBindings>'
    if kind == "none":
        return ""
    params = "".join(
        f'<ssv:Parameter name={quoteattr(draw(st.sampled_from(parameter_names)))}>'
        f'<ssv:{draw(st.sampled_from(["Real"] * 6 + ["Integer", "Boolean", "String", "Enumeration"]))} '
        f'value={quoteattr(draw(values))}/></ssv:Parameter>'
        for _ in range(draw(st.integers(0, 3))))
    return (f'<ssd:ParameterBindings><ssd:ParameterBinding{prefix}><ssd:ParameterValues>'
            f'<ssv:ParameterSet version="1.0" name="p"><ssv:Parameters>{params}</ssv:Parameters>'
            f'</ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>')


def system_binding():
    """The system's own bindings name component.parameter."""
    return parameter_binding(("a.num[0]", "b.den[1]", "c.k", "num[0]", "a.", ".k"))


SERIES_CONNECTIONS = ('<ssd:Connection startConnector="in" endElement="a" endConnector="u"/>'
                      '<ssd:Connection startElement="a" startConnector="y" endElement="b" endConnector="u"/>'
                      '<ssd:Connection startElement="b" startConnector="y" endConnector="out"/>')


def _series_component(draw, name: str, clean: bool) -> str:
    """Component ``name`` of the valid series system, each attribute sometimes replaced by a random one
    (``clean``: never)."""
    def maybe(good, other):
        return good if clean else draw(st.sampled_from([good, good, good, None])) or draw(other)

    step = draw(st.none() | st.sampled_from(["0.1", "0.2"] if clean else ["0.1", "0.2", "0", "-1", "nan", "x", "1e-300"]))
    info = f'<ssd:SimulationInformation><ssd:FixedStepMaster stepSize="{step}"/></ssd:SimulationInformation>' \
        if step is not None else ""
    return (f'<ssd:Component name={quoteattr(maybe(name, names))} '
            f'source={quoteattr(maybe(f"resources/{name}.fmu", sources))} type="application/x-fmu-sharedlibrary">'
            f'{"" if clean else draw(parameter_binding())}{info}</ssd:Component>')


@st.composite
def ssd_documents(draw) -> str:
    """The text of a random ``.ssd`` (``{outside}`` stands for an absolute path outside the folder):
    half of them the valid series system a -> b with a few attributes changed, half random structure."""
    series = draw(st.booleans())
    clean = series and draw(st.booleans())      # the series system as it is, but for its step sizes
    components = [_series_component(draw, "a", clean), _series_component(draw, "b", clean)] if series else []
    for _ in range(draw(st.integers(0, 0 if clean else 1 if series else 4))):
        kind = draw(st.none() | st.sampled_from(["application/x-fmu-sharedlibrary", "application/x-ssp-package",
                                                 "text/plain"]))
        step = draw(st.none() | st.sampled_from(["0.1", "0.2", "0.05", "0", "-1", "nan", "x"]))
        info = f'<ssd:SimulationInformation><ssd:FixedStepMaster stepSize="{step}"/></ssd:SimulationInformation>' \
            if step is not None else ""
        components.append(f'<ssd:Component{_attr("name", draw(st.none() | names))}'
                          f'{_attr("source", draw(st.none() | sources))}{_attr("type", kind)}>'
                          f'{draw(parameter_binding())}{info}</ssd:Component>')
    if not clean and draw(st.integers(0, 19)) == 0:
        components.append('<ssd:System name="nested"/>')
    base_connectors = '<ssd:Connector name="in" kind="input"/><ssd:Connector name="out" kind="output"/>' \
        if series else ""
    system_connectors = base_connectors + "".join(f'<ssd:Connector name={quoteattr(draw(connectors))} '
                                f'kind="{draw(st.sampled_from(["input", "output", "parameter", "inout", "x"]))}"/>'
                                for _ in range(draw(st.integers(0, 3))))
    connections = [SERIES_CONNECTIONS] if series else []
    for _ in range(draw(st.integers(0, 0 if clean else 1 if series else 5))):
        transform = '<ssc:LinearTransformation factor="2"/>' if draw(st.integers(0, 9)) == 0 else ""
        connections.append(f'<ssd:Connection{_attr("startElement", draw(st.none() | names))}'
                           f'{_attr("startConnector", draw(st.none() | connectors))}'
                           f'{_attr("endElement", draw(st.none() | names))}'
                           f'{_attr("endConnector", draw(st.none() | connectors))}>{transform}</ssd:Connection>')
    master = draw(st.none() | st.sampled_from(["0.1", "0.01"] if clean else ["0.1", "0.01", "0", "abc"]))
    sim = f'<ssd:SimulationInformation><ssd:FixedStepMaster stepSize="{master}"/></ssd:SimulationInformation>' \
        if master is not None else ""
    root = "ssd:SystemStructureDescription" if clean else \
        draw(st.sampled_from(["ssd:SystemStructureDescription"] * 12 + ["ssd:System", "other"]))
    text = (f'<?xml version="1.0" encoding="UTF-8"?>\n<{root} {SSD_NS} version="1.0" name="s">'
            f'<ssd:System name={quoteattr(draw(names))}>{"" if clean else draw(system_binding())}'
            f'<ssd:Connectors>{system_connectors}</ssd:Connectors>'
            f'<ssd:Elements>{"".join(components)}</ssd:Elements>'
            f'<ssd:Connections>{"".join(connections)}</ssd:Connections>{sim}</ssd:System></{root}>\n')
    damage = "none" if clean else draw(st.sampled_from(["none"] * 18 + ["cut", "flip", "laughs", "xxe", "bytes", "empty"]))
    if damage == "cut":
        text = text[: draw(st.integers(0, len(text)))]
    elif damage == "flip":
        at = draw(st.integers(0, len(text) - 1))
        text = text[:at] + draw(st.sampled_from(["<", ">", "&", "\x00", "\"", "]]>", "&lol;"])) + text[at + 1:]
    elif damage in ("laughs", "xxe"):
        head, _, body = text.partition("\n")
        text = f"{head}\n{LAUGHS if damage == 'laughs' else XXE}\n{body.replace(' name=', ' label=&e; name=', 1) if damage == 'xxe' else body}"
    elif damage == "bytes":
        text = draw(st.binary(max_size=64)).decode("latin-1")
    elif damage == "empty":
        text = ""
    return text


SSV = ('<?xml version="1.0" encoding="UTF-8"?>\n<ssv:ParameterSet '
       'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="p">'
       '<ssv:Parameters><ssv:Parameter name="num[0]"><ssv:Real value="0.5"/></ssv:Parameter></ssv:Parameters>'
       '</ssv:ParameterSet>\n')


@pytest.fixture(scope="module")
def system_folder(tmp_path_factory):
    """A folder with resources/a.fmu, b.fmu (lti), a link inside, .ssv files good and bad, and an FMU outside."""
    root = tmp_path_factory.mktemp("fuzz-ssd")
    lti = fmu_build.build_fmu("lti", 2).path
    resources = root / "sys" / "resources"
    resources.mkdir(parents=True)
    for name in ("a", "b"):
        shutil.copy(lti, resources / f"{name}.fmu")
    (resources / "link.fmu").symlink_to(resources / "a.fmu")
    (resources / "p.ssv").write_text(SSV)
    (resources / "bad.ssv").write_text(SSV[:80])
    (resources / "laughs.ssv").write_text(SSV.replace("\n", f"\n{LAUGHS}\n", 1))
    (root / "outside").mkdir()
    shutil.copy(lti, root / "outside" / "lti.fmu")
    (root / "p.ssv").write_text(SSV)
    return root


def _write_ssd(folder: Path, text: str) -> Path:
    path = folder / "sys" / "fuzz.ssd"
    path.write_bytes(text.replace("{outside}", str(folder / "outside" / "lti.fmu")).encode("utf-8", "surrogatepass"))
    return path


def _check_ssd(folder: Path, text: str) -> None:
    path = _write_ssd(folder, text)
    try:
        spec = read_system_file(str(path), folder, "[plant] system")
    except CosimError as exc:
        assert_one_cosim_line(exc)
        return
    inside = (folder / "sys").resolve()
    for c in spec.components:      # what was accepted lies inside the system's folder, or is a bundled plant
        if "/" in c.fmu:
            assert Path(c.fmu).resolve().is_relative_to(inside), c.fmu


@settings(**FAST)
@given(text=ssd_documents())
def test_a_random_ssd_is_read_or_refused_in_one_line(system_folder, text):
    _check_ssd(system_folder, text)


@pytest.mark.slow
@settings(**SLOW)
@given(text=ssd_documents())
def test_a_random_ssd_is_read_or_refused_in_one_line_thoroughly(system_folder, text):
    _check_ssd(system_folder, text)


SYSTEM_RECIPE = """[run]
trials = 2
[plant]
system = "{system}"
ilc_enters = "input"
isolate = "never"
step = 0.1
[reference]
samples = 12
kind = "point_to_point"
[learner]
kind = "heuristic"
[log]
rerun = false
"""


def _run_ssd(folder: Path, text: str) -> None:
    path = _write_ssd(folder, text)
    work = folder / "work"
    shutil.rmtree(work, ignore_errors=True)
    recipe = write_recipe(work, SYSTEM_RECIPE.format(system=path))
    with TreeGuard(folder, allowed=[work / "runs"]) as guard:
        outcome = cli(["run", recipe, "--output", work / "runs" / "r", "-q"])
    guard.assert_untouched()
    assert "Traceback" not in outcome.err and "internal error" not in outcome.err, outcome.err
    if outcome.code not in (0, 3):
        assert outcome.code == 2, outcome.err
        assert_one_line(outcome)


@settings(**THROUGH_CLI)
@given(text=ssd_documents())
def test_a_random_ssd_runs_or_is_refused_by_cosim_run(system_folder, text):
    _run_ssd(system_folder, text)


@pytest.mark.slow
@settings(**SLOW_CLI)
@given(text=ssd_documents())
def test_a_random_ssd_runs_or_is_refused_by_cosim_run_thoroughly(system_folder, text):
    _run_ssd(system_folder, text)


def test_the_xml_parser_expands_no_entity(system_folder):
    """The billion laughs and an external entity are refused before ElementTree sees them."""
    for prolog in (LAUGHS, XXE):
        text = f'<?xml version="1.0"?>\n{prolog}\n<ssd:SystemStructureDescription {SSD_NS}/>'
        with pytest.raises(CosimError, match=r"declares a document type \(<!DOCTYPE \.\.\.>\); SSP files declare none"):
            read_system_file(str(_write_ssd(system_folder, text)), system_folder, "[plant] system")


# --- measured files --------------------------------------------------------------------------------

N = 101
COLUMN_NAMES = st.sampled_from(["trial", "time", "y", "y", "Y", "u", "", " y", "y ", "out:y", "trial"]) | \
    st.text(max_size=5)


@st.composite
def columns(draw, n: int):
    """One column: (name, kind, python values)."""
    name = draw(COLUMN_NAMES)
    kind = draw(st.sampled_from(["float", "float", "int", "bool", "text", "numeric-text", "empty", "date"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if kind == "float":
        vals = rng.normal(size=n).tolist()
        for _ in range(draw(st.integers(0, 2))):
            if n:
                vals[draw(st.integers(0, n - 1))] = draw(st.sampled_from([math.nan, math.inf, -math.inf, 1e308, 0.0]))
    elif kind == "int":
        vals = [int(v) for v in rng.integers(-5, 5, size=n)]
    elif kind == "bool":
        vals = [bool(v) for v in rng.integers(0, 2, size=n)]
    elif kind == "text":
        vals = [draw(st.sampled_from(["a", "high", "", "NA", "1,5", '"q"'])) for _ in range(min(n, 3))] + ["x"] * (n - min(n, 3))
    elif kind == "numeric-text":
        vals = [f"{v:.3f}" for v in rng.normal(size=n)]
    elif kind == "empty":
        vals = [None] * n
    else:
        vals = [np.datetime64("2026-01-01") + np.timedelta64(int(i), "D") for i in range(n)]
    return name, kind, vals


@st.composite
def measured_tables(draw):
    """(rows, columns): a third the good trial 1 as it is (but for one value, maybe), a third the good
    columns and random others, a third random columns only."""
    mode = draw(st.sampled_from(["clean", "good+random", "random"]))
    n = N if mode == "clean" else draw(st.sampled_from([N, N, N, N - 1, N + 1, 0, 1]))
    cols = [] if mode == "clean" else draw(st.lists(columns(n), min_size=0, max_size=3 if mode == "good+random" else 5))
    if mode != "random":
        t = np.arange(n) * 0.1
        y = np.cos(t)
        if mode == "clean" and draw(st.booleans()):
            y[draw(st.integers(0, n - 1))] = draw(st.sampled_from([math.nan, math.inf, 1e300, -0.0, 5e-324]))
        time = t + (draw(st.sampled_from([0.0, 0.0, 0.04, 0.06, -0.06])) if mode == "clean" else 0.0)
        cols = [("trial", "int", [1] * n), ("time", "float", time.tolist()), ("y", "float", y.tolist())] + cols
    return n, cols


def _parquet_bytes(cols) -> bytes | None:
    arrays = []
    for _, kind, vals in cols:
        try:
            arrays.append(pa.array(vals, type=pa.null() if kind == "empty" else None))
        except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError):   # a mix pyarrow cannot store: not a file
            return None
    table = pa.Table.from_arrays(arrays, names=[name for name, _, _ in cols])
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return sink.getvalue().to_pybytes()


@st.composite
def csv_texts(draw, cols, n):
    sep = draw(st.sampled_from([",", ",", ",", ";", "\t"]))
    end = draw(st.sampled_from(["\n", "\r\n"]))
    quote = draw(st.booleans())
    pad = draw(st.sampled_from(["", "", " "]))
    trailing = draw(st.sampled_from(["", "", sep]))

    def cell(v):
        text = "" if v is None else (repr(v) if isinstance(v, float) else str(v))
        return f'"{text}"' if quote else f"{pad}{text}"

    header = sep.join(cell(name) for name, _, _ in cols) + trailing
    rows = [sep.join(cell(vals[i]) for _, _, vals in cols) + trailing for i in range(n)]
    text = end.join([header, *rows]) + end
    if draw(st.integers(0, 5)) == 0:
        text = "\ufeff" + text
    if draw(st.integers(0, 5)) == 0 and text:
        text = text[: draw(st.integers(0, len(text)))]
    return text


@pytest.fixture(scope="module")
def stepped(tmp_path_factory):
    """A manual lti run with trial 0 recorded, and the prepared recipe for the parser-level checks."""
    from cosim.loop import prepare
    from cosim.recipe import load_recipe

    root = tmp_path_factory.mktemp("fuzz-measured")
    recipe_path = write_recipe(root, SMALL_RECIPE.format(trials=4) + "[log]\nrerun = false\n")
    run_dir = root / "run"
    assert cli(["step", "--init", recipe_path, "--output", run_dir]).code == 0
    t = np.arange(N) * 0.1
    pq.write_table(pa.table({"trial": [0] * N, "time": t, "y": np.sin(t)}), root / "m0.parquet")
    assert cli(["step", run_dir, "--measured", root / "m0.parquet"]).code == 0
    prepared = prepare(load_recipe(recipe_path), trials=4)
    yield root, run_dir, prepared
    prepared.plant.close()


def _measured_file(folder: Path, data, fmt: str) -> Path | None:
    path = folder / f"fuzz.{fmt}"
    if data is None:
        return None
    path.write_bytes(data)
    return path


def _check_measured(stepped, data, fmt) -> None:
    from cosim.manual import measured_trial, read_measured

    root, _, prepared = stepped
    path = _measured_file(root, data, fmt)
    if path is None:
        return
    try:
        trial = measured_trial(read_measured(path), prepared, 1, str(path))
    except CosimError as exc:
        assert_one_cosim_line(exc)
        return
    assert np.isfinite(trial.measured).all() and trial.measured.shape == (N, 1)


@st.composite
def measured_files(draw):
    n, cols = draw(measured_tables())
    if draw(st.booleans()):
        return _parquet_bytes(cols), "parquet"
    return draw(csv_texts(cols, n)).encode("utf-8", "surrogatepass"), "csv"


@settings(**FAST)
@given(file=measured_files())
def test_a_random_measured_file_is_taken_or_refused_in_one_line(stepped, file):
    _check_measured(stepped, *file)


@pytest.mark.slow
@settings(**SLOW)
@given(file=measured_files())
def test_a_random_measured_file_is_taken_or_refused_in_one_line_thoroughly(stepped, file):
    _check_measured(stepped, *file)


def _step_measured(stepped, data, fmt) -> None:
    root, template, _ = stepped
    path = _measured_file(root, data, fmt)
    if path is None:
        return
    run_dir = root / "copy"
    shutil.rmtree(run_dir, ignore_errors=True)
    shutil.copytree(template, run_dir)
    with TreeGuard(root, allowed=[run_dir]) as guard:
        outcome = cli(["step", run_dir, "--measured", path])
    guard.assert_untouched()
    assert "Traceback" not in outcome.err and "internal error" not in outcome.err, outcome.err
    if outcome.code not in (0, 3):        # taken (3: a measurement the learning diverged on, e.g. 1e300)
        assert outcome.code == 2, outcome.err
        assert_one_line(outcome)
        assert len(list((run_dir / "trials").glob("trial_*.parquet"))) == 1    # nothing appended


@settings(**THROUGH_CLI)
@given(file=measured_files())
def test_a_random_measured_file_is_stepped_or_refused_by_cosim_step(stepped, file):
    _step_measured(stepped, *file)


@pytest.mark.slow
@settings(**SLOW_CLI)
@given(file=measured_files())
def test_a_random_measured_file_is_stepped_or_refused_by_cosim_step_thoroughly(stepped, file):
    _step_measured(stepped, *file)
