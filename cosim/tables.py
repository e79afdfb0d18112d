"""Typed TOML tables: a frozen dataclass per table, its fields the table's keys.

:func:`parse_table` checks a table against such a class (unknown keys with "did you mean", types,
ranges, choices) and says what is wrong in one line naming the key, what was expected and what was
found.  The recipe's sections (cosim.recipe) and each learner's parameters (cosim.learners) are
checked by it; it depends on neither.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing

from .errors import RecipeError, did_you_mean


def meta(unit: str = "", doc: str = "", **checks) -> dict:
    """A field's metadata: its unit and one-line doc (recipes/README.md shows both) and its checks
    (``gt``, ``ge``, ``lt``, ``le`` bounds, ``why`` added to a bound's message)."""
    return {"unit": unit, "doc": doc, **checks}


#: Every whole number in a recipe fits a signed 64-bit integer (numpy, Parquet and FMI 3's Int64 hold
#: it); fields bound themselves more tightly with ``le``/``ge`` metadata.
INT_MIN, INT_MAX = -(2**63), 2**63 - 1


def number_text(value) -> str:
    """A number as a message shows it: a 400-digit integer as 1e+400, not 400 digits (or a ValueError
    from Python's limit on converting huge integers to text)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**16:
        digits = int(value.bit_length() * 0.30103)
        try:
            return f"{float(value):.6g}"
        except OverflowError:
            return f"{'-' if value < 0 else ''}~1e+{digits}"
    return repr(value)


def describe(value) -> str:
    if isinstance(value, str):
        return f"the string {value!r}"
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, (int, float)):
        return number_text(value)
    return f"{type(value).__name__} {str(value)!r}"


def convert(value, hint, where: str, meta: dict | None = None):
    """Check ``value`` against the type hint ``hint``; return it converted (lists become tuples).

    Every number is checked here, wherever it sits (a key, a list entry, a table value): a float must
    be finite unless the field's metadata says ``allow_inf`` (NaN never is), and a whole number must
    fit 64 bits.  ``meta`` is the field's metadata."""
    meta = meta or {}
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return convert(value, option, where, meta)
            except RecipeError as exc:
                errors.append(exc)
        # a value of the right kind but out of range says so, rather than "expected a number or a list"
        for option, exc in zip([o for o in options if o is not type(None)], errors):
            if kind_matches(value, option):
                raise exc
        names = " or ".join(type_name(o) for o in options if o is not type(None))
        raise RecipeError(f"{where}: expected {names} but was {describe(value)}")
    if origin is typing.Literal:
        choices = typing.get_args(hint)
        if isinstance(value, (list, dict)) or value not in choices:
            hint_text = did_you_mean(str(value), [str(c) for c in choices]) if isinstance(value, str) else ""
            raise RecipeError(f"{where}: expected one of {', '.join(repr(c) for c in choices)} but was "
                              f"{describe(value)}{hint_text}")
        return value
    if origin is tuple:
        inner = typing.get_args(hint)[0]
        if not isinstance(value, list):
            raise RecipeError(f"{where}: expected {type_name(hint)} but was {describe(value)}")
        return tuple(convert(v, inner, f"{where}[{i}]", meta) for i, v in enumerate(value))
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise RecipeError(f"{where}: expected a number but was {describe(value)}")
        try:
            number = float(value)
        except OverflowError:
            raise RecipeError(f"{where}: expected a finite number but was {describe(value)} (beyond the "
                              "largest double, ~1.8e308)") from None
        if math.isnan(number) or (math.isinf(number) and not meta.get("allow_inf")):
            raise RecipeError(f"{where}: expected a finite number but was {number}")
        return number
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise RecipeError(f"{where}: expected a whole number but was {describe(value)}")
        if not INT_MIN <= value <= INT_MAX:
            raise RecipeError(f"{where}: expected a whole number that fits 64 bits (|n| < 2^63) but was "
                              f"{describe(value)}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise RecipeError(f"{where}: expected true or false but was {describe(value)}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise RecipeError(f"{where}: expected a string but was {describe(value)}")
        if "\x00" in value:   # a NUL ends a C string: no file name, variable or label may hold one
            raise RecipeError(f"{where}: expected a string without NUL characters but was {value!r}")
        return value
    if hint is dict or origin is dict:
        if not isinstance(value, dict):
            raise RecipeError(f"{where}: expected a table but was {describe(value)}")
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is not object:
            return {k: convert(v, args[1], f"{where}.{k}", meta) for k, v in value.items()}
        return dict(value)
    raise TypeError(f"unsupported recipe field type {hint!r}")


def kind_matches(value, hint) -> bool:
    """Whether ``value`` is of the kind ``hint`` asks for (before any range check)."""
    if isinstance(value, bool):
        return hint is bool
    if hint is float:
        return isinstance(value, (int, float))
    if hint is int:
        return isinstance(value, int)
    if typing.get_origin(hint) is tuple:
        return isinstance(value, list)
    return False


def type_name(hint) -> str:
    origin = typing.get_origin(hint)
    if origin is tuple:
        inner = typing.get_args(hint)[0]
        return "a list of " + {float: "numbers", int: "whole numbers", str: "strings", bool: "booleans"}.get(
            inner, type_name(inner))
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(c) for c in typing.get_args(hint))
    if origin is dict:
        return "a table"
    return {float: "a number", int: "a whole number", bool: "true or false", str: "a string",
            dict: "a table"}.get(hint, str(hint))


def check_bounds(value, meta: dict, where: str) -> None:
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        for key, op, ok in (("gt", ">", lambda a, b: a > b), ("ge", ">=", lambda a, b: a >= b),
                            ("lt", "<", lambda a, b: a < b), ("le", "<=", lambda a, b: a <= b)):
            if key in meta and not ok(v, meta[key]):
                raise RecipeError(f"{where}: expected a value {op} {number_text(meta[key])} but was "
                                  f"{number_text(v)}{meta.get('why', '')}")


@functools.cache
def _fields(cls) -> tuple[dict, dict]:
    """A table dataclass's init fields and resolved type hints, once per class (resolving them takes
    0.2 ms, and every recipe parsed resolves a dozen tables)."""
    return {f.name: f for f in dataclasses.fields(cls) if f.init}, typing.get_type_hints(cls)


def parse_table(cls, raw: dict, where: str, *, ignore: tuple[str, ...] = ()):
    """Build the frozen dataclass ``cls`` from the TOML table ``raw``; ``where`` prefixes errors."""
    if not isinstance(raw, dict):
        raise RecipeError(f"{where}: expected a table but was {describe(raw)}")
    fields, hints = _fields(cls)
    for key in raw:
        if key not in fields and key not in ignore:
            raise RecipeError(f"{where}: unknown key '{key}'{did_you_mean(key, fields)}; "
                              f"known keys are: {', '.join(fields)}")
    values = {}
    for name, f in fields.items():
        key_where = f"{where} {name}"
        if name not in raw:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                doc = f.metadata.get("doc")
                raise RecipeError(f"{where}: missing key '{name}'" + (f" ({doc})" if doc else ""))
            continue
        value = convert(raw[name], hints[name], key_where, f.metadata)
        check_bounds(value, f.metadata, key_where)
        values[name] = value
    return cls(**values)
