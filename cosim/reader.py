"""The one reader of inputs: every file that can change a result is read here, hashed, and listed.

A recipe, the FMU it runs, an ``.ssp`` and the ``.ssd``, ``.ssv`` and ``.ssm`` files of a system, a
CSV reference, a measured trial: each is opened by :func:`read` (the bytes, for cosim to parse) or
:func:`hash_file` (a file a library opens by its path, such as an FMU archive that fmpy unpacks),
and nowhere else.  Both check what the path is before reading it (a folder, a named pipe or a
device is called what it is, and a pipe is never opened), bound its size, and enter it — its
resolved path, its role, its SHA-256 — in every :class:`Ledger` that is recording.

What reads the ledgers:

- a run's provenance (:func:`cosim.loop.run_provenance`) names every file its plant and task were
  made of, with its digest, so ``cosim run --resume``, ``cosim step`` and a sweep's reuse of its
  finished runs compare exactly the files that were read, not a list kept apart;
- a run's manifest lists them with their paths (``inputs``), which ``tests/test_reader_audit.py``
  holds against every file Python opened during the run (an audit hook), so a new surface that
  reads around this module fails the suite;
- a sweep on a cluster ships what the ledger of each point holds, and refuses to start when a file
  read cannot be shipped.

Files unpacked from an archive (the members of an ``.ssp``) are named by the archive and their
member path (``system.ssp!/resources/a.ssv``): their bytes come from the archive's, already hashed,
and the temporary folder they sit in means nothing once the run ends.
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import os
import stat
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from .errors import CosimError, RecipeError

#: the largest input file read into memory whole (an FMU that a library opens by path is only hashed)
MAX_READ_BYTES = 64 * 2**20
_BLOCK = 1 << 20


@dataclass(frozen=True)
class Entry:
    """One input file as it was read.

    Attributes
    ----------
    path : str
        The resolved absolute path read.
    role : str
        What it is to the run (``recipe``, ``FMU``, ``system file``, ``parameter set``, ``CSV
        reference``, ``measured file``, ...).
    sha256 : str
        The SHA-256 of the bytes read.
    size : int
        Their length.
    name : str or None
        How provenances name it when its path is not the right name (a bundled plant's build in
        the cache is named by the plant); None: by its path.
    """

    path: str
    role: str
    sha256: str
    size: int
    name: str | None = None


class Ledger:
    """The input files read while it records (see :func:`recording`), in the order first read."""

    def __init__(self) -> None:
        self.entries: dict[str, Entry] = {}
        #: extraction folders of archives read while recording: folder -> the archive's path
        self.archives: dict[str, str] = {}

    def add(self, entry: Entry) -> None:
        known = self.entries.get(entry.path)
        if known is None or known.name is None:
            self.entries[entry.path] = entry

    def merge(self, other: Ledger | None) -> Ledger:
        if other is not None:
            for entry in other.entries.values():
                self.add(entry)
            self.archives.update(other.archives)
        return self

    def archive_of(self, path: str) -> tuple[str, str] | None:
        """(archive path, member path) when ``path`` lies in an archive's extraction folder."""
        for folder, archive in self.archives.items():
            if path.startswith(folder.rstrip("/") + "/"):
                return archive, path[len(folder.rstrip("/")) + 1:]
        return None

    def names(self, base: Path | None = None) -> dict[str, Entry]:
        """Every entry by the name a provenance gives it: ``role name``, the name being the entry's
        own, else its path relative to ``base`` when inside it, an archive member as
        ``archive!/member``, else the absolute path."""
        out = {}
        for entry in self.entries.values():
            out[f"{entry.role} {self.display(entry, base)}"] = entry
        return out

    def display(self, entry: Entry, base: Path | None = None) -> str:
        if entry.name is not None:
            return entry.name
        inside = self.archive_of(entry.path)
        if inside is not None:
            archive, member = inside
            known = self.entries.get(archive)
            shown = self.display(known, base) if known is not None else archive
            return f"{shown}!/{member}"
        return _relative(entry.path, base)

    def listing(self, base: Path | None = None) -> list[dict]:
        """The manifest's ``inputs``: every entry with its path, role, name and digest."""
        return [{"name": name, "role": e.role, "path": e.path, "sha256": e.sha256, "size": e.size}
                for name, e in self.names(base).items()] + \
               [{"name": f"extracted {self.display(self.entries[a], base) if a in self.entries else a}",
                 "role": "extraction folder", "path": folder, "sha256": None, "size": None}
                for folder, a in self.archives.items()]


def _relative(path: str, base: Path | None) -> str:
    if base is not None:
        try:
            return Path(path).relative_to(Path(base).resolve()).as_posix()
        except ValueError:
            pass
    return path


_RECORDING: contextvars.ContextVar[tuple[Ledger, ...]] = contextvars.ContextVar("cosim_reader_ledgers", default=())


@contextlib.contextmanager
def recording(ledger: Ledger | None = None) -> Iterator[Ledger]:
    """Record every input read inside the ``with`` block into ``ledger`` (a new one by default),
    and into every ledger already recording around it."""
    ledger = Ledger() if ledger is None else ledger
    token = _RECORDING.set(_RECORDING.get() + (ledger,))
    try:
        yield ledger
    finally:
        _RECORDING.reset(token)


def _enter(entry: Entry) -> None:
    for ledger in _RECORDING.get():
        ledger.add(entry)


def extracted(folder: str | Path, archive: str | Path) -> None:
    """Say that ``folder`` holds the members of the (already read) ``archive``."""
    folder, archive = str(Path(folder).resolve()), str(Path(archive).resolve())
    for ledger in _RECORDING.get():
        ledger.archives[folder] = archive


def describe(path: Path) -> str | None:
    """What ``path`` is when it is not a regular file (``a folder``, ``a named pipe (FIFO)`` ...),
    ``no such file`` when nothing is there, None for a regular file (links followed)."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return "no such file" if not os.path.lexists(path) else "a symbolic link to nothing (its target is missing)"
    except NotADirectoryError:
        return "no such file (a parent of it is a file)"
    except OSError as exc:
        return f"unreadable ({exc.strerror or exc})"
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a named pipe (FIFO)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"


def _open(path: Path, role: str, where: str, error: type[CosimError]) -> tuple[int, int]:
    """A descriptor of the regular file ``path`` and its size; never blocks on a pipe."""
    what = describe(path)
    if what is not None:
        raise error(f"{where}: expected a {role} (a regular file) but {path} is {what}")
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC | os.O_NONBLOCK)
    except OSError as exc:
        raise error(f"{where}: cannot read the {role} {path}: {exc.strerror or exc}") from None
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):        # swapped between the look and the open
        os.close(fd)
        raise error(f"{where}: expected a {role} (a regular file) but {path} is not one")
    return fd, info.st_size


def read(path: str | os.PathLike, role: str, *, where: str | None = None, limit: int = MAX_READ_BYTES,
         error: type[CosimError] = RecipeError) -> bytes:
    """The bytes of the input file ``path``, recorded (see the module docstring).

    Parameters
    ----------
    path : path-like
        The file.
    role : str
        What it is (named in messages and in the manifest).
    where : str, optional
        What names it in messages (the recipe key, say); default its path.
    limit : int
        The most bytes accepted: a larger file is refused unread.
    error : type
        The :class:`~cosim.errors.CosimError` raised when it cannot be read.
    """
    path = Path(path)
    where = where or str(path)
    fd, size = _open(path, role, where, error)
    try:
        if size > limit:
            raise error(f"{where}: the {role} is {_size(size)}: expected at most {_size(limit)}")
        chunks, total = [], 0
        while chunk := os.read(fd, _BLOCK):
            total += len(chunk)
            if total > limit:
                raise error(f"{where}: the {role} grew past {_size(limit)} while it was read")
            chunks.append(chunk)
    except OSError as exc:
        raise error(f"{where}: cannot read the {role} {path}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    _enter(Entry(str(path.resolve()), role, hashlib.sha256(data).hexdigest(), len(data)))
    return data


def hash_file(path: str | os.PathLike, role: str, *, where: str | None = None, name: str | None = None,
              error: type[CosimError] = RecipeError) -> str:
    """The SHA-256 of the input file ``path``, which a library then opens by its path (an FMU
    archive); recorded like :func:`read`, ``name`` (optional) naming it in provenances."""
    path = Path(path)
    where = where or str(path)
    fd, _ = _open(path, role, where, error)
    digest, total = hashlib.sha256(), 0
    try:
        while chunk := os.read(fd, _BLOCK):
            digest.update(chunk)
            total += len(chunk)
    except OSError as exc:
        raise error(f"{where}: cannot read the {role} {path}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    sha = digest.hexdigest()
    _enter(Entry(str(path.resolve()), role, sha, total, name))
    return sha


def _size(n: int) -> str:
    return f"{n / 2**20:.1f} MiB" if n >= 2**20 else f"{n} bytes"
