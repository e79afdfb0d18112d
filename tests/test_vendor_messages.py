"""Issue 13, messages: what a vendor FMU's user reads when something does not fit, each one line."""

import json
import re
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim import fmu_build
from cosim.errors import PlantError, did_you_mean
from cosim.fmu_archive import check_archive, safe_extract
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
