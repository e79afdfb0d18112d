"""What a path given as an input is, before anything opens it.

Every input a user names (a recipe, an FMU, an ``.ssp``/``.ssd``, a CSV reference, a measured
file) is first classified by :func:`path_kind` (one ``lstat``-free ``stat``: missing, a folder, a
named pipe, a device, a socket or a regular file) and checked against the operating system's
length limits by :func:`check_length`, so that a folder is called a folder, a FIFO is never opened
(an ``open`` on a FIFO blocks until a writer comes) and a path too long for the system is one line
naming the limit, never ``OSError: [Errno 36]`` echoing the whole path.  :func:`require_file` does
both and raises the caller's error class.

Limits (POSIX, as Linux defines them): :data:`NAME_MAX` bytes per path component and
:data:`PATH_MAX` bytes per whole path, both counted in the file system's encoding (UTF-8), so a
name of 128 two-byte characters is 256 bytes and too long.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

from .errors import CosimError, RecipeError

#: Bytes per path component (Linux's ``NAME_MAX``).
NAME_MAX = 255
#: Bytes per whole path, terminating NUL included (Linux's ``PATH_MAX``): a path of 4096 bytes is one too many.
PATH_MAX = 4096

#: UTF-8 bytes of a run's name at most: with the suffixes cosim adds (``-sweep``, a temporary's) within NAME_MAX.
RUN_NAME_MAX_BYTES = 200
#: Bytes a run or sweep folder's path must leave below PATH_MAX for the files cosim writes inside it
#: (e.g. ``/runs/<point>/trials/trial_00000.parquet.tmp``): a folder path leaving less room is refused up front.
INNER_PATH_RESERVE = 200

MISSING, FOLDER, FIFO, DEVICE, SOCKET, FILE = "missing", "folder", "fifo", "device", "socket", "file"


def shorten(text: str, keep: int = 60) -> str:
    """``text`` if at most ``keep`` characters, else its start and end around ``...`` (a message
    names a long path without echoing all of it)."""
    text = str(text)
    if len(text) <= keep:
        return text
    half = (keep - 3) // 2
    return f"{text[:half]}...{text[-half:]} ({len(text)} characters)"


def length_problem(path: str | os.PathLike) -> str | None:
    """Why ``path`` is too long for the operating system (naming the limit), or None."""
    raw = os.fsencode(os.fspath(path))
    if len(raw) >= PATH_MAX:
        return f"the path is {len(raw)} bytes long; the system's limit is PATH_MAX = {PATH_MAX} bytes"
    for i, part in enumerate(p for p in raw.split(b"/") if p):
        if len(part) > NAME_MAX:
            return (f"its {_ordinal(i + 1)} component is {len(part)} bytes long; the system's limit is "
                    f"NAME_MAX = {NAME_MAX} bytes per file or folder name")
    return None


def _ordinal(n: int) -> str:
    return f"{n}{'th' if 10 <= n % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(n % 10, 'th')}"


def check_length(path: str | os.PathLike, where: str, error: type[CosimError] = RecipeError) -> None:
    """Refuse, in one line, a path the operating system cannot use (see :func:`length_problem`)."""
    problem = length_problem(path)
    if problem:
        raise error(f"{where}: {shorten(os.fspath(path))}: {problem}")


def path_kind(path: str | os.PathLike) -> str:
    """``"missing"``, ``"folder"``, ``"fifo"``, ``"device"``, ``"socket"`` or ``"file"`` (a regular
    file), following symbolic links (a dangling link is missing).  Never opens the path; an
    ``OSError`` other than "no such file" (a path too long, a loop of links, no permission to look)
    propagates."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return MISSING
    except NotADirectoryError:           # a component of the path is a file: nothing there
        return MISSING
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return MISSING
        raise
    if stat.S_ISDIR(mode):
        return FOLDER
    if stat.S_ISFIFO(mode):
        return FIFO
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return DEVICE
    if stat.S_ISSOCK(mode):
        return SOCKET
    return FILE


_WHAT_IT_IS = {FOLDER: "is a folder", FIFO: "is a named pipe (FIFO)", DEVICE: "is a device",
               SOCKET: "is a socket"}


def require_file(path: str | os.PathLike, what: str, error: type[CosimError] = RecipeError,
                 where: str | None = None, folder_hint: str = "") -> Path:
    """``path`` as a Path if it is a regular file (after following links), else ``error`` in one line:

    ``"<where>: <path>: no such <what>"``, ``"... is a folder, expected a <what>"``, ``"... is a
    named pipe (FIFO), expected a regular <what>"`` (never opened: that would block), a device or
    a socket likewise, or the length limit it breaks.  ``where`` (optional) prefixes the message;
    ``folder_hint`` is appended when the path is a folder (e.g. how to make an archive of it)."""
    text = os.fspath(path)
    lead = f"{where}: " if where else ""
    problem = length_problem(text) if text else "the path is empty"
    if problem:
        raise error(f"{lead}{shorten(text)}: {problem}")
    try:
        kind = path_kind(text)
    except OSError as exc:
        raise error(f"{lead}{shorten(text)}: cannot look at the {what}: {exc.strerror or exc}") from None
    shown = shorten(text, 200)
    if kind == MISSING:
        raise error(f"{lead}{shown}: no such {what}")
    if kind != FILE:
        article = "an" if what[:1].lower() in "aeiou" or what.startswith(("FMU", "SSP", "SSD", "SSV", "SSM")) else "a"
        expected = f"expected {article} {what}" if kind == FOLDER else f"expected a regular {what}"
        raise error(f"{lead}{shown}: {_WHAT_IT_IS[kind]}, {expected}{folder_hint if kind == FOLDER else ''}")
    return Path(text)


def names_fmu_file(text: str) -> bool:
    """Whether a plant given as ``text`` names a file rather than a bundled plant: it ends in
    ``.fmu`` in any case (``plant.FMU`` is a file, not a plant name), holds a path separator (no
    bundled name does), or is an existing file."""
    text = str(text)
    if text.lower().endswith(".fmu") or "/" in text or os.sep in text:
        return True
    try:
        return path_kind(text) == FILE
    except OSError:
        return True


#: What a folder given as an FMU is told: cosim runs FMU archives, not their extracted trees.
FMU_FOLDER_HINT = (" (an FMU is a zip archive; an extracted FMU folder is not run: zip its contents, "
                   "modelDescription.xml at the top, into a .fmu file)")
