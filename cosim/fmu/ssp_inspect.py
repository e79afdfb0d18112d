"""``cosim inspect SYSTEM.ssp`` (or a bare ``.ssd``): what a system of FMUs is made of, and the
``[plant]`` table that runs it.

The system is read as a run reads it (:func:`cosim.fmu.ssp.read_system_file`, through
:mod:`cosim.reader`), each component's ``modelDescription.xml`` as ``cosim inspect FMU`` reads it
(nothing loaded).  The report lists the components (name, FMU, FMI version, interfaces, model), the
connections between them (the FMI types of both ends, and what the connection does to the value:
a unit conversion, an SSP transformation), the system's inputs and outputs, the parameters its
``.ssv`` files and inline sets bind, and ends with a ``[plant]`` table to paste into a recipe.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from .ssp import SystemSpec

#: the FMI types a connection carries as Real (the run's rule, cosim.fmu.system)
_REAL = ("Real", "Float64")


@dataclass(frozen=True)
class SystemInspection:
    """A system file, what it describes, and each component's model description (by component name)."""

    path: Path
    spec: SystemSpec
    descriptions: dict
    fmus: dict          # how the report names each component's FMU: its source in the system


def names_system_file(text: str) -> bool:
    """Whether ``cosim inspect``'s argument names a system (an ``.ssp`` archive or a bare ``.ssd``)."""
    return str(text).lower().endswith((".ssp", ".ssd"))


def inspect_system(target: str | Path) -> SystemInspection:
    """Read the system file ``target`` and every component's model description."""
    from . import build as fmu_build
    from .archive import read_description
    from .ssp import read_system_file
    from ..paths import names_fmu_file

    path = Path(target).resolve()
    spec = read_system_file(str(path), path.parent, "cosim inspect")
    descriptions, fmus = {}, {}
    for c in spec.components:
        if names_fmu_file(c.fmu):
            file = Path(c.fmu)
            top = file.parent
            while top.parent != top and not (top / "SystemStructure.ssd").is_file() and top != path.parent:
                top = top.parent
            try:
                fmus[c.name] = file.relative_to(top).as_posix()
            except ValueError:
                fmus[c.name] = str(file)
        else:
            file = fmu_build.build_fmu(c.fmu, c.fmi_version or 2).path
            fmus[c.name] = f"cosim:{c.fmu}"
        descriptions[c.name] = read_description(file, f"{target}: component '{c.name}'")
    return SystemInspection(path=path, spec=spec, descriptions=descriptions, fmus=fmus)


def _variables(ins: SystemInspection, comp: str) -> dict:
    return {v.name: v for v in ins.descriptions[comp].modelVariables}


def _interfaces(md) -> str:
    found = [name for name, i in (("co-simulation", md.coSimulation), ("model exchange", md.modelExchange))
             if i is not None]
    if getattr(md, "scheduledExecution", None) is not None:
        found.append("scheduled execution")
    return ", ".join(found) or "none"


def _table(rows: list[list[str]]) -> list[str]:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return ["  " + "  ".join(cell.ljust(w) for cell, w in zip(r, widths)).rstrip() for r in rows]


def _unit(v) -> str:
    if v is None:
        return ""
    return v.unit or (v.declaredType.unit if getattr(v, "declaredType", None) is not None else None) or ""


def _does(ins: SystemInspection, link) -> str:
    """What connection ``link`` does to its value, as the run applies it (cosim.fmu.system)."""
    spec = ins.spec
    (ca, va), (cb, vb) = link
    xa, xb = _variables(ins, ca).get(va), _variables(ins, cb).get(vb)
    parts = []
    if xa is not None and xb is not None and xa.type in _REAL and xb.type in _REAL:
        ua = spec.connector_units.get((ca, va)) or _unit(xa)
        ub = spec.connector_units.get((cb, vb)) or _unit(xb)
        if ua and ub and ua != ub:
            parts.append(f"units {ua} -> {ub}" + (" (suppressed)" if link in spec.suppress_units else ""))
    t = spec.transformations.get(link)
    if t is not None:
        parts.append(t.text())
    return "; ".join(parts) or "-"


def _free(ins: SystemInspection, causality: str) -> list[str]:
    """Real inputs no connection drives (``causality = "input"``), or every Real output, as ``component.variable``."""
    driven = {b for _, b in ins.spec.connections}
    out = []
    for c in ins.spec.components:
        for v in ins.descriptions[c.name].modelVariables:
            if v.causality == causality and v.type in _REAL and not getattr(v, "dimensions", None) \
                    and (causality != "input" or (c.name, v.name) not in driven):
                out.append(f"{c.name}.{v.name}")
    return out


def _typed_links(ins: SystemInspection) -> list:
    typed = []
    for a, b in ins.spec.connections:
        x = _variables(ins, a[0]).get(a[1])
        if x is not None and x.type not in _REAL:
            typed.append((a, b))
    return typed


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v) if isinstance(v, float) else str(v)


def format_system(ins: SystemInspection, sandbox: str | None = None) -> str:
    """The whole report of a system: header, components, connections, parameters and the ``[plant]`` table."""
    spec = ins.spec
    header = [("system", str(ins.path)),
              ("step", f"{spec.step:g} s (ssd:FixedStepMaster)" if spec.step is not None else
               "- (the run takes [plant] step, else the components' smallest default step)"),
              ("master", f"{spec.master} (cosim's default; [plant.system] master = \"jacobi\" for the other)")]
    if sandbox is not None:
        header.append(("sandbox", sandbox))
    width = max(len(k) for k, _ in header)
    lines = [f"{k:<{width}}  {v}" for k, v in header]
    rows = [["name", "FMU", "FMI", "interfaces", "model"]]
    for c in spec.components:
        md = ins.descriptions[c.name]
        rows.append([c.name, ins.fmus[c.name], md.fmiVersion, _interfaces(md), md.modelName])
    lines += ["", f"components ({len(spec.components)})", *_table(rows)]
    rows = [["from", "to", "types", "on the way"]]
    for a, b in spec.connections:
        xa, xb = _variables(ins, a[0]).get(a[1]), _variables(ins, b[0]).get(b[1])
        types = f"{xa.type if xa else '?'} -> {xb.type if xb else '?'}"
        rows.append([f"{a[0]}.{a[1]}", f"{b[0]}.{b[1]}", types, _does(ins, (a, b))])
    lines += ["", f"connections ({len(spec.connections)})", *(_table(rows) if len(rows) > 1 else ["  (none)"])]
    lines += ["", f"system inputs   {', '.join(spec.inputs) or '(none)'}",
              f"system outputs  {', '.join(spec.outputs) or '(none)'}"]
    rows = [["component", "parameter", "value"]]
    for c in spec.components:
        for name, value in c.parameters.items():
            rows.append([c.name, name, _value(value)])
    lines += ["", f"parameters bound by the system ({len(rows) - 1})",
              *(_table(rows) if len(rows) > 1 else ["  (none)"])]
    lines += ["", "# paste into a recipe:", system_toml(ins)]
    return "\n".join(lines)


def system_toml(ins: SystemInspection) -> str:
    """A ``[plant]`` table for a recipe that runs the system as described."""
    from ..paths import names_fmu_file

    spec = ins.spec
    ilc = list(spec.inputs) or _free(ins, "input")
    measured = list(spec.outputs) or _free(ins, "output")
    lines = ["[plant]", f"system = {json.dumps(str(ins.path))}"]
    lines.append(f"ilc_input = {json.dumps(ilc)}" if ilc else
                 "# ilc_input = []   # no component has a Real input free of connections")
    for key in ("measured", "controlled"):
        lines.append(f"{key} = {json.dumps(measured)}" if measured else f"# {key} = []   # no Real output")
    if ilc and measured and len(measured) != len(ilc):
        lines.append(f"# per-channel ILC learns one output per ILC input: keep {len(ilc)} of the "
                     f"{len(measured)} measured outputs")
    if spec.step is None:
        steps = []
        for c in spec.components:
            de = ins.descriptions[c.name].defaultExperiment
            steps.append(float(de.stepSize) if de is not None and de.stepSize else None)
        if None in steps:
            lines.append("# step = ...   # s, REQUIRED: a component declares no default step size")
        else:
            lines.append(f"step = {min(steps)!r}   # s, the components' smallest default step")
    typed = _typed_links(ins)
    if typed and any(names_fmu_file(c.fmu) for c in spec.components):
        (a, b) = typed[0]
        lines.append(f"isolate = \"never\"   # {a[0]}.{a[1]} -> {b[0]}.{b[1]} carries {_a_type(ins, a)}: Integer and "
                     "Boolean connections run between components in this process only")
    return "\n".join(lines)


def _a_type(ins: SystemInspection, end) -> str:
    v = _variables(ins, end[0]).get(end[1])
    return f"an {v.type}" if v is not None and v.type[0] in "AEIOU" else f"a {v.type if v else '?'}"
