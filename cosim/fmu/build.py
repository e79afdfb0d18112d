"""Generate and compile the bundled plant FMUs.

Each plant folder under ``fmus/`` holds its physics (``model.c``, ``model_state.h``), a readme and
one variable table, ``variables.toml``.  From that table this module generates the C side
(``model_vars.h``, ``model_vars.c``: the ``ModelData`` struct, value references, ranges and start
values) and the FMI 2.0 and FMI 3.0 model descriptions, compiles the shared library with the
machine's C compiler together with the FMI glue in ``fmus/common/``, and zips the FMU into a cache
outside the source tree.  An FMU is identified by a content hash of everything that goes into it,
so an unchanged plant is never compiled twice and an edited one is rebuilt on next use.

FMI 3 arrays and structural parameters are opt-in per variable (no bundled plant uses them; the
test plants ``tests/array_fmus/gain_array`` and ``statespace`` do): ``structural = true`` on a scalar
Integer parameter with a ``max`` makes it a UInt64 structural parameter of the FMI 3 build (set in
configuration mode), and ``fmi3_array = true, dimension = "<that parameter>"`` (or a list of them and
fixed sizes, one per dimension: ``dimension = ["n", "n"]``) on a sized Real input, output or parameter
makes the FMI 3 build declare one array variable (the value reference of element 0, one
``<Dimension>`` per dimension) instead of the scalars ``name[i]`` that the FMI 2 build keeps; its
values are packed row-major from element 0 at the current sizes.  The C side then also gets
``MODEL_FMI3_ARRAYS`` and the glue moves the product of the dimensions' values per array value reference.

An output may declare its direct feedthrough, ``depends_on = ["<input>", ...]`` (``[]``: none, its
value at a communication point follows from the state alone); the ModelStructure then lists those
inputs as its ``dependencies``, which an importer connecting several FMUs uses to order them.  Without
it FMI reads the output as depending on every input.

Model exchange (``interface="me"``, FMI 2.0 and 3.0) is opt-in per plant: ``[model] model_exchange =
true`` with its ``states``; ``event_indicators = N`` adds N event indicators and the
``model_event_indicators``/``model_event_update`` hooks (state and time events, FMI 3.0 only).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import subprocess
import tempfile
import tomllib
import uuid
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path

from .. import status
from ..errors import BuildError, did_you_mean

FMI_VERSIONS = (2, 3)
_CAUSALITIES = ("parameter", "input", "output")
_TYPES = ("Real", "Integer", "Boolean")
_VAR_KEYS = {"causality", "type", "start", "unit", "min", "max", "description", "size", "structural", "fmi3_array",
             "dimension", "depends_on"}


def source_root() -> Path:
    """The folder that holds ``common/`` and one folder per bundled plant.

    ``COSIM_FMU_SOURCES`` overrides it (tests use this to build an edited copy)."""
    env = os.environ.get("COSIM_FMU_SOURCES")
    if env:
        return Path(env)
    package = Path(__file__).resolve().parent.parent   # cosim/: fmus/ beside it in a checkout, cosim/_fmus installed
    for candidate in (package.parent / "fmus", package / "_fmus"):
        if (candidate / "common").is_dir():
            return candidate
    raise BuildError(f"cannot find the plant sources: neither {package.parent / 'fmus'} nor {package / '_fmus'} exists")


def cache_root() -> Path:
    """Where built FMUs live: ``COSIM_CACHE_DIR``, else ``$XDG_CACHE_HOME/cosim``, else ``~/.cache/cosim``."""
    env = os.environ.get("COSIM_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "cosim"


# --- the variable table -------------------------------------------------------------------------


@dataclass(frozen=True)
class Variable:
    """One scalar FMU variable as the table defines it (array entries are expanded)."""

    name: str          # FMU name, e.g. ``num[3]``
    field: str         # C member of ModelData, e.g. ``num``
    index: int | None  # element of an array member, or None
    causality: str
    type: str
    start: float | int | bool | None
    unit: str | None
    min: float | None
    max: float | None
    description: str
    structural: bool = False     # FMI 3: a structural parameter (set in configuration mode); FMI 2: a parameter
    dimension: tuple | None = None  # FMI 3: an element of an array variable; per dimension a structural
                                    # parameter's name or a fixed size (row-major, the last index fastest)
    depends_on: tuple | None = None  # an output's direct feedthrough: the inputs it depends on within a step
                                     # (None: undeclared, i.e. on every input, as FMI reads a missing list)


@dataclass(frozen=True)
class States:
    """The continuous states a plant declares for its model-exchange build (``[model] states``).

    ``member`` is where they live in the C ``ModelData`` (e.g. ``s.x``); the plant's model.c gets
    and sets them and computes their derivatives (the ``model_*_states`` hooks of cosim_fmu.h)."""

    name: str
    size: int
    member: str
    description: str
    event_indicators: int = 0   # ``[model] event_indicators``: the plant's model.c computes them and handles events

    def names(self) -> list[str]:
        return [f"{self.name}[{i}]" for i in range(self.size)]

    def indicator_names(self) -> list[str]:
        return [f"event_indicator[{i}]" for i in range(self.event_indicators)]


INTERFACES = ("cs", "me")
"""Build flavours: co-simulation (FMI 2.0 and 3.0) and model exchange (FMI 2.0 and 3.0, plants with states;
a plant with event indicators builds as FMI 3.0 model exchange only)."""


@dataclass(frozen=True)
class PlantTable:
    """A plant's variable table: the single source of truth for its variables."""

    name: str
    description: str
    step: float
    stop_time: float
    io: dict
    variables: tuple[Variable, ...]   # value reference = position + 1 (0 is time)
    folder: Path
    states: States | None = None      # declared by plants that also build as model exchange

    def value_reference(self, name: str) -> int:
        for i, v in enumerate(self.variables):
            if v.name == name:
                return i + 1
        raise KeyError(name)


def bundled_plants(root: Path | None = None) -> list[str]:
    """Names of the bundled plants (folders with a ``variables.toml``), sorted."""
    root = root or source_root()
    return sorted(p.parent.name for p in root.glob("*/variables.toml"))


def check_plant_name(name: str, root: Path | None = None) -> str:
    names = bundled_plants(root)
    if name not in names:
        raise BuildError(f"unknown bundled plant '{name}'{did_you_mean(name, names)}; bundled plants are: "
                         + ", ".join(names))
    return name


def load_table(name: str, root: Path | None = None) -> PlantTable:
    """Read and check ``fmus/<name>/variables.toml``."""
    root = root or source_root()
    check_plant_name(name, root)
    path = root / name / "variables.toml"
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise BuildError(f"{path}: not valid TOML: {exc}") from None
    model = raw.get("model", {})
    variables: list[Variable] = []
    for field, spec in raw.get("variables", {}).items():
        where = f"{path}: variables.{field}"
        unknown = set(spec) - _VAR_KEYS
        if unknown:
            key = sorted(unknown)[0]
            raise BuildError(f"{where}: unknown key '{key}'{did_you_mean(key, _VAR_KEYS)}")
        causality = spec.get("causality")
        if causality not in _CAUSALITIES:
            raise BuildError(f"{where}.causality: expected one of {', '.join(_CAUSALITIES)} but was {causality!r}")
        vtype = spec.get("type", "Real")
        if vtype not in _TYPES:
            raise BuildError(f"{where}.type: expected one of {', '.join(_TYPES)} but was {vtype!r}")
        if causality != "output" and "start" not in spec:
            raise BuildError(f"{where}: a {causality} needs a start value")
        size = spec.get("size")
        structural = spec.get("structural", False)
        if structural and (causality != "parameter" or vtype != "Integer" or size is not None
                           or spec.get("max") is None):
            raise BuildError(f"{where}.structural: only a scalar Integer parameter with a max can be structural")
        dimension = None
        if spec.get("fmi3_array", False):
            dimension = spec.get("dimension")
            dimension = [dimension] if isinstance(dimension, str) else dimension
            if size is None or not isinstance(dimension, list) or not dimension or not all(
                    isinstance(d, str) or (isinstance(d, int) and d >= 1) for d in dimension):
                raise BuildError(f"{where}.fmi3_array: an FMI 3 array needs a size and dimension = \"<structural "
                                 "parameter>\" (or a list of them and fixed sizes, one per dimension)")
            if vtype != "Real":
                raise BuildError(f"{where}.fmi3_array: only Real variables can be FMI 3 arrays")
            dimension = tuple(dimension)
        elif "dimension" in spec:
            raise BuildError(f"{where}.dimension: only for fmi3_array = true")
        depends_on = spec.get("depends_on")
        if depends_on is not None:
            if causality != "output" or not isinstance(depends_on, list) or not all(
                    isinstance(d, str) for d in depends_on):
                raise BuildError(f"{where}.depends_on: only an output has one, a list of the inputs it depends on "
                                 f"within a step (expected a list of names but was {depends_on!r})")
            depends_on = tuple(depends_on)
        starts = spec.get("start")
        if size is None:
            elements = [(field, None, starts)]
        else:
            starts = list(starts) if isinstance(starts, list) else [starts] * size
            starts += [0.0] * (size - len(starts))
            elements = [(f"{field}[{i}]", i, starts[i]) for i in range(size)]
        for fmu_name, index, start in elements:
            variables.append(Variable(
                name=fmu_name, field=field, index=index, causality=causality, type=vtype,
                start=None if causality == "output" else start, unit=spec.get("unit"),
                min=spec.get("min"), max=spec.get("max"), description=spec.get("description", ""),
                structural=structural, dimension=dimension, depends_on=depends_on))
    by_name = {v.name: v for v in variables}
    for v in variables:
        for d in v.depends_on or ():
            if by_name.get(d) is None or by_name[d].causality != "input":
                inputs = [x.name for x in variables if x.causality == "input"]
                raise BuildError(f"{path}: variables.{v.field}.depends_on: '{d}' is not an input"
                                 f"{did_you_mean(d, inputs)}; inputs are: {', '.join(inputs) or 'none'}")
    for v in variables:
        if v.dimension is None:
            continue
        largest = 1
        for d in v.dimension:
            if isinstance(d, int):
                largest *= d
                continue
            dim = by_name.get(d)
            if dim is None or not dim.structural:
                raise BuildError(f"{path}: variables.{v.field}.dimension: '{d}' is not a structural parameter"
                                 f"{did_you_mean(d, [x.name for x in variables if x.structural])}")
            largest *= int(dim.max)
        size = sum(1 for x in variables if x.field == v.field)
        if largest > size:
            raise BuildError(f"{path}: variables.{v.field}: its dimensions {' x '.join(map(str, v.dimension))} may "
                             f"reach {largest} elements but the array has {size}")
    states = None
    if model.get("model_exchange", False):
        spec = model.get("states")
        where = f"{path}: model.states"
        if not isinstance(spec, dict) or not {"name", "size", "member"} <= set(spec):
            raise BuildError(f"{where}: model_exchange = true needs states = {{ name = ..., size = ..., member = ... }}")
        unknown = set(spec) - {"name", "size", "member", "description"}
        if unknown:
            raise BuildError(f"{where}: unknown key '{sorted(unknown)[0]}'")
        if not isinstance(spec["size"], int) or spec["size"] < 1:
            raise BuildError(f"{where}.size: expected a whole number >= 1 but was {spec['size']!r}")
        events = model.get("event_indicators", 0)
        if not isinstance(events, int) or isinstance(events, bool) or events < 0:
            raise BuildError(f"{path}: model.event_indicators: expected a whole number >= 0 but was {events!r}")
        states = States(name=spec["name"], size=spec["size"], member=spec["member"],
                        description=spec.get("description", ""), event_indicators=events)
    elif "event_indicators" in model:
        raise BuildError(f"{path}: model.event_indicators: only for model_exchange = true")
    return PlantTable(name=model.get("name", name), description=model.get("description", ""),
                      step=float(model["step"]), stop_time=float(model.get("stop_time", 1.0)),
                      io=raw.get("io", {}), variables=tuple(variables), folder=root / name, states=states)


# --- code generation ----------------------------------------------------------------------------


def _c_number(x: float) -> str:
    if x == float("inf"):
        return "INFINITY"
    if x == float("-inf"):
        return "-INFINITY"
    return repr(float(x))


def generate_c(table: PlantTable, token: str, interface: str = "cs") -> tuple[str, str]:
    """The generated ``model_vars.h`` and ``model_vars.c`` of a plant.

    The model-exchange build (``interface="me"``) adds the continuous states and their derivatives
    as local variables after the table's, ``MODEL_NSTATES`` and a ``der_<name>`` member that the glue
    fills from ``model_derivatives``."""
    me = interface == "me"
    states = table.states
    ctype = {"Real": "double", "Integer": "int", "Boolean": "int"}
    members: dict[str, tuple[str, int | None]] = {}
    for v in table.variables:
        size = (v.index + 1) if v.index is not None else None
        members[v.field] = (ctype[v.type], size)
    lines = [
        "/* Generated by cosim.fmu.build from variables.toml: do not edit. */",
        "#ifndef MODEL_VARS_H", "#define MODEL_VARS_H", '#include "model_state.h"',
        f'#define MODEL_IDENTIFIER "{table.name}"', f'#define MODEL_TOKEN "{token}"',
        "typedef struct ModelData {",
    ]
    for field, (ct, size) in members.items():
        lines.append(f"    {ct} {field}{f'[{size}]' if size else ''};")
    n_events = states.event_indicators if me else 0
    n_local = 2 * states.size + n_events if me else 0
    if me:
        lines.append(f"    double der_{states.name}[{states.size}];")
    if n_events:
        lines.append(f"    double event_z[{n_events}];")
    lines += ["    ModelState s;", "} ModelData;", f"#define MODEL_NVARS {len(table.variables) + 1 + n_local}",
              "extern const VarInfo MODEL_VARS[MODEL_NVARS];"]
    if me:
        lines += [f"#define MODEL_NSTATES {states.size}", f"#define MODEL_DERIVATIVES der_{states.name}"]
    if n_events:
        lines += [f"#define MODEL_NEVENTS {n_events}"]
    arrays = _fmi3_arrays(table)
    structural = [vr for vr, v in enumerate(table.variables, start=1) if v.structural]
    if arrays or structural:   # FMI 3 arrays and configuration mode; absent from every plant that opts out
        lines += ["#define MODEL_FMI3_ARRAYS 1",
                  "size_t model_fmi3_count(const ModelData *d, unsigned int vr);  /* values behind one vr */",
                  "int model_structural(unsigned int vr);  /* a structural parameter (configuration mode) */"]
    lines += ["#endif", ""]
    header = "\n".join(lines)

    ctypes_enum = {"Real": "T_REAL", "Integer": "T_INTEGER", "Boolean": "T_BOOLEAN"}
    caus_enum = {"parameter": "C_PARAMETER", "input": "C_INPUT", "output": "C_OUTPUT"}
    rows = ['    {"time", T_REAL, C_INDEPENDENT, 0, -INFINITY, INFINITY},']
    defaults = []
    for v in table.variables:
        member = f"{v.field}[{v.index}]" if v.index is not None else v.field
        offset = f"offsetof(ModelData, {v.field})"
        if v.index is not None:
            offset += f" + {v.index} * sizeof({ctype[v.type]})"
        lo = _c_number(v.min if v.min is not None else (0 if v.type == "Boolean" else float("-inf")))
        hi = _c_number(v.max if v.max is not None else (1 if v.type == "Boolean" else float("inf")))
        rows.append(f'    {{"{v.name}", {ctypes_enum[v.type]}, {caus_enum[v.causality]}, {offset}, {lo}, {hi}}},')
        if v.start is not None:
            value = int(v.start) if v.type != "Real" else _c_number(v.start)
            defaults.append(f"    d->{member} = {value};")
    if me:   # the states, then their derivatives: the value references after the table's
        for label, member in (("{}", states.member), ("der({})", f"der_{states.name}")):
            for i, name in enumerate(states.names()):
                rows.append(f'    {{"{label.format(name)}", T_REAL, C_LOCAL, offsetof(ModelData, {member}[{i}]), '
                            '-INFINITY, INFINITY},')
        for i, name in enumerate(states.indicator_names()):
            rows.append(f'    {{"{name}", T_REAL, C_LOCAL, offsetof(ModelData, event_z[{i}]), -INFINITY, INFINITY}},')
    source = "\n".join([
        "/* Generated by cosim.fmu.build from variables.toml: do not edit. */",
        "#include <math.h>", "#include <stddef.h>", '#include "cosim_fmu.h"', "",
        "const VarInfo MODEL_VARS[MODEL_NVARS] = {", *rows, "};", "",
        "void model_defaults(ModelData *d) {", *defaults, "}", ""])
    if arrays or structural:
        def count(dims):
            return " * ".join(f"(size_t){d}" if isinstance(d, int) else f"(size_t)d->{d}" for d in dims)

        cases = [f"    case {vr}: return {count(v.dimension)};" for vr, (v, _) in arrays.items()]
        tests = " || ".join(f"vr == {vr}" for vr in structural) or "0"
        source += "\n".join([
            "size_t model_fmi3_count(const ModelData *d, unsigned int vr) {", "    (void)d;", "    switch (vr) {",
            *cases, "    default: return 1;", "    }", "}", "",
            f"int model_structural(unsigned int vr) {{ return {tests}; }}", ""])
    return header, source


def _fmi3_arrays(table: PlantTable) -> dict[int, tuple[Variable, list]]:
    """FMI 3 array variables by the value reference of their element 0: (element 0, its dimensions),
    each dimension a fixed size (int) or (structural parameter, its value reference).  The other
    elements keep their value references (consecutive) in the C table but are not declared in the
    FMI 3 model description; the array's values are packed row-major from element 0."""
    vrs = {v.name: vr for vr, v in enumerate(table.variables, start=1)}
    return {vr: (v, [d if isinstance(d, int) else (table.variables[vrs[d] - 1], vrs[d]) for d in v.dimension])
            for vr, v in enumerate(table.variables, start=1) if v.dimension is not None and v.index == 0}


def _load_units(root: Path) -> dict[str, dict[str, int]]:
    return tomllib.loads((root / "common" / "units.toml").read_text())


def _dependencies(table: PlantTable, vr: int, offset: int) -> dict[str, str]:
    """The ``dependencies`` attribute of an output's ModelStructure entry, when its table declares
    ``depends_on``: the inputs by value reference plus ``offset`` (FMI 2.0 numbers them by their 1-based
    position in ModelVariables, FMI 3.0 by value reference).  Empty: no direct feedthrough."""
    depends_on = table.variables[vr - 1].depends_on
    if depends_on is None:
        return {}
    return {"dependencies": " ".join(str(table.value_reference(d) + offset) for d in depends_on)}


def generate_model_description(table: PlantTable, fmi_version: int, token: str, root: Path,
                               interface: str = "cs") -> str:
    """The ``modelDescription.xml`` of the FMI 2.0 or 3.0 build (``interface="me"``: the
    model-exchange build, with the states, their derivatives, the event indicators (FMI 3.0) and
    their ModelStructure entries)."""
    me = interface == "me"
    units = _load_units(root)
    used = sorted({v.unit for v in table.variables if v.unit})
    for u in used:
        if u not in units:
            raise BuildError(f"{table.folder / 'variables.toml'}: unit '{u}' is not in common/units.toml"
                             f"{did_you_mean(u, units)}")
    fmi2 = fmi_version == 2
    root_el = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0" if fmi2 else "3.0", "modelName": table.name,
        ("guid" if fmi2 else "instantiationToken"): token, "description": table.description,
        "generationTool": "cosim", "variableNamingConvention": "flat"})
    cs = {"modelIdentifier": table.name, "canHandleVariableCommunicationStepSize": "true",
          "canBeInstantiatedOnlyOncePerProcess": "false", "needsExecutionTool": "false"}
    if fmi2:
        cs |= {"canGetAndSetFMUstate": "true", "canSerializeFMUstate": "true"}
        root_el.attrib["numberOfEventIndicators"] = "0"
    elif me:
        cs |= {"canGetAndSetFMUState": "true", "canSerializeFMUState": "true", "needsCompletedIntegratorStep": "false",
               "providesEvaluateDiscreteStates": "false"}
    else:
        cs |= {"canGetAndSetFMUState": "true", "canSerializeFMUState": "true", "hasEventMode": "false",
               "providesIntermediateUpdate": "false", "canReturnEarlyAfterIntermediateUpdate": "false"}
    if me:
        del cs["canHandleVariableCommunicationStepSize"]
        ET.SubElement(root_el, "ModelExchange", cs)
    else:
        ET.SubElement(root_el, "CoSimulation", cs)
    if used:
        unit_defs = ET.SubElement(root_el, "UnitDefinitions")
        for u in used:
            ET.SubElement(ET.SubElement(unit_defs, "Unit", {"name": u}), "BaseUnit",
                          {k: str(e) for k, e in units[u].items()})
    ET.SubElement(root_el, "DefaultExperiment", {
        "startTime": "0", "stopTime": repr(table.stop_time), "stepSize": repr(table.step)})
    mv = ET.SubElement(root_el, "ModelVariables")
    type3 = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}

    def add(name: str, vr: int, causality: str, variability: str, vtype: str, extra: dict, description: str = ""):
        attrs = {"name": name, "valueReference": str(vr), "causality": causality, "variability": variability}
        if description:
            attrs["description"] = description
        if fmi2:
            sv = ET.SubElement(mv, "ScalarVariable", attrs)
            ET.SubElement(sv, vtype, extra)
            return sv
        return ET.SubElement(mv, type3[vtype], attrs | extra)

    add("time", 0, "independent", "continuous", "Real", {}, "simulation time")
    outputs = []
    arrays = {} if fmi2 else _fmi3_arrays(table)
    for vr, v in enumerate(table.variables, start=1):
        extra: dict[str, str] = {}
        if not fmi2 and v.dimension is not None:   # FMI 3: one array variable, declared at its element 0
            if vr not in arrays:
                continue
            _, dims = arrays[vr]
            if v.start is not None:
                count = 1
                for d in dims:
                    count *= d if isinstance(d, int) else int(d[0].start)
                elements = table.variables[vr - 1: vr - 1 + count]
                extra["start"] = " ".join(repr(float(e.start)) for e in elements)
            if v.unit and v.type == "Real":
                extra["unit"] = v.unit
            variability = ("fixed" if v.causality == "parameter" else
                           "continuous" if v.type == "Real" else "discrete")
            el = add(v.field, vr, v.causality, variability, v.type, extra, v.description)
            for d in dims:
                ET.SubElement(el, "Dimension", {"start": str(d)} if isinstance(d, int)
                              else {"valueReference": str(d[1])})
            if v.causality == "output":
                outputs.append(vr)
            continue
        if v.start is not None:
            extra["start"] = ("true" if v.start else "false") if v.type == "Boolean" else repr(v.start)
        if v.unit and v.type == "Real":
            extra["unit"] = v.unit
        for key in ("min", "max"):
            bound = getattr(v, key)
            if bound is not None and v.type != "Boolean":
                extra[key] = repr(int(bound) if v.type == "Integer" else float(bound))
        variability = {"parameter": "fixed", "input": "continuous" if v.type == "Real" else "discrete",
                       "output": "continuous" if v.type == "Real" else "discrete"}[v.causality]
        if v.structural and not fmi2:   # an array size: UInt64, set in configuration mode
            el = add(v.name, vr, "structuralParameter", "fixed", "Real", extra, v.description)
            el.tag = "UInt64"
        else:
            add(v.name, vr, v.causality, variability, v.type, extra, v.description)
        if v.causality == "output":
            outputs.append(vr)
    states, derivatives, indicators = [], [], []
    if me:   # value references (= position - 1) follow the table's, as in generate_c
        vr = len(table.variables) + 1
        for name in table.states.names():
            add(name, vr, "local", "continuous", "Real", {}, table.states.description)
            states.append(vr)
            vr += 1
        for name, state in zip(table.states.names(), states):
            # FMI 2.0 names the state by its 1-based index in ModelVariables, FMI 3.0 by its value reference
            add(f"der({name})", vr, "local", "continuous", "Real", {"derivative": str(state + 1 if fmi2 else state)},
                f"time derivative of {name}")
            derivatives.append(vr)
            vr += 1
        for name in table.states.indicator_names():
            add(name, vr, "local", "continuous", "Real", {}, "event indicator: an event where it changes sign")
            indicators.append(vr)
            vr += 1
    ms = ET.SubElement(root_el, "ModelStructure")
    if fmi2:
        out_el = ET.SubElement(ms, "Outputs")
        for vr in outputs:   # index: 1-based position in ModelVariables
            ET.SubElement(out_el, "Unknown", {"index": str(vr + 1)} | _dependencies(table, vr, 1))
        if me:
            der_el = ET.SubElement(ms, "Derivatives")
            for vr in derivatives:
                ET.SubElement(der_el, "Unknown", {"index": str(vr + 1)})
        init_el = ET.SubElement(ms, "InitialUnknowns")
        for vr in [*outputs, *states, *derivatives]:
            ET.SubElement(init_el, "Unknown", {"index": str(vr + 1)})
    else:
        for vr in outputs:
            ET.SubElement(ms, "Output", {"valueReference": str(vr)} | _dependencies(table, vr, 0))
        for vr in derivatives:
            ET.SubElement(ms, "ContinuousStateDerivative", {"valueReference": str(vr)})
        for vr in [*outputs, *states, *derivatives]:
            ET.SubElement(ms, "InitialUnknown", {"valueReference": str(vr)})
        for vr in indicators:
            ET.SubElement(ms, "EventIndicator", {"valueReference": str(vr)})
    ET.indent(root_el)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root_el, encoding="unicode") + "\n"


# --- hashing, compiling, caching ----------------------------------------------------------------


def _input_files(name: str, root: Path) -> list[Path]:
    files = sorted(p for p in (root / "common").iterdir() if p.is_file())
    files += sorted(p for p in (root / name).iterdir() if p.is_file())
    return files


def _flavour(fmi_version: int, interface: str = "cs") -> str:
    """``fmi2``, ``fmi3`` (co-simulation) or ``fmi2me``: the name of a build in hashes and the cache."""
    return f"fmi{fmi_version}" + ("me" if interface == "me" else "")


def content_hash(name: str, fmi_version: int, root: Path | None = None, interface: str = "cs") -> str:
    """Hash of every input of one FMU build: plant folder, FMI glue, this generator, FMI version and
    interface (co-simulation or model exchange)."""
    root = root or source_root()
    h = hashlib.sha256(_flavour(fmi_version, interface).encode())
    h.update(Path(__file__).read_bytes())
    for f in _input_files(name, root):
        h.update(f.relative_to(root).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def fmu_cache_path(name: str, fmi_version: int, digest: str, interface: str = "cs") -> Path:
    return cache_root() / "fmus" / name / f"{_flavour(fmi_version, interface)}-{digest[:16]}.fmu"


def find_compiler() -> str:
    """The C compiler to use: ``$CC``, else the first of cc, gcc, clang on PATH."""
    cc = os.environ.get("CC")
    if cc:
        if shutil.which(cc.split()[0]) is None:
            raise BuildError(f"CC={cc!r} is not an executable on PATH; install a C compiler or unset CC")
        return cc
    for candidate in ("cc", "gcc", "clang"):
        if shutil.which(candidate):
            return candidate
    raise BuildError("no C compiler found (looked for $CC, cc, gcc, clang): install one, e.g. "
                     "'apt-get install gcc', to build the bundled plant FMUs")


def _fmi_headers() -> Path:
    import fmpy

    path = Path(fmpy.__file__).parent / "c-code"
    if not (path / "fmi2Functions.h").exists():
        raise BuildError(f"the FMI headers that fmpy ships are missing from {path}; reinstall fmpy")
    return path


def _platform_folder(fmi_version: int) -> str:
    import fmpy

    return fmpy.platform if fmi_version == 2 else fmpy.platform_tuple


@status.timed(lambda table, fmi_version, *_, interface="cs", **__:
              f"building the FMU {table.name} (FMI {fmi_version}.0{', model exchange' if interface == 'me' else ''})")
def _compile(table: PlantTable, fmi_version: int, token: str, root: Path, work: Path, interface: str = "cs") -> Path:
    import fmpy

    header, source = generate_c(table, token, interface)
    gen = work / "generated"
    gen.mkdir()
    (gen / "model_vars.h").write_text(header)
    (gen / "model_vars.c").write_text(source)
    tree = work / "fmu"
    binary_dir = tree / "binaries" / _platform_folder(fmi_version)
    binary_dir.mkdir(parents=True)
    library = binary_dir / (table.name + fmpy.sharedLibraryExtension)
    common = root / "common"
    cmd = [*find_compiler().split(), "-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-Wall",
           f"-I{_fmi_headers()}", f"-I{common}", f"-I{table.folder}", f"-I{gen}",
           str(common / f"fmi{fmi_version}_glue.c"), str(common / "instance.c"), str(common / "linalg.c"),
           str(table.folder / "model.c"), str(gen / "model_vars.c"), "-o", str(library), "-lm"]
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        first = next((ln for ln in result.stderr.splitlines() if "error" in ln), result.stderr.strip()[:300])
        what = f"FMI {fmi_version}.0" + (", model exchange" if interface == "me" else "")
        raise BuildError(f"compiling plant '{table.name}' ({what}) failed: {first}")
    (tree / "modelDescription.xml").write_text(generate_model_description(table, fmi_version, token, root, interface))
    docs = tree / "documentation"
    docs.mkdir()
    readme = table.folder / "README.md"
    if readme.exists():
        shutil.copy(readme, docs / "README.md")
    archive = work / "plant.fmu"
    # Reproducible: no file times in the archive, so a rebuild from the same sources gives the same
    # bytes, and a run's recorded FMU checksum (cosim.folders) still holds after the cache is rebuilt.
    with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as zf:
        for f in sorted(tree.rglob("*")):
            if f.is_file():
                info = zipfile.ZipInfo(f.relative_to(tree).as_posix(), date_time=(1980, 1, 1, 0, 0, 0))
                info.external_attr = (0o755 if f.suffix in (".so", ".dylib", ".dll") else 0o644) << 16
                info.compress_type = zipfile.ZIP_DEFLATED
                zf.writestr(info, f.read_bytes())
    return archive


@contextlib.contextmanager
def _locked(path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as fh:
        try:
            import fcntl
        except ImportError:  # not POSIX: builds are rare enough to race harmlessly
            yield
            return
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _seal_path(target: Path) -> Path:
    return target.with_name(target.name + ".sha256")


def seal(target: Path) -> None:
    """Record the SHA-256 of a file just built into the cache, beside it."""
    digest = hashlib.sha256(target.read_bytes()).hexdigest()
    partial = _seal_path(target).with_name(_seal_path(target).name + ".partial")
    partial.write_text(digest + "\n")
    os.replace(partial, _seal_path(target))


def sealed(target: Path) -> bool:
    """Whether a cached file is the one that was built: its bytes still match the recorded SHA-256
    (a cache damaged on disk, or edited by hand, is built again instead of being run)."""
    try:
        expected = _seal_path(target).read_text().strip()
        return hashlib.sha256(target.read_bytes()).hexdigest() == expected
    except OSError:
        return False


@dataclass(frozen=True)
class BuildResult:
    name: str
    fmi_version: int
    path: Path
    compiled: bool   # False when the cache already held this exact build
    interface: str = "cs"


def build_fmu(name: str, fmi_version: int = 2, force: bool = False, interface: str = "cs") -> BuildResult:
    """Return the cached FMU of a bundled plant, compiling it first if its sources changed.

    ``interface="me"`` builds the model-exchange-only FMU of a plant whose table declares
    ``[model] model_exchange = true`` and its ``states`` (cached apart from the co-simulation builds)."""
    if fmi_version not in FMI_VERSIONS:
        raise BuildError(f"FMI version must be 2 or 3 but was {fmi_version!r}")
    if interface not in INTERFACES:
        raise BuildError(f"interface must be 'cs' or 'me' but was {interface!r}")
    root = source_root()
    table = load_table(name, root)
    if interface == "me":
        if table.states is None:
            raise BuildError(f"plant '{name}' has no model-exchange build: its variables.toml declares no "
                             "[model] model_exchange = true with its continuous states")
        if table.states.event_indicators and fmi_version != 3:
            raise BuildError(f"plant '{name}': a model-exchange build with event indicators is FMI 3.0 only, but "
                             f"FMI {fmi_version}.0 was asked for")
    flavour = _flavour(fmi_version, interface)
    digest = content_hash(name, fmi_version, root, interface)
    target = fmu_cache_path(name, fmi_version, digest, interface)
    with _locked(target.parent / f".{flavour}.lock"):
        if target.exists() and not force and sealed(target):
            return BuildResult(name, fmi_version, target, compiled=False, interface=interface)
        token = "{" + str(uuid.UUID(digest[:32])) + "}"
        with tempfile.TemporaryDirectory(prefix=f"cosim-build-{name}-") as tmp:
            archive = _compile(table, fmi_version, token, root, Path(tmp), interface)
            for stale in [*target.parent.glob(f"{flavour}-*.fmu"), *target.parent.glob(f"{flavour}-*.fmu.sha256")]:
                stale.unlink()
            partial = target.with_suffix(".partial")
            shutil.copyfile(archive, partial)   # the cache may sit on another file system than tmp
            os.replace(partial, target)
            seal(target)
    return BuildResult(name, fmi_version, target, compiled=True, interface=interface)


def build_status(name: str, fmi_version: int) -> str:
    """``current``, ``stale`` (an older build is cached) or ``not built``."""
    root = source_root()
    target = fmu_cache_path(name, fmi_version, content_hash(name, fmi_version, root))
    if target.exists() and sealed(target):
        return "current"
    if any(target.parent.glob(f"fmi{fmi_version}-*.fmu")):
        return "stale"
    return "not built"
