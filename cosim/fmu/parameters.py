"""The plant's parameters: each value checked against its FMI type and declared range, then set on
the FMU at the start of every trial.

:func:`coerce` converts a recipe's value to what an FMI type takes, refusing what would arrive
changed (an integer that overflows, a NaN, a number where a Boolean belongs, a value outside the
declared min/max).  :class:`ParameterTable` holds the values by FMU name (FMI 3 arrays whole or by
element, structural parameters that size them first) and applies them to an FMI adapter.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from ..errors import PlantError
from .variables import REAL_TYPES, Var, VariableLayout


#: The range of every FMI integer type: FMI 2's Integer is a 32-bit int (fmi2Integer), FMI 3 names its width.
INT_RANGES = {"Integer": (-(2**31), 2**31 - 1), "Int8": (-(2**7), 2**7 - 1), "Int16": (-(2**15), 2**15 - 1),
               "Int32": (-(2**31), 2**31 - 1), "Int64": (-(2**63), 2**63 - 1), "UInt8": (0, 2**8 - 1),
               "UInt16": (0, 2**16 - 1), "UInt32": (0, 2**32 - 1), "UInt64": (0, 2**64 - 1)}
FLOAT32_MAX = 3.4028234663852886e38


def declared_range(md, name: str, fmu: Path | None = None) -> tuple[float | None, float | None]:
    """The min and max the modelDescription declares for variable ``name`` (None where it declares none).

    fmpy reads them for FMI 2 variables and FMI 3 floats; an FMI 3 integer's come from the XML itself."""
    def number(text):
        try:
            return float(text) if text not in (None, "") else None
        except (TypeError, ValueError):
            return None

    for v in md.modelVariables:
        if v.name == name:
            low, high = number(getattr(v, "min", None)), number(getattr(v, "max", None))
            if low is None and high is None and md.fmiVersion.startswith("3") and fmu is not None:
                low, high = fmi3_xml_range(str(fmu)).get(name, (None, None))
                low, high = number(low), number(high)
            return low, high
    return None, None


@functools.lru_cache(maxsize=16)
def fmi3_xml_range(fmu: str) -> dict:
    """{name: (min, max)} of an FMI 3 modelDescription.xml's variables, as written."""
    import xml.etree.ElementTree as ET
    import zipfile

    try:
        with zipfile.ZipFile(fmu) as z:
            root = ET.fromstring(z.read("modelDescription.xml"))
    except Exception:   # the archive was checked when the plant opened; no range is no check
        return {}
    variables = root.find("ModelVariables")
    return {} if variables is None else {e.get("name"): (e.get("min"), e.get("max")) for e in variables}


def coerce(label: str, name: str, vtype: str, value, declared: tuple = (None, None)):
    """``value`` as the FMI type ``vtype`` takes it, or a PlantError saying why it cannot be.

    Nothing is converted silently: an integer must fit its type (4294967297 into a 32-bit Integer
    would arrive as 1), a Real must be finite (NaN is no parameter value; the bundled FMUs refuse inf
    too) and fit a Float32 when that is its type, a Boolean must be true or false, and any value must
    lie within the min and max the FMU declares (``declared``)."""
    def text(v):
        if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 10**16:
            return f"{float(v):.6g}" if abs(v) < 10**300 else f"a whole number of {len(str(v)[:400])}+ digits"
        return repr(v)

    if vtype in ("Boolean",):
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        raise PlantError(f"{label}: parameter '{name}' is a Boolean: expected true or false but was {text(value)}")
    if vtype in INT_RANGES:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
            raise PlantError(f"{label}: parameter '{name}' is an Integer: expected a whole number but was {text(value)}")
        low, high = INT_RANGES[vtype]
        width = "FMI 2 Integer, 32-bit" if vtype == "Integer" else vtype
        if not low <= int(value) <= high:
            raise PlantError(f"{label}: parameter '{name}' is an Integer ({width}): expected a whole number in "
                             f"[{low}, {high}] but was {text(int(value))}")
        value = int(value)
    elif vtype in REAL_TYPES or vtype == "Float32":
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.floating, np.integer)):
            raise PlantError(f"{label}: parameter '{name}' is a Real: expected a number but was {text(value)}")
        try:
            value = float(value)
        except OverflowError:
            raise PlantError(f"{label}: parameter '{name}' is a Real: expected a finite number but was "
                             f"{text(value)}") from None
        if not np.isfinite(value):
            raise PlantError(f"{label}: parameter '{name}' is a Real: expected a finite number but was {value}")
        if vtype == "Float32" and abs(value) > FLOAT32_MAX:
            raise PlantError(f"{label}: parameter '{name}' is a Float32: expected a number of magnitude at most "
                             f"{FLOAT32_MAX:.8g} but was {value:g}")
    else:
        raise PlantError(f"{label}: parameter '{name}' has type {vtype}, which cosim cannot set yet")
    low, high = declared
    if (low is not None and value < low) or (high is not None and value > high):
        wanted = (f"in [{low:g}, {high:g}]" if low is not None and high is not None
                  else f">= {low:g}" if low is not None else f"<= {high:g}")
        raise PlantError(f"{label}: parameter '{name}': expected a value {wanted} (the FMU's declared min/max) but "
                         f"was {value:g}")
    return value


class ParameterTable:
    """The parameter values of a plant, checked when set and applied at the start of each trial.

    Parameters
    ----------
    layout : VariableLayout
        The FMU's variables; its ``parameters`` dict is the table's ``values`` (one dict, so the
        structural parameters set here size the layout's arrays).
    model_description : fmpy ModelDescription
        For the declared min and max of each variable.
    path : Path
        The FMU file (an FMI 3 integer's range is read from its XML).
    last_log : callable
        ``() -> str``: the FMU's last error message, as a suffix for a refused value's message.
    """

    def __init__(self, layout: VariableLayout, model_description, path: Path, last_log: Callable[[], str]):
        self.layout = layout
        self.values = layout.parameters
        self.model_description = model_description
        self.path = path
        self.label = layout.label
        self.last_log = last_log

    def set(self, values: Mapping[str, object]) -> bool:
        """Set parameters by FMU variable name; they take effect from the next trial on.

        Structural parameters (FMI 3) are taken first, whatever the order of ``values``: they size
        the arrays, which are then checked against the new dimensions.  An FMI 3 array parameter is
        set whole, as a flat list in row-major order or as a nested list of its shape (``A = [[0.0,
        1.0], [-4.0, -2.0]]``), or element by element with zero-based indices (``"A[1,0]" = -4.0``);
        elements named beside a whole array override it, elements alone change only themselves.

        Returns whether the FMU has arrays (whose sizes a structural parameter may have changed:
        the plant then checks its element names again)."""
        def structural(name):
            v = self.layout.variables.get(name)
            return v is not None and v.causality == "structuralParameter"

        ordered = sorted(values.items(), key=lambda item: not structural(item[0]))
        resized = False
        for name, value in ordered:
            v, index = self.layout.element(name)
            if v is not None:   # one element of an array parameter
                self.layout.check_variable(v.name, "parameter", ("parameter", "structuralParameter"))
                self._array_type(v, name)
                shape = self.layout.shape(v)
                key = self.layout.element_name(v.name, np.unravel_index(index, shape)) if len(shape) > 1 else \
                    f"{v.name}[{index}]"
                self.values[key] = coerce(self.label, name, v.type, value)
                continue
            v = self.layout.check_variable(name, "parameter", ("parameter", "structuralParameter"))
            if v.dims:
                self._array_type(v, name)
                self.values[name] = self._array_value(v, name, value)
                continue
            old = self.values.get(name)
            self.values[name] = coerce(self.label, name, v.type, value,
                                       declared_range(self.model_description, name, self.path))
            resized |= v.causality == "structuralParameter" and old != self.values[name]
        if resized:   # arrays set before (or beside) a new size must fit it
            for name, value in list(self.values.items()):
                v = self.layout.variables.get(name)
                if v is not None and v.dims and len(value) != self.layout.count(v):
                    raise PlantError(f"{self.label}: parameter '{name}' has shape {self.layout.shape_text(v)} but "
                                     f"the value set has {len(value)} elements; set it again for the new size")
                if v is None:
                    self.layout.element(name)
        return self.layout.arrays

    def _array_type(self, v: Var, name: str) -> None:
        """Refuse an array parameter of a type other than Float64 (the only one the adapters set)."""
        if v.type != "Float64":
            raise PlantError(f"{self.label}: parameter '{name}' is an array of {v.type}, which cosim cannot set yet "
                             "(it sets Float64 arrays)")

    def _array_value(self, v: Var, name: str, value) -> tuple:
        """``value`` (flat row-major, or nested of the array's shape) as the tuple of its values in row-major order."""
        def shape_of(x):
            if isinstance(x, (list, tuple, np.ndarray)):
                inner = {shape_of(e) for e in x}
                if None in inner or len(inner) > 1:
                    return None
                return (len(x), *(inner.pop() if inner else ()))
            return ()

        shape, given = self.layout.shape(v), shape_of(value)
        count = self.layout.count(v)
        if given is None:
            raise PlantError(f"{self.label}: parameter '{name}' has shape {self.layout.shape_text(v)} but the value "
                             f"is a ragged nested list (rows of different lengths)")
        if given != shape and given != (count,):
            found = "is a single number" if given == () else f"has shape {' x '.join(map(str, given))}"
            raise PlantError(f"{self.label}: parameter '{name}' has shape {self.layout.shape_text(v)} but the value "
                             f"{found} (give {count} numbers row-major, or a nested list of shape "
                             f"{' x '.join(map(str, shape))})")
        flat = np.asarray(value, dtype=object).reshape(-1) if count else []
        names = self.layout.element_names(v)
        return tuple(coerce(self.label, element, v.type, x) for element, x in zip(names, flat))

    def apply(self, fmi, t0: float) -> None:
        """Set every parameter on a started instance and enter initialization mode at ``t0``.

        Structural parameters (FMI 3) first, in configuration mode; then the scalars and the arrays
        set whole; then, in initialization mode, the arrays set by element only (the FMU's own values,
        read back and patched).  A value the FMU refuses is a PlantError naming the parameter."""
        structural = [(v.type, v.vr, value) for v, value in
                      ((self.layout.variables.get(name), value) for name, value in self.values.items())
                      if v is not None and v.causality == "structuralParameter"]
        if structural:   # FMI 3: array sizes are set in configuration mode, before everything else
            fmi.configure(structural)
        arrays: dict[str, list] = {}     # array parameters set whole (elements patched in below)
        elements: dict[str, list] = {}   # array parameters set by element: {array: [(position, value)]}
        for name, value in self.values.items():
            v = self.layout.variables.get(name)
            if v is None:   # an element of an array parameter
                v, index = self.layout.element(name)
                elements.setdefault(v.name, []).append((index, value))
            elif v.dims:
                arrays[name] = list(value)
            elif v.causality != "structuralParameter":
                self._set(name, value, lambda: fmi.set_scalar(v.type, v.vr, value))
        for name, values in arrays.items():
            for index, value in elements.pop(name, []):
                values[index] = value
            self._set(name, values, lambda: fmi.set_array(self.layout.variables[name].vr, values))
        fmi.enter_init(t0)
        for name, changes in elements.items():   # the FMU's own values, read in initialization mode, patched
            v = self.layout.variables[name]
            values = list(fmi.get_array(v.vr, self.layout.count(v)))
            for index, value in changes:
                values[index] = value
            self._set(name, values, lambda: fmi.set_array(v.vr, values))

    def _set(self, name: str, value, call) -> None:
        """Make the FMI ``call`` that sets parameter ``name``; a refusal is the recipe's error, one line."""
        try:
            call()
        except Exception as exc:   # the recipe's value, refused: a user error, not the FMU failing
            shown = f"{value!r}" if not isinstance(value, list) or len(value) <= 16 else f"[{len(value)} values]"
            raise PlantError(f"{self.label}: parameter '{name}' = {shown} was refused: "
                             f"{str(exc).rstrip('.')}{self.last_log()}") from None
