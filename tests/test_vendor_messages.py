"""Issue 13, messages: what a vendor FMU's user reads when something does not fit, each one line."""

import re
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.fmu import build as fmu_build
from cosim.errors import PlantError, did_you_mean
from cosim.fmu.archive import check_archive, safe_extract
from cosim.plant import FmuPlant


def test_a_bare_name_is_matched_against_the_last_component():
    names = ["Axis1.kp", "Axis1.ki", "Axis2.kd", "load.mass"]
    assert did_you_mean("kp", names) == " (did you mean 'Axis1.kp'?)"
    assert did_you_mean("KI", names) == " (did you mean 'Axis1.ki'?)"
    assert did_you_mean("mas", names) == " (did you mean 'load.mass'?)"
    assert did_you_mean("zeta", names) == ""


def _with_description(src: Path, dest: Path, edit) -> Path:
    """A copy of the FMU ``src`` whose modelDescription.xml is ``edit(text)``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == "modelDescription.xml":
                data = edit(data.decode()).encode()
            zout.writestr(info, data)
    return dest


def test_a_scheduled_execution_only_fmu_is_named_as_such(tmp_path):
    src = fmu_build.build_fmu("lti", 3).path
    fmu = _with_description(src, tmp_path / "scheduled.fmu",
                            lambda x: re.sub(r"<CoSimulation\b", "<ScheduledExecution", x, count=1))
    with pytest.raises(PlantError) as info:
        FmuPlant(fmu)
    assert str(info.value) == ("scheduled.fmu: the FMU offers only scheduled execution (FMI 3.0 <ScheduledExecution>), "
                               "which cosim cannot run (expected a <CoSimulation> or <ModelExchange> interface)")


def _with_extra_member(src: Path, dest: Path, name: str, data: bytes) -> Path:
    dest.write_bytes(src.read_bytes())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")          # zipfile's own "Duplicate name" warning
        with zipfile.ZipFile(dest, "a") as zf:
            zf.writestr(name, data)
    return dest


def test_an_exact_duplicate_member_is_accepted_with_a_warning(tmp_path):
    src = fmu_build.build_fmu("lti", 2).path
    name = "modelDescription.xml"
    fmu = _with_extra_member(src, tmp_path / "dup.fmu", name, zipfile.ZipFile(src).read(name))
    with pytest.warns(UserWarning, match=r"^cosim: dup\.fmu: archive member 'modelDescription\.xml' appears twice "
                                         r"with identical contents; extracting it once$"):
        safe_extract(fmu, tmp_path / "out")
    assert (tmp_path / "out" / name).read_bytes() == zipfile.ZipFile(src).read(name)
    with pytest.warns(UserWarning):
        with FmuPlant(fmu) as plant:
            assert np.isfinite(plant.run_trial(np.ones(5)).measured).all()


def test_differing_duplicate_members_are_refused_saying_they_differ(tmp_path):
    src = fmu_build.build_fmu("lti", 2).path
    fmu = _with_extra_member(src, tmp_path / "dup.fmu", "resources/notes.txt", b"first")
    fmu = _with_extra_member(fmu, tmp_path / "dup2.fmu", "resources/notes.txt", b"second!")
    with pytest.raises(PlantError) as info:
        check_archive(fmu)
    crc = [f"{i.CRC:08x}" for i in zipfile.ZipFile(fmu).infolist() if i.filename == "resources/notes.txt"]
    assert str(info.value) == (f"dup2.fmu: archive member 'resources/notes.txt' appears twice (also as the same "
                               f"name) with different contents (5 and 7 bytes, CRC-32 {crc[0]} and {crc[1]}); "
                               "expected one file per name")


# --- the communication step against fixedInternalStepSize (FMI 3.0: advice to the importer) -------

def _coarse(tmp_path) -> Path:
    """two_mass (FMI 3) declaring fixedInternalStepSize = 1 s, though it steps correctly at any step."""
    src = fmu_build.build_fmu("two_mass", 3).path
    return _with_description(src, tmp_path / "coarse.fmu",
                             lambda x: re.sub(r"<CoSimulation\b", '<CoSimulation fixedInternalStepSize="1"', x,
                                              count=1))


@pytest.mark.parametrize("isolate", [False, True])
def test_a_finer_step_than_the_declared_fixed_internal_step_runs_with_a_warning(tmp_path, isolate):
    from cosim.plant import open_plant

    fmu = _coarse(tmp_path)
    u = np.sin(np.linspace(0, 3, 200))
    with open_plant(fmu_build.build_fmu("two_mass", 3).path, step=0.01, isolate="never") as plain:
        expected = plain.run_trial(u).measured
    message = (r"^cosim: coarse\.fmu: communication step 0\.01 s is not a whole multiple of the FMU's fixed internal "
               r"step 1 s; FMI 3\.0 makes fixedInternalStepSize advice to the importer, not a condition of doStep, so "
               r"the FMU decides how it steps \(check its outputs, or set \[plant\] accept_step = true to run this "
               r"step without this warning\)$")
    with pytest.warns(UserWarning, match=message):
        plant = open_plant(fmu, step=0.01, isolate="always" if isolate else "never")
    with plant:
        assert np.array_equal(plant.run_trial(u).measured, expected)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with open_plant(fmu, step=0.01, isolate="never", accept_step=True) as accepted:
            assert np.array_equal(accepted.run_trial(u).measured, expected)


def test_accept_step_is_a_recipe_key(tmp_path):
    from cosim.loop import run_recipe
    from cosim.recipe import load_recipe

    fmu = _coarse(tmp_path)
    recipe = tmp_path / "coarse.toml"
    recipe.write_text(f'[run]\ntrials = 2\n[plant]\nfmu = "{fmu}"\nstep = 0.01\naccept_step = true\n'
                      'measured = ["motor_angle"]\ncontrolled = ["arm_angle"]\n'
                      '[reference]\nduration = 1.0\nkind = "point_to_point"\n[learner]\nkind = "heuristic"\n'
                      '[log]\nrerun = false\nplot = false\n')
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        result = run_recipe(load_recipe(recipe), output=tmp_path / "out")
    assert result.status == "completed"


def test_a_step_other_than_the_only_one_is_refused_unless_accepted(tmp_path):
    src = fmu_build.build_fmu("two_mass", 3).path
    fmu = _with_description(src, tmp_path / "fixed.fmu",
                            lambda x: re.sub(r'canHandleVariableCommunicationStepSize="true"',
                                             'canHandleVariableCommunicationStepSize="false"', x))
    with pytest.raises(PlantError) as info:
        FmuPlant(fmu, step=0.002)
    assert str(info.value) == ("fixed.fmu: the FMU cannot handle a variable communication step and declares 0.001 s, "
                               "but the step asked for is 0.002 s (set [plant] accept_step = true to run it anyway)")
    with FmuPlant(fmu, step=0.002, accept_step=True) as plant:
        assert plant.step == 0.002
