"""What `cosim inspect` proposes runs as pasted, for every FMU of the test suite.

For each FMU the `[plant]` table inspect prints is pasted into a recipe with a one-trial task around it
(a one-minus-cosine reference per channel, the heuristic learner), following only what the table's
own comments say (keep as many outputs as ILC inputs, give the step it marks REQUIRED).  The run then
completes, or it ends in one stderr line that says why, with the exit code of that reason: an FMU that
fails in its trial (exit 4) or one inspect itself refuses (exit 2).  It is never refused for a variable
inspect proposed (the contradiction of issue #29: an ILC input inspect called real and the run did
not).

Not swept: tests/hostile_fmus and tests/malicious_fmu, which hang, flood or attack by design (the
sandbox's tests drive them).  The full sweep is slow (each vendor FMU starts an isolated child); a
representative subset runs by default: a bundled plant, an FMI 3 array FMU and an archive inspect
refuses (the FMU with Float32 and integer I/O is pasted by default in test_fmi3_types.py)."""

import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from cosim.fmu import build as fmu_build

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from faulty import SOURCE_FAULTS, build_faulty  # noqa: E402
from hostile import assert_refused, cli, write_recipe  # noqa: E402
from system_fmus import integer_output, strictly_proper  # noqa: E402
from typed_fmus import build_typed  # noqa: E402

#: lines of a refusal that would contradict inspect: the run refusing a variable inspect proposed
CONTRADICTIONS = ("cannot be the", "no variable '", "is an array of", "expected at least one", "lacks")


def _test_plant(tmp: Path, folder: str, name: str, fmi_version: int, interface: str = "cs") -> Path:
    """A test-only plant of tests/<folder>/<name>, built from a copy of fmus/common beside it."""
    import os

    root = tmp / "sources"
    if not (root / "common").exists():
        shutil.copytree(fmu_build.source_root() / "common", root / "common")
    shutil.copytree(HERE / folder / name, root / name, dirs_exist_ok=True)
    old = os.environ.get("COSIM_FMU_SOURCES")
    os.environ["COSIM_FMU_SOURCES"] = str(root)
    try:
        built = fmu_build.build_fmu(name, fmi_version, interface=interface)
    finally:
        os.environ.pop("COSIM_FMU_SOURCES") if old is None else os.environ.__setitem__("COSIM_FMU_SOURCES", old)
    target = tmp / f"{name}-fmi{fmi_version}-{interface}.fmu"
    shutil.copyfile(built.path, target)
    return target


def _pythonfmu(tmp: Path) -> Path:
    pytest.importorskip("pythonfmu")
    from test_pythonfmu import MODEL

    (tmp / "Axis.py").write_text(MODEL)
    exe = shutil.which("pythonfmu") or str(Path(sys.executable).parent / "pythonfmu")
    subprocess.run([exe, "build", "-f", "Axis.py"], cwd=tmp, check=True, capture_output=True)
    return tmp / "Axis.fmu"


def _integer_outputs_only(tmp: Path) -> Path:
    """The typed FMU without its Float64 and Float32 outputs: what inspect proposes are integers."""
    source = build_typed(tmp)
    out = tmp / "typed_integers.fmu"
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "modelDescription.xml":
                text = data.decode()
                for vr, name in ((5, "y64"), (6, "y32"), (7, "echo32")):
                    text = re.sub(rf'(?m)^ *<Float(64|32) name="{name}".*\n', "", text)
                    text = re.sub(rf'(?m)^ *<(Output|InitialUnknown) valueReference="{vr}".*\n', "", text)
                data = text.encode()
            dst.writestr(info, data)
    return out


def _bundled(name: str, version: int):
    return lambda tmp: (name, ["--fmi", str(version)])


def _file(make):
    return lambda tmp: (str(make(tmp)), [])


RUNS = ("runs", 0, None)
#: id -> (how to make the inspect target and its options, expected outcome, in the default subset)
CASES = {
    **{f"{name}-fmi{v}": (_bundled(name, v), RUNS, (name, v) == ("lti", 2))
       for name in fmu_build.bundled_plants() for v in (2, 3)},
    # lti's defaults are a discrete plant, which its model-exchange build says it cannot integrate: the
    # FMU's own line (its parameters are commented out in the table, as pasted)
    **{f"lti-me-fmi{v}": (_file(lambda tmp, v=v: fmu_build.build_fmu("lti", v, interface="me").path),
                          ("fails", 4, "set discrete = false for model exchange$"), False) for v in (2, 3)},
    "bouncing_ball-me-fmi3": (_file(lambda tmp: _test_plant(tmp, "me_fmus", "bouncing_ball", 3, "me")), RUNS, False),
    "gain_array-fmi3": (_file(lambda tmp: _test_plant(tmp, "array_fmus", "gain_array", 3)), RUNS, True),
    "gain_array-fmi2": (_file(lambda tmp: _test_plant(tmp, "array_fmus", "gain_array", 2)), RUNS, False),
    "statespace-fmi3": (_file(lambda tmp: _test_plant(tmp, "array_fmus", "statespace", 3)), RUNS, False),
    "typed-fmi3": (_file(build_typed), RUNS, False),   # by default in test_fmi3_types.py
    "typed-integer-outputs-fmi3": (_file(_integer_outputs_only), RUNS, False),
    "lti_integer_output-fmi2": (_file(integer_output), RUNS, False),
    "lti_strictly_proper-fmi2": (_file(strictly_proper), RUNS, False),
    "pythonfmu-axis-fmi2": (_file(_pythonfmu), RUNS, False),
    # faulty: each fails in its trial (exit 4, one line), or runs to the end with what it output
    **{f"{name}-fmi{v}": (_file(lambda tmp, name=name, v=v: build_faulty(name, tmp, v)), "faulty", False)
       for name in SOURCE_FAULTS for v in (2, 3)},
    # archives inspect itself refuses, in one line
    "not_a_zip": (_file(lambda tmp: build_faulty("not_a_zip", tmp)), ("inspect refuses", 2, "not a zip|zip"), True),
    "dotdot_path": (_file(lambda tmp: build_faulty("dotdot_path", tmp)), ("inspect refuses", 2, r"\.\."), False),
    "no_interface": (_file(lambda tmp: build_faulty("no_interface", tmp)),
                     ("refused", 2, "neither co-simulation nor model exchange"), False),
    "model_exchange_only": (_file(lambda tmp: build_faulty("model_exchange_only", tmp)),
                            ("refused", 2, "cannot instantiate: the binary does not export "
                                           "fmi2CompletedIntegratorStep"), False),
}


def advised(table: str) -> tuple[str, int]:
    """The table with what its comments ask for done: as many measured and controlled outputs (and ILC
    inputs) as the smallest count, a step where it says REQUIRED; and that count of channels."""
    plant = tomllib.loads(table)["plant"]
    lists = {key: plant[key] for key in ("ilc_input", "measured", "controlled") if key in plant}
    keep = min(map(len, lists.values())) if len(lists) == 3 else 1
    if "# per-channel ILC learns one output per ILC input" in table:
        for key, names in lists.items():
            table = re.sub(rf"(?m)^{key} = .*$", f"{key} = {names[:keep]!r}".replace("'", '"'), table)
    table = table.replace("# step = ...   # s, REQUIRED", "step = 0.01   #", 1)
    return table, keep


def task(channels: int, step: float) -> str:
    period = 20 * step
    one = f'{{ kind = "one_minus_cosine", amplitude = 0.05, period = {period!r}, end = {period!r} }}'
    return (f"\n[run]\ntrials = 1\n\n[reference]\nsamples = 20\nchannels = [{', '.join([one] * channels)}]\n\n"
            '[learner]\nkind = "heuristic"\n\n[log]\nrerun = false   # the recording costs more than the trial\n')


def sweep(case: str, tmp_path: Path) -> None:
    make, expected, _ = CASES[case]
    target, options = make(tmp_path)
    shown = cli(["inspect", target, *options])
    if expected[0] == "inspect refuses":
        assert_refused(shown, expected[1], expected[2])
        return
    assert shown.code == 0, shown.err
    table, channels = advised(shown.out.split("# paste into a recipe:\n", 1)[1])
    step = tomllib.loads(table)["plant"].get("step", 0.01)
    recipe = write_recipe(tmp_path, table + task(channels, step))
    outcome = cli(["run", recipe, "--output", tmp_path / "run"])
    line = outcome.err.strip().splitlines()[-1] if outcome.err.strip() else ""
    assert "Traceback" not in outcome.err and "internal error" not in outcome.err, outcome.err
    assert not any(c in line for c in CONTRADICTIONS), f"the run refuses what inspect proposed: {line}"
    if expected == "faulty":   # a faulty FMU may fail in its trial or run on (a silent NaN is its output)
        assert outcome.code in (0, 3, 4, 5), outcome.err
        if outcome.code == 4:
            assert_refused(outcome, 4)
        return
    if expected[0] in ("refused", "fails"):
        assert_refused(outcome, expected[1], expected[2])
        return
    assert outcome.code in (0, 5), f"exit {outcome.code}: {outcome.err}"
    assert (tmp_path / "run" / "trials" / "trial_00000.parquet").is_file()


@pytest.mark.parametrize("case", [c for c, (_, _, fast) in CASES.items() if fast])
def test_the_pasted_table_runs(case, tmp_path):
    sweep(case, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("case", [c for c, (_, _, fast) in CASES.items() if not fast])
def test_the_pasted_table_runs_for_every_fmu_of_the_suite(case, tmp_path):
    sweep(case, tmp_path)
