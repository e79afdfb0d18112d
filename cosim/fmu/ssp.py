"""A system of FMUs as data: read from an inline ``[plant.system]`` table, an ``.ssd`` file or an
``.ssp`` archive (SSP 1.0, System Structure and Parameterization).

Every source gives the same :class:`SystemSpec`: components (an FMU and its parameters, an
optional own step), connections ``component.variable -> component.variable``, the system's
inputs (component inputs that system input connectors drive) and outputs (component outputs that
feed system output connectors), the system step and the master algorithm.  Nothing here opens an
FMU; :mod:`cosim.fmu.system` does.

The inline table::

    [plant.system]
    step = 0.001                      # optional: else [plant] step, else the components' smallest default
    master = "gauss-seidel"           # or "jacobi"
    connections = ["ctrl.torque -> mech.torque", "mech.motor_angle -> ctrl.y"]
    inputs = ["ctrl.r"]               # optional: the default ILC inputs
    outputs = ["mech.motor_angle", "mech.arm_angle"]   # optional: the default measured/controlled

    [plant.system.components.ctrl]
    fmu = "two_mass_controller"       # a bundled plant name or a .fmu path (relative to the recipe)
    parameters = { kp = 2.0 }
    step = 0.002                      # optional: an integer multiple of the system step
    isolate = "auto"                  # optional: as [plant] isolate, per component ("separate": a process of its own)
    no_feedthrough = ["y"]            # optional: outputs that depend on no input within a step (your statement,
                                      # for an FMU whose modelDescription declares no dependencies)

``[plant] system = "file.ssp"`` (or ``.ssd``) reads the same from SSP: ``ssd:Component``
elements (``source`` a ``.fmu`` inside the archive, or beside the ``.ssd``), their parameter bindings
(an ``ssv:ParameterSet`` of Real, Integer and Boolean values, inline or in a ``.ssv`` file its
``source`` names; a ``prefix``; an ``ssd:ParameterMapping`` that renames, inline or in a ``.ssm``
file; the system's own bindings of ``component.parameter``, which take precedence),
``ssd:Connection`` elements (a connection from a system input connector makes that component input
a system input; one to a system output connector makes the component output a system output) and the system's ``ssd:SimulationInformation/ssd:FixedStepMaster
stepSize`` (SSP 1.1; the step can always be given as ``[plant] step``).  A component ``source =
"cosim:two_mass"`` names a bundled plant (cosim's own convention, built on first use).  ``system = {
file = "x.ssp", master = "jacobi" }`` gives a file with options.  A connection's ``ssc:LinearTransformation``,
``ssc:IntegerMappingTransformation`` and ``ssc:BooleanMappingTransformation``, the ``.ssd``'s
``ssd:Units``, each component connector's ``ssc:Real unit`` and ``suppressUnitConversion`` are read
into the spec (:mod:`cosim.fmu.system` applies them, in SSP 1.0's order: unit conversion, then the
transformation); any other transformation, a malformed one and nested systems are refused (one
line), not approximated; so are a parameter mapping entry with a transformation and a parameter
source that is not a file in the system's folder.
"""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.parsers import expat

from .. import reader
from ..errors import RecipeError, did_you_mean
from ..paths import names_fmu_file

MASTERS = ("gauss-seidel", "jacobi")
ISOLATE = ("auto", "always", "never", "separate")

_SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
_SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
_SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
NS = {"ssd": _SSD, "ssc": _SSC, "ssv": _SSV}


@dataclass(frozen=True)
class ComponentSpec:
    """One FMU of the system.

    Attributes
    ----------
    name : str
        The component's name, the prefix of its variables (``name.variable``).
    fmu : str
        A bundled plant name or the path of a ``.fmu`` file (absolute once read).
    parameters : dict
        Parameter values by the FMU's own variable names.
    step : float or None
        The component's communication step (an integer multiple of the system's); None: the system's.
    isolate : str
        ``auto``, ``always``, ``never`` or ``separate`` (isolated in a process of its own, not the one the
        system's other isolated components share), as ``[plant] isolate``.
    fmi_version : int or None
        2 or 3: which build of a bundled plant (default 2).
    no_feedthrough : tuple of str
        Outputs the user states depend on no input within a step (for an FMU whose modelDescription
        declares no dependencies, which by FMI means every input); inline tables only.
    """

    name: str
    fmu: str
    parameters: dict = field(default_factory=dict)
    step: float | None = None
    isolate: str = "auto"
    fmi_version: int | None = None
    no_feedthrough: tuple[str, ...] = ()


@dataclass(frozen=True)
class Transformation:
    """What an SSP connection does to the value it carries (``ssc:GTransformationChoice``).

    Attributes
    ----------
    kind : str
        ``"linear"`` (``ssc:LinearTransformation``: target = factor * source + offset, Real
        connections), ``"integer"`` (``ssc:IntegerMappingTransformation``) or ``"boolean"``
        (``ssc:BooleanMappingTransformation``): a table of source -> target values; a value the
        table does not list passes unchanged.
    factor, offset : float
        Of a linear transformation.
    mapping : tuple of (source, target)
        Of a mapping transformation (ints, or bools).
    """

    kind: str
    factor: float = 1.0
    offset: float = 0.0
    mapping: tuple = ()

    def text(self) -> str:
        """One line: ``linear factor 2 offset 0.5``, ``integer map 1->2, 3->4``."""
        if self.kind == "linear":
            return f"linear factor {self.factor:g} offset {self.offset:g}"
        pairs = ", ".join(f"{_lower(a)}->{_lower(b)}" for a, b in self.mapping)
        return f"{self.kind} map {pairs}"


def _lower(value) -> str:
    return str(value).lower() if isinstance(value, bool) else str(value)


#: the SI base units of an ``ssc:BaseUnit``, in the order of :attr:`UnitDefinition.exponents`
BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


@dataclass(frozen=True)
class UnitDefinition:
    """An ``ssc:Unit`` of an ``.ssd``: a value ``v`` in this unit is ``factor * v + offset`` in the
    SI base units ``kg^e0 m^e1 ...`` (:data:`BASE_UNITS`, exponents in that order)."""

    name: str
    exponents: tuple[int, ...]
    factor: float = 1.0
    offset: float = 0.0

    def dimension(self) -> str:
        """``m.s-1``-style text of the exponents (``1`` for none)."""
        parts = [f"{b}{e if e != 1 else ''}" for b, e in zip(BASE_UNITS, self.exponents) if e]
        return ".".join(parts) or "1"


@dataclass(frozen=True)
class SystemSpec:
    """A system: components, connections ``(component, variable) -> (component, variable)``, its
    inputs and outputs (as component variables), its step (None: not given) and master algorithm.

    From SSP also: ``transformations`` (a connection's :class:`Transformation`, by its ``(start,
    end)`` pair), ``unit_definitions`` (the ``.ssd``'s ``ssd:Units``, by name), ``connector_units``
    (a component connector's declared unit, by ``(component, connector)``) and
    ``suppress_units`` (the ``(start, end)`` pairs with ``suppressUnitConversion="true"``).
    ``converts_units``: a Real connection between different units converts (SSP's rule); an inline
    table's refuses (cosim's own rule: it never rescales what the recipe did not ask for)."""

    components: tuple[ComponentSpec, ...]
    connections: tuple[tuple[tuple[str, str], tuple[str, str]], ...]
    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    step: float | None = None
    master: str = "gauss-seidel"
    source: str = "[plant.system]"     # how messages name where the system was described
    transformations: dict = field(default_factory=dict)
    unit_definitions: dict = field(default_factory=dict)
    connector_units: dict = field(default_factory=dict)
    suppress_units: frozenset = frozenset()
    converts_units: bool = False       # SSP: a Real connection between different units converts


def split_name(name: str, where: str) -> tuple[str, str]:
    """``"ctrl.u"`` -> ``("ctrl", "u")``; the component is what comes before the first dot."""
    comp, dot, var = str(name).strip().partition(".")
    if not dot or not comp or not var:
        raise RecipeError(f"{where}: expected 'component.variable' but was {name!r}")
    return comp, var


_ARROW = re.compile(r"^\s*(\S+)\s*->\s*(\S+)\s*$")


def parse_connection(text, where: str) -> tuple[tuple[str, str], tuple[str, str]]:
    """``"ctrl.y -> mech.u"`` (or a two-element list) as ((ctrl, y), (mech, u))."""
    if isinstance(text, list) and len(text) == 2 and all(isinstance(x, str) for x in text):
        start, end = text
    elif isinstance(text, str) and _ARROW.match(text):
        start, end = _ARROW.match(text).groups()
    else:
        raise RecipeError(f"{where}: expected a connection \"component.output -> component.input\" but was {text!r}")
    return split_name(start, where), split_name(end, where)


_COMPONENT_KEYS = ("fmu", "parameters", "step", "isolate", "fmi_version", "no_feedthrough")
_SYSTEM_KEYS = ("components", "connections", "inputs", "outputs", "step", "master", "file")


def _number(value, where: str, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value == value \
            or value in (float("inf"), float("-inf")):
        raise RecipeError(f"{where}: expected a finite number but was {value!r}")
    if positive and not value > 0:
        raise RecipeError(f"{where}: expected a value > 0 but was {value!r}")
    return float(value)


def _choice(value, choices, where: str) -> str:
    if not isinstance(value, str) or value not in choices:
        hint = did_you_mean(value, choices) if isinstance(value, str) else ""
        raise RecipeError(f"{where}: expected one of {', '.join(repr(c) for c in choices)} but was {value!r}{hint}")
    return value


def _names(value, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(x, str) for x in value):
        raise RecipeError(f"{where}: expected a list of 'component.variable' strings but was {value!r}")
    for x in value:
        split_name(x, where)
    return tuple(value)


def _plain_names(value, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(x, str) for x in value):
        raise RecipeError(f"{where}: expected a list of the component's output names but was {value!r}")
    return tuple(value)


def system_from_table(raw: dict, where: str, base: Path) -> SystemSpec:
    """The inline ``[plant.system]`` table (``where`` names it in messages; ``base``: the recipe's folder)."""
    if not isinstance(raw, dict):
        raise RecipeError(f"{where}: expected a table but was {raw!r}")
    for key in raw:
        if key not in _SYSTEM_KEYS:
            raise RecipeError(f"{where}: unknown key '{key}'{did_you_mean(key, _SYSTEM_KEYS)}; known keys are: "
                              f"{', '.join(_SYSTEM_KEYS)}")
    options = dict(step=_number(raw["step"], f"{where} step") if "step" in raw else None,
                   master=_choice(raw.get("master", "gauss-seidel"), MASTERS, f"{where} master"))
    if "file" in raw:
        extra = sorted(set(raw) - {"file", "step", "master"})
        if extra:
            raise RecipeError(f"{where}: key '{extra[0]}' describes an inline system; with 'file' only step and "
                              "master may be given")
        if not isinstance(raw["file"], str):
            raise RecipeError(f"{where} file: expected a string but was {raw['file']!r}")
        spec = read_system_file(raw["file"], base, f"{where} file")
        return SystemSpec(**{**spec.__dict__, **{k: v for k, v in options.items() if v is not None}})
    comps = raw.get("components")
    if not isinstance(comps, dict) or not comps:
        raise RecipeError(f"{where}: missing key 'components' (a table of components, each with its fmu)"
                          if comps is None else f"{where} components: expected a table of components but was {comps!r}")
    _check_component_count(len(comps), where)
    components = []
    for name, spec in comps.items():
        cw = f"{where}.components.{name}"
        if "." in name or not name:
            raise RecipeError(f"{cw}: a component name may not contain '.' (it separates component and variable)")
        if not isinstance(spec, dict):
            raise RecipeError(f"{cw}: expected a table with fmu = ... but was {spec!r}")
        for key in spec:
            if key not in _COMPONENT_KEYS:
                raise RecipeError(f"{cw}: unknown key '{key}'{did_you_mean(key, _COMPONENT_KEYS)}; known keys are: "
                                  f"{', '.join(_COMPONENT_KEYS)}")
        fmu = spec.get("fmu")
        if not isinstance(fmu, str) or not fmu:
            raise RecipeError(f"{cw}: missing key 'fmu' (a bundled plant name or a .fmu path)" if fmu is None
                              else f"{cw} fmu: expected a string but was {fmu!r}")
        if names_fmu_file(fmu) and not Path(fmu).is_absolute():
            fmu = str(base / fmu)
        params = spec.get("parameters", {})
        if not isinstance(params, dict):
            raise RecipeError(f"{cw} parameters: expected a table but was {params!r}")
        version = spec.get("fmi_version")
        if version is not None and version not in (2, 3):
            raise RecipeError(f"{cw} fmi_version: expected 2 or 3 but was {version!r}")
        components.append(ComponentSpec(
            name=name, fmu=fmu, parameters=dict(params),
            step=_number(spec["step"], f"{cw} step") if "step" in spec else None,
            isolate=_choice(spec.get("isolate", "auto"), ISOLATE, f"{cw} isolate"), fmi_version=version,
            no_feedthrough=_plain_names(spec.get("no_feedthrough", []), f"{cw} no_feedthrough")))
    connections = raw.get("connections", [])
    if not isinstance(connections, list):
        raise RecipeError(f"{where} connections: expected a list of \"a.y -> b.u\" strings but was {connections!r}")
    return SystemSpec(components=tuple(components),
                      connections=tuple(parse_connection(c, f"{where} connections[{i}]")
                                        for i, c in enumerate(connections)),
                      inputs=_names(raw.get("inputs", []), f"{where} inputs"),
                      outputs=_names(raw.get("outputs", []), f"{where} outputs"),
                      source=where, **options)


# --- SSP ------------------------------------------------------------------------------------------


class _Extracted:
    """Folders an .ssp archive was unpacked into, removed when the process ends, also on the
    watchdog's hard exit (an FMU path must outlive the reading: the components open their FMUs
    afterwards).  An archive is unpacked once per process while its file stays the same (a sweep
    reads its system for every point)."""

    folders: dict[tuple, Path] = {}

    @classmethod
    def of(cls, path: Path, unpack) -> Path:
        """The folder ``path`` is unpacked in: an earlier one if the file is unchanged (same inode,
        size and modification time) and the folder still there, else a new one ``unpack(folder)`` fills."""
        import os

        from .. import scratch

        st = os.stat(path)
        key = (os.path.realpath(path), st.st_ino, st.st_size, st.st_mtime_ns)
        known = cls.folders.get(key)
        if known is not None and (known / "SystemStructure.ssd").is_file():
            return known
        folder = Path(scratch.make("cosim-ssp-"))
        try:
            unpack(folder)
        except BaseException:
            scratch.remove(folder)
            raise
        cls.folders[key] = folder
        return folder


#: An SSP XML file (.ssd, .ssv, .ssm) larger than this is not a system description (and is refused unread).
MAX_XML_BYTES = 16 * 2**20
#: Components a system may have: each is an FMU opened (and extracted) on its own.
MAX_COMPONENTS = 256


def _check_component_count(count: int, where: str) -> None:
    if count > MAX_COMPONENTS:
        raise RecipeError(f"{where}: the system has {count} components: cosim runs at most {MAX_COMPONENTS} "
                          "(each is an FMU extracted and instantiated on its own)")


class _Doctype(Exception):
    pass


def parse_xml(data: bytes, where: str) -> ET.Element:
    """The root element of an SSP XML file's bytes.  A document type declaration (``<!DOCTYPE``, and
    with it every entity declaration: the billion-laughs expansion, external entities) is refused
    before ElementTree sees the text: SSP files declare none."""
    probe = expat.ParserCreate()

    def refuse(*_):
        raise _Doctype

    probe.StartDoctypeDeclHandler = refuse
    probe.EntityDeclHandler = refuse
    try:
        probe.Parse(data, True)
        return ET.fromstring(data)
    except _Doctype:
        raise RecipeError(f"{where}: the XML declares a document type (<!DOCTYPE ...>); SSP files declare none, "
                          "and cosim expands no entities") from None
    except (expat.ExpatError, ET.ParseError) as exc:
        raise RecipeError(f"{where}: not a well-formed XML file: {exc}") from None
    except (ValueError, RecursionError) as exc:
        raise RecipeError(f"{where}: not a readable XML file: {type(exc).__name__}") from None


def read_xml(path: Path, what: str, where: str, role: str | None = None) -> ET.Element:
    """The root element of the SSP XML file ``path`` (a ``what``: "system file", "parameter set"...),
    refused in one line when it is not a regular file or is larger than :data:`MAX_XML_BYTES` (unread);
    read through :mod:`cosim.reader` as ``role`` (default ``what``)."""
    return parse_xml(reader.read(path, role or what, what=what, where=where, limit=MAX_XML_BYTES),
                     f"{where} ({path.name})")


_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")


def resolve_source(src: str | None, folder: Path, what: str, where: str) -> Path:
    """The file a ``source`` attribute names, inside ``folder`` (the .ssd's folder, or the archive it
    was extracted into); the one rule for component FMUs and parameter files alike.  Refused in one
    line, naming the source and the rule: a URI with a scheme, an absolute path, a path climbing out
    with ``..``, and a path whose symbolic links lead out of the folder."""
    if not src:
        raise RecipeError(f"{where}: {what} has no source (expected a path relative to the .ssd)")
    rule = "sources must be paths inside the system's folder or archive, relative to the .ssd, without '..'"
    if "\x00" in src:
        raise RecipeError(f"{where}: {what} source holds a NUL character; {rule}")
    if _SCHEME.match(src):
        raise RecipeError(f"{where}: {what} '{src}' is a URI with a scheme; cosim reads files in the system's "
                          f"resources only ({rule}, such as resources/x.fmu)")
    if src.startswith(("/", "\\")) or Path(src).is_absolute() or re.match(r"^[A-Za-z]:", src):
        raise RecipeError(f"{where}: {what} '{src}' is an absolute path; {rule}")
    parts = src.replace("\\", "/").split("/")
    if ".." in parts:
        raise RecipeError(f"{where}: {what} '{src}' climbs out with '..'; {rule}")
    file = folder / src
    root = os.path.realpath(folder)
    real = os.path.realpath(file)
    if os.path.commonpath([root, real]) != root:
        raise RecipeError(f"{where}: {what} '{src}' is a symbolic link leading out of the system's folder (to "
                          f"{real}); {rule}")
    return file


def read_system_file(name: str, base: Path, where: str) -> SystemSpec:
    """An ``.ssp`` archive or a bare ``.ssd`` file (``name`` relative to ``base``)."""
    from ..paths import require_file

    path = Path(name) if Path(name).is_absolute() else base / name
    require_file(path, "system file", RecipeError, where)
    if path.suffix.lower() == ".ssp":
        reader.hash_file(path, "system archive", where=where)
        try:
            with zipfile.ZipFile(path) as z:
                members = z.namelist()
                if "SystemStructure.ssd" not in members:
                    raise RecipeError(f"{where}: {path.name} has no SystemStructure.ssd (members: "
                                      f"{', '.join(members[:8]) or 'none'})")
                info = z.getinfo("SystemStructure.ssd")
                if info.file_size > MAX_XML_BYTES:
                    raise RecipeError(f"{where}: {path.name}: SystemStructure.ssd is {info.file_size / 2**20:.1f} MiB: "
                                      f"expected at most {MAX_XML_BYTES // 2**20} MiB")
                with z.open(info) as fh:
                    text = fh.read(MAX_XML_BYTES + 1)
                # the components are counted before anything is extracted
                root = parse_xml(text, f"{where} ({path.name})")
                _check_component_count(len(root.findall(".//{%s}Component" % _SSD)), f"{where} ({path.name})")
                from .archive import safe_extract

                folder = _Extracted.of(path, lambda into: safe_extract(path, str(into), str(path)))
                reader.extracted(folder, path)
        except zipfile.BadZipFile:
            raise RecipeError(f"{where}: {path} is not a zip archive (an .ssp is one)") from None
        except OSError as exc:
            raise RecipeError(f"{where}: cannot read {path}: {exc.strerror or exc}") from None
        return read_ssd(folder / "SystemStructure.ssd", f"{where} ({path.name})", folder, str(path))
    if path.suffix.lower() == ".ssd":
        return read_ssd(path, f"{where} ({path.name})", path.parent, str(path))
    raise RecipeError(f"{where}: expected a .ssp or .ssd file but was '{path.name}'")


def _parameter_value(p: ET.Element, where: str):
    for tag, convert in (("Real", float), ("Integer", int),
                         ("Boolean", lambda v: {"true": True, "false": False, "1": True, "0": False}[v])):
        e = p.find(f"ssv:{tag}", NS)
        if e is not None:
            try:
                return convert(e.get("value"))
            except (KeyError, TypeError, ValueError):
                raise RecipeError(f"{where}: parameter '{p.get('name')}': expected a {tag} value but was "
                                  f"{e.get('value')!r}") from None
    raise RecipeError(f"{where}: parameter '{p.get('name')}': cosim reads Real, Integer and Boolean parameters only")


_SSM = "http://ssp-standard.org/SSP1/SystemStructureParameterMapping"
_SET = "application/x-ssp-parameter-set"
_MAP = "application/x-ssp-parameter-mapping"


def _referenced(element: ET.Element, what: str, kind: str, where: str, folder: Path) -> ET.Element:
    """The root element of the file an ssd:ParameterBinding or ssd:ParameterMapping names in its
    ``source`` (relative to the .ssd; inside an .ssp, a member of the archive), checked to be ``kind``."""
    src = element.get("source")
    if element.get("sourceBase", "SSD") != "SSD":
        raise RecipeError(f"{where}: {what} '{src}' has sourceBase='{element.get('sourceBase')}'; cosim reads "
                          "sources relative to the .ssd only (expected sourceBase='SSD')")
    file = resolve_source(src, folder, what, where)
    if not file.exists():
        raise RecipeError(f"{where}: {what} '{src}': no such file beside the .ssd or in the archive")
    root = read_xml(file, what, f"{where}: {what} '{src}'")
    if root.tag != kind:
        raise RecipeError(f"{where}: {what} '{src}': expected a {kind.split('}')[1]} root element but was "
                          f"{root.tag!r}")
    return root


def _bindings(element: ET.Element, where: str, folder: Path) -> dict:
    """The parameter values of an element's ssd:ParameterBindings, in order (a later binding's value
    wins): each an ssv:ParameterSet inline or in a ``.ssv`` file (``source``), its names with the
    binding's ``prefix`` prepended and renamed by its ssd:ParameterMapping (inline or a ``.ssm`` file;
    entries without a transformation only)."""
    params = {}
    for binding in element.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        if binding.get("type", _SET) != _SET:
            raise RecipeError(f"{where}: a parameter binding of type '{binding.get('type')}'; cosim reads "
                              f"SSP parameter sets ({_SET}) only")
        if binding.get("source"):
            pset = _referenced(binding, "parameter set", f"{{{_SSV}}}ParameterSet", where, folder)
            label = f"{where}: parameter set '{binding.get('source')}'"
        else:
            pset = binding.find("ssd:ParameterValues/ssv:ParameterSet", NS)
            label = where
            if pset is None:
                continue
        names = {}
        mapping = binding.find("ssd:ParameterMapping", NS)
        if mapping is not None:
            if mapping.get("type", _MAP) != _MAP:
                raise RecipeError(f"{where}: a parameter mapping of type '{mapping.get('type')}'; cosim reads SSP "
                                  f"parameter mappings ({_MAP}) only")
            root = _referenced(mapping, "parameter mapping", f"{{{_SSM}}}ParameterMapping", where, folder) \
                if mapping.get("source") else mapping.find(f"{{{_SSM}}}ParameterMapping")
            for entry in [] if root is None else root.findall(f"{{{_SSM}}}MappingEntry"):
                moved = [child for child in entry if not child.tag.endswith("}Annotations")]
                if moved:
                    raise RecipeError(f"{where}: parameter mapping entry {entry.get('source')} -> "
                                      f"{entry.get('target')} has a {moved[0].tag.split('}')[-1]}; cosim maps names "
                                      "only and never changes a value")
                names[entry.get("source")] = entry.get("target")
        prefix = binding.get("prefix", "")
        for p in pset.findall("ssv:Parameters/ssv:Parameter", NS):
            name = prefix + p.get("name")
            params[names.get(name, name)] = _parameter_value(p, label)
    return params


def _step_size(text: str, where: str) -> float:
    """An ssd:FixedStepMaster's stepSize attribute: a number > 0 (xs:double)."""
    try:
        value = float(text)
    except ValueError:
        raise RecipeError(f"{where}: expected a number > 0 (seconds) but was {text!r}") from None
    return _number(value, where)


def read_ssd(path: Path, where: str, resources: Path, source: str) -> SystemSpec:
    """Read ``SystemStructure.ssd`` (SSP 1.0); ``resources`` is the folder component sources are relative to."""
    root = read_xml(path, "system file", where, role="system structure file")
    if root.tag != f"{{{_SSD}}}SystemStructureDescription":
        raise RecipeError(f"{where}: expected an ssd:SystemStructureDescription (SSP 1.0) root element but was "
                          f"{root.tag!r}")
    system = root.find("ssd:System", NS)
    if system is None:
        raise RecipeError(f"{where}: no ssd:System element")
    for tag, what in (("System", "a nested system"), ("SignalDictionaryReference", "a signal dictionary reference")):
        found = system.find(f"ssd:Elements/ssd:{tag}", NS)
        if found is not None:
            raise RecipeError(f"{where}: element '{found.get('name')}' is {what}, which cosim does not run yet "
                              "(expected ssd:Component elements only)")
    _check_component_count(len(system.findall("ssd:Elements/ssd:Component", NS)), where)
    components = []
    for c in system.findall("ssd:Elements/ssd:Component", NS):
        name, src = c.get("name"), c.get("source")
        kind = c.get("type", "application/x-fmu-sharedlibrary")
        if kind != "application/x-fmu-sharedlibrary":
            raise RecipeError(f"{where}: component '{name}' has type '{kind}'; cosim runs FMUs "
                              "(application/x-fmu-sharedlibrary) only")
        if not name or not src:
            raise RecipeError(f"{where}: an ssd:Component needs a name and a source (found name={name!r}, "
                              f"source={src!r})")
        if src.startswith("cosim:"):   # cosim's own: a bundled plant by name, built on first use
            fmu = src.removeprefix("cosim:")
        else:
            file = resolve_source(src, resources, f"component '{name}' source", where)
            if not file.exists():
                raise RecipeError(f"{where}: component '{name}': no FMU '{src}' in the system's resources")
            from .loading import check_fmu_file

            fmu = str(check_fmu_file(file, f"{where}: component '{name}'"))
        params = _bindings(c, f"{where}: component '{name}'", path.parent)
        step = None
        master = c.find("ssd:SimulationInformation/ssd:FixedStepMaster", NS)
        if master is not None and master.get("stepSize"):
            step = _step_size(master.get("stepSize"), f"{where}: component '{name}' stepSize")
        components.append(ComponentSpec(name=name, fmu=fmu, parameters=params, step=step))
    if not components:
        raise RecipeError(f"{where}: the system has no ssd:Component")
    # the system's own bindings name component.parameter and take precedence over the components' (SSP 1.0)
    by_name = {c.name: c for c in components}
    for key, value in _bindings(system, f"{where}: system '{system.get('name')}'", path.parent).items():
        comp, _, var = key.partition(".")
        if comp not in by_name or not var:
            raise RecipeError(f"{where}: system '{system.get('name')}': parameter '{key}': expected "
                              f"'component.parameter' naming one of the components {', '.join(by_name)}"
                              f"{did_you_mean(comp, by_name)}")
        by_name[comp].parameters[var] = value
    system_inputs = {c.get("name") for c in system.findall("ssd:Connectors/ssd:Connector", NS)
                     if c.get("kind") in ("input", "parameter")}
    connections, inputs, outputs = [], [], []
    transformations, suppressed = {}, set()
    for c in system.findall("ssd:Connections/ssd:Connection", NS):
        start = (c.get("startElement"), c.get("startConnector"))
        end = (c.get("endElement"), c.get("endConnector"))
        text = f"connection {'.'.join(filter(None, start))} -> {'.'.join(filter(None, end))}"
        transformation = _transformation(c, f"{where}: {text}")
        if transformation is not None and (start[0] is None or end[0] is None):
            raise RecipeError(f"{where}: {text} has a transformation, which cosim applies between components only "
                              "(expected none on a connection to or from a system connector)")
        if start[0] is None and end[0] is None:
            raise RecipeError(f"{where}: a connection between two system connectors ({start[1]} -> {end[1]})")
        if start[0] is None:   # from a system input connector: a system input of the component
            if start[1] not in system_inputs:
                raise RecipeError(f"{where}: connection from system connector '{start[1]}', which is not a system "
                                  f"input{did_you_mean(str(start[1]), system_inputs)}")
            inputs.append(f"{end[0]}.{end[1]}")
        elif end[0] is None:
            outputs.append(f"{start[0]}.{start[1]}")
        else:
            connections.append((start, end))
            if transformation is not None:
                transformations[(start, end)] = transformation
            if c.get("suppressUnitConversion", "false") in ("true", "1"):
                suppressed.add((start, end))
    step = None
    master = system.find("ssd:SimulationInformation/ssd:FixedStepMaster", NS)
    if master is not None and master.get("stepSize"):
        step = _step_size(master.get("stepSize"), f"{where}: system stepSize")
    return SystemSpec(components=tuple(components), connections=tuple(connections), inputs=tuple(inputs),
                      outputs=tuple(outputs), step=step, source=source, transformations=transformations,
                      unit_definitions=_unit_definitions(root, where), connector_units=_connector_units(system),
                      suppress_units=frozenset(suppressed), converts_units=True)


_TRANSFORMATIONS = ("LinearTransformation", "IntegerMappingTransformation", "BooleanMappingTransformation")


def _transformation(connection: ET.Element, where: str) -> Transformation | None:
    """The transformation of an ``ssd:Connection`` (an ``ssc:`` element of SSP 1.0's
    GTransformationChoice), or None; one that cosim does not apply, or a malformed one, is refused."""
    found = [child for child in connection if child.tag.startswith(("{%s}" % _SSC, "{%s}" % _SSD))
             and child.tag.split("}")[1].endswith("Transformation")]
    if not found:
        return None
    e = found[0]
    tag = e.tag.split("}")[1]
    if tag not in _TRANSFORMATIONS or not e.tag.startswith("{%s}" % _SSC):
        raise RecipeError(f"{where}: has a {tag}; cosim applies ssc:{', ssc:'.join(_TRANSFORMATIONS)} only")
    if tag == "LinearTransformation":
        numbers = []
        for key, default in (("factor", 1.0), ("offset", 0.0)):
            raw = e.get(key)
            try:
                value = default if raw is None else float(raw)
            except ValueError:
                raise RecipeError(f"{where}: LinearTransformation {key}: expected a finite number but was "
                                  f"{raw!r}") from None
            if value != value or value in (float("inf"), float("-inf")):
                raise RecipeError(f"{where}: LinearTransformation {key}: expected a finite number but was {raw!r}")
            numbers.append(value)
        return Transformation("linear", factor=numbers[0], offset=numbers[1])
    kind = "integer" if tag == "IntegerMappingTransformation" else "boolean"
    convert = int if kind == "integer" else (lambda v: {"true": True, "false": False, "1": True, "0": False}[v])
    mapping, seen = [], set()
    for entry in e.findall("ssc:MapEntry", NS):
        try:
            pair = (convert(entry.get("source")), convert(entry.get("target")))
        except (KeyError, TypeError, ValueError):
            raise RecipeError(f"{where}: {tag} MapEntry source={entry.get('source')!r} "
                              f"target={entry.get('target')!r}: expected two "
                              f"{'xs:int' if kind == 'integer' else 'xs:boolean'} "
                              "values") from None
        if pair[0] in seen:
            raise RecipeError(f"{where}: {tag} maps source {_lower(pair[0])} twice (expected each source once)")
        seen.add(pair[0])
        mapping.append(pair)
    if not mapping:
        raise RecipeError(f"{where}: {tag} has no ssc:MapEntry (expected at least one)")
    return Transformation(kind, mapping=tuple(mapping))


def _unit_definitions(root: ET.Element, where: str) -> dict:
    """The ``ssd:Units`` of an ``.ssd``, by name."""
    units = {}
    for u in root.findall("ssd:Units/ssc:Unit", NS):
        name, base = u.get("name"), u.find("ssc:BaseUnit", NS)
        label = f"{where}: unit '{name}'"
        if not name or base is None:
            raise RecipeError(f"{label}: an ssc:Unit needs a name and an ssc:BaseUnit")
        try:
            exponents = tuple(int(base.get(b, "0")) for b in BASE_UNITS)
            factor, offset = float(base.get("factor", "1")), float(base.get("offset", "0"))
        except ValueError:
            raise RecipeError(f"{label}: ssc:BaseUnit: expected integer exponents and a number factor and offset "
                              f"but found {dict(base.attrib)}") from None
        if not (factor == factor and abs(factor) != float("inf") and factor != 0 and offset == offset
                and abs(offset) != float("inf")):
            raise RecipeError(f"{label}: ssc:BaseUnit: expected a finite non-zero factor and a finite offset but "
                              f"found factor={base.get('factor')!r} offset={base.get('offset')!r}")
        units[name] = UnitDefinition(name, exponents, factor, offset)
    return units


def _connector_units(system: ET.Element) -> dict:
    """The unit each component connector declares (``ssd:Connector/ssc:Real unit``), by (component, connector)."""
    units = {}
    for c in system.findall("ssd:Elements/ssd:Component", NS):
        for k in c.findall("ssd:Connectors/ssd:Connector", NS):
            real = k.find("ssc:Real", NS)
            if real is not None and real.get("unit"):
                units[(c.get("name"), k.get("name"))] = real.get("unit")
    return units


def pack_ssd(path: Path, where: str) -> bytes:
    """A bare ``.ssd`` file and every file it draws on as the bytes of one ``.ssp`` archive, for a
    worker that shares no file system with the sweep: ``SystemStructure.ssd``, every file reading it
    reads (its ``.ssv`` and ``.ssm`` files, as :mod:`cosim.reader` recorded them) and every
    component's FMU, each at its path relative to the ``.ssd``.  The archive's bytes depend on the
    files' alone (fixed member dates), so the same system gives the same archive.  A file outside
    the ``.ssd``'s folder is a one-line RecipeError (an archive cannot hold it at that path)."""
    with reader.recording() as ledger:
        spec = read_ssd(path, where, path.parent, str(path))
    folder = path.parent.resolve()
    files = [(Path(e.path), e.role) for e in ledger.entries.values()]
    files += [(Path(c.fmu).resolve(), "FMU") for c in spec.components if names_fmu_file(c.fmu)]   # not cosim:<plant>
    members = {}
    for file, role in files:
        try:
            member = file.relative_to(folder).as_posix()
        except ValueError:
            raise RecipeError(f"{where}: the {role} {file} is outside the folder of {path.name}; to ship the "
                              "system to a cluster keep its files beside the .ssd, or give an .ssp") from None
        members[member] = (file, role)
    members["SystemStructure.ssd"] = members.pop(path.resolve().relative_to(folder).as_posix())
    import io

    sink = io.BytesIO()
    with zipfile.ZipFile(sink, "w", zipfile.ZIP_DEFLATED) as z:
        for name in ["SystemStructure.ssd", *sorted(set(members) - {"SystemStructure.ssd"})]:
            file, role = members[name]
            z.writestr(zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0)),
                       reader.read(file, role, where=where, limit=2**31), compress_type=zipfile.ZIP_DEFLATED)
    return sink.getvalue()


# --- writing (tests and examples: a system as an .ssp another importer reads) ---------------------------


#: the SSP connector type (ssc:Real, ssc:Integer, ssc:Boolean) of an FMI variable type
_SSC_TYPE = {"Boolean": "Boolean", "Integer": "Integer", **{t: "Integer" for t in (
    "Int8", "Int16", "Int32", "Int64", "UInt8", "UInt16", "UInt32", "UInt64")}}


def write_ssp(path: Path, spec: SystemSpec, name: str = "system") -> Path:
    """Write ``spec`` as an SSP 1.0 archive: ``SystemStructure.ssd`` plus each component's FMU in
    ``resources/`` (a bundled component is built and its FMI 2.0 file copied in).  Connector kinds
    come from the connections (a connection's start is an output, its end an input), their types
    (ssc:Real, ssc:Integer, ssc:Boolean) from the FMU's variables; system inputs
    and outputs become system connectors named ``component_variable``.  The step and the master are
    not written (the SSP 1.0 schema FMPy validates against has no element for them): give them in the
    recipe."""
    ET.register_namespace("ssd", _SSD)
    ET.register_namespace("ssc", _SSC)
    ET.register_namespace("ssv", _SSV)
    q = lambda ns, tag: f"{{{ns}}}{tag}"   # noqa: E731
    root = ET.Element(q(_SSD, "SystemStructureDescription"), {"version": "1.0", "name": name})
    system = ET.SubElement(root, q(_SSD, "System"), {"name": name})
    if spec.unit_definitions:
        units = ET.SubElement(root, q(_SSD, "Units"))   # after ssd:System, as the schema orders them
        for u in spec.unit_definitions.values():
            e = ET.SubElement(units, q(_SSC, "Unit"), {"name": u.name})
            attrs = {b: str(x) for b, x in zip(BASE_UNITS, u.exponents) if x}
            if u.factor != 1.0:
                attrs["factor"] = repr(u.factor)
            if u.offset != 0.0:
                attrs["offset"] = repr(u.offset)
            ET.SubElement(e, q(_SSC, "BaseUnit"), attrs)
    connectors = ET.SubElement(system, q(_SSD, "Connectors"))
    for kind, names in (("input", spec.inputs), ("output", spec.outputs)):
        for n in names:
            c = ET.SubElement(connectors, q(_SSD, "Connector"), {"name": n.replace(".", "_"), "kind": kind})
            ET.SubElement(c, q(_SSC, "Real"))
    elements = ET.SubElement(system, q(_SSD, "Elements"))
    files = {}
    for comp in spec.components:
        fmu = Path(comp.fmu)
        if not fmu.is_file():
            from . import build as fmu_build

            fmu = fmu_build.build_fmu(comp.fmu, comp.fmi_version or 2).path
        member = f"resources/{comp.name}.fmu"
        files[member] = fmu
        e = ET.SubElement(elements, q(_SSD, "Component"), {"name": comp.name, "source": member,
                                                           "type": "application/x-fmu-sharedlibrary"})
        kinds = {}
        for (a, b) in spec.connections:
            if a[0] == comp.name:
                kinds.setdefault(a[1], "output")
            if b[0] == comp.name:
                kinds.setdefault(b[1], "input")
        for n in spec.inputs:
            if n.startswith(comp.name + "."):
                kinds.setdefault(n.split(".", 1)[1], "input")
        for n in spec.outputs:
            if n.startswith(comp.name + "."):
                kinds.setdefault(n.split(".", 1)[1], "output")
        if kinds:
            from .archive import read_description

            types = {v.name: v.type for v in read_description(fmu, comp.name).modelVariables}
            cs = ET.SubElement(e, q(_SSD, "Connectors"))
            for var, kind in kinds.items():
                c = ET.SubElement(cs, q(_SSD, "Connector"), {"name": var, "kind": kind})
                ssc_type = _SSC_TYPE.get(types.get(var), "Real")
                unit = spec.connector_units.get((comp.name, var)) if ssc_type == "Real" else None
                ET.SubElement(c, q(_SSC, ssc_type), {"unit": unit} if unit else {})
        if comp.parameters:
            binding = ET.SubElement(ET.SubElement(e, q(_SSD, "ParameterBindings")), q(_SSD, "ParameterBinding"))
            pset = ET.SubElement(ET.SubElement(binding, q(_SSD, "ParameterValues")), q(_SSV, "ParameterSet"),
                                 {"version": "1.0", "name": f"{comp.name}_parameters"})
            params = ET.SubElement(pset, q(_SSV, "Parameters"))
            for pname, value in comp.parameters.items():
                p = ET.SubElement(params, q(_SSV, "Parameter"), {"name": pname})
                if isinstance(value, bool):
                    ET.SubElement(p, q(_SSV, "Boolean"), {"value": str(value).lower()})
                elif isinstance(value, int):
                    ET.SubElement(p, q(_SSV, "Integer"), {"value": str(value)})
                else:
                    ET.SubElement(p, q(_SSV, "Real"), {"value": repr(float(value))})
    links = ET.SubElement(system, q(_SSD, "Connections"))
    for n in spec.inputs:
        comp, var = n.split(".", 1)
        ET.SubElement(links, q(_SSD, "Connection"), {"startConnector": n.replace(".", "_"), "endElement": comp,
                                                    "endConnector": var})
    for (a, b) in spec.connections:
        attrs = {"startElement": a[0], "startConnector": a[1], "endElement": b[0], "endConnector": b[1]}
        if (a, b) in spec.suppress_units:
            attrs["suppressUnitConversion"] = "true"
        link = ET.SubElement(links, q(_SSD, "Connection"), attrs)
        t = spec.transformations.get((a, b))
        if t is not None and t.kind == "linear":
            ET.SubElement(link, q(_SSC, "LinearTransformation"), {"factor": repr(t.factor), "offset": repr(t.offset)})
        elif t is not None:
            tag = "IntegerMappingTransformation" if t.kind == "integer" else "BooleanMappingTransformation"
            m = ET.SubElement(link, q(_SSC, tag))
            for x, y in t.mapping:
                ET.SubElement(m, q(_SSC, "MapEntry"), {"source": _lower(x), "target": _lower(y)})
    for n in spec.outputs:
        comp, var = n.split(".", 1)
        ET.SubElement(links, q(_SSD, "Connection"), {"startElement": comp, "startConnector": var,
                                                    "endConnector": n.replace(".", "_")})
    ET.indent(root)
    text = '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", text)
        for member, fmu in files.items():
            z.write(fmu, member)
    return path
