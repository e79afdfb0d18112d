"""A system of FMUs as one plant: :class:`SystemPlant` has the interface the trial loop uses of
:class:`cosim.plant.FmuPlant` (``run_trial``, the input/measured/controlled names, ``step``,
``set_parameters``, ``time_vector``, ``close``), over components that are each an ``FmuPlant``
(in this process) or an :class:`cosim.fmu.isolation.IsolatedPlant` (in a child process of its own).

Variables are named ``component.variable``.  The trial input's columns go to the system inputs
(free component inputs), or are **added onto connections** (``ilc_enters = "connection"``: the ILC
input names a connection's source output or destination input, and its column is added to the
value the connection carries).  The master algorithm is :mod:`cosim.fmu.master`'s.

A trial's ``outputs`` hold every output of every component, by ``component.variable``; an output
of a component with a slower step holds its last value between that component's steps.

A connection carries a Real, an integer (FMI 2 Integer, FMI 3 Int*/UInt*) or a Boolean to a
like-typed input, and from SSP converts units and applies its transformation on the way
(:meth:`SystemPlant._connection_conversion` says the rules).

How a trial is stepped (the same values every way):

- Gauss–Seidel without feedback between components and without Integer or Boolean connections:
  each component's whole trial in order, one native call each (isolated components too, in their child);
- otherwise, with every component in this process: the whole system in one C call
  (:mod:`cosim.fmu.system_native`);
- otherwise (an isolated component, an in-trial ``feedback``, an Integer or Boolean connection, a
  unit conversion or a transformation, ``native = False``, no compiler): the
  Python master, sample by sample (an isolated component over its socket, one round trip per sample
  for Gauss–Seidel, two for Jacobi).

Isolated components share ONE child process (:class:`cosim.fmu.isolation.SystemHost`) unless they
say ``isolate = "separate"`` (a process each, as a lone isolated component has).  When every
component is in that child, a trial without ``feedback`` is one request: the child steps it the
way above (:class:`HostedCore`, from the master tables this process built), and only the trial's
input and outputs cross the socket; with ``feedback``, or beside components in this process, the
hosted components are stepped over the one socket like separate ones.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..errors import PlantError, did_you_mean
from ..paths import names_fmu_file
from .loading import check_fmu_file
from .trial import Trial, TrialClock
from . import master as _master
from .component import LocalComponent, RemoteComponent
from .ssp import SystemSpec, split_name

_REAL = ("Real", "Float64")
#: the integer types a connection carries, with their ranges (FMI 2 Integer is a 32-bit int)
_INTEGER_RANGE = {"Integer": (-2**31, 2**31 - 1), "Int8": (-2**7, 2**7 - 1), "Int16": (-2**15, 2**15 - 1),
                  "Int32": (-2**31, 2**31 - 1), "Int64": (-2**63, 2**63 - 1), "UInt8": (0, 2**8 - 1),
                  "UInt16": (0, 2**16 - 1), "UInt32": (0, 2**32 - 1), "UInt64": (0, 2**64 - 1)}
#: a connection's value travels as a float64 in the master: integers up to this magnitude exactly
_EXACT_INTEGER = 2**53


def _kind(vtype: str) -> str | None:
    """What a connection of a variable of FMI type ``vtype`` carries: "Real", "integer", "Boolean", or None."""
    return "Real" if vtype in _REAL else "integer" if vtype in _INTEGER_RANGE else \
        "Boolean" if vtype == "Boolean" else None


class _Var:
    """What the loop's logger reads of a system variable: its unit."""

    def __init__(self, unit):
        self.unit = unit


class SystemPlant(TrialClock):
    """A system of FMUs that runs trials like one FMU.

    Parameters
    ----------
    spec : SystemSpec
        Components, connections, system inputs/outputs, step and master (cosim.fmu.ssp).
    inputs : sequence of str, optional
        The ``component.variable`` names the trial input's columns go to (the recipe's ilc_input);
        default: the system's inputs.
    measured, controlled : sequence of str, optional
        Component outputs, ``component.variable``; default: the system's outputs.
    parameters : mapping, optional
        ``component.parameter`` values, applied over the components' own.
    step : float, optional
        The system step h (default: the spec's, else the smallest component step).
    units : mapping, optional
        Expected units by ``component.variable`` (checked by each component).
    isolate : str
        The default of the components' own ``isolate`` (``auto``: FMUs cosim did not build run in a
        child process).
    timeout : float, optional
        Per isolated component, as ``[plant] timeout``.
    ilc_enters : str
        ``"connection"``: each ILC input names a connection endpoint and its column is added onto it.
    path : Path, optional
        The file that describes the system (provenance); default: the first component's FMU.
    """

    def __init__(self, spec: SystemSpec, *, inputs: Sequence[str] | None = None,
                 measured: Sequence[str] | None = None, controlled: Sequence[str] | None = None,
                 parameters: Mapping[str, object] | None = None, step: float | None = None,
                 units: Mapping[str, str] | None = None, isolate: str = "auto", timeout: float | None = None,
                 accept_step: bool = False, ilc_enters: str = "reference", label: str | None = None,
                 path: str | Path | None = None, sandbox=None):
        self.spec = spec
        self.label = label or f"system {spec.source}"
        self.master = spec.master
        self.ilc_enters = ilc_enters
        self.native = True
        self.components: dict = {}
        names = [c.name for c in spec.components]
        if len(set(names)) != len(names):
            twice = next(n for n in names if names.count(n) > 1)
            raise PlantError(f"{self.label}: two components are named '{twice}'")
        by_comp: dict[str, dict] = {c.name: {} for c in spec.components}
        for key, value in flat_parameters(parameters or {}).items():
            comp, var = self._split(key, "parameter")
            by_comp[comp][var] = value
        unit_by: dict[str, dict] = {c.name: {} for c in spec.components}
        for key, value in (units or {}).items():
            comp, var = self._split(key, "units")
            unit_by[comp][var] = value
        try:
            self._open(spec, step, by_comp, unit_by, isolate, timeout, accept_step, sandbox)
            self._wire(spec, inputs, measured, controlled)
            self._wire_host()
        except BaseException:
            self.close()
            raise
        first = self.components[spec.components[0].name]
        self.path = Path(path) if path is not None else Path(first.path)
        self.fmi_version = first.fmi_version
        self.start_time = 0.0
        self._times: dict = {}

    # -- building ------------------------------------------------------------------------------

    def _split(self, name: str, what: str) -> tuple[str, str]:
        try:
            comp, var = split_name(name, f"{self.label}: {what} '{name}'")
        except Exception as exc:
            raise PlantError(str(exc)) from None
        known = [c.name for c in self.spec.components]
        if comp not in known:
            raise PlantError(f"{self.label}: {what} '{name}': no component '{comp}'{did_you_mean(comp, known)}; "
                             f"components are: {', '.join(known)}")
        return comp, var

    def _open(self, spec: SystemSpec, step, by_comp, unit_by, isolate, timeout, accept_step, sandbox=None) -> None:
        from . import build as fmu_build
        from .archive import read_description
        from .opening import open_plant

        h = step if step is not None else spec.step
        shared = hosted_components(spec, isolate)
        hosted: dict[str, dict] = {}      # FmuPlant arguments of the components that share one child
        mds = {}
        for c in spec.components:
            own = c.step if c.step is not None else h
            mode = c.isolate if c.isolate != "auto" else isolate
            label = f"component '{c.name}'"
            try:
                bundled = not names_fmu_file(c.fmu)
                if bundled:
                    fmu_build.check_plant_name(c.fmu)
                    file = fmu_build.build_fmu(c.fmu, c.fmi_version or 2).path
                else:
                    if c.fmi_version is not None:
                        raise PlantError(f"{c.fmu}: fmi_version is only for bundled plants; a .fmu file has its own")
                    file = check_fmu_file(c.fmu)
                md = read_description(file, c.name)
                if mode == "always" or (mode == "auto" and not bundled):
                    _refuse_typed_in_child(spec, c.name, md, self.label)   # before a child is started for it
                real_in = [v.name for v in md.modelVariables if v.causality == "input" and v.type in _REAL
                           and not getattr(v, "dimensions", None)]
                real_out = [v.name for v in md.modelVariables if v.causality == "output" and v.type in _REAL
                            and not getattr(v, "dimensions", None)]
                if c.name in shared:
                    hosted[c.name] = _hosted_arguments(c, file, real_in, real_out, {**c.parameters, **by_comp[c.name]},
                                                       own, unit_by[c.name] or None, accept_step)
                    plant = None
                else:
                    plant = open_plant(c.fmu, fmi_version=c.fmi_version, inputs=real_in or None,
                                       measured=real_out or None, controlled=real_out or None,
                                       parameters={**c.parameters, **by_comp[c.name]}, step=own,
                                       units=unit_by[c.name] or None,
                                       isolate="always" if mode == "separate" else mode, timeout=timeout,
                                       accept_step=accept_step, sandbox=sandbox)
            except PlantError as exc:
                raise type(exc)(f"{self.label}: {label}: {exc}") from None
            mds[c.name] = md
            self.components[c.name] = plant     # a hosted one's place kept, in the system's order
            if plant is not None:
                plant._system_md = md
        self._host = None
        if hosted:
            from .isolation import SystemHost

            try:
                self._host = SystemHost(hosted, timeout=timeout, sandbox=sandbox)
            except PlantError as exc:
                raise type(exc)(f"{self.label}: {exc}") from None
            for name, plant in self._host.components.items():
                plant._system_md = mds[name]
                self.components[name] = plant
        steps = {name: p.step for name, p in self.components.items()}
        self.step = float(h) if h is not None else min(steps.values())
        self._factor = {}
        for name, s in steps.items():
            ratio = s / self.step
            if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
                raise PlantError(f"{self.label}: component '{name}' steps at {s:g} s, which is not an integer "
                                 f"multiple of the system step {self.step:g} s (expected m x {self.step:g} s with m = 1, "
                                 f"2, ...: the nearest are {self.step * max(1, math.floor(ratio)):g} s and "
                                 f"{self.step * max(2, math.ceil(ratio)):g} s)")
            self._factor[name] = int(round(ratio))

    def _variable(self, name: str, what: str, causality: str):
        comp, var = self._split(name, what)
        plant = self.components[comp]
        v = plant.variables.get(var)
        if v is None:
            pool = [n for n, x in plant.variables.items() if x.causality == causality]
            raise PlantError(f"{self.label}: {what} '{name}': component '{comp}' has no variable '{var}'"
                             f"{did_you_mean(var, pool)}; its {causality}s are: {', '.join(pool) or '(none)'}")
        if v.causality != causality:
            raise PlantError(f"{self.label}: {what} '{name}': expected an {causality} but '{var}' of component "
                             f"'{comp}' has causality {v.causality}")
        return comp, var, v

    def _typed_ports(self, spec: SystemSpec) -> dict:
        """The Integer and Boolean variables connections name, per component: ``{"in": [...], "out":
        [...]}`` of :class:`cosim.fmu.variables.Var` (the master sets and reads them besides the Real ones)."""
        ports = {c.name: {"in": [], "out": []} for c in spec.components}
        for (a, b) in spec.connections:
            for (comp, var), side in ((a, "out"), (b, "in")):
                v = self.components[comp].variables.get(var) if comp in self.components else None
                if v is not None and _kind(v.type) in ("integer", "Boolean") and \
                        v.name not in [x.name for x in ports[comp][side]]:
                    ports[comp][side].append(v)
        return ports

    def _wire(self, spec: SystemSpec, inputs, measured, controlled) -> None:
        names = [c.name for c in spec.components]
        index = {n: i for i, n in enumerate(names)}
        members = []
        self._typed = typed = self._typed_ports(spec)
        self._conversions = {}
        for n in names:
            p = self.components[n]
            md = p._system_md
            deps = {}
            for o in md.outputs:
                if o.dependencies is None:
                    deps[o.variable.name] = set(p.input_names)
                else:
                    deps[o.variable.name] = {d.name for d in o.dependencies}
            for o in p.recorded_names:
                deps.setdefault(o, set(p.input_names))
            comp_spec = spec.components[index[n]]
            for o in comp_spec.no_feedthrough:   # the user's statement over the modelDescription's
                if o not in deps:
                    raise PlantError(f"{self.label}: component '{n}' no_feedthrough: '{o}' is not one of its Real "
                                     f"outputs{did_you_mean(o, list(deps))}; they are: {', '.join(deps)}")
                deps[o] = set()
            members.append(_master.Member(name=n, factor=self._factor[n],
                                          inputs=list(p.input_names) + [v.name for v in typed[n]["in"]],
                                          outputs=list(p.recorded_names) + [v.name for v in typed[n]["out"]],
                                          depends=deps))
        for m in members:
            p = self.components[m.name]
            for inp in m.inputs:
                v = p.variables[inp]
                if _kind(v.type) == "Boolean":
                    start = 1.0 if str(v.start).lower() in ("true", "1") else 0.0
                else:
                    start = float(v.start) if getattr(v, "start", None) not in (None, "") else self._start(p, inp)
                m.routes.append(("const", start))
                m.added.append([])
        sources: dict[tuple, list] = {}
        for (a, b) in spec.connections:
            text = f"connection {a[0]}.{a[1]} -> {b[0]}.{b[1]}"
            ca, va, xa = self._variable(f"{a[0]}.{a[1]}", text + ": source", "output")
            cb, vb, xb = self._variable(f"{b[0]}.{b[1]}", text + ": destination", "input")
            conversion = self._connection_conversion(spec, (a, b), text, xa, xb)
            mb = members[index[cb]]
            j = mb.inputs.index(vb)
            if mb.routes[j][0] == "out":
                prev = members[mb.routes[j][1]]
                raise PlantError(f"{self.label}: {text}: {cb}.{vb} is already driven by "
                                 f"{prev.name}.{prev.outputs[mb.routes[j][2]]}")
            ma = members[index[ca]]
            mb.routes[j] = ("out", index[ca], ma.outputs.index(va))
            if conversion is not None:
                self._conversions[(index[cb], j)] = conversion
            sources.setdefault((ca, va), []).append((index[cb], j))
        chosen = list(inputs) if inputs is not None else list(spec.inputs)
        if not chosen:
            raise PlantError(f"{self.label}: no ILC input: name one as [plant] ilc_input = [\"component.input\"] (the "
                             "system declares no inputs)")
        for col, name in enumerate(chosen):
            if self.ilc_enters == "connection":
                comp, var = self._split(name, "ilc_input")
                targets = sources.get((comp, var))
                if targets is None:
                    cm = members[index[comp]]
                    if var in cm.inputs and cm.routes[cm.inputs.index(var)][0] == "out":
                        targets = [(index[comp], cm.inputs.index(var))]
                if not targets:
                    ends = [f"{a[0]}.{a[1]}" for a, _ in spec.connections] + \
                           [f"{b[0]}.{b[1]}" for _, b in spec.connections]
                    raise PlantError(f"{self.label}: ilc_input '{name}': with ilc_enters = \"connection\" it must name "
                                     f"a connection's source or destination{did_you_mean(name, ends)}; connection "
                                     f"ends are: {', '.join(ends) or '(no connections)'}")
                for c, j in targets:
                    if _kind(self.components[members[c].name].variables[members[c].inputs[j]].type) != "Real":
                        raise PlantError(f"{self.label}: ilc_input '{name}': the connection it names carries "
                                         f"{_a(self.components[members[c].name].variables[members[c].inputs[j]].type)}"
                                         "; an ILC input must take real values (expected a Real connection)")
                    members[c].added[j].append(col)
            else:
                comp, var, _ = self._variable(name, "ilc_input", "input")
                m = members[index[comp]]
                j = m.inputs.index(var)
                if m.routes[j][0] == "out":
                    src = members[m.routes[j][1]]
                    raise PlantError(f"{self.label}: ilc_input '{name}' is driven by the connection "
                                     f"{src.name}.{src.outputs[m.routes[j][2]]} -> {name}; to add the ILC signal onto "
                                     "it set [plant] ilc_enters = \"connection\"")
                if m.routes[j][0] == "ilc":
                    raise PlantError(f"{self.label}: ilc_input '{name}' is named twice")
                m.routes[j] = ("ilc", col)
        self.input_names = chosen
        self.reference_names = []
        if self.ilc_enters == "connection":   # the system's inputs take the reference r (cosim.loop feeds it)
            for i, name in enumerate(spec.inputs):
                comp, var, _ = self._variable(name, "system input", "input")
                m = members[index[comp]]
                j = m.inputs.index(var)
                if m.routes[j][0] == "out":
                    raise PlantError(f"{self.label}: system input '{name}' is also driven by a connection")
                m.routes[j] = ("ref", i)
                self.reference_names.append(name)
        self.reference = None
        outs = [f"{m.name}.{o}" for m in members for o in m.outputs]
        for what, given in (("measured", measured), ("controlled", controlled)):
            picked = list(given) if given is not None else list(spec.outputs)
            if not picked:
                raise PlantError(f"{self.label}: no {what} output: name them as [plant] {what} = "
                                 "[\"component.output\"] (the system declares no outputs)")
            for name in picked:
                self._variable(name, what, "output")
                if name not in outs:
                    raise PlantError(f"{self.label}: {what} '{name}' is not a Real output{did_you_mean(name, outs)}")
            setattr(self, f"{what}_names", picked)
        self.recorded_names = outs
        self.members = members
        self._schedule = _master.schedule(members, self.label)   # also the algebraic-loop check, for Jacobi too
        self._order = _master.component_order(members)
        self.variables = {f"{m.name}.{v}": _Var(x.unit) for m in members
                          for v, x in self.components[m.name].variables.items()}
        self.parameters = {f"{n}.{k}": v for n, p in self.components.items() for k, v in p.parameters.items()}
        self.units = {f"{n}.{k}": v for n, p in self.components.items() for k, v in getattr(p, "units", {}).items()}
        self.step_warnings = [w for p in self.components.values() for w in getattr(p, "step_warnings", [])]

    def _connection_conversion(self, spec: SystemSpec, link, text: str, xa, xb):
        """What the connection ``link`` does to its value, checked: None (passes unchanged) or a
        function of the source value (numbers or numpy arrays).  Like types only: SSP 1.0 defines no
        conversion between a Real and an Integer or Boolean connector and libcosim refuses one.  An
        integer goes to an integer type whose range holds the source's.  A Real connection between
        different units converts through the SSP unit definitions (the .ssd's ssd:Units, else the
        FMUs' own UnitDefinitions), unless suppressUnitConversion; then its LinearTransformation
        applies (target = factor * converted + offset, SSP 1.0's order); a mapping transformation maps
        the values its table lists and passes the others unchanged."""
        (ca, va), (cb, vb) = link
        ka, kb = _kind(xa.type), _kind(xb.type)
        head = f"{self.label}: {text}"
        if ka is None or kb is None:
            odd = xa if ka is None else xb
            raise PlantError(f"{head}: {odd.name} of component '{ca if ka is None else cb}' is {_a(odd.type)}; cosim "
                             "connects Real, integer (FMI 2 Integer, FMI 3 Int*/UInt*) and Boolean variables")
        if ka != kb:
            raise PlantError(f"{head}: incompatible types: {ca}.{va} is {_a(xa.type)} but {cb}.{vb} is {_a(xb.type)}; "
                             "SSP 1.0 defines no conversion between them and libcosim refuses such a connection, so "
                             "cosim connects like types only (Real -> Real, integer -> integer, Boolean -> Boolean)")
        if ka != "Real":
            from .isolation import IsolatedPlant

            for comp in (ca, cb):
                if isinstance(self.components[comp], IsolatedPlant):
                    raise PlantError(f"{head}: component '{comp}' runs in a child process of its own, which carries "
                                     f"Real values only; {_a(xa.type)} connection needs it in this process (set its "
                                     "isolate = \"never\")")
            for comp in (ca, cb):
                if getattr(self.components[comp], "model_exchange", False):
                    raise PlantError(f"{head}: component '{comp}' is a model-exchange FMU; cosim carries Integer and "
                                     "Boolean connections between co-simulation components only")
        if ka == "integer":
            lo, hi = _INTEGER_RANGE[xa.type]
            dlo, dhi = _INTEGER_RANGE[xb.type]
            if lo < dlo or hi > dhi:
                raise PlantError(f"{head}: {ca}.{va} is {_a(xa.type)} but {cb}.{vb} is {_a(xb.type)}, whose range "
                                 f"[{dlo}, {dhi}] does not hold every {xa.type} (expected a destination type at least "
                                 "as wide as the source's)")
        steps = []
        if ka == "Real":
            unit_a = spec.connector_units.get((ca, va)) or xa.unit
            unit_b = spec.connector_units.get((cb, vb)) or xb.unit
            if unit_a and unit_b and unit_a != unit_b and link not in spec.suppress_units:
                if not spec.converts_units:
                    raise PlantError(f"{head}: incompatible units: {ca}.{va} is in '{unit_a}' but {cb}.{vb} expects "
                                     f"'{unit_b}' (cosim never rescales silently; an .ssp converts between the units "
                                     "its ssd:Units define)")
                steps.append(self._unit_conversion(spec, link, head, unit_a, unit_b))
        t = spec.transformations.get(link)
        if t is not None:
            wanted = {"linear": "Real", "integer": "integer", "boolean": "Boolean"}[t.kind]
            if wanted != ka:
                raise PlantError(f"{head}: a {t.text().split(' ')[0]} transformation applies to {wanted} connections "
                                 f"but this one carries {_a(xa.type)} (SSP 1.0: LinearTransformation for Real, "
                                 "IntegerMappingTransformation for integers, BooleanMappingTransformation for "
                                 "Booleans)")
            if t.kind == "linear":
                if not (t.factor == 1.0 and t.offset == 0.0):
                    factor, offset = t.factor, t.offset
                    steps.append(lambda v: factor * v + offset)
            else:
                table = {float(a): float(b) for a, b in t.mapping}
                if ka == "integer":
                    lo, hi = _INTEGER_RANGE[xb.type]
                    bad = [b for b in table.values() if not lo <= b <= hi]
                    if bad:
                        raise PlantError(f"{head}: its IntegerMappingTransformation maps to {int(bad[0])}, outside the "
                                         f"range [{lo}, {hi}] of {cb}.{vb} ({xb.type})")
                steps.append(lambda v: _mapped(table, v))
        if not steps:
            return None
        if len(steps) == 1:
            return steps[0]
        first, second = steps
        return lambda v: second(first(v))

    def _unit_conversion(self, spec: SystemSpec, link, head: str, unit_a: str, unit_b: str):
        """The conversion of a value in ``unit_a`` to ``unit_b`` (same SI dimension), or a PlantError."""
        (ca, va), (cb, vb) = link
        got = []
        for comp, unit in ((ca, unit_a), (cb, unit_b)):
            d = spec.unit_definitions.get(unit) or _fmu_unit(self.components[comp], unit)
            if d is None:
                raise PlantError(f"{head}: incompatible units: {ca}.{va} is in '{unit_a}' but {cb}.{vb} expects "
                                 f"'{unit_b}', and no unit definition says what '{unit}' is (expected an ssc:Unit of "
                                 "that name in the .ssd's ssd:Units, or in the FMU's UnitDefinitions; cosim never "
                                 "rescales without one)")
            got.append(d)
        da, db = got
        if da.exponents != db.exponents:
            raise PlantError(f"{head}: incompatible units: {ca}.{va} is in '{unit_a}' ({da.dimension()}) but {cb}.{vb} "
                             f"expects '{unit_b}' ({db.dimension()}): different dimensions, no conversion exists")
        if (da.factor, da.offset) == (db.factor, db.offset):
            return lambda v: v
        fa, oa, fb, ob = da.factor, da.offset, db.factor, db.offset
        return lambda v: (fa * v + oa - ob) / fb

    def _input_value(self, c: int, m, j: int, values, rows) -> float:
        """Input ``j`` of member ``c``, as :func:`cosim.fmu.master.input_value`, through its connection's conversion."""
        conversion = self._conversions.get((c, j))
        if conversion is None:
            return _master.input_value(m, j, values, rows)
        route = m.routes[j]
        v = conversion(values[route[1]][route[2]])
        for col in m.added[j]:
            v = v + rows[0][col]
        return float(v)

    @staticmethod
    def _start(plant, name) -> float:
        md = plant._system_md
        for v in md.modelVariables:
            if v.name == name and v.start not in (None, ""):
                try:
                    return float(v.start)
                except (TypeError, ValueError):
                    return 0.0
        return 0.0

    # -- what the loop uses --------------------------------------------------------------------

    def use_reference(self, r) -> None:
        """With ``ilc_enters = "connection"``: the reference ``r`` (shape (N, channels)) the system's
        inputs take in the following trials, one channel per system input (the trial input is then
        the ILC signal alone, added onto its connections).  Without system inputs, or in the other
        modes (where the trial input carries r), nothing is stored."""
        if not self.reference_names:
            return
        r = np.asarray(r, dtype=float)
        r = r[:, None] if r.ndim == 1 else r
        if r.shape[1] != len(self.reference_names):
            raise PlantError(f"{self.label}: the reference has {r.shape[1]} channel(s) but the system has "
                             f"{len(self.reference_names)} input(s) to take it ({', '.join(self.reference_names)})")
        self.reference = r

    def _reference_for(self, n: int) -> np.ndarray:
        r = self.reference
        if r is None:
            return np.zeros((n, len(self.reference_names)))
        if len(r) < n:
            raise PlantError(f"{self.label}: the trial has {n} samples but the reference the system inputs take has "
                             f"{len(r)}")
        return r[:n]

    def set_parameters(self, values: Mapping[str, object]) -> None:
        """Set ``component.parameter`` values; they take effect from the next trial on."""
        grouped: dict[str, dict] = {}
        for key, value in flat_parameters(values).items():
            comp, var = self._split(key, "parameter")
            grouped.setdefault(comp, {})[var] = value
        for comp, vals in grouped.items():
            self.components[comp].set_parameters(vals)
            self.parameters.update({f"{comp}.{k}": v for k, v in self.components[comp].parameters.items()})

    def _as_input(self, u) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if u.ndim == 1:
            u = u[:, None]
        if u.ndim != 2 or u.shape[1] != self.n_inputs or u.shape[0] < 1:
            raise PlantError(f"{self.label}: trial input has shape {u.shape} but the system has {self.n_inputs} "
                             f"input(s) ({', '.join(self.input_names)}): expected (N, {self.n_inputs}) with N >= 1")
        return u

    def run_trial(self, u, t0: float | None = None, feedback=None):
        """One trial of the whole system from the input array ``u`` (shape (N,) or (N, n_inputs)).

        ``feedback`` as for :meth:`cosim.plant.FmuPlant.run_trial` (the system is then stepped sample
        by sample).  Gauss–Seidel on a system without feedback between components runs each
        component's whole trial in one call, in topological order; otherwise sample by sample."""
        u = self._as_input(u).copy()
        t0 = self.start_time if t0 is None else float(t0)
        # the hosted child rebuilds the master from the members' tables, which hold no typed connection
        # and no conversion: such a system is stepped here, its hosted components over the socket
        if feedback is None and self._whole_host is not None and not self._typed_count() \
                and not getattr(self, "_conversions", None):
            out = self._host_trial(u, t0)
        elif feedback is None and self.master == "gauss-seidel" and self._order is not None \
                and getattr(self, "blockwise", True) and not self._typed_count():
            out = self._run_blocks(u, t0)
        elif feedback is None and self.native and self._native() is not None:
            out = self._native().run(u, self._reference_for(len(u)), t0, self.master == "jacobi")
        else:
            out = self._run_samples(u, t0, feedback)
        key = (len(u), t0)
        time = self._times.get(key)
        if time is None:
            time = self.time_vector(len(u), t0)
            time.flags.writeable = False
            self._times = {key: time}
        col = {name: i for i, name in enumerate(self.recorded_names)}
        return Trial(time=time, inputs=u, measured=out[:, [col[n] for n in self.measured_names]],
                     controlled=out[:, [col[n] for n in self.controlled_names]],
                     outputs={name: out[:, i] for name, i in col.items()})

    # -- a hosted system (every component in one isolated child) ---------------------------------

    def _wire_host(self) -> None:
        """With every component hosted in one child, give the child the master's tables: a trial is then
        one request (:meth:`_host_trial`); otherwise the hosted components are stepped over the socket."""
        host = self._host
        self._whole_host = None
        if host is not None and all(name in host.components for name in self.components):
            host.wire_system(member_tables(self.members), self.step)
            self._whole_host = host

    def _host_trial(self, u: np.ndarray, t0: float) -> np.ndarray:
        """One trial of the hosted system, stepped in its child as :meth:`run_trial` steps it here."""
        return self._whole_host.run_system(u, self._reference_for(len(u)), t0, {
            "master": self.master, "blockwise": bool(getattr(self, "blockwise", True)), "native": bool(self.native)})

    # -- the two ways of stepping -----------------------------------------------------------------

    def _columns(self):
        at, spans = 0, []
        for m in self.members:
            spans.append(slice(at, at + len(m.outputs)))
            at += len(m.outputs)
        return spans, at

    def _run_blocks(self, u: np.ndarray, t0: float) -> np.ndarray:
        """Gauss–Seidel without feedback between components: each component's whole trial, in order."""
        n = len(u)
        spans, width = self._columns()
        out = np.empty((n, width))
        ref = self._reference_for(n)
        for c in self._order:
            m = self.members[c]
            at = slice(0, n, m.factor)              # the component's samples (a view, not a copy)
            uc = np.empty((len(range(0, n, m.factor)), len(m.inputs)))
            for j, route in enumerate(m.routes):
                if route[0] == "out":
                    uc[:, j] = out[at, spans[route[1]].start + route[2]]
                    if (c, j) in self._conversions:
                        uc[:, j] = self._conversions[(c, j)](uc[:, j])
                elif route[0] == "ilc":
                    uc[:, j] = u[at, route[1]]
                elif route[0] == "ref":
                    uc[:, j] = ref[at, route[1]]
                else:
                    uc[:, j] = route[1]
                for col in m.added[j]:
                    uc[:, j] += u[at, col]
            trial = self.components[m.name].run_trial(uc, t0=t0)
            block = out[:, spans[c]]
            for i, o in enumerate(m.outputs):
                block[:, i] = np.repeat(trial.outputs[o], m.factor)[:n] if m.factor > 1 else trial.outputs[o]
        return out

    def _typed_count(self) -> int:
        """How many Integer and Boolean variables the connections carry."""
        return sum(len(p["in"]) + len(p["out"]) for p in getattr(self, "_typed", {}).values())

    def _why_python(self) -> str:
        """The first connection the native loop cannot carry, as the run's note names it."""
        for (a, b) in self.spec.connections:
            xa = self.components[a[0]].variables[a[1]]
            if _kind(xa.type) != "Real":
                return f"connection {a[0]}.{a[1]} -> {b[0]}.{b[1]} carries {_a(xa.type)}"
        names = [m.name for m in self.members]
        for (a, b) in self.spec.connections:
            c = names.index(b[0])
            if (c, self.members[c].inputs.index(b[1])) in self._conversions:
                return f"connection {a[0]}.{a[1]} -> {b[0]}.{b[1]} converts its value"
        return "a connection converts its value"

    def _native(self):
        """The whole-trial C loop of this system (cosim.fmu.system_native), or None: the Python master.
        The C loop carries unconverted Real connections only: a system with an Integer or Boolean
        connection, a unit conversion or a transformation is stepped by the Python master."""
        if self._typed_count() or getattr(self, "_conversions", None):
            if not getattr(self, "_said_python", False):   # once per system: why it is not at native speed
                import warnings

                self._said_python = True
                warnings.warn(f"cosim: {self.label}: stepped sample by sample by the Python master: "
                              f"{self._why_python()}, and the native loop carries plain Real connections only",
                              stacklevel=3)
            return None
        if not hasattr(self, "_native_system"):
            from .system_native import NativeSystem

            self._native_system = NativeSystem.make(self)
        return self._native_system

    def _sessions(self) -> list:
        from .isolation import IsolatedPlant

        got = getattr(self, "_session_list", None)
        if got is None:
            got = self._session_list = [RemoteComponent(p) if isinstance(p, IsolatedPlant) else LocalComponent(p)
                                        for p in (self.components[m.name] for m in self.members)]
            typed = getattr(self, "_typed", {})
            got = [_TypedSession(s, self.components[m.name], typed[m.name])
                   if m.name in typed and (typed[m.name]["in"] or typed[m.name]["out"]) else s
                   for s, m in zip(got, self.members)]
            self._session_list = got
        return got

    def _run_samples(self, u: np.ndarray, t0: float, feedback=None) -> np.ndarray:
        """Sample by sample: the Gauss–Seidel schedule (every sample, or sample 0 of Jacobi) or Jacobi."""
        n_samples, h = len(u), self.step
        members, sessions, steps = self.members, self._sessions(), self._schedule
        spans, width = self._columns()
        out = np.empty((n_samples, width))
        values = [np.zeros(len(m.outputs)) for m in members]
        jacobi = self.master == "jacobi"
        measured = [self.recorded_names.index(x) for x in self.measured_names] if feedback is not None else None
        last_set = {}
        for k, (kind, c, _) in enumerate(steps):
            if kind == "set":
                last_set[c] = k
        for s in sessions:
            s.begin(t0)
        for c, s in enumerate(sessions):
            if c not in last_set:
                s.exit_init()
        ref = self._reference_for(n_samples)
        for n in range(n_samples):
            if feedback is not None:
                u[n] = feedback.input(n)
            row = (u[n], ref[n])
            active = [n % m.factor == 0 for m in members]
            if n == 0 or not jacobi:
                for k, (kind, c, idx) in enumerate(steps):
                    if not active[c]:
                        continue
                    m = members[c]
                    if kind == "set":
                        sessions[c].set(tuple(idx), [self._input_value(c, m, j, values, row) for j in idx])
                        if n == 0 and last_set[c] == k:
                            sessions[c].exit_init()
                    else:
                        values[c][idx] = sessions[c].get(tuple(idx))
            else:
                for c, m in enumerate(members):          # the exchange: every value as it was at t_n
                    if active[c]:
                        values[c] = sessions[c].get(tuple(range(len(m.outputs))))
                frozen = [v.copy() for v in values]
                for c, m in enumerate(members):
                    if active[c] and m.inputs:
                        sessions[c].set(tuple(range(len(m.inputs))),
                                        [self._input_value(c, m, j, frozen, row) for j in range(len(m.inputs))])
                for c, m in enumerate(members):          # the record: outputs after sample n's inputs
                    if active[c]:
                        values[c] = sessions[c].get(tuple(range(len(m.outputs))))
            for c in range(len(members)):
                out[n, spans[c]] = values[c]
            if feedback is not None:
                feedback.observe(n, out[n, measured])
            for c, m in enumerate(members):
                if active[c] and n + m.factor <= n_samples - 1:
                    sessions[c].step(t0 + n * h, m.factor * h)
        for s in sessions:
            s.flush()
        return out

    # -- life cycle ----------------------------------------------------------------------------

    def close(self) -> None:
        for plant in [*getattr(self, "components", {}).values(), getattr(self, "_host", None)]:
            try:
                if plant is not None:
                    plant.close()
            except Exception:
                pass

    def __enter__(self) -> SystemPlant:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _refuse_typed_in_child(spec: SystemSpec, comp: str, md, label: str) -> None:
    """A PlantError if a connection to or from component ``comp``, which is to run in a child process,
    carries an Integer or Boolean of its."""
    types = {v.name: v.type for v in md.modelVariables}
    for a, b in spec.connections:
        for end in (a, b):
            if end[0] == comp and _kind(types.get(end[1], "")) in ("integer", "Boolean"):
                raise PlantError(f"{label}: connection {a[0]}.{a[1]} -> {b[0]}.{b[1]}: component '{comp}' runs in a "
                                 f"child process of its own, which carries Real values only; {_a(types[end[1]])} "
                                 "connection needs it in this process (set its isolate = \"never\")")


def _mapped(table: dict, v):
    """A mapping transformation's value of ``v`` (a number or an array): the table's, else ``v``."""
    if isinstance(v, np.ndarray):
        return np.array([table.get(float(x), x) for x in v], dtype=float)
    return table.get(float(v), v)


def _fmu_unit(plant, name: str):
    """The FMU's own definition of unit ``name`` (its UnitDefinitions) as an SSP unit definition, or None."""
    from .ssp import BASE_UNITS, UnitDefinition

    for u in getattr(plant._system_md, "unitDefinitions", None) or []:
        if u.name == name and u.baseUnit is not None:
            b = u.baseUnit
            return UnitDefinition(name, tuple(int(getattr(b, k, 0) or 0) for k in BASE_UNITS),
                                  float(getattr(b, "factor", 1.0) or 1.0), float(getattr(b, "offset", 0.0) or 0.0))
    return None


class _TypedSession:
    """A component's sample-by-sample calls with its Integer and Boolean connection variables too: the
    member's inputs and outputs past the Real ones (the plant's) are these, set and read by their
    own FMI calls; their values travel as float64 (an integer exactly up to 2**53, beyond which the
    run stops rather than round it)."""

    def __init__(self, session, plant, ports: dict):
        self.session, self.plant = session, plant
        self.n_in, self.n_out = len(plant.input_names), len(plant.recorded_names)
        self.ins, self.outs = ports["in"], ports["out"]
        fmu = plant._fmi.fmu
        three = plant.fmi_version == 3

        def calls(v):
            vtype = v.type
            if vtype == "Boolean":
                return fmu.getBoolean, fmu.setBoolean
            if not three:
                return fmu.getInteger, fmu.setInteger
            return getattr(fmu, f"get{vtype}"), getattr(fmu, f"set{vtype}")

        self._in_calls = [calls(v) for v in self.ins]
        self._out_calls = [calls(v) for v in self.outs]

    def _guard(self, fn, *args):
        try:
            return fn(*args)
        except PlantError:
            raise
        except Exception as exc:
            raise self.plant._fault(exc, self.session._t) from None

    def begin(self, t0):
        self.session.begin(t0)

    def exit_init(self):
        self.session.exit_init()

    def step(self, t, h):
        self.session.step(t, h)

    def flush(self):
        return self.session.flush()

    def set(self, idx, values) -> None:
        real = [(j, v) for j, v in zip(idx, values) if j < self.n_in]
        if real:
            self.session.set(tuple(j for j, _ in real), [v for _, v in real])
        for j, v in zip(idx, values):
            if j >= self.n_in:
                var = self.ins[j - self.n_in]
                value = bool(v) if var.type == "Boolean" else int(v)
                if var.type != "Boolean" and not (_INTEGER_RANGE[var.type][0] <= value <= _INTEGER_RANGE[var.type][1]):
                    raise PlantError(f"{self.plant.label}: input {var.name} ({var.type}) was sent {value}, outside its "
                                     "range")
                self._guard(self._in_calls[j - self.n_in][1], [var.vr], [value])

    def get(self, idx) -> np.ndarray:
        real = [i for i in idx if i < self.n_out]
        got = dict(zip(real, self.session.get(tuple(real)))) if real else {}
        for i in idx:
            if i >= self.n_out:
                var = self.outs[i - self.n_out]
                value = self._guard(self._out_calls[i - self.n_out][0], [var.vr])[0]
                if abs(int(value)) > _EXACT_INTEGER:
                    raise PlantError(f"{self.plant.label}: output {var.name} ({var.type}) is {int(value)}, beyond "
                                     f"2**53: a connection carries integers up to that magnitude exactly")
                got[i] = float(value)
        return np.array([got[i] for i in idx], dtype=float)


def flat_parameters(values: Mapping[str, object]) -> dict:
    """A system's parameters by ``component.parameter``: a table per component (``{mech = {J_m =
    0.05}}``, what TOML makes of ``mech.J_m = 0.05`` and a sweep of ``plant.parameters.mech.J_m``)
    is the same as its flat keys (``{"mech.J_m" = 0.05}``)."""
    out = {}
    for key, value in values.items():
        if isinstance(value, Mapping):
            out.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            out[key] = value
    return out


def _a(vtype: str) -> str:
    return f"an {vtype}" if vtype[0] in "AEIOU" else f"a {vtype}"


def check_plant_section(plant, where: str) -> None:
    """The [plant] keys of a system: exactly one of fmu and system; ilc_enters = "connection" only with
    a system; keys of one FMU (fmi_version) not with one."""
    from ..errors import RecipeError

    if plant.system is None and not plant.fmu:
        raise RecipeError(f"{where}: missing key 'fmu' (a bundled plant name or a .fmu path) or 'system' (a .ssp/.ssd "
                          "file or a [plant.system] table)")
    if plant.system is not None and plant.fmu:
        raise RecipeError(f"{where}: expected one of 'fmu' and 'system' but found both")
    if plant.system is None and plant.ilc_enters == "connection":
        raise RecipeError(f"{where} ilc_enters: 'connection' adds the ILC signal onto a connection of a system of "
                          "FMUs: expected [plant] system, or ilc_enters = 'reference' or 'input' for one FMU")
    if plant.system is None and plant.isolate == "separate":
        raise RecipeError(f"{where} isolate: 'separate' gives each isolated component of a system a process of its "
                          "own; one FMU always has its own: expected 'auto', 'always' or 'never'")
    if plant.system is not None and plant.fmi_version is not None:
        raise RecipeError(f"{where} fmi_version: give it per component ([plant.system.components.<name>] fmi_version)")


def system_spec(recipe) -> SystemSpec:
    """The recipe's system, read from its [plant] system file or inline table."""
    from .ssp import read_system_file, system_from_table

    where = f"{recipe.path}: [plant] system"
    raw = recipe.plant.system
    if isinstance(raw, str):
        return read_system_file(raw, recipe.base, where)
    return system_from_table(raw, f"{recipe.path}: [plant.system]", recipe.base)


def open_recipe_system(recipe) -> SystemPlant:
    """The recipe's system as a plant (cosim.loop.open_recipe_plant's branch for [plant] system)."""
    from ..errors import CosimError

    from .sandbox import policy_of

    spec_ = recipe.plant
    system = system_spec(recipe)
    path = None
    if isinstance(spec_.system, str):
        path = Path(spec_.system) if Path(spec_.system).is_absolute() else recipe.base / spec_.system
    elif "file" in spec_.system:
        path = Path(spec_.system["file"]) if Path(spec_.system["file"]).is_absolute() \
            else recipe.base / spec_.system["file"]
    try:
        plant = SystemPlant(system, inputs=spec_.ilc_input, measured=spec_.measured, controlled=spec_.controlled,
                            parameters=spec_.parameters, step=spec_.step, units=spec_.units, isolate=spec_.isolate,
                            timeout=spec_.timeout, accept_step=spec_.accept_step, ilc_enters=spec_.ilc_enters,
                            label="system", path=path, sandbox=policy_of(recipe))
    except CosimError as exc:
        raise type(exc)(f"{recipe.path}: [plant] {exc}") from None
    plant.label = f"{recipe.path}: [plant] system"   # later messages (the reference's channels) name the recipe
    return plant


def system_file(recipe) -> Path:
    """The file that stands for the recipe's system in a provenance: its .ssp/.ssd, or for an inline
    table the first component's FMU (a bundled one built); the other components' files are hashed as
    files the recipe names (cosim.folders.named_files)."""
    from . import build as fmu_build

    raw = recipe.plant.system
    name = raw if isinstance(raw, str) else raw.get("file")
    if isinstance(name, str):
        return Path(name) if Path(name).is_absolute() else recipe.base / name
    spec = system_spec(recipe)
    first = spec.components[0]
    if Path(first.fmu).is_file():
        return Path(first.fmu)
    fmu_build.check_plant_name(first.fmu)
    return fmu_build.build_fmu(first.fmu, first.fmi_version or 2).path


def component_files(recipe) -> dict[str, Path]:
    """Every component's FMU file by component name (a bundled plant built, or found in the cache),
    for provenances: a changed component must change what a run or sweep folder says it was made of."""
    from . import build as fmu_build

    files = {}
    for c in system_spec(recipe).components:
        if names_fmu_file(c.fmu):
            files[c.name] = Path(c.fmu)
        else:
            fmu_build.check_plant_name(c.fmu)
            files[c.name] = fmu_build.build_fmu(c.fmu, c.fmi_version or 2).path
    return files


def shipment(recipe) -> dict[str, Path]:
    """The files a worker on another host needs to open the recipe's system, by the recipe key each
    stands for (cosim.sweep ships them and points that key at the received copy): an ``.ssp`` as it
    is; a bare ``.ssd`` packed with the FMUs beside it into an ``.ssp`` (cosim.fmu.ssp.pack_ssd,
    written once in the cosim cache); for an inline table every component's FMU, a bundled one as
    built here, so the worker runs the sweep's build and builds nothing."""
    from . import build as fmu_build
    from ..folders import sha256_bytes, write_atomic
    from .ssp import pack_ssd

    raw = recipe.plant.system
    key = "plant.system" if isinstance(raw, str) else "plant.system.file" if "file" in raw else None
    if key is None:
        return {f"plant.system.components.{name}.fmu": file for name, file in component_files(recipe).items()}
    file = system_file(recipe)
    if file.suffix.lower() != ".ssd":
        return {key: file}
    data = pack_ssd(file, f"{recipe.path}: [plant] system")
    packed = fmu_build.cache_root() / "packed" / sha256_bytes(data) / f"{file.stem}.ssp"
    if not packed.is_file():
        packed.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(packed, data)
    return {key: packed}


def use_shipped(raw: dict, keys) -> dict:
    """The recipe table ``raw`` for shipped component FMUs (keys ``plant.system.components.<name>.fmu``):
    their ``fmi_version`` removed, since the shipped file is the build the sweep chose (a .fmu path
    takes none).  ``raw`` itself is not changed."""
    import copy

    names = [k.split(".")[3] for k in keys if k.startswith("plant.system.components.") and k.endswith(".fmu")]
    components = raw.get("plant", {}).get("system", {})
    components = components.get("components", {}) if isinstance(components, dict) else {}
    if not any("fmi_version" in components.get(n, {}) for n in names):
        return raw
    raw = copy.deepcopy(raw)
    for n in names:
        raw["plant"]["system"]["components"].get(n, {}).pop("fmi_version", None)
    return raw


# --- hosted systems: the isolated components of a system in one child ---------------------------------

def hosted_components(spec: SystemSpec, isolate: str) -> set:
    """The components that share one isolated child (cosim.fmu.isolation.SystemHost): those isolated
    (``isolate = "always"``, or ``"auto"`` and not built by cosim) and not ``"separate"``, when there
    are at least two of them (one alone is an isolated plant of its own, as ever)."""
    shared = set()
    for c in spec.components:
        mode = c.isolate if c.isolate != "auto" else isolate
        if mode == "always" or (mode == "auto" and names_fmu_file(c.fmu)):
            shared.add(c.name)
    return shared if len(shared) >= 2 else set()


def _hosted_arguments(c, file, real_in, real_out, parameters, step, units, accept_step) -> dict:
    """The FmuPlant arguments of a hosted component, as :func:`cosim.fmu.opening.open_plant` makes them
    for an isolated plant (the file hashed into the ledger; a bundled plant's label and [io] defaults)."""
    from .. import reader
    from . import build as fmu_build

    kwargs = dict(inputs=real_in or None, measured=real_out or None, controlled=real_out or None,
                  parameters=parameters, step=step, units=units, accept_step=accept_step)
    if names_fmu_file(c.fmu):
        reader.hash_file(str(file), "FMU", error=PlantError)
        return {"fmu": str(file), **kwargs}
    version = c.fmi_version or 2
    reader.hash_file(file, "FMU", name=f"bundled plant '{c.fmu}' (FMI {version}.0)", error=PlantError)
    table = fmu_build.load_table(c.fmu)
    return {"fmu": str(file), **kwargs, "inputs": real_in or table.io.get("ilc_input"),
            "measured": real_out or table.io.get("measured"), "controlled": real_out or table.io.get("controlled"),
            "label": f"plant '{c.fmu}' (FMI {version}.0)"}


def _plain(value):
    """A master table's value as the wire carries it (sets sorted into lists, tuples as lists)."""
    if isinstance(value, (set, frozenset)):
        return sorted(value)
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def member_tables(members: list) -> list[dict]:
    """The master's members (cosim.fmu.master.Member, every field) as plain tables for a hosted child."""
    import dataclasses

    return [{f.name: _plain(getattr(m, f.name)) for f in dataclasses.fields(m)} for m in members]


def members_from_tables(tables: list) -> list:
    """:func:`member_tables` read back: each dependency a set, each route a tuple, as the master builds them."""
    out = []
    for t in tables:
        t = dict(t)
        t["depends"] = {k: set(v) for k, v in t["depends"].items()}
        t["routes"] = [tuple(r) for r in t["routes"]]
        out.append(_master.Member(**t))
    return out


class HostedCore:
    """The master of a hosted system in its child (:mod:`cosim.fmu.host_child`): SystemPlant's own stepping
    (whole trials per component, the native system loop, the Python master) over the child's FmuPlants,
    from the member tables the parent built and checked; so a hosted trial gives the in-process system's
    values, bit for bit.

    Parameters
    ----------
    components : dict
        The child's :class:`~cosim.plant.FmuPlant` by component name.
    tables : list of dict
        :func:`member_tables` of the parent's system.
    step : float
        The system step.
    """

    _columns = SystemPlant._columns
    _run_blocks = SystemPlant._run_blocks
    _native = SystemPlant._native
    _sessions = SystemPlant._sessions
    _run_samples = SystemPlant._run_samples
    _typed_count = SystemPlant._typed_count
    _input_value = SystemPlant._input_value
    # the parent hosts a whole system only when its connections neither convert nor carry integers
    _typed: dict = {}
    _conversions: dict = {}

    def __init__(self, components: dict, tables: list, step: float):
        self.components = components
        self.members = members_from_tables(tables)
        self.step = float(step)
        self.label = "the hosted system"
        self._schedule = _master.schedule(self.members, self.label)
        self._order = _master.component_order(self.members)
        self.master, self.native, self.blockwise = "gauss-seidel", True, True
        self._ref = np.zeros((1, 0))

    def _reference_for(self, n: int) -> np.ndarray:
        return self._ref[:n]

    def run(self, u: np.ndarray, ref: np.ndarray, t0: float, master: str, blockwise: bool, native: bool) -> np.ndarray:
        """One trial's outputs (N, width), chosen as :meth:`SystemPlant.run_trial` chooses without feedback."""
        self.master, self.blockwise, self.native = master, blockwise, native
        self._ref = ref
        if self.master == "gauss-seidel" and self._order is not None and self.blockwise:
            return self._run_blocks(u, t0)
        if self.native and self._native() is not None:
            return self._native().run(u, ref, t0, self.master == "jacobi")
        return self._run_samples(u, t0)
