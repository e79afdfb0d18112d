"""The FMU's variable table: names, FMI 3 array shapes and elements, and how values move over FMI calls.

:class:`VariableLayout` answers every question about the FMU's variables that does not step it:
which variable a name means (``u[2]`` and ``A[1,2]`` name elements of FMI 3 arrays), its shape with
the structural parameters set, which variables may be the ILC input or a measured output, and
whether the recipe's units agree with the FMU's.  :class:`Transfers` turns the chosen input and
output names into the value references and buffers one FMI call moves.

Element names are cosim's (FMI 3.0 names only whole arrays): zero-based indices, one per dimension,
comma-separated, e.g. ``A[1,2]`` is row 1, column 2 of a matrix A.  The flat position of an element
is its row-major (last index fastest) place, which is the order in which FMI 3.0 serializes an
array's values over fmi3Get/SetFloat64 and in its start attribute (and NumPy's default C order, as
fmpy flattens arrays).
"""

from __future__ import annotations

import ctypes
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import PlantError, did_you_mean

#: the FMI types of a real-valued signal (FMI 2.0 and 3.0): what an ILC input may be, and what
#: ``cosim inspect`` proposes as ILC input and measured output.  A Float32 moves as a C float: an input
#: is rounded to the nearest float32 on its way in (relative error at most 2**-24, about 6e-8), an
#: output is widened to float64 exactly.
REAL_TYPES = ("Real", "Float64", "Float32")
#: the FMI integer types (FMI 2.0 Integer, FMI 3.0 Int8 .. UInt64): measurable outputs, read as float64
#: (exact up to 2**53 in magnitude), never ILC inputs
INTEGER_TYPES = ("Integer", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64")
#: what a measured or controlled output may be
MEASURABLE_TYPES = REAL_TYPES + INTEGER_TYPES
#: the types moved as C doubles, over fmi2SetReal/GetReal and fmi3SetFloat64/GetFloat64 (and natively)
DOUBLE_TYPES = ("Real", "Float64")
_FLOAT32_MAX = float(np.finfo(np.float32).max)


def refusal(vtype: str, what: str) -> str | None:
    """Why a variable of FMI type ``vtype`` cannot be the ``what`` (an ``"input"`` or a ``"measured
    output"`` / ``"controlled output"``), or None when it can.

    The one rule both ``cosim inspect`` and the run's variable check follow: an ILC input must take
    real values (the learner's update is a real number), so it is a Float64, Float32 or Real; an output
    is measured as a number, so it may also be an integer."""
    if what == "input":
        if vtype in REAL_TYPES:
            return None
        return (f"it is {vtype}, and an ILC input must take real values (a Float64, Float32 or Real): "
                "cosim does not round the learner's input to an integer or a switch")
    if vtype in MEASURABLE_TYPES:
        return None
    return (f"it is {vtype}, and a measured output must be a number (a Float64, Float32, Real or integer "
            "type)")


@dataclass(frozen=True)
class Var:
    """One variable of the modelDescription, as the plant uses it."""

    name: str
    vr: int
    type: str
    causality: str
    unit: str | None
    dims: tuple = ()     # FMI 3 array: per dimension (fixed size or None, vr of the structural parameter or None)
    start: str | None = None


def variable_table(md) -> dict[str, Var]:
    """Every variable of a modelDescription (as fmpy reads it) by name."""
    return {v.name: Var(v.name, v.valueReference, v.type, v.causality,
                        v.unit or (v.declaredType.unit if v.declaredType is not None else None),
                        tuple((int(d.start) if d.start is not None else None,
                               d.valueReference if d.start is None else None)
                              for d in getattr(v, "dimensions", None) or ()),
                        v.start if isinstance(v.start, str) else None)
            for v in md.modelVariables}


class VariableLayout:
    """The FMU's variables by name, their shapes and elements, and the checks of names against them.

    Parameters
    ----------
    variables : mapping of str to Var
        The variable table (:func:`variable_table`).
    label : str
        How messages name the plant.
    parameters : dict
        The plant's parameter values (the same dict, kept up to date by the plant): a structural
        parameter set there sizes the arrays.
    """

    def __init__(self, variables: Mapping[str, Var], label: str, parameters: Mapping[str, object]):
        self.variables = variables
        self.label = label
        self.parameters = parameters
        self.by_vr = {v.vr: v for v in variables.values()}
        self.arrays = any(v.dims for v in variables.values())

    def check_units(self, units: Mapping[str, str]) -> dict:
        """Check the recipe's ``units`` against the FMU's; the units as summary.json records them.

        A variable the FMU gives no unit cannot contradict the recipe: the recipe's unit is taken as
        the user's statement and recorded as such (``declared_by_fmu`` false), rather than refusing a
        vendor FMU that simply leaves units out."""
        checked = {}
        for name, expected in units.items():
            v = self.variables.get(name) or self.element(name)[0]
            if v is None:
                raise PlantError(f"{self.label}: units: no variable '{name}'{did_you_mean(name, self.variables)}")
            if v.unit is None:
                checked[name] = {"unit": expected, "declared_by_fmu": False,
                                 "note": "the FMU declares no unit for this variable; the unit is the recipe's"}
                continue
            checked[name] = {"unit": expected, "declared_by_fmu": True}
            if v.unit != expected:
                raise PlantError(f"{self.label}: variable '{name}' has unit '{v.unit}' but '{expected}' is "
                                 "expected (cosim never rescales silently)")
        return checked

    def pick(self, names, default, what, causalities) -> list[str]:
        """``names`` (or ``default`` when None), each checked as a ``what`` of these causalities."""
        chosen = list(default if names is None else names)
        if not chosen:
            raise PlantError(f"{self.label}: expected at least one {what} but the FMU has none of causality "
                             f"{'/'.join(causalities)}")
        for name in chosen:
            self.check_variable(name, what, causalities)
        return chosen

    def shape(self, v: Var) -> tuple[int, ...]:
        """The current shape of an FMI 3 array ``v`` (() for a scalar), with the structural parameters set."""
        shape = []
        for size, vr in v.dims:
            if size is None:
                dim = self.by_vr.get(vr)
                size = self.parameters.get(dim.name, int(dim.start or 0)) if dim is not None else 0
            shape.append(int(size))
        return tuple(shape)

    def count(self, v: Var) -> int:
        """The number of values of variable ``v`` (1 for a scalar), with the structural parameters set."""
        return int(np.prod(self.shape(v), dtype=np.int64)) if v.dims else 1

    def shape_text(self, v: Var) -> str:
        """``4 x 4 (n x n, n = 4)``: the shape and, where a structural parameter gives a dimension, its name."""
        shape = self.shape(v)
        names = [self.by_vr[vr].name if size is None and vr in self.by_vr else str(n)
                 for (size, vr), n in zip(v.dims, shape)]
        text = " x ".join(map(str, shape))
        if any(not x.isdigit() for x in names):
            given = ", ".join(dict.fromkeys(f"{x} = {n}" for x, n in zip(names, shape) if not x.isdigit()))
            text += f" ({' x '.join(names)}, {given})"
        return text

    @staticmethod
    def element_name(base: str, index: Sequence[int]) -> str:
        """``A[1,2]``: the name of the element of ``base`` at these zero-based indices."""
        return f"{base}[{','.join(map(str, index))}]"

    def element(self, name: str) -> tuple[Var | None, int | None]:
        """``u[2]`` of an FMI 3 array variable ``u``: (u, 2); ``A[1,2]`` of a 3 x 3 ``A``: (A, 5); else (None, None)."""
        base, bracket, rest = name.partition("[")
        v = self.variables.get(base)
        if not bracket or v is None or not v.dims or not rest.endswith("]"):
            return None, None
        parts = [x.strip() for x in rest[:-1].split(",")]
        if not all(x.isdigit() for x in parts):
            return None, None
        index = [int(x) for x in parts]
        shape = self.shape(v)
        if len(shape) == 1 and len(index) == 1:
            count = shape[0]
            if index[0] >= count:
                raise PlantError(f"{self.label}: variable '{base}' has {count} elements, index {index[0]} is out of "
                                 f"range (use {base}[0] .. {base}[{count - 1}])" if count else
                                 f"{self.label}: variable '{base}' has 0 elements, index {index[0]} is out of range")
            return v, index[0]
        if len(index) != len(shape):
            first = self.element_name(base, [0] * len(shape))
            raise PlantError(f"{self.label}: variable '{base}' is an array of shape {self.shape_text(v)}: name an "
                             f"element by {len(shape)} zero-based indices, e.g. '{first}', but '{name}' has {len(index)}")
        if any(i >= n for i, n in zip(index, shape)):
            last = self.element_name(base, [n - 1 for n in shape]) if all(shape) else None
            raise PlantError(f"{self.label}: variable '{base}' has shape {self.shape_text(v)}, index "
                             f"[{','.join(map(str, index))}] is out of range"
                             + (f" (use {self.element_name(base, [0] * len(shape))} .. {last})" if last else ""))
        return v, int(np.ravel_multi_index(index, shape))

    def element_names(self, v: Var, limit: int | None = None) -> list[str]:
        """Every element of array ``v`` by name, row-major (at most ``limit`` of them)."""
        import itertools

        shape = self.shape(v)
        indices = itertools.product(*(range(n) for n in shape))
        if len(shape) == 1:
            return [f"{v.name}[{i}]" for i in range(shape[0])][:limit]
        return [self.element_name(v.name, i) for i in itertools.islice(indices, limit)]

    def resolve(self, name: str) -> tuple[Var, int | None]:
        """The variable a signal name means and, for an array element, its flat position."""
        v = self.variables.get(name)
        return (v, None) if v is not None and not v.dims else self.element(name)

    def names(self, types, causalities) -> list[str]:
        """Every variable of these types and causalities by name, FMI 3 arrays by element."""
        names = []
        for v in self.variables.values():
            if v.type in types and v.causality in causalities:
                names += self.element_names(v, None if v.causality in ("input", "output") else 1000) \
                    if v.dims else [v.name]
        return names

    def check_variable(self, name: str, what: str, causalities: Sequence[str]) -> Var:
        """The variable ``name`` if it may serve as a ``what`` of these causalities, else a PlantError
        naming it, with "did you mean" and the variables that could."""
        v = self.variables.get(name)
        if v is not None and v.dims and what != "parameter":
            raise PlantError(f"{self.label}: variable '{name}' is an array of {self.count(v)} elements: name one "
                             f"element as the {what}, e.g. '{name}[0]'")
        if v is None:
            v = self.element(name)[0]
        if v is None:
            candidates = self.names(set(x.type for x in self.variables.values()), causalities)
            listed = candidates
            if what == "parameter":   # arrays are set whole or by element: suggest both, list them whole
                arrays = [x.name for x in self.variables.values() if x.dims and x.causality in causalities]
                listed = [c for c in candidates if c.partition("[")[0] not in arrays] + arrays
                candidates = [*arrays, *candidates]
            raise PlantError(f"{self.label}: no variable '{name}' to use as {what}{did_you_mean(name, candidates)}"
                             f"; {'/'.join(causalities)} variables are: {', '.join(listed) or '(none)'}")
        if v.causality not in causalities:
            raise PlantError(f"{self.label}: variable '{name}' cannot be the {what}: expected causality "
                             f"{' or '.join(causalities)} but it is {v.causality}")
        reason = None if what == "parameter" else refusal(v.type, what)
        if reason:
            raise PlantError(f"{self.label}: variable '{name}' cannot be the {what}: {reason}")
        return v


class Transfers:
    """Value references and buffers that move the inputs and recorded outputs over the FMI calls.

    Without arrays there is one value per value reference, in column order.  An FMI 3 array moves
    whole (all its values behind one value reference); ``pos_in``/``pos_out`` then place each column
    among the values, and undriven input elements keep their start values.

    The buffers are C doubles.  When every variable moved is a double (Real, Float64) they go over
    set_real/get_real in one call each, and natively; otherwise (``typed``: a Float32, an integer
    output) each FMI type moves in its own call, converted at the boundary (:meth:`write`,
    :meth:`read`), and the trial runs through the Python loop.

    Parameters
    ----------
    layout : VariableLayout
        The FMU's variables, with the structural parameters that size its arrays.
    input_names, recorded_names : sequence of str
        The trial's input columns and recorded outputs, in column order.

    Attributes
    ----------
    vr_in, vr_out : ctypes arrays of unsigned int
        The value references set and read per sample (what the native stepper is given).
    buf_in, buf_out : ctypes arrays of double
        The values moved over one FMI call.
    pos_in, pos_out : ndarray of intp or None
        Each column's place among those values (None without arrays: one value per column).
    typed : bool
        Some variable moved is not a double: use :meth:`write` and :meth:`read`, not set_real/get_real.
    """

    def __init__(self, layout: VariableLayout, input_names: Sequence[str], recorded_names: Sequence[str]):
        def plan(names):
            vrs, offsets, positions, total = [], {}, [], 0
            for name in names:
                v, index = layout.resolve(name)
                if v.vr not in offsets:
                    offsets[v.vr] = total
                    vrs.append(v)
                    total += layout.count(v)
                positions.append(offsets[v.vr] + (index or 0))
            return vrs, total, np.array(positions, dtype=np.intp)

        def by_type(variables):
            """Per FMI type: (type, its value references, where its values sit in the buffer)."""
            groups, at = {}, 0
            for v in variables:
                count = layout.count(v)
                vrs, places = groups.setdefault(v.type, ([], []))
                vrs.append(v.vr)
                places.extend(range(at, at + count))
                at += count
            return [(vtype, (ctypes.c_uint * len(vrs))(*vrs), np.array(places, dtype=np.intp))
                    for vtype, (vrs, places) in groups.items()]

        ins, n_in, self.pos_in = plan(input_names)
        outs, n_out, self.pos_out = plan(recorded_names)
        self.vr_in = (ctypes.c_uint * len(ins))(*[v.vr for v in ins])
        self.vr_out = (ctypes.c_uint * len(outs))(*[v.vr for v in outs])
        self.buf_in = (ctypes.c_double * n_in)()
        self.buf_out = (ctypes.c_double * n_out)()
        self.view_in = np.frombuffer(self.buf_in, dtype=float)
        self.view_out = np.frombuffer(self.buf_out, dtype=float)
        self._label = layout.label
        self._owner = [v.name for v in ins for _ in range(layout.count(v))]   # the variable of each input value
        self.typed = any(v.type not in DOUBLE_TYPES for v in [*ins, *outs])
        self._groups_in, self._groups_out = (by_type(ins), by_type(outs)) if self.typed else ((), ())
        if not layout.arrays:
            self.pos_in = self.pos_out = None
            return
        at = 0
        for v in ins:   # the start values of the elements no column drives
            count = layout.count(v)
            try:
                starts = [float(x) for x in (v.start or "").split()] if v.dims else []
            except ValueError:
                starts = []
            starts = (starts + [starts[-1] if starts else 0.0] * count)[:count]
            self.buf_in[at:at + count] = starts
            at += count

    def write(self, fmi) -> None:
        """Set the inputs in ``buf_in`` on the FMU through its adapter ``fmi``, each type by its own call."""
        if not self.typed:
            fmi.set_real(self.vr_in, self.buf_in)
            return
        for vtype, vrs, places in self._groups_in:
            values = self.view_in[places]
            if vtype == "Float32" and (np.abs(values) > _FLOAT32_MAX).any() and np.isfinite(values).all():
                at = int(np.flatnonzero(np.abs(values) > _FLOAT32_MAX)[0])   # overflow would set inf: refuse
                name = self._owner[places[at]]
                raise PlantError(f"{self._label}: the input value {float(values[at])!r} for '{name}' is beyond the "
                                 f"range of its type Float32 (|u| <= {_FLOAT32_MAX:.7g})")
            fmi.set_typed(vtype, vrs, values)

    def read(self, fmi) -> None:
        """Read the recorded outputs into ``buf_out`` through the adapter ``fmi``, each type by its own call."""
        if not self.typed:
            fmi.get_real(self.vr_out, self.buf_out)
            return
        for vtype, vrs, places in self._groups_out:
            self.view_out[places] = fmi.get_typed(vtype, vrs, len(places))
