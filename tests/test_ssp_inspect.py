"""``cosim inspect SYSTEM.ssp`` (and a bare ``.ssd``): its report, exactly, and the ``[plant]`` table
it ends with, which runs as pasted.

The system is two instances of ``tests/typed_fmus/typed`` (see tests/test_system_types.py): ``cnt``
counts, ``gain`` adds what ``cnt`` sends through an Integer, a Boolean (mapped) and a Real connection
(mm -> m and a LinearTransformation)."""

import dataclasses
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest

from cosim.fmu.ssp import NS, Transformation, UnitDefinition, system_from_table, write_ssp

from hostile import assert_ok, assert_refused, assert_trials_intact, cli, write_recipe
from system_fmus import typed_fmu

METRE = (0, 1, 0, 0, 0, 0, 0, 0)


@pytest.fixture(scope="module")
def system(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("ssp-inspect")
    fmu = typed_fmu(folder, 2)
    spec = system_from_table({"components": {"cnt": {"fmu": str(fmu), "parameters": {"stride": 3, "g": 0.5}},
                                             "gain": {"fmu": str(fmu)}},
                              "connections": ["cnt.count -> gain.n", "cnt.odd -> gain.on", "cnt.level -> gain.x"],
                              "inputs": ["gain.u"], "outputs": ["gain.y"]}, "[plant.system]", folder)
    spec = dataclasses.replace(
        spec, transformations={(("cnt", "level"), ("gain", "x")): Transformation("linear", factor=2.5, offset=0.25),
                               (("cnt", "odd"), ("gain", "on")): Transformation("boolean", mapping=((True, False),))},
        unit_definitions={"mm": UnitDefinition("mm", METRE, 0.001), "m": UnitDefinition("m", METRE)},
        connector_units={("cnt", "level"): "mm"})
    return write_ssp(folder / "counting.ssp", spec)


def report(path: Path, fmu_folder: str = "resources") -> str:
    return f"""\
system   {path}
step     - (the run takes [plant] step, else the components' smallest default step)
master   gauss-seidel (cosim's default; [plant.system] master = "jacobi" for the other)

components (2)
  name  FMU                 FMI  interfaces     model
  cnt   {fmu_folder}/cnt.fmu   2.0  co-simulation  typed
  gain  {fmu_folder}/gain.fmu  2.0  co-simulation  typed

connections (3)
  from       to       types               on the way
  cnt.count  gain.n   Integer -> Integer  -
  cnt.odd    gain.on  Boolean -> Boolean  boolean map true->false
  cnt.level  gain.x   Real -> Real        units mm -> m; linear factor 2.5 offset 0.25

system inputs   gain.u
system outputs  gain.y

parameters bound by the system (2)
  component  parameter  value
  cnt        stride     3
  cnt        g          0.5

# paste into a recipe:
[plant]
system = "{path}"
ilc_input = ["gain.u"]
measured = ["gain.y"]
controlled = ["gain.y"]
step = 0.1   # s, the components' smallest default step
isolate = "never"   # cnt.count -> gain.n carries an Integer: Integer and Boolean connections run between components \
in this process only
"""


def without_sandbox(out: str) -> str:
    lines = out.splitlines(keepends=True)
    assert sum(line.startswith("sandbox  when isolated") for line in lines) == 1
    return "".join(line for line in lines if not line.startswith("sandbox  "))


def test_inspect_an_ssp_lists_components_connections_parameters_and_its_table_runs_as_pasted(system, tmp_path):
    got = cli(["inspect", system])
    assert_ok(got)
    assert without_sandbox(got.out) == report(system)
    table = got.out.split("# paste into a recipe:\n")[1]
    recipe = write_recipe(tmp_path, "[run]\ntrials = 2\n\n" + table + """
[reference]
samples = 20
kind = "point_to_point"
positions = [0.0, 1.0, 0.0]
start = 0.3
move_time = 1.0
dwell = 0.3

[learner]
kind = "heuristic"
kappa = 1.0
delta = 0
""")
    assert_ok(cli(["run", recipe, "--output", tmp_path / "run", "--no-rerun", "-q"]))
    assert assert_trials_intact(tmp_path / "run", 2) == 2


def test_inspect_a_bare_ssd_with_a_parameter_file(system, tmp_path):
    folder = tmp_path / "unpacked"
    with zipfile.ZipFile(system) as z:
        z.extractall(folder)
    ssd = folder / "SystemStructure.ssd"
    root = ET.parse(ssd).getroot()
    cnt = next(c for c in root.iter(f"{{{NS['ssd']}}}Component") if c.get("name") == "cnt")
    bindings = cnt.find("ssd:ParameterBindings", NS)
    pset = bindings.find("ssd:ParameterBinding/ssd:ParameterValues/ssv:ParameterSet", NS)
    ET.ElementTree(pset).write(folder / "cnt.ssv", xml_declaration=True, encoding="UTF-8")
    cnt.remove(bindings)
    ET.SubElement(ET.SubElement(cnt, f"{{{NS['ssd']}}}ParameterBindings"), f"{{{NS['ssd']}}}ParameterBinding",
                  {"source": "cnt.ssv"})
    ET.ElementTree(root).write(ssd, xml_declaration=True, encoding="UTF-8")
    got = cli(["inspect", ssd])
    assert_ok(got)
    assert without_sandbox(got.out) == report(ssd)


def test_inspect_refuses_a_malformed_transformation_in_one_line(system, tmp_path):
    bad = tmp_path / "bad.ssp"
    with zipfile.ZipFile(system) as src, zipfile.ZipFile(bad, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "SystemStructure.ssd":
                data = data.replace(b'factor="2.5"', b'factor="2.5x"')
            dst.writestr(info, data)
    assert_refused(cli(["inspect", bad]), match=r"^cosim: error: cosim inspect \(bad\.ssp\): connection cnt\.level -> "
                                                 r"gain\.x: LinearTransformation factor: expected a finite number but "
                                                 r"was '2\.5x'$")
