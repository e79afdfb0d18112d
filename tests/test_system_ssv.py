"""SSP parameter bindings read from files: an ``.ssv`` parameter set a binding's ``source`` names,
an ``ssd:ParameterMapping`` that renames (inline or a ``.ssm`` file), a binding's ``prefix`` and the
system's own bindings.  Each variant of the same system gives the trials of the inline values bit for
bit; a missing file or a mapping that would change a value is one line."""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.errors import RecipeError
from cosim.fmu.ssp import read_system_file, system_from_table, write_ssp
from cosim.fmu.system import SystemPlant

HERE = Path(__file__).resolve().parent
SSD, SSV, SSM = ("http://ssp-standard.org/SSP1/SystemStructure" + x
                 for x in ("Description", "ParameterValues", "ParameterMapping"))
A = {"num[0]": 0.5, "num[1]": 0.1, "den[1]": -0.8}
RENAMED = {"gain": "num[0]", "lead": "num[1]", "pole": "den[1]"}       # vendor's name -> the FMU's
U = np.random.default_rng(5).normal(size=60)


def q(ns: str, tag: str) -> str:
    return f"{{{ns}}}{tag}"


def inline_ssp(tmp_path: Path) -> Path:
    spec = system_from_table({"components": {"a": {"fmu": "lti", "parameters": A}, "b": {"fmu": "lti"}},
                              "connections": ["a.y -> b.u"], "inputs": ["a.u"], "outputs": ["b.y"]},
                             "[plant.system]", HERE)
    return write_ssp(tmp_path / "inline.ssp", spec)


def parameter_set(values: dict) -> ET.Element:
    pset = ET.Element(q(SSV, "ParameterSet"), {"version": "1.0", "name": "a_parameters"})
    params = ET.SubElement(pset, q(SSV, "Parameters"))
    for name, value in values.items():
        ET.SubElement(ET.SubElement(params, q(SSV, "Parameter"), {"name": name}), q(SSV, "Real"),
                      {"value": repr(value)})
    return pset


def mapping(names: dict) -> ET.Element:
    root = ET.Element(q(SSM, "ParameterMapping"), {"version": "1.0"})
    for source, target in names.items():
        ET.SubElement(root, q(SSM, "MappingEntry"), {"source": source, "target": target})
    return root


def variant(tmp_path: Path, name: str, change) -> Path:
    """inline.ssp with component a's inline binding removed and ``change(ssd_root, component_a)``
    applied; ``change`` returns the extra archive members {name: element}."""
    source = inline_ssp(tmp_path)
    with zipfile.ZipFile(source) as z:
        members = {n: z.read(n) for n in z.namelist()}
    root = ET.fromstring(members["SystemStructure.ssd"])
    a = next(c for c in root.iter(q(SSD, "Component")) if c.get("name") == "a")
    a.remove(a.find(q(SSD, "ParameterBindings")))
    extra = change(root, a)
    for ns, prefix in ((SSD, "ssd"), (SSV, "ssv"), (SSM, "ssm")):
        ET.register_namespace(prefix, ns)
    members["SystemStructure.ssd"] = ET.tostring(root, encoding="utf-8", xml_declaration=True)
    members |= {n: ET.tostring(e, encoding="utf-8", xml_declaration=True) for n, e in extra.items()}
    out = tmp_path / f"{name}.ssp"
    with zipfile.ZipFile(out, "w") as z:
        for n, data in members.items():
            z.writestr(n, data)
    return out


def bind(element: ET.Element, **attributes) -> ET.Element:
    bindings = element.find(q(SSD, "ParameterBindings"))
    if bindings is None:
        bindings = ET.Element(q(SSD, "ParameterBindings"))
        # ParameterBindings follows Connectors (and precedes Connections/Elements of a system) in the schema
        at = [c.tag for c in element].index(q(SSD, "Connectors")) + 1 if element.find(q(SSD, "Connectors")) \
            is not None else 0
        element.insert(at, bindings)
    return ET.SubElement(bindings, q(SSD, "ParameterBinding"), attributes)


def from_file(root, a):
    bind(a, source="resources/a.ssv")
    return {"resources/a.ssv": parameter_set(A)}


def renamed_inline(root, a):
    binding = bind(a, source="resources/vendor.ssv")
    ET.SubElement(ET.SubElement(binding, q(SSD, "ParameterMapping")), q(SSM, "ParameterMapping"), {"version": "1.0"}) \
        .extend(list(mapping(RENAMED)))
    return {"resources/vendor.ssv": parameter_set({v: A[k] for v, k in RENAMED.items()})}


def renamed_file(root, a):
    binding = bind(a, source="resources/vendor.ssv")
    ET.SubElement(binding, q(SSD, "ParameterMapping"), {"source": "resources/vendor.ssm"})
    return {"resources/vendor.ssv": parameter_set({v: A[k] for v, k in RENAMED.items()}),
            "resources/vendor.ssm": mapping(RENAMED)}


def at_system_level(root, a):
    """A set of bare names applied to component a from the system, by the binding's prefix "a."; the
    component's own (wrong) value of num[0] loses to the system's."""
    own = bind(a)
    ET.SubElement(own, q(SSD, "ParameterValues")).append(parameter_set({"num[0]": 9.0}))
    bind(root.find(q(SSD, "System")), source="resources/system.ssv", prefix="a.")
    return {"resources/system.ssv": parameter_set(A)}


def trial(path: Path):
    with SystemPlant(read_system_file(str(path), path.parent, "[plant] system"), isolate="never") as plant:
        return plant.run_trial(U).outputs


@pytest.mark.parametrize("change", [from_file, renamed_inline, renamed_file, at_system_level])
def test_a_parameter_set_from_a_file_gives_the_inline_values_trials(tmp_path, change):
    spec = read_system_file(str(variant(tmp_path, change.__name__, change)), tmp_path, "[plant] system")
    assert spec.components[0].parameters == A
    inline, other = trial(inline_ssp(tmp_path)), trial(tmp_path / f"{change.__name__}.ssp")
    for name in inline:
        assert np.array_equal(inline[name], other[name]), name
    # the parameters matter: without them a is lti's default and the output is another one
    default = trial(variant(tmp_path, "default", lambda root, a: {}))
    assert np.max(np.abs(default["b.y"] - inline["b.y"])) > 0.1


def test_a_missing_parameter_file_is_one_line_naming_it(tmp_path, capsys):
    from cosim.cli import main

    path = variant(tmp_path, "missing", lambda root, a: (bind(a, source="resources/a.ssv"), {})[1])
    with pytest.raises(RecipeError) as info:
        read_system_file(str(path), tmp_path, "[plant] system")
    assert str(info.value) == ("[plant] system (missing.ssp): component 'a': parameter set 'resources/a.ssv': no "
                               "such file beside the .ssd or in the archive")
    (tmp_path / "r.toml").write_text('[run]\ntrials = 1\n[plant]\nsystem = "missing.ssp"\nilc_enters = "input"\n'
                                     'step = 0.1\n[reference]\nsamples = 20\nkind = "point_to_point"\n'
                                     '[learner]\nkind = "heuristic"\n')
    assert main(["run", str(tmp_path / "r.toml"), "--output", str(tmp_path / "run"), "--no-rerun", "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "parameter set 'resources/a.ssv': no such file" in err[0] and "r.toml" in err[0], err


def test_a_mapping_that_would_transform_a_value_is_refused_in_one_line(tmp_path):
    def scaled(root, a):
        extra = renamed_file(root, a)
        entry = extra["resources/vendor.ssm"][0]
        ET.SubElement(entry, "{http://ssp-standard.org/SSP1/SystemStructureCommon}LinearTransformation",
                      {"factor": "2.0"})
        return extra

    with pytest.raises(RecipeError, match=r"^\[plant\] system \(scaled.ssp\): component 'a': parameter mapping entry "
                                          r"gain -> num\[0\] has a LinearTransformation; cosim maps names only and "
                                          r"never changes a value$"):
        read_system_file(str(variant(tmp_path, "scaled", scaled)), tmp_path, "[plant] system")


def test_fmpy_reads_the_archive_with_a_parameter_file(tmp_path):
    """The archive with an .ssv source is valid SSP for another tool: FMPy's reader (schema-validated)
    finds the same values in it."""
    ssd = pytest.importorskip("fmpy.ssp.ssd")
    path = variant(tmp_path, "from_file", from_file)
    system = ssd.read_ssd(str(path)).system
    a = next(e for e in system.elements if e.name == "a")
    values = {p.name: float(p.value) for b in a.parameterBindings for pset in b.parameterValues
              for p in pset.parameters}
    assert values == A, values
