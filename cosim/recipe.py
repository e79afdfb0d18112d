"""Recipes: a TOML file read into frozen, validated objects.

The recipe is the only configuration.  Every section is a frozen dataclass whose fields are the
section's keys; :func:`parse_table` checks a TOML table against such a class — unknown keys (with
"did you mean"), types, ranges and choices — and every error is one line naming the file, the key,
what was expected and what was found.  The format is documented key by key in recipes/README.md.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

from .errors import RecipeError, did_you_mean
from .tables import check_bounds, convert, describe, meta, type_name, parse_table


# --- the sections -------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunSection:
    name: str = field(default="", metadata=meta(doc="name of the run (default: the recipe's file name)"))
    trials: int = field(default=10, metadata=meta(
        doc="number of trials (iterations) k = 0 .. trials-1; a run whose trials x samples x channels would not fit "
            "the memory budget (COSIM_MEMORY_BUDGET, default 4 GiB for one trial's arrays) or the disk budget "
            "(COSIM_DISK_BUDGET, default 20 GiB, and the free space) is refused before it starts", ge=1))
    seed: int = field(default=0, metadata=meta(doc="seed of every random choice of the run", ge=0))
    output: str = field(default="", metadata=meta(doc="output folder (default: runs/<name>), relative to "
                                                       "the current directory"))
    divergence_factor: float = field(default=10.0, metadata=meta(
        doc="stop when the learning error's RMS exceeds this multiple of trial 0's (inf: never; a non-finite "
            "error always stops)", gt=1.0, allow_inf=True))
    tolerance: float = field(default=0.0, metadata=meta(
        unit="output unit", doc="stop early once the controlled error's RMS is at most this (0: never)", ge=0.0))


@dataclass(frozen=True)
class PlantSection:
    fmu: str = field(default="", metadata=meta(doc="a bundled plant name or a path to a .fmu file (relative to the "
                                                  "recipe); or give system instead"))
    system: str | dict | None = field(default=None, metadata=meta(
        doc="a system of FMUs instead of one (cosim.fmu.ssp): a .ssp or .ssd file (relative to the recipe), or the "
            "inline table [plant.system] (components, connections \"a.y -> b.u\", inputs, outputs, step, master = "
            "'gauss-seidel' or 'jacobi'); variables are then named 'component.variable'"))
    fmi_version: int | None = field(default=None, metadata=meta(doc="2 or 3: which build of a bundled plant",
                                                                  ge=2, le=3))
    step: float | None = field(default=None, metadata=meta(unit="s", doc="communication step (default: the "
                                                                         "FMU's default experiment)", gt=0.0))
    ilc_input: tuple[str, ...] | None = field(default=None, metadata=meta(doc="FMU inputs that receive the "
                                                                               "ILC signal"))
    measured: tuple[str, ...] | None = field(default=None, metadata=meta(doc="FMU outputs that are measured"))
    controlled: tuple[str, ...] | None = field(default=None, metadata=meta(doc="FMU outputs that are "
                                                                                "controlled"))
    ilc_enters: typing.Literal["reference", "input", "connection"] = field(default="reference", metadata=meta(
        doc="'reference': the FMU input is r + u_k; 'input': the FMU input is u_k itself; 'connection' (a system): "
            "u_k is added onto the connection whose source or destination ilc_input names"))
    learn_from: typing.Literal["measured", "controlled"] = field(default="measured", metadata=meta(
        doc="error the learner sees: r - y (measured) or r - z (controlled, simulation only)"))
    parameters: dict = field(default_factory=dict, metadata=meta(
        doc="FMU parameters by name; an FMI 3 array whole, as a flat row-major list or a nested list of its shape "
            "(A = [[0.0, 1.0], [-4.0, -2.0]]), or by element with zero-based indices (\"A[1,0]\" = -4.0); "
            "structural parameters (array sizes) are set first, in configuration mode"))
    interface: typing.Literal["auto", "co_simulation", "model_exchange"] = field(default="auto", metadata=meta(
        doc="which interface of the FMU to run: 'co_simulation', or 'model_exchange' (integrated by cosim with "
            "CVode, discrete-time inputs set in event mode); 'auto' co-simulation where the FMU offers it, else "
            "model exchange; a bundled plant runs as model exchange from its model-exchange build, where it has one"))
    isolate: typing.Literal["auto", "always", "never", "separate"] = field(default="auto", metadata=meta(
        doc="run the FMU in a child process, so a native crash ends the run cleanly: 'auto' for FMUs not built "
            "by cosim; a system's isolated components share one process, 'separate' gives each its own"))
    units: dict[str, str] = field(default_factory=dict, metadata=meta(
        doc="the unit expected of a variable, by name (e.g. { arm_angle = \"rad\" }); a mismatch is an error, a "
            "variable the FMU gives no unit takes this one (noted in summary.json)"))
    accept_step: bool = field(default=False, metadata=meta(
        doc="run at [plant] step even where the FMU advises against it: no warning for a step off its "
            "fixedInternalStepSize grid (FMI 3.0 makes that grid advice), no refusal of a step other than the "
            "only one an FMU without variable steps declares"))
    timeout: float | None = field(default=None, metadata=meta(
        unit="s", doc="wall-clock limit of opening an isolated FMU and of each of its trials; past it the FMU's "
                      "process is killed and the run fails (exit 4). Default: 60 s for opening and the first trial, "
                      "then max(10 s, 20 x the first trial's time)", gt=0.0))
    sandbox: typing.Literal["auto", "require", "off"] = field(default="auto", metadata=meta(
        doc="how an isolated FMU's process is sandboxed (cosim.fmu.sandbox): 'auto' every layer the machine offers, "
            "the level stated; 'require' refuses to load the FMU below full (exit 2); 'off' isolation only"))
    env: tuple[str, ...] = field(default=(), metadata=meta(
        doc="environment variables an isolated FMU may see (its environment is otherwise minimal): NAME passes "
            "cosim's value, NAME=value sets one"))
    allow_paths: tuple[str, ...] = field(default=(), metadata=meta(
        doc="files or folders (relative to the recipe) an isolated FMU may read besides its own archive, for an "
            "FMU that truly needs data outside it; everything else of the machine's files stays out of its view"))


@dataclass(frozen=True)
class ReferenceSection:
    samples: int | None = field(default=None, metadata=meta(doc="N, samples per trial", ge=2, le=10**8))
    duration: float | None = field(default=None, metadata=meta(unit="s", doc="trial length; N = duration/h + 1 "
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
    rerun: bool = field(default=True, metadata=meta(doc="write run.rrd"))
    signals: tuple[str, ...] = field(default=("r", "y", "z", "u", "e"), metadata=meta(
        doc="per-trial signals to log to rerun: any of r, y, z, u, e"))
    error_map: bool = field(default=True, metadata=meta(doc="log log10|e| over (iteration x time)"))
    path3d: tuple[str, ...] = field(default=(), metadata=meta(
        doc="three FMU outputs (x, y, z) drawn in rerun as a 3-D path, desired vs trial k; empty: the "
            "controlled (or measured) outputs named *x, *y, *z in m, if any"))
    plot: bool = field(default=True, metadata=meta(doc="write errors.png"))


@dataclass(frozen=True)
class EvaluateSection:
    """``[evaluate]``: one extra trial after the last, on another reference, with the learned feedforward and no
    learning (cosim.loop.evaluate_transfer)."""

    reference: ReferenceSection
    step: float | None = field(default=None, metadata=meta(
        unit="s", doc="the sample time the new reference is meant for; must be the plant's step (the learned "
                      "feedforward is in samples of it)", gt=0.0))


#: Monte-Carlo runs per point at most (each is a row per trial in the job files, and a task to schedule).
MAX_RUNS = 10**6


@dataclass(frozen=True)
class SweepSection:
    runs: int = field(default=1, metadata=meta(doc="Monte-Carlo runs per point", ge=1, le=MAX_RUNS))
    time: float | None = field(default=None, metadata={
        "unit": "s", "doc": "when E{eps(t)} and its variance are evaluated (default: the middle of the trial)",
        "ge": 0.0})
    cases: tuple[dict, ...] = field(default=(), metadata={
        "doc": "named variants: tables of 'label' and dotted recipe keys (or whole sections) to override"})
    grid: dict = field(default_factory=dict, metadata={"doc": "dotted recipe key = [values]: the Cartesian product"})


def parse_sweep(raw: dict, where: str) -> SweepSection:
    """The ``[sweep]`` table (read by ``cosim sweep``; cosim.sweep runs it)."""
    section = parse_table(SweepSection, raw, where)
    for i, case in enumerate(section.cases):
        if not isinstance(case, dict):
            raise RecipeError(f"{where} cases[{i}]: expected a table but was {case!r}")
    for key, values in section.grid.items():
        if not isinstance(values, list) or not values:
            raise RecipeError(f"{where} grid.{key}: expected a non-empty list of values but was {values!r}")
    return section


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
    sweep: SweepSection | None = None
    evaluate: EvaluateSection | None = None
    machine: object = None          # a cosim.machine.section.MachineSection: the trials run on a controller
    #: the input files read to make it (its own file; see cosim.reader), for the run's manifest
    reads: object = field(default=None, compare=False, repr=False)

    @property
    def base(self) -> Path:
        return self.path.parent


_SECTIONS = ("run", "plant", "reference", "model", "learner", "disturbance", "log", "sweep", "evaluate", "machine")
_LOG_SIGNALS = ("r", "y", "z", "u", "e")


def _parse_reference(raw: dict, where: str) -> ReferenceSection:
    from .references import REFERENCES

    if not isinstance(raw, dict):
        raise RecipeError(f"{where}: expected a table but was {describe(raw)}")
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
        raise RecipeError(f"{where}: expected a table but was {describe(raw)}")
    if "channels" in raw:
        specs = raw["channels"]
        if not isinstance(specs, list) or not specs or not all(isinstance(s, dict) for s in specs):
            raise RecipeError(f"{where} channels: expected a non-empty list of tables but was {describe(specs)}")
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
            raise RecipeError(f"{label} kind: expected a string (one of {', '.join(kinds)}) but was {describe(kind)}")
        if kind not in kinds:
            raise RecipeError(f"{label} kind: unknown {what} '{kind}'{did_you_mean(str(kind), kinds)}; "
                              f"known kinds are: {', '.join(kinds)}")
        out.append(parse_table(kinds[kind], {k: v for k, v in spec.items() if k != "kind"}, f"{label} ({kind})"))
    return tuple(out)


def _parse_learner(raw: dict, where: str) -> LearnerSection:
    from .learners import learner_class

    if not isinstance(raw, dict):
        raise RecipeError(f"{where}: expected a table but was {describe(raw)}")
    kind = raw.get("kind")
    if not isinstance(kind, str):
        raise RecipeError(f"{where}: missing key 'kind' (the learner's registered name)" if kind is None else
                          f"{where} kind: expected a string but was {describe(kind)}")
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
    if plant.system is not None or plant.ilc_enters == "connection" or not plant.fmu or plant.isolate == "separate":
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
        sweep = parse_sweep(raw["sweep"], f"{label}: [sweep]")
    evaluate = _parse_evaluate(raw["evaluate"], f"{label}: [evaluate]") if "evaluate" in raw else None
    machine = None
    if "machine" in raw:
        from .machine.section import parse_machine

        machine = parse_machine(raw["machine"], f"{label}: [machine]")
    return Recipe(path=path, raw=raw, run=run, plant=plant, reference=reference, learner=learner, log=log,
                  model=model, disturbance=disturbance, sweep=sweep, evaluate=evaluate, machine=machine)


def _parse_evaluate(raw: dict, where: str) -> EvaluateSection:
    """[evaluate]: a reference in the form of [reference], and optionally the ``step`` it is meant for."""
    if not isinstance(raw, dict):
        raise RecipeError(f"{where}: expected a table but was {describe(raw)}")
    step = None
    if "step" in raw:
        step = convert(raw["step"], float, f"{where} step")
        check_bounds(step, {"gt": 0.0}, f"{where} step")
    reference = _parse_reference({k: v for k, v in raw.items() if k != "step"}, where)
    return EvaluateSection(reference=reference, step=step)


def _parse_disturbance(raw: dict, where: str):
    from .disturbance import DisturbanceSection, NoiseSpec

    if not isinstance(raw, dict):
        raise RecipeError(f"{where}: expected a table but was {describe(raw)}")
    known = ("load", "measurement", "repeating", "load_on_measured")
    values = {}
    for key, value in raw.items():
        if key not in known:
            raise RecipeError(f"{where}: unknown key '{key}'{did_you_mean(key, known)}; known keys are: "
                              f"{', '.join(known)}")
        if key == "load_on_measured":
            values[key] = convert(value, bool, f"{where} {key}")
        else:
            values[key] = parse_table(NoiseSpec, value, f"{where} {key}")
    return DisturbanceSection(**values)


#: A recipe is a few kilobytes of TOML; anything this large is not one (and is refused unread).
MAX_RECIPE_BYTES = 4 * 2**20


def read_recipe_text(path: Path) -> str:
    """The text of the recipe file ``path``: a readable regular file of UTF-8 text, at most
    :data:`MAX_RECIPE_BYTES` (larger: refused unread), with no NUL byte (a binary file); a leading
    byte-order mark is dropped.  A folder, a named pipe (never opened) or a device is called what it
    is (:func:`cosim.paths.require_file`)."""
    from . import reader

    data = reader.read(path, "recipe file", limit=MAX_RECIPE_BYTES)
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
    from . import reader

    path = Path(path)
    with reader.recording() as ledger:
        recipe = parse_recipe(read_recipe_text(path), path)
    return dataclasses.replace(recipe, reads=ledger)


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
        kind = " or ".join(type_name(a) for a in typing.get_args(hints[f.name]) if a is not type(None)) \
            if typing.get_origin(hints[f.name]) in (typing.Union, types.UnionType) else type_name(hints[f.name])
        bounds = ", ".join(f"{op} {f.metadata[k]:g}" for k, op in (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤"))
                          if k in f.metadata)
        if f.metadata.get("allow_inf"):
            bounds += (", " if bounds else "") + "inf allowed"
        # a | inside the meaning (max(1, |input|)) would split its cell in Markdown
        doc = (f.metadata.get("doc", "") + (f" ({bounds})" if bounds else "")).replace("|", "\\|")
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
    from .machine.section import MachineSection

    out += ["### `[machine]`", "", "The trials run on a controller over OPC UA instead of the FMU (`cosim run` as "
            "ever; docs/machine-opcua.md): `[plant]` still names the variables, units, step and the model "
            "the learner may use, and `cosim machine serve RECIPE` serves the FMU as such a machine.", "",
            *_table(MachineSection), ""]
    out += ["### `[log]`", "", *_table(LogSection), ""]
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
