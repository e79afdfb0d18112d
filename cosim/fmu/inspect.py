"""``cosim inspect FMU``: what an FMU offers, and the ``[plant]`` table that runs it.

Reads ``modelDescription.xml`` straight from the archive (nothing is extracted or loaded; the
archive is checked as :mod:`cosim.fmu.archive` checks it before a run) and prints the FMI version,
interfaces, generation tool and date, the platforms it has binaries for, its default experiment,
its capability flags, and every input, output and parameter (structural parameters too) with
causality, variability, type, unit, start value and description, as an aligned table.  It ends
with a ``[plant]`` table ready to paste into a recipe: ``fmu`` the FMU, ``ilc_input`` its real-valued
inputs, ``measured``/``controlled`` its real-valued outputs (what a run takes is the same rule,
:func:`cosim.fmu.variables.refusal`, so the table runs as pasted), comments naming the integer outputs
it could measure, the inputs it cannot drive and which lists to shorten for one channel per input, and
its parameters at their start values, commented out.  A bundled plant's name works too (its FMU is
built first).  An FMI 3.0 description is checked against the FMI 3.0 schema (:func:`schema_violation`):
the first violation is a warning line, here and when a plant opens the FMU.
"""

from __future__ import annotations

import json
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

from ..errors import PlantError
from ..paths import names_fmu_file
from .archive import check_archive, read_description
from .variables import INTEGER_TYPES, REAL_TYPES, refusal

_REAL = REAL_TYPES   # what a run takes as ILC input and measured output: the run's own rule (variables.refusal)
_SHOWN = ("input", "output", "parameter", "structuralParameter", "calculatedParameter")
_CAUSALITY_ORDER = {c: i for i, c in enumerate(("structuralParameter", "parameter", "calculatedParameter",
                                                 "input", "output"))}
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


@dataclass(frozen=True)
class Inspection:
    """An FMU's description, the platforms in its archive, and how a recipe names it."""

    fmu: str            # what the [plant] table's `fmu` says: a bundled name or an absolute path
    path: Path          # the .fmu file
    md: object          # fmpy's ModelDescription
    platforms: tuple[str, ...]
    io: dict            # a bundled plant's [io] defaults, else {}


def _platforms(path: Path) -> tuple[str, ...]:
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
    found = sorted({n.split("/")[1] for n in names
                    if n.startswith("binaries/") and n.count("/") >= 2 and not n.endswith("/")})
    if any(n.startswith("sources/") and n.endswith(".c") for n in names):
        found.append("c-code")
    return tuple(found)


def inspect_fmu(target: str | Path, fmi_version: int | None = None) -> Inspection:
    """Open ``target`` (a ``.fmu`` path or a bundled plant name) for inspection."""
    from . import build as fmu_build

    text = str(target)
    io: dict = {}
    from .ssp_inspect import inspect_system, names_system_file

    if names_system_file(text):   # a system of FMUs: cosim.fmu.ssp_inspect reports it
        return inspect_system(text)
    if names_fmu_file(text):
        if fmi_version is not None:
            raise PlantError(f"{text}: --fmi is only for bundled plants; a .fmu file has its own FMI version")
        from .loading import check_fmu_file

        path = check_fmu_file(text)
        fmu = str(path.resolve())
    else:
        fmu_build.check_plant_name(text)
        io = dict(fmu_build.load_table(text).io)
        path = fmu_build.build_fmu(text, fmi_version or 2).path
        fmu = text
    check_archive(path, path.name)
    md = read_description(path, path.name)
    return Inspection(fmu=fmu, path=path, md=md, platforms=_platforms(path), io=io)


# --- formatting -----------------------------------------------------------------------------------


def _yes(x) -> str:
    return "yes" if x else "no"


def _unit(v) -> str:
    unit = v.unit or (v.declaredType.unit if getattr(v, "declaredType", None) is not None else None)
    return unit or ""


def _type(v) -> str:
    dims = getattr(v, "dimensions", None) or []
    if not dims:
        return v.type
    sizes = []
    for d in dims:
        if getattr(d, "start", None) not in (None, ""):
            sizes.append(str(d.start))
        elif getattr(d, "variable", None) is not None:
            sizes.append(d.variable.name)
        else:
            sizes.append("?")
    return f"{v.type}[{','.join(sizes)}]"


def _shown(md) -> list:
    variables = [v for v in md.modelVariables if v.causality in _SHOWN]
    return sorted(variables, key=lambda v: _CAUSALITY_ORDER[v.causality])   # stable: file order within


def _table(rows: list[list[str]]) -> list[str]:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]) - 1)]
    lines = []
    for r in rows:
        cells = [c.ljust(w) for c, w in zip(r, widths)] + [r[-1]]
        lines.append("  " + "  ".join(cells).rstrip())
    return lines


def _capabilities(md) -> list[tuple[str, str]]:
    out = []
    cs, me = md.coSimulation, md.modelExchange
    if cs is not None:
        fixed = getattr(cs, "fixedInternalStepSize", None)
        out += [
            ("variable communication step", _yes(cs.canHandleVariableCommunicationStepSize)),
            ("fixed internal step", f"{float(fixed):g} s" if fixed else "none declared"),
            ("get/set FMU state", _yes(cs.canGetAndSetFMUstate)),
            ("serialize FMU state", _yes(cs.canSerializeFMUstate)),
            ("instantiate only once per process", _yes(cs.canBeInstantiatedOnlyOncePerProcess)),
            ("needs execution tool", _yes(cs.needsExecutionTool)),
            ("interpolate inputs", _yes(cs.canInterpolateInputs)),
            ("max output derivative order", str(cs.maxOutputDerivativeOrder or 0)),
            ("directional derivatives", _yes(cs.providesDirectionalDerivative)),
        ]
        if md.fmiVersion.startswith("3"):
            out += [("event mode", _yes(cs.hasEventMode)),
                    ("intermediate update", _yes(cs.providesIntermediateUpdate)),
                    ("return early after intermediate update", _yes(cs.canReturnEarlyAfterIntermediateUpdate)),
                    ("might return early from doStep", _yes(cs.mightReturnEarlyFromDoStep))]
    if me is not None:
        prefix = "model exchange: " if cs is not None else ""
        out += [(prefix + "get/set FMU state", _yes(me.canGetAndSetFMUstate)),
                (prefix + "instantiate only once per process", _yes(me.canBeInstantiatedOnlyOncePerProcess)),
                (prefix + "needs completed integrator step",
                 _yes(not getattr(me, "completedIntegratorStepNotNeeded", False)
                      if md.fmiVersion.startswith("2") else getattr(me, "needsCompletedIntegratorStep", False))),
                (prefix + "continuous states", str(md.numberOfContinuousStates or 0)),
                (prefix + "event indicators", str(md.numberOfEventIndicators or 0))]
    return out


def format_inspection(ins: Inspection, sandbox: str | None = None) -> str:
    """The whole report: header, capabilities, variable table and the ``[plant]`` table; ``sandbox``: what an
    isolated run of it gets on this machine (:func:`cosim.fmu.sandbox.probe`), a header line when given."""
    import fmpy

    from .ssp_inspect import SystemInspection, format_system

    if isinstance(ins, SystemInspection):
        return format_system(ins, sandbox)
    md = ins.md
    here = fmpy.platform if md.fmiVersion.startswith("2") else fmpy.platform_tuple
    interfaces = [f"{name} ({i.modelIdentifier})" for name, i in
                  (("co-simulation", md.coSimulation), ("model exchange", md.modelExchange)) if i is not None]
    scheduled = getattr(md, "scheduledExecution", None)
    if scheduled is not None:
        interfaces.append(f"scheduled execution ({scheduled.modelIdentifier}, which cosim cannot run)")
    de = md.defaultExperiment

    def num(x, unit=" s"):
        return f"{float(x):g}{unit}" if x not in (None, "") else "-"

    platforms = ", ".join(ins.platforms) or "none"
    platforms += f"  (this machine: {here}, {'present' if here in ins.platforms else 'MISSING'})"
    header = [
        ("FMU", str(ins.path)),
        ("model", md.modelName + (f": {md.description}" if md.description else "")),
        ("FMI version", md.fmiVersion),
        ("interfaces", ", ".join(interfaces) + ("; runs as co-simulation unless [plant] interface = "
                                                "\"model_exchange\"" if len(interfaces) == 2 else "")
         or "none (neither co-simulation nor model exchange)"),
        ("generated by", (md.generationTool or "-") + (f", {md.generationDateAndTime}"
                                                        if md.generationDateAndTime else "")),
        ("platforms", platforms),
        ("default experiment", "-" if de is None else
         f"start {num(de.startTime)}, stop {num(de.stopTime)}, step {num(de.stepSize)}, "
         f"tolerance {num(de.tolerance, '')}"),
    ]
    if sandbox is not None:
        header.append(("sandbox", sandbox))
    violation = schema_violation(ins.path, md.fmiVersion)
    if violation:
        header.append(("schema", f"WARNING: {violation}"))
    width = max(len(k) for k, _ in header)
    lines = [f"{k:<{width}}  {v}" for k, v in header]
    caps = _capabilities(md)
    if caps:
        lines += ["", "capabilities"]
        cw = max(len(k) for k, _ in caps)
        lines += [f"  {k:<{cw}}  {v}" for k, v in caps]
    variables = _shown(md)
    lines += ["", f"variables ({len(variables)} of {len(md.modelVariables)}; locals and the independent "
                  "variable not shown)"]
    rows = [["name", "causality", "variability", "type", "unit", "start", "description"]]
    for v in variables:
        rows.append([v.name, v.causality, v.variability or "", _type(v), _unit(v),
                     "" if v.start is None else str(v.start), " ".join((v.description or "").split())])
    lines += _table(rows) if len(rows) > 1 else ["  (none)"]
    lines += ["", "# paste into a recipe:", plant_toml(ins)]
    return "\n".join(lines)


def _key(name: str) -> str:
    return name if _BARE_KEY.match(name) else json.dumps(name)


def _toml_value(v) -> str | None:
    """A start value as TOML, or None when it has none cosim can set."""
    s = v.start
    if s is None:
        return None
    if getattr(v, "dimensions", None):
        return _toml_array(v)
    text = str(s).strip()
    try:
        if v.type in _REAL:
            return repr(float(text))
        if v.type == "Boolean":
            return "true" if text.lower() in ("true", "1") else "false"
        if v.type.startswith(("Int", "UInt")) or v.type == "Enumeration":
            return str(int(text))
    except ValueError:
        return None
    return json.dumps(text)


def _toml_array(v) -> str | None:
    """An FMI 3 array's start values as TOML: a list, nested by its (start) shape, row-major; None
    when they are not Float64 numbers that fill that shape (a single start value fills every element)."""
    import numpy as np

    shape = tuple(int(n) for n in (getattr(v, "shape", None) or ()))
    try:
        values = [float(x) for x in str(v.start).split()] if v.type in _REAL else None
    except ValueError:
        values = None
    count = int(np.prod(shape)) if shape else 0
    if not values or v.type != "Float64" or not count or len(values) not in (1, count):
        return None
    array = np.array(values * count if len(values) == 1 else values).reshape(shape)

    def toml(a):
        return "[" + ", ".join(toml(x) if isinstance(x, np.ndarray) else repr(float(x)) for x in a) + "]"

    return toml(array)


def _shape_note(v) -> str:
    """``array 3 x 3 (n x n)``: the start shape of an FMI 3 array, and which structural parameters size it."""
    shape = [str(int(n)) for n in (getattr(v, "shape", None) or ())]
    names = [d.variable.name if getattr(d, "variable", None) is not None else str(d.start) for d in v.dimensions]
    note = f"array {' x '.join(shape)}"
    if any(not x.isdigit() for x in names):
        note += f" ({' x '.join(names)})"
    return note + ", row-major"


def _names(values) -> str:
    return "[" + ", ".join(json.dumps(n) for n in values) + "]"


def _elements(v) -> list[str]:
    """A scalar's name, or an FMI 3 array's elements as a recipe names them (``u[0]``, ``A[0,1]``: zero-based,
    row-major), at its start size."""
    if not getattr(v, "dimensions", None):
        return [v.name]
    import itertools

    shape = [int(size) for size in getattr(v, "shape", None) or ()]
    if len(shape) == 1:
        return [f"{v.name}[{i}]" for i in range(shape[0])]
    return [f"{v.name}[{','.join(map(str, i))}]" for i in itertools.product(*(range(n) for n in shape))]


def _count_advice(n_in: int, n_measured: int, n_controlled: int) -> list[str]:
    """The comment on a table whose counts a per-channel run refuses: one ILC input, one measured and one
    controlled output (one reference channel) per channel."""
    if not n_in or not n_measured or n_in == n_measured == n_controlled:
        return []
    keep = min(n_in, n_measured, n_controlled or n_measured)
    cut = [what for what, n in (("ILC inputs", n_in), ("measured outputs", n_measured),
                                ("controlled outputs", n_controlled)) if n > keep]
    return [f"# per-channel ILC learns one output per ILC input ({n_in} ILC input{'s' * (n_in != 1)}, "
            f"{n_measured} measured, {n_controlled} controlled): keep "
            + " and ".join(f"{keep} of the {what}" for what in cut)
            + f", with {keep} reference channel{'s' * (keep != 1)}"]


def plant_toml(ins: Inspection) -> str:
    """A ``[plant]`` table for a recipe: the FMU, its I/O and (commented out) its parameters."""
    md = ins.md
    real_in = [n for v in md.modelVariables if v.causality == "input" and not refusal(v.type, "input")
               for n in _elements(v)]
    real_out = [n for v in md.modelVariables if v.causality == "output" and v.type in _REAL for n in _elements(v)]
    integer_out = [n for v in md.modelVariables if v.causality == "output" and v.type in INTEGER_TYPES
                   for n in _elements(v)]
    refused_in = [f"{v.name} ({v.type})" for v in md.modelVariables if v.causality == "input"
                  and refusal(v.type, "input")]
    outputs = real_out or integer_out   # only integer outputs: named, since a run's default takes real ones
    ilc = ins.io.get("ilc_input", real_in)
    measured = ins.io.get("measured", outputs)
    controlled = ins.io.get("controlled", outputs)
    lines = ["[plant]", f"fmu = {json.dumps(ins.fmu)}"]
    if md.coSimulation is not None and md.modelExchange is not None:   # [plant] interface chooses
        lines.append('# interface = "model_exchange"   # the FMU offers both; "co_simulation" runs without this '
                     'line, this one runs model exchange (integrated by cosim with CVode)')
    if not names_fmu_file(ins.fmu) and md.fmiVersion.startswith("3"):   # a bundled plant's FMI 3 build
        lines.append("fmi_version = 3")
    lines.append(f"ilc_input = {_names(ilc)}" if ilc else
                 "# ilc_input = []   # the FMU has no real-valued input (Float64, Float32 or Real)")
    for key, names in (("measured", measured), ("controlled", controlled)):
        lines.append(f"{key} = {_names(names)}" if names else
                     f"# {key} = []   # the FMU has no output of a number type")
    if integer_out and real_out:
        lines.append(f"# integer outputs, measurable too (read as float64, exact up to 2^53): {_names(integer_out)}")
    if refused_in:
        lines.append(f"# not ILC inputs (an ILC input must take real values): {', '.join(refused_in)}")
    lines += _count_advice(len(ilc), len(measured), len(controlled))
    de = md.defaultExperiment
    if de is not None and de.stepSize:
        lines.append(f"step = {float(de.stepSize)!r}   # s, the FMU's default experiment")
    else:
        lines.append("# step = ...   # s, REQUIRED: the FMU declares no default step size")
    units = {n: _unit(v) for v in md.modelVariables for n in _elements(v) if n in {*ilc, *measured, *controlled}
             and _unit(v)}
    if units:
        lines.append("# units = { " + ", ".join(f"{_key(n)} = {json.dumps(u)}" for n, u in units.items())
                     + " }   # a mismatch with the FMU is an error")
    params = [v for v in md.modelVariables if v.causality in ("parameter", "structuralParameter")
              and v.variability in ("fixed", "tunable")]
    if params:
        lines.append("# [plant.parameters]   # uncomment this line and the ones to change (start values shown)")
        entries = []
        for v in params:
            value = _toml_value(v)
            left = f"# {_key(v.name)} = {value if value is not None else '...'}"
            note = f"{v.type}, {v.variability}" + (", structural" if v.causality == "structuralParameter" else "")
            if getattr(v, "dimensions", None):
                note = f"{v.type} {_shape_note(v)}, {v.variability}"
            if _unit(v):
                note += f", {_unit(v)}"
            if value is None:
                note += ", no start value cosim can write"
            entries.append((left, note))
        w = max(len(left) for left, _ in entries)
        lines += [f"{left:<{w}}   # {note}" for left, note in entries]
    return "\n".join(lines)


def schema_violation(path, fmi_version: str) -> str | None:
    """The first way an FMI 3.0 ``modelDescription.xml`` breaks the FMI 3.0 XSD schema (the copy fmpy
    ships), as one line, or None (also for FMI 2.0, whose files fmpy's reader already takes as they come).

    cosim reads descriptions without fmpy's validation, so that a vendor FMU with a small flaw still
    runs; this says what the flaw is, for a warning."""
    if not str(fmi_version).startswith("3"):
        return None
    import fmpy
    from lxml import etree

    from .archive import MAX_DESCRIPTION_BYTES

    schema_file = Path(fmpy.__file__).parent / "schema" / "fmi3" / "fmi3ModelDescription.xsd"
    if not schema_file.is_file():
        return None
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo("modelDescription.xml")
        if info.file_size > MAX_DESCRIPTION_BYTES:
            return None
        data = zf.read(info)
    try:
        parser = etree.XMLParser(resolve_entities=False, no_network=True)
        root = etree.fromstring(data, parser)
        schema = etree.XMLSchema(file=str(schema_file))
    except Exception:   # unreadable XML is refused where it is read (archive.read_description)
        return None
    if schema.validate(root):
        return None
    first = schema.error_log[0]
    message = " ".join(first.message.split())
    return f"modelDescription.xml fails the FMI 3.0 schema at line {first.line}: {message}"


def warn_schema(path, md, label: str) -> list[str]:
    """Warn when an FMI 3.0 description fails the schema (a warning, not a refusal: fmpy and other
    importers run such FMUs too); the warning's text in a list (empty when it passes), for the plant's
    ``step_warnings``, which an isolated plant's parent repeats."""
    import warnings

    violation = schema_violation(path, md.fmiVersion)
    if not violation:
        return []
    text = f"cosim: {label}: {violation} (cosim runs it as fmpy reads it; check the FMU with its exporter)"
    warnings.warn(text, stacklevel=3)
    return [text]
