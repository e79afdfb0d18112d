"""Hostile and broken FMU archives: refused in one line, nothing written outside the extraction folder."""

import os
import re
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import pytest

from cosim.fmu import build as fmu_build
from cosim.errors import PlantError
from cosim.fmu.archive import check_binary, read_description, safe_extract
from cosim.plant import FmuPlant

sys.path.insert(0, str(Path(__file__).resolve().parent))
from faulty import build_faulty  # noqa: E402

# archive fault -> the exact message FmuPlant(path) gives (after "<name>.fmu: "); {out} is tmp_path/outside
REFUSED = {
    "absolute_path": "archive member '{out}/escaped_absolute.txt' has an absolute path; expected a path inside the FMU",
    "dotdot_path": "archive member 'resources/../../escaped_dotdot.txt' has a '..' component that would leave the "
                   "extraction folder; expected a path inside the FMU",
    "backslash_path": "archive member '..\\escaped_backslash.txt' has a '..' component that would leave the "
                      "extraction folder; expected a path inside the FMU",
    "symlink_member": "archive member 'resources/outside' is a symbolic link; an FMU may not contain links",
    "missing_binary": "no binary for this platform (linux64): expected binaries/linux64/lti.so but it has binaries "
                      "for: darwin64, win64",
    # a model-exchange description over a co-simulation binary: accepted as FMI 2.0 model exchange, refused
    # when fmpy finds the binary lacks the model-exchange functions
    "model_exchange_only": "cannot instantiate: the binary does not export fmi2CompletedIntegratorStep, which its "
                           "<ModelExchange> interface needs",
    "no_interface": "the FMU offers neither co-simulation nor model exchange (its modelDescription.xml has no "
                    "<CoSimulation> and no <ModelExchange> element)",
    "malformed_description": "modelDescription.xml is malformed: AttValue: ' expected, line 89, column 62 "
                             "(modelDescription.xml, line 89)",
    "no_description": "the archive has no modelDescription.xml at its top level; expected an FMU (a zip with "
                      "modelDescription.xml, binaries/ ...)",
    "zip_bomb": "archive member 'resources/bomb.bin' inflates {csize} bytes to 67108864 (ratio {ratio}); expected "
                "a ratio of at most 200 for a member this large (a zip bomb?)",
    "not_a_zip": "not a valid FMU archive (expected a zip file): File is not a zip file",
    "truncated_archive": "not a valid FMU archive (expected a zip file): File is not a zip file",
    "corrupt_member": "archive member 'binaries/linux64/lti.so' cannot be extracted (a corrupt archive?): "
                      "Bad CRC-32 for file 'binaries/linux64/lti.so'",
    "too_many_members": "the archive has 10004 members, more than the 10000 cosim accepts",
}
EXTRACTION = {"absolute_path", "dotdot_path", "backslash_path", "symlink_member", "zip_bomb", "corrupt_member",
              "too_many_members", "not_a_zip", "truncated_archive"}
LINUX64 = sys.platform.startswith("linux") and os.uname().machine == "x86_64"


def expected(name: str, fmu: Path, tmp_path: Path) -> str:
    text = REFUSED[name]
    if name == "zip_bomb":
        info = zipfile.ZipFile(fmu).getinfo("resources/bomb.bin")
        text = text.format(csize=info.compress_size, ratio=f"{info.file_size / info.compress_size:.0f}")
    return f"{fmu.name}: " + text.replace("{out}", (tmp_path / "outside").as_posix())


def files_under(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.fixture
def private_tmpdir(tmp_path, monkeypatch):
    """Send FmuPlant's extraction folder (tempfile.mkdtemp) to a folder of our own, to see what stays."""
    folder = tmp_path / "TMPDIR"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


@pytest.mark.skipif(not LINUX64, reason="the messages name the linux64 platform")
@pytest.mark.parametrize("name", sorted(REFUSED))
def test_plant_refuses_the_faulty_archive_in_one_line_and_leaves_nothing(name, tmp_path, private_tmpdir):
    fmu = build_faulty(name, tmp_path)
    before = files_under(tmp_path)
    with pytest.raises(PlantError) as caught:
        FmuPlant(fmu)
    assert str(caught.value) == expected(name, fmu, tmp_path)
    assert "\n" not in str(caught.value)
    assert files_under(private_tmpdir) == []          # the extraction folder is gone, nothing beside it
    assert files_under(tmp_path) == before            # no escaped_* file, no outside/ folder
    assert not (tmp_path / "outside").exists()


@pytest.mark.parametrize("name", sorted(EXTRACTION))
def test_safe_extract_checks_before_writing_anything(name, tmp_path):
    fmu = build_faulty(name, tmp_path)
    parent = tmp_path / "parent"
    dest = parent / "dest"
    dest.mkdir(parents=True)
    with pytest.raises(PlantError, match=re.escape(fmu.name + ": ")):
        safe_extract(fmu, dest)
    written = files_under(parent)
    if name == "corrupt_member":   # refused while inflating: what was written so far is inside dest
        assert written[0] == "dest" and all(p.startswith("dest/") for p in written[1:]), written
    else:
        assert written == ["dest"], written
    assert not (tmp_path / "outside").exists()
    assert not list(tmp_path.rglob("escaped_*"))


def test_safe_extract_of_a_good_fmu_gives_its_members_byte_for_byte(tmp_path):
    fmu = fmu_build.build_fmu("lti", 2).path
    safe_extract(fmu, tmp_path / "x")
    with zipfile.ZipFile(fmu) as zf:
        names = [n for n in zf.namelist() if not n.endswith("/")]
        extracted = sorted(str(f.relative_to(tmp_path / "x")) for f in (tmp_path / "x").rglob("*") if f.is_file())
        assert extracted == sorted(names)
        for n in names:
            assert (tmp_path / "x" / n).read_bytes() == zf.read(n)


def test_total_size_and_member_count_limits_name_the_numbers(tmp_path):
    fmu = fmu_build.build_fmu("lti", 2).path
    sizes = {i.filename: i.file_size for i in zipfile.ZipFile(fmu).infolist()}
    first = sorted(sizes)[0]   # members in archive order: binaries/... first
    with pytest.raises(PlantError, match=rf"^custom: the archive inflates to more than 100 bytes \(at member "
                                         rf"'{re.escape(first)}'\); expected at most that much$"):
        safe_extract(fmu, tmp_path / "a", "custom", max_total_bytes=100)
    with pytest.raises(PlantError, match=r"^custom: the archive has 3 members, more than the 2 cosim accepts$"):
        safe_extract(fmu, tmp_path / "b", "custom", max_members=2)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_check_binary_names_the_library_it_wanted(tmp_path):
    fmu = fmu_build.build_fmu("lti", 3).path
    md = read_description(fmu)
    safe_extract(fmu, tmp_path / "x")
    import fmpy

    library = check_binary(md, tmp_path / "x", 3)
    assert library == tmp_path / "x" / "binaries" / fmpy.platform_tuple / f"lti{fmpy.sharedLibraryExtension}"
    library.unlink()
    (library.parent / "other.so").write_bytes(b"")
    with pytest.raises(PlantError, match=rf"^lti: no binary for this platform \({fmpy.platform_tuple}\): expected "
                                         rf"binaries/{fmpy.platform_tuple}/lti\.so but binaries/"
                                         rf"{fmpy.platform_tuple}/ has no lti\.so$"):
        check_binary(md, tmp_path / "x", 3)


RECIPE = """[run]
trials = 3
[plant]
fmu = "{fmu}"
ilc_enters = "input"
[reference]
samples = 50
kind = "point_to_point"
[learner]
kind = "heuristic"
"""


@pytest.mark.skipif(not LINUX64, reason="the messages name the linux64 platform")
@pytest.mark.parametrize("name", ["dotdot_path", "missing_binary", "model_exchange_only", "zip_bomb",
                                  "malformed_description"])
def test_cosim_run_on_a_faulty_archive_is_exit_2_and_one_line(name, tmp_path):
    fmu = build_faulty(name, tmp_path)
    recipe = tmp_path / "recipe.toml"
    recipe.write_text(RECIPE.format(fmu=fmu.name))
    tmpdir = tmp_path / "TMPDIR"
    tmpdir.mkdir()
    before = files_under(tmp_path)
    result = subprocess.run([sys.executable, "-m", "cosim", "run", str(recipe), "--output", str(tmp_path / "run"),
                             "-q"], capture_output=True, text=True, env={**os.environ, "TMPDIR": str(tmpdir)})
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr, result.stderr
    assert result.stderr.strip() == f"cosim: error: {recipe}: [plant] {expected(name, fmu, tmp_path)}"
    assert files_under(tmpdir) == []
    assert files_under(tmp_path) == before      # no run folder: the FMU was refused before the first trial
