"""Recipes: a TOML file read into frozen, validated objects.

The recipe is the only configuration.  Every section is a frozen dataclass whose fields are the
section's keys; :func:`parse_table` checks a TOML table against such a class — unknown keys (with
"did you mean"), types, ranges and choices — and every error is one line naming the file, the key,
what was expected and what was found.  The format is documented key by key in recipes/README.md.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

from .errors import RecipeError, did_you_mean


def _meta(unit: str = "", doc: str = "", **checks) -> dict:
    return {"unit": unit, "doc": doc, **checks}


# --- generic table checking ---------------------------------------------------------------------


#: Every whole number in a recipe fits a signed 64-bit integer (numpy, Parquet and FMI 3's Int64 hold
#: it); fields bound themselves more tightly with ``le``/``ge`` metadata.
INT_MIN, INT_MAX = -(2**63), 2**63 - 1


def _number_text(value) -> str:
    """A number as a message shows it: a 400-digit integer as 1e+400, not 400 digits (or a ValueError
    from Python's limit on converting huge integers to text)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**16:
        digits = int(value.bit_length() * 0.30103)
        try:
            return f"{float(value):.6g}"
        except OverflowError:
            return f"{'-' if value < 0 else ''}~1e+{digits}"
    return repr(value)


def _describe(value) -> str:
    if isinstance(value, str):
        return f"the string {value!r}"
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, (int, float)):
        return _number_text(value)
    return f"{type(value).__name__} {str(value)!r}"


def _convert(value, hint, where: str, meta: dict | None = None):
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
                return _convert(value, option, where, meta)
            except RecipeError as exc:
                errors.append(exc)
        # a value of the right kind but out of range says so, rather than "expected a number or a list"
        for option, exc in zip([o for o in options if o is not type(None)], errors):
            if _kind_matches(value, option):
                raise exc
        names = " or ".join(_type_name(o) for o in options if o is not type(None))
        raise RecipeError(f"{where}: expected {names} but was {_describe(value)}")
    if origin is typing.Literal:
        choices = typing.get_args(hint)
        if isinstance(value, (list, dict)) or value not in choices:
            hint_text = did_you_mean(str(value), [str(c) for c in choices]) if isinstance(value, str) else ""
            raise RecipeError(f"{where}: expected one of {', '.join(repr(c) for c in choices)} but was "
                              f"{_describe(value)}{hint_text}")
        return value
    if origin is tuple:
        inner = typing.get_args(hint)[0]
        if not isinstance(value, list):
            raise RecipeError(f"{where}: expected {_type_name(hint)} but was {_describe(value)}")
        return tuple(_convert(v, inner, f"{where}[{i}]", meta) for i, v in enumerate(value))
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise RecipeError(f"{where}: expected a number but was {_describe(value)}")
        try:
            number = float(value)
        except OverflowError:
            raise RecipeError(f"{where}: expected a finite number but was {_describe(value)} (beyond the "
                              "largest double, ~1.8e308)") from None
        if math.isnan(number) or (math.isinf(number) and not meta.get("allow_inf")):
            raise RecipeError(f"{where}: expected a finite number but was {number}")
        return number
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise RecipeError(f"{where}: expected a whole number but was {_describe(value)}")
        if not INT_MIN <= value <= INT_MAX:
            raise RecipeError(f"{where}: expected a whole number that fits 64 bits (|n| < 2^63) but was "
                              f"{_describe(value)}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise RecipeError(f"{where}: expected true or false but was {_describe(value)}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise RecipeError(f"{where}: expected a string but was {_describe(value)}")
        if "\x00" in value:   # a NUL ends a C string: no file name, variable or label may hold one
            raise RecipeError(f"{where}: expected a string without NUL characters but was {value!r}")
        return value
    if hint is dict or origin is dict:
        if not isinstance(value, dict):
            raise RecipeError(f"{where}: expected a table but was {_describe(value)}")
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is not object:
            return {k: _convert(v, args[1], f"{where}.{k}", meta) for k, v in value.items()}
        return dict(value)
    raise TypeError(f"unsupported recipe field type {hint!r}")


def _kind_matches(value, hint) -> bool:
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


def _type_name(hint) -> str:
    origin = typing.get_origin(hint)
    if origin is tuple:
        inner = typing.get_args(hint)[0]
        return "a list of " + {float: "numbers", int: "whole numbers", str: "strings", bool: "booleans"}.get(
            inner, _type_name(inner))
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(c) for c in typing.get_args(hint))
    if origin is dict:
        return "a table"
    return {float: "a number", int: "a whole number", bool: "true or false", str: "a string",
            dict: "a table"}.get(hint, str(hint))


def _check_bounds(value, meta: dict, where: str) -> None:
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        for key, op, ok in (("gt", ">", lambda a, b: a > b), ("ge", ">=", lambda a, b: a >= b),
                            ("lt", "<", lambda a, b: a < b), ("le", "<=", lambda a, b: a <= b)):
            if key in meta and not ok(v, meta[key]):
                raise RecipeError(f"{where}: expected a value {op} {_number_text(meta[key])} but was "
                                  f"{_number_text(v)}{meta.get('why', '')}")


def parse_table(cls, raw: dict, where: str, *, ignore: tuple[str, ...] = ()):
    """Build the frozen dataclass ``cls`` from the TOML table ``raw``; ``where`` prefixes errors."""
    if not isinstance(raw, dict):
        raise RecipeError(f"{where}: expected a table but was {_describe(raw)}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    hints = typing.get_type_hints(cls)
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
        value = _convert(raw[name], hints[name], key_where, f.metadata)
        _check_bounds(value, f.metadata, key_where)
        values[name] = value
    return cls(**values)


# --- the sections -------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunSection:
    name: str = field(default="", metadata=_meta(doc="name of the run (default: the recipe's file name)"))
    trials: int = field(default=10, metadata=_meta(
        doc="number of trials (iterations) k = 0 .. trials-1; a run whose trials x samples x channels would not fit "
            "the memory budget (COSIM_MEMORY_BUDGET, default 4 GiB for one trial's arrays) or the disk budget "
            "(COSIM_DISK_BUDGET, default 20 GiB, and the free space) is refused before it starts", ge=1))
    seed: int = field(default=0, metadata=_meta(doc="seed of every random choice of the run", ge=0))
    output: str = field(default="", metadata=_meta(doc="output folder (default: runs/<name>), relative to "
                                                       "the current directory"))
    divergence_factor: float = field(default=10.0, metadata=_meta(
        doc="stop when the learning error's RMS exceeds this multiple of trial 0's (inf: never; a non-finite "
            "error always stops)", gt=1.0, allow_inf=True))
    tolerance: float = field(default=0.0, metadata=_meta(
        unit="output unit", doc="stop early once the controlled error's RMS is at most this (0: never)", ge=0.0))


@dataclass(frozen=True)
class PlantSection:
    fmu: str = field(default="", metadata=_meta(doc="a bundled plant name or a path to a .fmu file (relative to the "
                                                   "recipe); or give system instead"))
    system: str | dict | None = field(default=None, metadata=_meta(
        doc="a system of FMUs instead of one (cosim.fmu.ssp): a .ssp or .ssd file (relative to the recipe), or the "
            "inline table [plant.system] (components, connections \"a.y -> b.u\", inputs, outputs, step, master = "
            "'gauss-seidel' or 'jacobi'); variables are then named 'component.variable'"))
    fmi_version: int | None = field(default=None, metadata=_meta(doc="2 or 3: which build of a bundled plant",
                                                                  ge=2, le=3))
    step: float | None = field(default=None, metadata=_meta(unit="s", doc="communication step (default: the "
                                                                         "FMU's default experiment)", gt=0.0))
    ilc_input: tuple[str, ...] | None = field(default=None, metadata=_meta(doc="FMU inputs that receive the "
                                                                               "ILC signal"))
    measured: tuple[str, ...] | None = field(default=None, metadata=_meta(doc="FMU outputs that are measured"))
    controlled: tuple[str, ...] | None = field(default=None, metadata=_meta(doc="FMU outputs that are "
                                                                                "controlled"))
    ilc_enters: typing.Literal["reference", "input", "connection"] = field(default="reference", metadata=_meta(
        doc="'reference': the FMU input is r + u_k; 'input': the FMU input is u_k itself; 'connection' (a system): "
            "u_k is added onto the connection whose source or destination ilc_input names"))
    learn_from: typing.Literal["measured", "controlled"] = field(default="measured", metadata=_meta(
        doc="error the learner sees: r - y (measured) or r - z (controlled, simulation only)"))
    parameters: dict = field(default_factory=dict, metadata=_meta(
        doc="FMU parameters by name; an FMI 3 array whole, as a flat row-major list or a nested list of its shape "
            "(A = [[0.0, 1.0], [-4.0, -2.0]]), or by element with zero-based indices (\"A[1,0]\" = -4.0); "
            "structural parameters (array sizes) are set first, in configuration mode"))
    isolate: typing.Literal["auto", "always", "never"] = field(default="auto", metadata=_meta(
        doc="run the FMU in a child process, so a native crash ends the run cleanly: 'auto' for FMUs not built "
            "by cosim"))
    units: dict[str, str] = field(default_factory=dict, metadata=_meta(
        doc="the unit expected of a variable, by name (e.g. { arm_angle = \"rad\" }); a mismatch is an error, a "
            "variable the FMU gives no unit takes this one (noted in summary.json)"))
    accept_step: bool = field(default=False, metadata=_meta(
        doc="run at [plant] step even where the FMU advises against it: no warning for a step off its "
            "fixedInternalStepSize grid (FMI 3.0 makes that grid advice), no refusal of a step other than the "
            "only one an FMU without variable steps declares"))
    timeout: float | None = field(default=None, metadata=_meta(
        unit="s", doc="wall-clock limit of opening an isolated FMU and of each of its trials; past it the FMU's "
                      "process is killed and the run fails (exit 4). Default: 60 s for opening and the first trial, "
                      "then max(10 s, 20 x the first trial's time)", gt=0.0))


@dataclass(frozen=True)
class ReferenceSection:
    samples: int | None = field(default=None, metadata=_meta(doc="N, samples per trial", ge=2, le=10**8))
    duration: float | None = field(default=None, metadata=_meta(unit="s", doc="trial length; N = duration/h + 1 "
                                                                "(at most 1e8 samples)", gt=0.0))
    channels: tuple[object, ...] = ()   # one generator per channel, filled by parse_recipe


@dataclass(frozen=True)
class ModelSection:
    """The learner's nominal model: one spec for every channel, or one per channel."""

    channels: tuple[object, ...] = ()


@dataclass(frozen=True)
class LearnerSection:
    kind: str
    params: object    # the learner's own frozen parameter dataclass


@dataclass(frozen=True)
class LogSection:
    rerun: bool = field(default=True, metadata=_meta(doc="write run.rrd"))
    signals: tuple[str, ...] = field(default=("r", "y", "z", "u", "e"), metadata=_meta(
        doc="per-trial signals to log to rerun: any of r, y, z, u, e"))
    error_map: bool = field(default=True, metadata=_meta(doc="log log10|e| over (iteration x time)"))
    path3d: tuple[str, ...] = field(default=(), metadata=_meta(
        doc="three FMU outputs (x, y, z) drawn in rerun as a 3-D path, desired vs trial k; empty: the "
            "controlled (or measured) outputs named *x, *y, *z in m, if any"))
    plot: bool = field(default=True, metadata=_meta(doc="write errors.png"))


@dataclass(frozen=True)
class EvaluateSection:
    """``[evaluate]``: one extra trial after the last, on another reference, with the learned feedforward and no
    learning (cosim.loop.evaluate_transfer)."""

    reference: ReferenceSection
    step: float | None = field(default=None, metadata=_meta(
        unit="s", doc="the sample time the new reference is meant for; must be the plant's step (the learned "
                      "feedforward is in samples of it)", gt=0.0))


@dataclass(frozen=True)
class Recipe:
    path: Path
    raw: dict
    run: RunSection
    plant: PlantSection
    reference: ReferenceSection
    learner: LearnerSection
    log: LogSection
    model: ModelSection | None = None
    disturbance: object = None      # a cosim.disturbance.DisturbanceSection, when the recipe has one
    sweep: object = None            # a cosim.sweep.SweepSection, when the recipe has one
    evaluate: EvaluateSection | None = None

    @property
    def base(self) -> Path:
        return self.path.parent


_SECTIONS = ("run", "plant", "reference", "model", "learner", "disturbance", "log", "sweep", "evaluate")
_LOG_SIGNALS = ("r", "y", "z", "u", "e")


def _parse_reference(raw: dict, where: str) -> ReferenceSection:
    from .references import REFERENCES

    if not isinstance(raw, dict):
        raise RecipeError(f"{where}: expected a table but was {_describe(raw)}")
    length = {k: raw[k] for k in ("samples", "duration") if k in raw}
    section = parse_table(ReferenceSection, length, where)
    if (section.samples is None) == (section.duration is None):
        raise RecipeError(f"{where}: expected exactly one of 'samples' or 'duration' but found "
                          f"{'both' if section.samples is not None else 'neither'}")
    generators = {k: v for k, v in raw.items() if k not in length}
    return dataclasses.replace(section, channels=_parse_kinds(generators, where, REFERENCES, "reference"))


def _parse_kinds(raw: dict, where: str, kinds: dict, what: str) -> tuple:
    """One spec, or ``channels = [...]`` of specs, each a ``kind`` from ``kinds`` and its keys."""
    if not isinstance(raw, dict):
        raise RecipeError(f"{where}: expected a table but was {_describe(raw)}")
    if "channels" in raw:
        specs = raw["channels"]
        if not isinstance(specs, list) or not specs or not all(isinstance(s, dict) for s in specs):
            raise RecipeError(f"{where} channels: expected a non-empty list of tables but was {_describe(specs)}")
        if set(raw) - {"channels"}:
            key = sorted(set(raw) - {"channels"})[0]
            raise RecipeError(f"{where}: key '{key}' belongs inside each entry of channels")
        labelled = [(f"{where} channels[{i}]", s) for i, s in enumerate(specs)]
    else:
        labelled = [(where, raw)]
    out = []
    for label, spec in labelled:
        kind = spec.get("kind")
        if kind is None:
            raise RecipeError(f"{label}: missing key 'kind' (one of {', '.join(kinds)})")
        if not isinstance(kind, str):
            raise RecipeError(f"{label} kind: expected a string (one of {', '.join(kinds)}) but was {_describe(kind)}")
        if kind not in kinds:
            raise RecipeError(f"{label} kind: unknown {what} '{kind}'{did_you_mean(str(kind), kinds)}; "
                              f"known kinds are: {', '.join(kinds)}")
        out.append(parse_table(kinds[kind], {k: v for k, v in spec.items() if k != "kind"}, f"{label} ({kind})"))
    return tuple(out)


def _parse_learner(raw: dict, where: str) -> LearnerSection:
    from .learners import learner_class

    if not isinstance(raw, dict):
        raise RecipeError(f"{where}: expected a table but was {_describe(raw)}")
    kind = raw.get("kind")
    if not isinstance(kind, str):
        raise RecipeError(f"{where}: missing key 'kind' (the learner's registered name)" if kind is None else
                          f"{where} kind: expected a string but was {_describe(kind)}")
    cls = learner_class(kind, where=f"{where} kind")
    params = parse_table(cls.Params, {k: v for k, v in raw.items() if k != "kind"}, f"{where} ({kind})")
    return LearnerSection(kind=kind, params=params)


def parse_recipe(text: str, path: Path) -> Recipe:
    """Check the TOML text of the recipe at ``path`` and return the frozen :class:`Recipe`."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RecipeError(f"{path}: not valid TOML: {exc}") from None
    return recipe_from_dict(raw, path)


def recipe_from_dict(raw: dict, path: Path) -> Recipe:
    """Check an already-parsed recipe table (e.g. one a sweep has modified) as :func:`parse_recipe` does."""
    path = Path(path)
    label = str(path)
    for key in raw:
        if key not in _SECTIONS:
            raise RecipeError(f"{label}: unknown section [{key}]{did_you_mean(key, _SECTIONS)}; "
                              f"sections are: {', '.join(f'[{s}]' for s in _SECTIONS)}")
    for required in ("plant", "reference", "learner"):
        if required not in raw:
            raise RecipeError(f"{label}: missing section [{required}]")
    run = parse_table(RunSection, raw.get("run", {}), f"{label}: [run]")
    from .folders import check_name, check_output_path

    if run.name:
        check_name(run.name, f"{label}: [run] name")
    else:
        run = dataclasses.replace(run, name=check_name(path.stem, f"{label}: the run's name (the recipe's file name; "
                                                                  "set [run] name)"))
    if run.output:
        check_output_path(run.output, f"{label}: [run] output")
    plant = parse_table(PlantSection, raw["plant"], f"{label}: [plant]")
    if plant.system is not None or plant.ilc_enters == "connection" or not plant.fmu:
        from .fmu.system import check_plant_section

        check_plant_section(plant, f"{label}: [plant]")
    reference = _parse_reference(raw["reference"], f"{label}: [reference]")
    learner = _parse_learner(raw["learner"], f"{label}: [learner]")
    log = parse_table(LogSection, raw.get("log", {}), f"{label}: [log]")
    model = None
    if "model" in raw:
        from .models import MODEL_KINDS

        model = ModelSection(channels=_parse_kinds(raw["model"], f"{label}: [model]", MODEL_KINDS, "model"))
    for s in log.signals:
        if s not in _LOG_SIGNALS:
            raise RecipeError(f"{label}: [log] signals: unknown signal '{s}'{did_you_mean(s, _LOG_SIGNALS)}; "
                              f"expected any of {', '.join(_LOG_SIGNALS)}")
    if len(log.path3d) not in (0, 3):
        raise RecipeError(f"{label}: [log] path3d: expected three FMU outputs (x, y, z) but found {len(log.path3d)}")
    disturbance = _parse_disturbance(raw["disturbance"], f"{label}: [disturbance]") if "disturbance" in raw else None
    sweep = None
    if "sweep" in raw:
        from .sweep import parse_sweep

        sweep = parse_sweep(raw["sweep"], f"{label}: [sweep]")
    evaluate = _parse_evaluate(raw["evaluate"], f"{label}: [evaluate]") if "evaluate" in raw else None
    return Recipe(path=path, raw=raw, run=run, plant=plant, reference=reference, learner=learner, log=log,
                  model=model, disturbance=disturbance, sweep=sweep, evaluate=evaluate)


def _parse_evaluate(raw: dict, where: str) -> EvaluateSection:
    """[evaluate]: a reference in the form of [reference], and optionally the ``step`` it is meant for."""
    if not isinstance(raw, dict):
        raise RecipeError(f"{where}: expected a table but was {_describe(raw)}")
    step = None
    if "step" in raw:
        step = _convert(raw["step"], float, f"{where} step")
        _check_bounds(step, {"gt": 0.0}, f"{where} step")
    reference = _parse_reference({k: v for k, v in raw.items() if k != "step"}, where)
    return EvaluateSection(reference=reference, step=step)


def _parse_disturbance(raw: dict, where: str):
    from .disturbance import DisturbanceSection, NoiseSpec

    if not isinstance(raw, dict):
        raise RecipeError(f"{where}: expected a table but was {_describe(raw)}")
    known = ("load", "measurement", "repeating", "load_on_measured")
    values = {}
    for key, value in raw.items():
        if key not in known:
            raise RecipeError(f"{where}: unknown key '{key}'{did_you_mean(key, known)}; known keys are: "
                              f"{', '.join(known)}")
        if key == "load_on_measured":
            values[key] = _convert(value, bool, f"{where} {key}")
        else:
            values[key] = parse_table(NoiseSpec, value, f"{where} {key}")
    return DisturbanceSection(**values)


#: A recipe is a few kilobytes of TOML; anything this large is not one (and is refused unread).
MAX_RECIPE_BYTES = 4 * 2**20


def read_recipe_text(path: Path) -> str:
    """The text of the recipe file ``path``: a readable regular file of UTF-8 text, at most
    :data:`MAX_RECIPE_BYTES`, with no NUL byte (a binary file); a leading byte-order mark is dropped."""
    if path.is_dir():
        raise RecipeError(f"{path}: is a directory, expected a recipe file (TOML)")
    if not path.exists():
        raise RecipeError(f"{path}: no such recipe file")
    if not path.is_file():
        raise RecipeError(f"{path}: expected a regular recipe file (TOML) but it is a device, socket or pipe")
    try:
        size = path.stat().st_size
        if size > MAX_RECIPE_BYTES:
            raise RecipeError(f"{path}: the recipe file is {size / 2**20:.1f} MiB: expected at most "
                              f"{MAX_RECIPE_BYTES // 2**20} MiB of TOML")
        with open(path, "rb") as fh:
            data = fh.read(MAX_RECIPE_BYTES + 1)
    except OSError as exc:
        raise RecipeError(f"{path}: cannot read the recipe file: {exc.strerror or exc}") from None
    if len(data) > MAX_RECIPE_BYTES:
        raise RecipeError(f"{path}: the recipe file is larger than {MAX_RECIPE_BYTES // 2**20} MiB")
    if b"\x00" in data:
        offset = data.index(b"\x00")
        line = data[:offset].count(b"\n") + 1
        raise RecipeError(f"{path}: expected a TOML text file but found a NUL byte at line {line} (byte {offset}): "
                          "a binary file?")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise RecipeError(f"{path}: expected UTF-8 text but line {line} holds the byte 0x{data[exc.start]:02x} "
                          f"(byte {exc.start}); save the recipe as UTF-8") from None
    text = text.removeprefix("\ufeff")
    if not text.strip():
        raise RecipeError(f"{path}: the recipe file is empty: expected [plant], [reference] and [learner]")
    return text


def load_recipe(path: str | Path) -> Recipe:
    """Read and check a recipe file."""
    path = Path(path)
    return parse_recipe(read_recipe_text(path), path)


# --- documentation, generated from the same dataclasses that check the recipe -------------------


def _default_text(f) -> str:
    if f.default is not dataclasses.MISSING:
        value = f.default
    elif f.default_factory is not dataclasses.MISSING:
        value = f.default_factory()
    else:
        return "required"
    if value is None:
        return "—"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, tuple):
        return "[" + ", ".join(repr(v) if isinstance(v, str) else f"{v:g}" if isinstance(v, float) else str(v)
                               for v in value) + "]"
    if isinstance(value, str):
        return f'"{value}"' if value else '""'
    if isinstance(value, dict):
        return "{}"
    return f"{value:g}" if isinstance(value, float) else str(value)


def _table(cls) -> list[str]:
    hints = typing.get_type_hints(cls)
    lines = ["| key | type | unit | default | meaning |", "|---|---|---|---|---|"]
    for f in dataclasses.fields(cls):
        if not f.init or f.name in ("channels", "reference"):
            continue
        kind = " or ".join(_type_name(a) for a in typing.get_args(hints[f.name]) if a is not type(None)) \
            if typing.get_origin(hints[f.name]) in (typing.Union, types.UnionType) else _type_name(hints[f.name])
        bounds = ", ".join(f"{op} {f.metadata[k]:g}" for k, op in (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤"))
                          if k in f.metadata)
        if f.metadata.get("allow_inf"):
            bounds += (", " if bounds else "") + "inf allowed"
        doc = f.metadata.get("doc", "") + (f" ({bounds})" if bounds else "")
        lines.append(f"| `{f.name}` | {kind} | {f.metadata.get('unit', '')} | {_default_text(f)} | {doc} |")
    return lines


def reference_markdown() -> str:
    """The key-by-key reference of the recipe format, as recipes/README.md shows it."""
    from .learners import learner_class, registered_learners
    from .references import REFERENCES

    out = ["<!-- generated by `python -m cosim.recipe`: do not edit by hand -->", ""]
    for title, cls in (("[run]", RunSection), ("[plant]", PlantSection), ("[reference]", ReferenceSection)):
        out += [f"### `{title}`", "", *_table(cls), ""]
    out += ["Besides `samples` or `duration`, `[reference]` holds one generator (`kind = ...` and its keys) "
            "or `channels = [{ kind = ... }, ...]`, one per channel.", ""]
    for kind, cls in REFERENCES.items():
        doc = " ".join((cls.__doc__ or "").split())
        out += [f"#### reference `kind = \"{kind}\"`", "", doc, "", *_table(cls), ""]
    from .models import MODEL_KINDS

    out += ["### `[model]`", "", "The learner's nominal model, kept apart from the plant: one `kind = ...` with its "
            "keys, or `channels = [{ kind = ... }, ...]`, one per channel.", ""]
    for kind, cls in MODEL_KINDS.items():
        doc = " ".join((cls.__doc__ or "").split())
        out += [f"#### model `kind = \"{kind}\"`", "", doc, "", *_table(cls), ""]
    for name in registered_learners():
        cls = learner_class(name)
        first = (cls.__doc__ or "").strip().splitlines()[0]
        out += [f"### `[learner]` `kind = \"{name}\"`", "", first, "", *_table(cls.Params), ""]
    from .disturbance import NoiseSpec

    out += ["### `[disturbance]`", "", "`load` (d_k: on the controlled outputs, and on the measured ones unless "
            "`load_on_measured = false`), `measurement` (n_k: on the measured outputs) and `repeating` (a load part "
            "drawn once per run, the same in every trial), each a table of:", "", *_table(NoiseSpec), ""]
    out += ["### `[evaluate]`", "", "After the last trial, one more trial on another reference with the learned "
            "feedforward and no learning (a basis learner's Psi(r*) theta; any other learner's last signal, "
            "replayed), besides the same trial without an ILC signal and with the last signal replayed: `summary.json` `evaluation` "
            "holds `e_rms`, `e_rms_without`, `e_rms_reused` (and `z_rms*`, `theta`). The new reference is given as "
            "`[reference]` is (`samples` or `duration`, one generator or `channels = [...]`), plus:", "",
            *_table(EvaluateSection), ""]
    out += ["### `[log]`", "", *_table(LogSection), ""]
    from .sweep import SweepSection

    out += ["### `[sweep]`", "", "Read by `cosim sweep` only (see its `--runs`, `--grid`, `--workers`, `--scheduler`).",
            "", *_table(SweepSection), ""]
    return "\n".join(out)


def write_reference_markdown(readme: Path) -> None:
    """Replace the generated part of ``readme`` (from its marker comment on) with the current one."""
    text = readme.read_text()
    marker = "<!-- generated by"
    head = text[: text.index(marker)] if marker in text else text.rstrip() + "\n\n"
    readme.write_text(head + reference_markdown() + "\n")


if __name__ == "__main__":
    import sys

    if sys.argv[1:2] == ["--write"]:
        write_reference_markdown(Path(sys.argv[2]))
    else:
        print(reference_markdown())
