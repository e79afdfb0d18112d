"""A corpus of faulty FMUs, built from our own sources — import it from any test.

``build_faulty(name, tmp_path) -> Path`` returns a fresh ``.fmu`` in ``tmp_path``:

- the run-time faults of ``tests/faulty_fmus/<name>/`` (``error_step``, ``nan_output``,
  ``silent_nan``, ``native_crash``; their parameters choose the trial and step or time), compiled by
  :mod:`cosim.fmu.build` from a temporary copy of ``fmus/common`` plus those folders;
- the archive-level faults of :data:`ARCHIVE_FAULTS`, made by rewriting the zip of the bundled
  ``lti`` FMU (FMI 2.0 by default).

``native_crash`` kills the process that steps it: run it only in a child process.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import stat
import zipfile
from pathlib import Path

from cosim.fmu import build as fmu_build

FAULTY_SOURCES = Path(__file__).resolve().parent / "faulty_fmus"
SOURCE_FAULTS = ("error_step", "nan_output", "silent_nan", "native_crash")

ARCHIVE_FAULTS = {
    "absolute_path": "a member with an absolute path (pointing into <tmp_path>/outside)",
    "dotdot_path": "a member 'resources/../../escaped_dotdot.txt' that climbs out of the extraction folder",
    "backslash_path": "a member '..\\escaped_backslash.txt' whose backslashes climb out",
    "symlink_member": "a symbolic-link member pointing outside",
    "missing_binary": "binaries only for win64 and darwin64",
    "model_exchange_only": "<CoSimulation> replaced by <ModelExchange>",
    "no_interface": "neither <CoSimulation> nor <ModelExchange>",
    "malformed_description": "modelDescription.xml cut in the middle of a tag",
    "no_description": "no modelDescription.xml at all",
    "zip_bomb": "a 64 MiB member of zeros that deflates to ~64 kB",
    "not_a_zip": "a text file named .fmu",
    "truncated_archive": "the zip cut in half (no central directory)",
    "corrupt_member": "the shared library's bytes altered after zipping (bad CRC)",
    "too_many_members": "10001 members",
}

_UNCHECKED = """static int outputs_finite(Instance *m) {
#ifdef FAULTY_UNCHECKED_OUTPUTS
    (void)m;
    return 1;
#endif
"""


@contextlib.contextmanager
def _env(**values):
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def faulty_sources(tmp_path: Path) -> Path:
    """A source tree with our FMI glue and the faulty plants (the glue's output check can be compiled out)."""
    root = Path(tmp_path) / "faulty-sources"
    if not root.exists():
        shutil.copytree(fmu_build.source_root() / "common", root / "common")
        instance = root / "common" / "instance.c"
        text = instance.read_text()
        head = "static int outputs_finite(Instance *m) {\n"
        assert text.count(head) == 1, "fmus/common/instance.c changed: update tests/faulty.py"
        instance.write_text(text.replace(head, _UNCHECKED))
        for name in SOURCE_FAULTS:
            shutil.copytree(FAULTY_SOURCES / name, root / name)
    return root


def _rewrite(src: Path, dst: Path, edit) -> Path:
    """Copy the zip ``src`` to ``dst`` through ``edit(name, data) -> [(info_or_name, data), ...]``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            for name, data in edit(info.filename, zin.read(info)):
                zout.writestr(name, data)
    return dst


def _keep(name, data):
    return [(name, data)]


def _edit_description(change):
    def edit(name, data):
        if name == "modelDescription.xml":
            return [(name, change(data.decode()).encode())]
        return [(name, data)]
    return edit


def _no_cosim(xml: str, replacement: str = "") -> str:
    new, count = re.subn(r"<CoSimulation\b[^>]*/>", replacement, xml)
    assert count == 1, "no <CoSimulation .../> in the generated modelDescription.xml"
    return new


def build_faulty(name: str, tmp_path, fmi_version: int = 2) -> Path:
    """Build the faulty FMU ``name`` (see the module docstring) and return its path in ``tmp_path``."""
    tmp_path = Path(tmp_path)
    target = tmp_path / f"{name}.fmu"
    if name in SOURCE_FAULTS:
        with _env(COSIM_FMU_SOURCES=str(faulty_sources(tmp_path))):
            built = fmu_build.build_fmu(name, fmi_version)
        shutil.copyfile(built.path, target)
        return target
    if name not in ARCHIVE_FAULTS:
        raise KeyError(f"unknown faulty FMU {name!r}; known: {', '.join([*SOURCE_FAULTS, *ARCHIVE_FAULTS])}")
    lti = fmu_build.build_fmu("lti", fmi_version).path
    if name == "not_a_zip":
        target.write_text("this is not a zip archive\n")
        return target
    if name == "truncated_archive":
        data = lti.read_bytes()
        target.write_bytes(data[: len(data) // 2])
        return target
    if name == "absolute_path":
        outside = (tmp_path / "outside" / "escaped_absolute.txt").as_posix()
        return _rewrite(lti, target, lambda n, d: [(n, d)] + ([(outside, b"escaped\n")] if n.endswith(".xml") else []))
    if name in ("dotdot_path", "backslash_path"):
        evil = "resources/../../escaped_dotdot.txt" if name == "dotdot_path" else "..\\escaped_backslash.txt"
        info = zipfile.ZipInfo(evil)   # ZipInfo keeps the name as written (writestr(str) would too)
        return _rewrite(lti, target, lambda n, d: [(n, d)] + ([(info, b"escaped\n")] if n.endswith(".xml") else []))
    if name == "symlink_member":
        info = zipfile.ZipInfo("resources/outside")
        info.create_system = 3
        info.external_attr = (stat.S_IFLNK | 0o777) << 16
        return _rewrite(lti, target, lambda n, d: [(n, d)] + ([(info, b"../../outside")] if n.endswith(".xml") else []))
    if name == "missing_binary":
        def move(n, d):
            if n.startswith("binaries/"):
                stem = Path(n).stem
                return [(f"binaries/win64/{stem}.dll", d), (f"binaries/darwin64/{stem}.dylib", d)]
            return [(n, d)]
        return _rewrite(lti, target, move)
    if name == "model_exchange_only":
        return _rewrite(lti, target, _edit_description(lambda x: _no_cosim(x, '<ModelExchange modelIdentifier="lti" />')))
    if name == "no_interface":
        return _rewrite(lti, target, _edit_description(_no_cosim))
    if name == "malformed_description":
        return _rewrite(lti, target, _edit_description(lambda x: x[: x.index('causality="input"') + 12]))
    if name == "no_description":
        return _rewrite(lti, target, lambda n, d: [] if n == "modelDescription.xml" else [(n, d)])
    if name == "zip_bomb":
        zeros = bytes(64 * 1024**2)
        return _rewrite(lti, target, lambda n, d: [(n, d)] + ([("resources/bomb.bin", zeros)] if n.endswith(".xml") else []))
    if name == "too_many_members":
        return _rewrite(lti, target, lambda n, d: [(n, d)] + (
            [(f"resources/many/{i:05d}.txt", b"") for i in range(10_001)] if n.endswith(".xml") else []))
    if name == "corrupt_member":
        with zipfile.ZipFile(lti) as zin, zipfile.ZipFile(target, "w", zipfile.ZIP_STORED) as zout:
            for info in zin.infolist():
                zout.writestr(info.filename, zin.read(info))
            library = next(zin.read(i) for i in zin.infolist() if i.filename.startswith("binaries/"))
        data = bytearray(target.read_bytes())
        at = data.find(library[1000:1064]) + 10
        data[at] ^= 0xFF
        target.write_bytes(bytes(data))
        return target
    raise AssertionError(name)
