"""The FMU build pipeline: valid FMUs, one source of truth, a cache that compiles only what changed."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from cosim.fmu import build as fmu_build
from cosim.errors import BuildError

PLANTS = fmu_build.bundled_plants()


def test_the_bundled_plants_are_there():
    assert {"two_mass", "lti"} <= set(PLANTS)


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", PLANTS)
def test_every_bundled_fmu_validates_with_zero_problems(name, version):
    fmu = fmu_build.build_fmu(name, version).path
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    assert md.fmiVersion == ("2.0" if version == 2 else "3.0")
    assert md.coSimulation.canGetAndSetFMUstate and not md.coSimulation.canBeInstantiatedOnlyOncePerProcess


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", PLANTS)
def test_model_description_follows_the_variable_table(name, version):
    table = fmu_build.load_table(name)
    md = read_model_description(str(fmu_build.build_fmu(name, version).path))
    declared = {v.name: v for v in md.modelVariables}
    assert set(declared) == {"time", *(v.name for v in table.variables)}
    for v in table.variables:
        assert declared[v.name].valueReference == table.value_reference(v.name)
        assert declared[v.name].causality == v.causality
        if v.start is not None and v.type == "Real":
            assert float(declared[v.name].start) == v.start
    assert float(md.defaultExperiment.stepSize) == table.step


def _build_all(env_root):
    return {(r.name, r.fmi_version): r.compiled for r in
            (fmu_build.build_fmu(n, v) for n in fmu_build.bundled_plants() for v in (2, 3))}


@pytest.mark.slow     # over 8 s on two cores; run with -m slow
def test_cache_compiles_nothing_twice_and_rebuilds_only_the_edited_plant(tmp_path, monkeypatch):
    sources = tmp_path / "fmus"
    shutil.copytree(fmu_build.source_root(), sources)
    monkeypatch.setenv("COSIM_FMU_SOURCES", str(sources))
    monkeypatch.setenv("COSIM_CACHE_DIR", str(tmp_path / "cache"))
    first = _build_all(sources)
    assert all(first.values())
    assert not any(_build_all(sources).values())
    with open(sources / "two_mass" / "model.c", "a") as fh:
        fh.write("\n/* an edit */\n")
    third = _build_all(sources)
    assert third == {key: key[0] == "two_mass" for key in third}
    # the stale build is replaced, not kept beside the new one
    assert len(list((tmp_path / "cache" / "fmus" / "two_mass").glob("fmi2-*.fmu"))) == 1


def _cosim(*args, env=None):
    return subprocess.run([sys.executable, "-m", "cosim", *args], capture_output=True, text=True,
                          env={**os.environ, **(env or {})})


def test_cli_build_then_list(tmp_path):
    env = {"COSIM_CACHE_DIR": str(tmp_path)}
    before = _cosim("fmus", "list", env=env)
    assert before.returncode == 0 and "not built" in before.stdout
    built = _cosim("fmus", "build", "lti", env=env)
    assert built.returncode == 0, built.stderr
    assert built.stdout.count(" built ") == 2
    again = _cosim("fmus", "build", "lti", env=env)
    assert again.stdout.count("up to date") == 2
    listing = _cosim("fmus", "list", env=env).stdout
    lines = listing.splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("lti"))
    assert lines[at].split()[1:5] == ["2.0", "3.0", "current", "current"]
    # each current build's file, under its plant: the paths `fmus build` printed
    assert [line.split() for line in lines[at + 1:at + 3]] == [
        ["FMI", f"{v}.0", "at", line.split()[-1]] for v, line in zip((2, 3), built.stdout.splitlines())]
    assert all(Path(line.split()[-1]).is_file() for line in lines[at + 1:at + 3])


def test_missing_compiler_is_one_clear_line(tmp_path):
    result = _cosim("fmus", "build", "lti", env={"COSIM_CACHE_DIR": str(tmp_path), "CC": "no-such-cc"})
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0
    assert "CC='no-such-cc' is not an executable" in result.stderr and "Traceback" not in result.stderr
    bare = _cosim("fmus", "build", "lti", env={"COSIM_CACHE_DIR": str(tmp_path), "PATH": str(tmp_path)})
    assert bare.returncode == 2 and "no C compiler found" in bare.stderr and "Traceback" not in bare.stderr


def test_compile_error_is_one_line_naming_the_plant(tmp_path, monkeypatch):
    sources = tmp_path / "fmus"
    shutil.copytree(fmu_build.source_root(), sources)
    (sources / "lti" / "model.c").write_text("this is not C;\n")
    monkeypatch.setenv("COSIM_FMU_SOURCES", str(sources))
    monkeypatch.setenv("COSIM_CACHE_DIR", str(tmp_path / "cache"))
    with pytest.raises(BuildError, match=r"compiling plant 'lti' \(FMI 2.0\) failed: .*error"):
        fmu_build.build_fmu("lti", 2)


def test_unknown_plant_name_suggests_the_close_one():
    with pytest.raises(BuildError, match=r"unknown bundled plant 'two_mas' \(did you mean 'two_mass'\?\)"):
        fmu_build.build_fmu("two_mas")


def test_the_listing_columns_line_up_for_names_longer_than_twelve(tmp_path):
    """Every row's state starts under its header, however long the longest plant name
    (two_mass_controller has 19 characters), in `fmus list` and in `fmus build`."""
    env = {"COSIM_CACHE_DIR": str(tmp_path)}
    assert max(map(len, PLANTS)) > 12
    header, *rows = _cosim("fmus", "list", env=env).stdout.splitlines()
    at = {column: header.index(column) for column in ("FMI ", "FMI 2.0", "FMI 3.0", "description")}
    assert header.index("FMI ") == max(map(len, PLANTS)) + 1
    assert [row[:at["FMI "]].rstrip() for row in rows] == PLANTS
    for row in rows:
        assert row[at["FMI "]:at["FMI 2.0"]] == "2.0 3.0  "
        assert row[at["FMI 2.0"]:at["FMI 3.0"]] == f"{'not built':10s} " and row[at["FMI 2.0"] - 1] == " "
        assert row[at["description"] - 1] == " " and row[at["description"]] != " "
    built = _cosim("fmus", "build", "lti", "two_mass_controller", "--fmi", "2", env=env)
    assert built.returncode == 0, built.stderr
    lines = built.stdout.splitlines()
    assert [line.index(" FMI 2.0") for line in lines] == [len("two_mass_controller")] * 2
