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


def _open(path: Path, what: str, where: str | None, error: type[CosimError]) -> tuple[int, int]:
    """A descriptor of the regular file ``path`` and its size.  What the path is comes first
    (:func:`cosim.paths.require_file`: a folder, a named pipe, a device is called what it is, a path
    too long for the system names the limit), so a pipe is never opened."""
    from .paths import require_file, shorten

    require_file(path, what, error, where)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC | os.O_NONBLOCK)
    except OSError as exc:
        raise error(f"{_lead(where)}{shorten(os.fspath(path), 200)}: cannot read the {what}: "
                    f"{exc.strerror or exc}") from None
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):        # swapped between the look and the open
        os.close(fd)
        raise error(f"{_lead(where)}{shorten(os.fspath(path), 200)}: expected a regular {what}, but it changed "
                    "into something else while cosim opened it")
    return fd, info.st_size


def _lead(where: str | None) -> str:
    return f"{where}: " if where else ""


def read(path: str | os.PathLike, role: str, *, where: str | None = None, limit: int = MAX_READ_BYTES,
         error: type[CosimError] = RecipeError, what: str | None = None) -> bytes:
    """The bytes of the input file ``path``, recorded (see the module docstring).

    Parameters
    ----------
    path : path-like
        The file.
    role : str
        What it is to the run, as the manifest and provenances name it ("CSV reference").
    where : str, optional
        What leads a message (the recipe, a recipe key).
    limit : int
        The most bytes accepted: a larger file is refused unread (its size from ``fstat``), and one
        that grows past it while it is read is refused too.
    error : type
        The :class:`~cosim.errors.CosimError` raised, in one line, when it cannot be read.
    what : str, optional
        What messages call it, when not ``role`` ("CSV file").
    """
    from .paths import shorten

    path, what = Path(path), what or role
    shown = f"{_lead(where)}{shorten(os.fspath(path), 200)}"
    fd, size = _open(path, what, where, error)
    try:
        if size > limit:
            raise error(f"{shown}: the {what} is {_size(size)}: expected at most {_size(limit)}")
        chunks, total = [], 0
        while chunk := os.read(fd, _BLOCK):
            total += len(chunk)
            if total > limit:
                raise error(f"{shown}: the {what} grew past {_size(limit)} while it was read")
            chunks.append(chunk)
    except OSError as exc:
        raise error(f"{shown}: cannot read the {what}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    _enter(Entry(str(path.resolve()), role, hashlib.sha256(data).hexdigest(), len(data)))
    return data


def hash_file(path: str | os.PathLike, role: str, *, where: str | None = None, name: str | None = None,
              error: type[CosimError] = RecipeError) -> str:
    """The SHA-256 of the input file ``path``, which a library then opens by its path (an FMU
    archive); recorded like :func:`read`, ``name`` (optional) naming it in provenances."""
    from .paths import shorten

    path = Path(path)
    fd, _ = _open(path, role, where, error)
    digest, total = hashlib.sha256(), 0
    try:
        while chunk := os.read(fd, _BLOCK):
            digest.update(chunk)
            total += len(chunk)
    except OSError as exc:
        raise error(f"{_lead(where)}{shorten(os.fspath(path), 200)}: cannot read the {role}: "
                    f"{exc.strerror or exc}") from None
    finally:
        os.close(fd)
    sha = digest.hexdigest()
    _enter(Entry(str(path.resolve()), role, sha, total, name))
    return sha


def _size(n: int) -> str:
    if n >= 2**20:
        return f"{n / 2**20:.1f} MiB" if n % 2**20 else f"{n // 2**20} MiB"
    return f"{n} bytes"
