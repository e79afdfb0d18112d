"""Opening an FMU archive without trusting it.

An FMU is a zip file from somebody else's tool.  Before anything is written, :func:`safe_extract`
checks every member: no absolute paths or drive letters, no ``..`` components, no backslash paths
that would climb out, no symbolic links, not too many members, and no zip bomb (a total
uncompressed size over a limit, or a large member with a suspicious compression ratio).  Only then
does it extract, into ``dest`` and nowhere else, counting the bytes it actually inflates (a
header that lies about a member's size does not get past the limit either).

:func:`read_description` reads ``modelDescription.xml`` straight from the archive with the same
distrust, and :func:`check_binary` refuses, before anything is loaded, an FMU that has no shared
library for this platform (naming the platforms it has) or that offers neither FMI interface.
Every refusal is a :class:`~cosim.errors.PlantError` of one line that names the FMU and, for a
member, the member.
"""

from __future__ import annotations

import os
import re
import stat
import warnings
import zipfile
from pathlib import Path, PurePosixPath

from ..errors import PlantError

MAX_MEMBERS = 10_000
"""More members than this and the archive is refused."""
MAX_TOTAL_BYTES = 2 * 1024**3
"""Largest total uncompressed size (2 GiB)."""
MAX_RATIO = 200.0
"""Largest compression ratio (uncompressed / compressed) of a member of at least RATIO_MIN_BYTES."""
RATIO_MIN_BYTES = 8 * 1024**2
"""Members smaller than this (8 MiB) may compress as well as they like."""
MAX_DESCRIPTION_BYTES = 256 * 1024**2
"""Largest modelDescription.xml read into memory (256 MiB)."""

_CHUNK = 1024 * 1024
_DRIVE = re.compile(r"^[A-Za-z]:")


def _name(fmu_path, label: str | None) -> str:
    return label or Path(fmu_path).name


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def _open(fmu_path, who: str) -> zipfile.ZipFile:
    try:
        return zipfile.ZipFile(fmu_path)
    except FileNotFoundError:
        raise PlantError(f"{who}: no such FMU file") from None
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise PlantError(f"{who}: not a valid FMU archive (expected a zip file): {_one_line(exc)}") from None


def _member_path(info: zipfile.ZipInfo, who: str) -> PurePosixPath | None:
    """The member's path relative to the extraction folder, or None for the archive's root itself."""
    raw = info.filename
    mode = info.external_attr >> 16
    if stat.S_ISLNK(mode):
        raise PlantError(f"{who}: archive member '{raw}' is a symbolic link; an FMU may not contain links")
    name = raw.replace("\\", "/")   # some Windows tools write backslashes: judge them as separators
    if name.startswith("/") or _DRIVE.match(name) or name.startswith("//"):
        raise PlantError(f"{who}: archive member '{raw}' has an absolute path; expected a path inside the FMU")
    if "\x00" in name:
        raise PlantError(f"{who}: archive member '{raw}' has a NUL character in its name")
    parts = [p for p in name.split("/") if p not in ("", ".")]
    if ".." in parts:
        raise PlantError(f"{who}: archive member '{raw}' has a '..' component that would leave the extraction "
                         "folder; expected a path inside the FMU")
    if any(":" in p for p in parts):
        raise PlantError(f"{who}: archive member '{raw}' has a ':' in its path (a drive or stream name); "
                         "expected a plain relative path")
    return PurePosixPath(*parts) if parts else None


def check_archive(fmu_path, label: str | None = None, *, max_members: int = MAX_MEMBERS,
                  max_total_bytes: int = MAX_TOTAL_BYTES, max_ratio: float = MAX_RATIO,
                  ratio_min_bytes: int = RATIO_MIN_BYTES) -> list[tuple[zipfile.ZipInfo, PurePosixPath]]:
    """Check every member of an FMU archive without extracting; return (member, relative path) pairs."""
    who = _name(fmu_path, label)
    with _open(fmu_path, who) as zf:
        infos = zf.infolist()
    if len(infos) > max_members:
        raise PlantError(f"{who}: the archive has {len(infos)} members, more than the {max_members} cosim accepts")
    checked, total, seen = [], 0, {}
    for info in infos:
        rel = _member_path(info, who)
        if rel is None:
            continue
        key = rel.as_posix()
        if key in seen and not info.is_dir():
            first = seen[key]
            # some zip tools append a member again instead of replacing it: with the same bytes the
            # archive means one file, with different bytes it is ambiguous which one the FMU is
            if first.file_size == info.file_size and first.CRC == info.CRC and _same_bytes(fmu_path, first, info):
                warnings.warn(f"cosim: {who}: archive member '{info.filename}' appears twice with identical "
                              "contents; extracting it once", stacklevel=2)
                continue
            also = f"'{first.filename}'" if first.filename != info.filename else "the same name"
            raise PlantError(f"{who}: archive member '{info.filename}' appears twice (also as {also}) with "
                             f"different contents ({first.file_size} and {info.file_size} bytes, CRC-32 "
                             f"{first.CRC:08x} and {info.CRC:08x}); expected one file per name")
        seen[key] = info
        total += info.file_size
        if total > max_total_bytes:
            raise PlantError(f"{who}: the archive inflates to more than {max_total_bytes} bytes (at member "
                             f"'{info.filename}'); expected at most that much")
        if info.file_size >= ratio_min_bytes and info.file_size > max_ratio * max(info.compress_size, 1):
            raise PlantError(f"{who}: archive member '{info.filename}' inflates {info.compress_size} bytes to "
                             f"{info.file_size} (ratio {info.file_size / max(info.compress_size, 1):.0f}); "
                             f"expected a ratio of at most {max_ratio:g} for a member this large (a zip bomb?)")
        checked.append((info, rel))
    return checked


def _same_bytes(fmu_path, a: zipfile.ZipInfo, b: zipfile.ZipInfo) -> bool:
    """Whether two members inflate to the same bytes (compared chunk by chunk; an unreadable one differs)."""
    try:
        with zipfile.ZipFile(fmu_path) as zf, zf.open(a) as x, zf.open(b) as y:
            while True:
                chunk = x.read(_CHUNK)
                if chunk != y.read(len(chunk) or 1):
                    return False
                if not chunk:
                    return True
    except (zipfile.BadZipFile, EOFError, ValueError, NotImplementedError, OSError):
        return False


def safe_extract(fmu_path, dest, label: str | None = None, **limits) -> None:
    """Extract the FMU ``fmu_path`` into the folder ``dest`` after checking every member.

    Writes nothing outside ``dest``; raises :class:`PlantError` naming the FMU and the member that
    was refused (see the module docstring for what is refused).  ``limits`` override the module's
    ``max_members``, ``max_total_bytes``, ``max_ratio`` and ``ratio_min_bytes``."""
    who = _name(fmu_path, label)
    max_total = limits.get("max_total_bytes", MAX_TOTAL_BYTES)
    members = check_archive(fmu_path, label, **limits)
    root = Path(dest).resolve()
    root.mkdir(parents=True, exist_ok=True)
    written = 0
    with _open(fmu_path, who) as zf:
        for info, rel in members:
            target = root.joinpath(*rel.parts)
            # belt and braces: whatever the name checks missed, the resolved path must stay inside
            if os.path.commonpath([root, target.resolve()]) != str(root):
                raise PlantError(f"{who}: archive member '{info.filename}' would be written outside the "
                                 "extraction folder")
            if info.is_dir():
                target.mkdir(parents=True, exist_ok=True)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            if target.parent.resolve() != target.resolve().parent or target.is_symlink():
                raise PlantError(f"{who}: archive member '{info.filename}' would be written through a link")
            try:
                with zf.open(info) as src, open(target, "wb") as out:
                    size = 0
                    while chunk := src.read(_CHUNK):
                        size += len(chunk)
                        written += len(chunk)
                        if size > info.file_size or written > max_total:
                            raise PlantError(f"{who}: archive member '{info.filename}' inflates to more than "
                                             f"its header says ({info.file_size} bytes) or past the "
                                             f"{max_total}-byte limit (a zip bomb?)")
                        out.write(chunk)
            except PlantError:
                raise
            except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, ValueError, NotImplementedError,
                    OSError) as exc:
                raise PlantError(f"{who}: archive member '{info.filename}' cannot be extracted (a corrupt "
                                 f"archive?): {_one_line(exc)}") from None


def read_description(fmu_path, label: str | None = None):
    """``modelDescription.xml`` of an FMU archive, read without extracting, as fmpy's ModelDescription.

    Raises ``PlantError`` for a file that is not a zip, an archive without a model description,
    one whose description is too large, and a description that is not well-formed XML or that
    fmpy cannot make sense of; the message is one line."""
    from fmpy.model_description import read_model_description

    who = _name(fmu_path, label)
    with _open(fmu_path, who) as zf:
        try:
            info = zf.getinfo("modelDescription.xml")
        except KeyError:
            raise PlantError(f"{who}: the archive has no modelDescription.xml at its top level; "
                             "expected an FMU (a zip with modelDescription.xml, binaries/ ...)") from None
    if info.file_size > MAX_DESCRIPTION_BYTES:
        raise PlantError(f"{who}: modelDescription.xml inflates to {info.file_size} bytes, more than the "
                         f"{MAX_DESCRIPTION_BYTES} cosim reads")
    try:
        return read_model_description(str(fmu_path), validate=False)
    except Exception as exc:
        detail = _one_line(exc) or type(exc).__name__
        raise PlantError(f"{who}: modelDescription.xml is malformed: {detail}") from None


def interface_refusal(md, label: str) -> str | None:
    """Why cosim cannot run this FMU's interfaces, or None when it offers co-simulation or model
    exchange (FMI 2.0 or 3.0, which cosim integrates between communication points,
    cosim.fmu.model_exchange.ModelExchange)."""
    if md.coSimulation is not None or md.modelExchange is not None:
        return None
    if getattr(md, "scheduledExecution", None) is not None:
        return (f"{label}: the FMU offers only scheduled execution (FMI {md.fmiVersion} <ScheduledExecution>), "
                "which cosim cannot run (expected a <CoSimulation> or <ModelExchange> interface)")
    return (f"{label}: the FMU offers neither co-simulation nor model exchange (its modelDescription.xml has "
            "no <CoSimulation> and no <ModelExchange> element)")


def _platform(fmi_version: int) -> str:
    import fmpy

    return fmpy.platform if fmi_version == 2 else fmpy.platform_tuple


def platforms_in(unzipdir) -> list[str]:
    """The platform folders under ``binaries/`` that hold at least one file (``c-code`` if sources/ has C)."""
    binaries = Path(unzipdir) / "binaries"
    found = sorted(p.name for p in binaries.iterdir() if p.is_dir() and any(f.is_file() for f in p.rglob("*"))) \
        if binaries.is_dir() else []
    if any((Path(unzipdir) / "sources").glob("*.c")):
        found.append("c-code")
    return found


def check_binary(model_description, unzipdir, fmi_version: int, label: str | None = None) -> Path:
    """The shared library the FMU's co-simulation interface needs on this platform; refuse if absent.

    Refuses an FMU with neither interface, and one without ``binaries/<platform>/<modelIdentifier>``
    for this machine, naming the platforms it does have."""
    import fmpy

    md = model_description
    who = label or md.modelName
    reason = interface_refusal(md, who)
    if reason and md.modelExchange is None:
        raise PlantError(reason)
    interface = md.coSimulation or md.modelExchange
    platform = _platform(fmi_version)
    library = Path(unzipdir) / "binaries" / platform / (interface.modelIdentifier + fmpy.sharedLibraryExtension)
    if library.is_file():
        return library
    have = platforms_in(unzipdir)
    other = [p for p in have if p != platform]
    if platform in have:
        detail = f"binaries/{platform}/ has no {library.name}"
    else:
        detail = "it has binaries for: " + (", ".join(other) if other else "no platform at all")
    raise PlantError(f"{who}: no binary for this platform ({platform}): expected "
                     f"binaries/{platform}/{library.name} but {detail}"
                     + ("; cosim does not compile an FMU's C sources" if "c-code" in have else ""))
