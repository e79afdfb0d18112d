"""Every FMI 3 numeric type as I/O, on an FMU of our own (``tests/typed_fmu``, built by typed_fmus.py).

The FMU has Float64, Float32, Int32 and Boolean inputs and Float64, Float32, UInt16, Int32, Int64 and
Boolean outputs: two first-order lags, one in float64 and one in float32 arithmetic, an echo of the
Float32 input as received, and integer counters.  Float32 values cross the boundary converted (an
input rounded to the nearest float32, an output widened exactly), integers are measured as float64,
and an Integer or Boolean ILC input is refused in one line giving the reason."""

import os
import re
import shutil
import sys
import tomllib
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.errors import PlantError
from cosim.fmu import build as fmu_build
from cosim.plant import FmuPlant
from cosim.results import read_trial

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hostile import assert_ok, assert_refused, cli, write_recipe  # noqa: E402
from typed_fmus import build_typed  # noqa: E402

A, A32 = 0.9, np.float32(0.75)   # the start values of the parameters a and a32
TWO_53 = 2.0 ** 53


@pytest.fixture(scope="module")
def typed_fmu(tmp_path_factory):
    return build_typed(tmp_path_factory.mktemp("typed"))


@pytest.fixture(scope="module")
def counter_fmu(tmp_path_factory):
    """tests/typed_fmu/counter's FMI 2.0 build: a lag with an Integer output (from a copy of fmus/common)."""
    root = tmp_path_factory.mktemp("counter-sources")
    shutil.copytree(fmu_build.source_root() / "common", root / "common")
    shutil.copytree(Path(__file__).resolve().parent / "typed_fmu" / "counter", root / "counter")
    old = os.environ.get("COSIM_FMU_SOURCES")
    os.environ["COSIM_FMU_SOURCES"] = str(root)
    try:
        built = fmu_build.build_fmu("counter", 2)
    finally:
        os.environ.pop("COSIM_FMU_SOURCES") if old is None else os.environ.__setitem__("COSIM_FMU_SOURCES", old)
    target = root / "counter.fmu"
    shutil.copyfile(built.path, target)
    return target


def lag64(u: np.ndarray) -> np.ndarray:
    """y[0] = 0, y[n+1] = a y[n] + (1 - a) u[n], in float64 (the FMU's x64)."""
    y = np.zeros(len(u))
    for n in range(len(u) - 1):
        y[n + 1] = A * y[n] + (1.0 - A) * u[n]
    return y


def lag32(u32: np.ndarray) -> np.ndarray:
    """The same lag in float32 arithmetic, on the float32 inputs (the FMU's x32)."""
    y = np.zeros(len(u32), dtype=np.float32)
    for n in range(len(u32) - 1):
        y[n + 1] = A32 * y[n] + (np.float32(1.0) - A32) * u32[n]
    return y


def edited(fmu: Path, folder: Path, name: str, change) -> Path:
    """A copy of ``fmu`` whose modelDescription.xml is ``change(text)``."""
    out = folder / f"{name}.fmu"
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "modelDescription.xml":
                data = change(data.decode()).encode()
            dst.writestr(info, data)
    return out


def test_float32_round_trips_within_float32_precision_and_integers_are_measured_exactly(typed_fmu):
    rng = np.random.default_rng(29)
    n = 200
    u = np.column_stack([rng.standard_normal(n), rng.standard_normal(n) * 10.0 ** rng.integers(-3, 4, n)])
    with FmuPlant(typed_fmu, inputs=["u64", "u32"], measured=["y64", "y32"],
                  controlled=["echo32", "steps", "level", "below"]) as plant:
        assert plant._transfers.typed and plant._native_stepper() is None   # the Python loop converts
        trial = plant.run_trial(u)
    out = trial.outputs
    u32 = u[:, 1].astype(np.float32)
    # the input arrives as the nearest float32: within 2^-24 relative, and not exactly the float64 value
    assert np.array_equal(out["echo32"], u32.astype(np.float64))
    relative = np.abs(out["echo32"] - u[:, 1]) / np.abs(u[:, 1])
    assert relative.max() <= 2.0 ** -24 and (relative > 0).sum() > n // 2
    # the FMU's float32 arithmetic, widened exactly to float64: bit for bit the independent recursion
    assert np.array_equal(out["y32"], lag32(u32).astype(np.float64))
    assert np.array_equal(out["y64"], lag64(u[:, 0]))
    steps = np.arange(n, dtype=float)
    assert np.array_equal(out["steps"], steps)                       # UInt16
    assert np.array_equal(out["below"], TWO_53 - steps)              # Int64 up to 2^53: exact
    assert np.array_equal(out["level"], np.floor(100.0 * lag64(u[:, 0])))   # Int32
    assert np.array_equal(trial.measured, np.column_stack([out["y64"], out["y32"]]))


def test_an_fmi2_integer_output_is_measured(counter_fmu):
    u = np.linspace(0.0, 1.0, 30)
    with FmuPlant(counter_fmu, inputs=["u"], measured=["count"], controlled=["y"]) as plant:
        assert plant._transfers.typed and plant.recorded_names == ["count", "y"]
        trial = plant.run_trial(u)
    assert np.array_equal(trial.measured[:, 0], np.arange(30.0))
    assert np.array_equal(trial.controlled[:, 0], lag64(u))


def test_an_input_beyond_float32_range_is_one_line(typed_fmu):
    with FmuPlant(typed_fmu, inputs=["u32"], measured=["y32"], controlled=["y32"]) as plant:
        with pytest.raises(PlantError, match=r"^typed\.fmu: the input value 1e\+39 for 'u32' is beyond the range of "
                                             r"its type Float32 \(\|u\| <= 3\.402823e\+38\)$"):
            plant.run_trial(np.array([0.0, 1e39, 0.0]))


def test_inspect_proposes_the_real_inputs_and_outputs_and_names_the_rest(typed_fmu, capsys):
    outcome = cli(["inspect", typed_fmu])
    assert_ok(outcome)
    table = outcome.out.split("# paste into a recipe:\n", 1)[1]
    assert tomllib.loads(table)["plant"] == {"fmu": str(typed_fmu.resolve()), "ilc_input": ["u64", "u32"],
                                             "measured": ["y64", "y32", "echo32"],
                                             "controlled": ["y64", "y32", "echo32"], "step": 0.1}
    lines = table.splitlines()
    assert '# integer outputs, measurable too (read as float64, exact up to 2^53): ["steps", "level", "below"]' in lines
    assert "# not ILC inputs (an ILC input must take real values): k (Int32), b (Boolean)" in lines
    assert ("# per-channel ILC learns one output per ILC input (2 ILC inputs, 3 measured, 3 controlled): keep 2 of "
            "the measured outputs and 2 of the controlled outputs, with 2 reference channels") in lines
    assert "interfaces          co-simulation (typed)" in outcome.out
    assert "schema" not in outcome.out.split("\n\n")[0]       # it passes the FMI 3.0 schema: no warning line


TASK = """
[run]
trials = 2

[reference]
samples = 40
channels = [{ kind = "one_minus_cosine", amplitude = 0.25, period = 4.0, end = 4.0 },
            { kind = "one_minus_cosine", amplitude = 0.25, period = 4.0, end = 4.0 }]

[learner]
kind = "heuristic"
kappa = 1.0
delta = 1

[log]
rerun = false
"""


@pytest.mark.parametrize("isolate", ["never", pytest.param("auto", marks=pytest.mark.slow)])
def test_the_pasted_table_as_advised_runs_and_its_trials_are_the_float32_computation(typed_fmu, tmp_path, isolate):
    table = cli(["inspect", typed_fmu]).out.split("# paste into a recipe:\n", 1)[1]
    if isolate != "auto":   # as printed, a vendor FMU runs isolated ("auto"): the slow variant
        table = table.replace("[plant]\n", f'[plant]\nisolate = "{isolate}"\n', 1)
    as_printed = write_recipe(tmp_path, table + TASK, "printed.toml")
    # as printed: the count the pasted comment warns of, refused before any trial
    assert_refused(cli(["run", as_printed, "--output", tmp_path / "printed"]), 2,
                   r"per-channel ILC needs as many reference channels, ILC inputs and learned outputs, but found 2 "
                   r"reference channels, 2 ILC inputs, 3 measured outputs$")
    advised = re.sub(r"(?m)^(measured|controlled) = .*$", r'\1 = ["y64", "y32"]', table)
    recipe = write_recipe(tmp_path, advised + TASK, "advised.toml")
    outcome = cli(["run", recipe, "--output", tmp_path / "run"])
    assert_ok(outcome)
    for k in (0, 1):
        trial = read_trial(tmp_path / "run", k)
        applied = trial["r"] + trial["u"]          # [plant] ilc_enters = "reference", the default
        u32 = applied[:, 1].astype(np.float32)
        assert np.array_equal(trial["y"][:, 0], lag64(applied[:, 0]))
        assert np.array_equal(trial["y"][:, 1], lag32(u32).astype(np.float64))
        assert np.array_equal(trial["outputs"]["echo32"], u32.astype(np.float64))
    assert not np.array_equal(read_trial(tmp_path / "run", 1)["u"], read_trial(tmp_path / "run", 0)["u"])


@pytest.mark.parametrize("key, name, reason", [
    ("ilc_input", "k", "it is Int32, and an ILC input must take real values"),
    ("ilc_input", "b", "it is Boolean, and an ILC input must take real values"),
    ("measured", "on", "it is Boolean, and a measured output must be a number"),
])
def test_an_integer_or_boolean_ilc_input_is_refused_with_the_reason(typed_fmu, tmp_path, key, name, reason):
    io = {"ilc_input": "u64", "measured": "y64", "controlled": "y64"} | {key: name}
    plant = "".join(f'{k} = ["{v}"]\n' for k, v in io.items())
    # in this process (the variable check is the same in an isolated child, but costs a child's start)
    recipe = write_recipe(tmp_path, f'[plant]\nfmu = "{typed_fmu}"\nisolate = "never"\n{plant}\n'
                                    '[run]\ntrials = 1\n\n[reference]\nsamples = 20\nkind = "one_minus_cosine"\n\n'
                                    '[learner]\nkind = "heuristic"\n\n[log]\nrerun = false\n')
    what = {"ilc_input": "input", "measured": "measured output"}[key]
    line = assert_refused(cli(["run", recipe, "--output", tmp_path / "run"]), 2)
    assert f"variable '{name}' cannot be the {what}: {reason}" in line


def test_scheduled_execution_is_named_and_a_schema_violation_warns(typed_fmu, tmp_path):
    scheduled = edited(typed_fmu, tmp_path, "scheduled", lambda t: re.sub(
        r"<CoSimulation [^>]*/>", '<ScheduledExecution modelIdentifier="typed"/>', t))
    outcome = cli(["inspect", scheduled])
    assert_ok(outcome)
    assert "interfaces          scheduled execution (typed, which cosim cannot run)" in outcome.out.splitlines()
    # an attribute the FMI 3.0 schema does not allow: fmpy (unvalidated) reads it, cosim warns and runs it
    flawed = edited(typed_fmu, tmp_path, "flawed", lambda t: t.replace('<Float64 name="u64"',
                                                                      '<Float64 bogus="1" name="u64"'))
    line = next(x for x in cli(["inspect", flawed]).out.splitlines() if x.startswith("schema"))
    assert re.fullmatch(r"schema +WARNING: modelDescription\.xml fails the FMI 3\.0 schema at line 9: Element "
                        r"'Float64', attribute 'bogus': The attribute 'bogus' is not allowed\.", line), line
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with FmuPlant(flawed, inputs=["u64"], measured=["y64"], controlled=["y64"]) as plant:
            assert np.array_equal(plant.run_trial(np.ones(5)).outputs["y64"], lag64(np.ones(5)))
    texts = [str(w.message) for w in caught]
    assert [t for t in texts if "schema" in t] == plant.step_warnings and len(plant.step_warnings) == 1
    assert plant.step_warnings[0].startswith("cosim: flawed.fmu: modelDescription.xml fails the FMI 3.0 schema "
                                             "at line 9: Element 'Float64', attribute 'bogus'")


@pytest.mark.slow
def test_an_isolated_plant_repeats_the_schema_warning_of_its_child(typed_fmu, tmp_path):
    from cosim.fmu.opening import open_plant

    flawed = edited(typed_fmu, tmp_path, "flawed", lambda t: t.replace('<Float64 name="u64"',
                                                                      '<Float64 bogus="1" name="u64"'))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        plant = open_plant(flawed, isolate="always", inputs=["u64"], measured=["y64"], controlled=["y64"])
        try:
            assert type(plant).__name__ == "IsolatedPlant"
        finally:
            plant.close()
    assert [str(w.message) for w in caught if "schema" in str(w.message)] == [
        "cosim: flawed.fmu: modelDescription.xml fails the FMI 3.0 schema at line 9: Element 'Float64', attribute "
        "'bogus': The attribute 'bogus' is not allowed. (cosim runs it as fmpy reads it; check the FMU with its "
        "exporter)"]
