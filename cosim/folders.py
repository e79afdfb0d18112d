"""Run and sweep folders: owned, locked, and described by a manifest that every read is checked against.

A folder that cosim writes into is *owned*: it was created by cosim, or it was empty, or it holds a
``cosim-manifest.json`` that says it is a cosim run (or sweep) folder.  Any other existing folder is
refused — cosim never deletes or overwrites a file it did not write, and a fresh run into an owned
folder removes only the files its manifest lists.

The manifest records

- ``provenance``: everything that determines the folder's numbers — the recipe as it ran (after the
  command line's overrides), the SHA-256 of every input file read to make its plant and task (the
  FMU, a system's files, a CSV reference: what :mod:`cosim.reader` recorded), the cosim version and
  a digest of its source — and ``fingerprint``, the SHA-256 of that provenance in canonical JSON;
- ``inputs``: every file read for the folder, with its path, role and SHA-256 (the recipe's own and
  a manual run's measured files included);
- ``files``: every file cosim wrote there, with the SHA-256 of the result files (trials, sweep jobs)
  whose numbers are read back.

Resuming a run and reusing a sweep's finished runs happen only when the provenance computed now is
identical to the recorded one and every file read back matches its checksum; otherwise
:class:`~cosim.errors.ResultsError` (exit 2) says what differs and how to start fresh.

One process at a time holds a folder: an advisory ``flock`` on ``.cosim.lock``, which also names
the holder's PID for the refusal a second process gets.

Every file is written by :mod:`cosim.writer`, relative to a descriptor of the folder: to a new
``.partial`` sibling (``O_EXCL | O_NOFOLLOW``), flushed with ``fdatasync``, then renamed; a result
file is entered in the manifest only once it has landed, so neither a full disk nor a kill can make a
folder claim a trial that is not there.  A symbolic link inside the folder, or the folder itself a
link, is refused in one line; nothing is written through one.

A run never replaces another unasked (:func:`claim_run`): a recipe's run whose folder holds one
goes to the next numbered folder beside it (``runs/<name>-2``, ...), its manifest's ``series``
naming the base, and :func:`latest_run` finds the highest; an explicit ``--output`` over a run is
refused unless ``--fresh``.

The manifest's ``kind`` says where the trials come from: ``simulated`` (cosim run), ``manual``
(cosim step) or ``machine`` (cosim.Session).  It is written by the first save, :meth:`Folder.claim`,
and every later save writes the same one: ``cosim run --resume`` never continues a machine's run on
the FMU, ``cosim step`` never adds a measurement to a simulated run.

A manual step — the trial, its metrics and summary, the measurement's checksums and the next input —
lands as one :meth:`Folder.transaction`: the new files are written under ``.pending`` names, the
manifest is saved listing them with their SHA-256 (the commit point), then they are renamed into
place and the manifest saved again.  :meth:`Folder.reopen` (which every command reading a folder goes
through) rolls a committed step forward and removes the pending files of one that was not committed,
so after a kill anywhere a step has either landed whole or not at all.
"""

from __future__ import annotations

import contextlib
import copy
import errno
import fcntl
import fnmatch
import hashlib
import json
import math
import os
import stat
import threading
import time
from collections.abc import Mapping
from pathlib import Path

from .errors import RecipeError, ResultsError

MANIFEST = "cosim-manifest.json"
LOCK = ".cosim.lock"
FORMAT = 1
PARTIAL = ".partial"
MAX_NAME = 100


# --- names ----------------------------------------------------------------------------------------


def check_name(name: str, where: str) -> str:
    """``name`` if it is one safe path component (a run's folder under ``runs/``), else RecipeError."""
    from . import paths as _paths

    problem = None
    if not name:
        problem = "it is empty"
    elif name in (".", ".."):
        problem = f"'{name}' names a folder above or at the current one"
    elif "/" in name or "\\" in name:
        problem = "it holds a path separator"
    elif "\x00" in name:
        problem = "it holds a NUL character"
    elif any(ord(c) < 32 or ord(c) == 127 for c in name):
        problem = "it holds a control character"
    elif len(name) > MAX_NAME:
        problem = f"it has {len(name)} characters"
    elif len(name.encode("utf-8", "surrogateescape")) > _paths.RUN_NAME_MAX_BYTES:
        problem = (f"it is {len(name.encode('utf-8', 'surrogateescape'))} bytes in UTF-8 (at most "
                   f"{_paths.RUN_NAME_MAX_BYTES}, so that with cosim's suffixes it fits NAME_MAX = {_paths.NAME_MAX})")
    elif name != name.strip():
        problem = "it starts or ends with white space"
    if problem:
        shown = name if len(name) <= 40 else name[:37] + "..."
        raise RecipeError(f"{where}: expected a folder name (one path component of at most {MAX_NAME} characters, "
                          f"no '/', '\\', '..', NUL or control characters) but {problem}: {shown!r}")
    return name


def check_output_path(path: str | os.PathLike, where: str) -> Path:
    """``path`` as a Path if it can name an output folder: not empty, no NUL, and within the system's
    limits (:data:`cosim.paths.NAME_MAX` bytes per component, :data:`cosim.paths.PATH_MAX` bytes in
    all, counted with the files cosim writes inside it), else one RecipeError line naming the limit
    and showing only the path's start and end."""
    from .paths import INNER_PATH_RESERVE, PATH_MAX, length_problem, shorten

    text = os.fspath(path)
    if "\x00" in text:
        raise RecipeError(f"{where}: expected a folder path but it holds a NUL character")
    if not text.strip():
        raise RecipeError(f"{where}: expected a folder path but it is empty")
    problem = length_problem(text)
    if problem is None:
        # the longest path cosim writes inside a run or sweep folder must fit too
        inner = len(os.fsencode(os.path.abspath(text))) + INNER_PATH_RESERVE
        if inner >= PATH_MAX:
            problem = (f"with the files cosim writes inside it the path would be {inner} bytes long; the system's "
                       f"limit is PATH_MAX = {PATH_MAX} bytes")
    if problem:
        raise RecipeError(f"{where}: {shorten(text)}: {problem}")
    return Path(text)


# --- digests --------------------------------------------------------------------------------------


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def canonical(value):
    """``value`` made JSON-exact: tuples as lists, non-finite floats as strings, keys sorted later."""
    if isinstance(value, Mapping):
        return {str(k): canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [canonical(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "isoformat"):            # TOML dates and times
        return value.isoformat()
    return value


def fingerprint(provenance: dict) -> str:
    text = json.dumps(canonical(provenance), sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return sha256_bytes(text.encode())


_SOURCE_DIGEST: str | None = None


def cosim_identity() -> dict:
    """The cosim version and a digest of its own source (the code that computed the numbers)."""
    global _SOURCE_DIGEST
    if _SOURCE_DIGEST is None:
        package = Path(__file__).resolve().parent
        digest = hashlib.sha256()
        files = sorted(p for pattern in ("*.py", "learners/*.py", "fmu/*.py", "fmu/_native/*.c") for p in package.glob(pattern))
        for path in files:
            digest.update(path.relative_to(package).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
        _SOURCE_DIGEST = digest.hexdigest()
    try:
        from importlib.metadata import version

        release = version("cosim")
    except Exception:   # noqa: BLE001 - running from a source tree that was never installed
        release = "unknown"
    return {"version": release, "source": _SOURCE_DIGEST}


# --- telling two provenances apart ------------------------------------------------------------------


def _flatten(value, key: str = "", out: dict | None = None) -> dict:
    out = {} if out is None else out
    if isinstance(value, dict) and value:
        for k in value:
            _flatten(value[k], f"{key}.{k}" if key else str(k), out)
    else:
        out[key] = value
    return out


def _short(value) -> str:
    if isinstance(value, str) and len(value) == 64 and all(c in "0123456789abcdef" for c in value):
        return value[:12] + "…"
    text = json.dumps(value, ensure_ascii=False) if not isinstance(value, str) else value
    return text if len(text) <= 60 else text[:57] + "..."


def difference(old: dict, new: dict, labels: Mapping[str, str] | None = None) -> str | None:
    """The first difference between two provenances, as ``learner.kappa changed: 0.3 -> 1.9``;
    ``labels`` rename flattened key prefixes (e.g. ``recipe.`` -> ``''``); None when identical."""
    a, b = _flatten(canonical(old)), _flatten(canonical(new))
    for key in sorted(set(a) | set(b)):
        if a.get(key, "<absent>") != b.get(key, "<absent>"):
            shown = key
            for prefix, label in (labels or {}).items():
                if key.startswith(prefix):
                    shown = label + key[len(prefix):]
                    break
            if key not in a:
                return f"{shown} was added ({_short(b[key])})"
            if key not in b:
                return f"{shown} was removed (was {_short(a[key])})"
            return f"{shown} changed: {_short(a[key])} -> {_short(b[key])}"
    return None


# --- atomic writes outside run and sweep folders (cosim's cache) ------------------------------------


def write_atomic(path: Path, data: bytes, *, sync: bool = True) -> None:
    """Write ``data`` to ``path`` (a file in cosim's own cache, never in a run or sweep folder: those
    are written by :class:`Folder`) so that ``path`` holds either its old contents or all of ``data``."""
    from . import writer

    path = Path(path)
    try:
        fd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except OSError as exc:
        raise ResultsError(f"{path}: cannot write: {exc.strerror or exc}") from None
    try:
        writer.write_file(fd, path.name, data, path, sync=sync)
    finally:
        os.close(fd)


def strict_json(value) -> tuple[bytes, list[str]]:
    """JSON that any parser reads: non-finite numbers become ``null``; returns the bytes and where."""
    where: list[str] = []

    def clean(v, key):
        if isinstance(v, float) and not math.isfinite(v):
            where.append(key)
            return None
        if isinstance(v, dict):
            return {str(k): clean(x, f"{key}.{k}" if key else str(k)) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x, f"{key}[{i}]") for i, x in enumerate(v)]
        if hasattr(v, "item") and not isinstance(v, (str, bytes)):     # numpy scalars
            return clean(v.item(), key)
        if hasattr(v, "tolist"):
            return clean(v.tolist(), key)
        if isinstance(v, Path):
            return str(v)
        if hasattr(v, "isoformat"):
            return v.isoformat()
        return v

    cleaned = clean(value, "")
    return json.dumps(cleaned, indent=2, allow_nan=False, ensure_ascii=False).encode(), where


# --- the folder ---------------------------------------------------------------------------------------


class Taken(ResultsError):
    """The folder holds an earlier run or sweep, which :meth:`Folder.claim` was asked not to replace."""

    def __init__(self, path: Path, manifest: dict):
        self.path, self.manifest = path, manifest
        super().__init__(f"{path}: holds {describe_run(manifest)}")


class InUse(ResultsError):
    """Another process holds the folder's lock."""


#: the run and sweep folders this process holds (what the watchdog's last line names)
_HELD: set[Path] = set()


def held() -> list[Path]:
    """The folders this process holds now, in no particular order."""
    return list(_HELD)


def describe_run(manifest: dict) -> str:
    """``an earlier run (10 trials, completed)``: what a manifest says about the run it records."""
    trials = sum(1 for k in manifest.get("files", {}) if isinstance(k, str) and k.startswith("trials/"))
    status = manifest.get("status")
    state = "not finished" if status == "running" else str(status)[:40] if status else "state unknown"
    what = "sweep" if manifest.get("cosim") == "sweep" else "run"
    count = f"{trials} trial{'s' if trials != 1 else ''}, " if what == "run" else ""
    return f"an earlier {what} ({count}{state})"

#: what a run folder's trials come from (the manifest's ``kind``): stepped FMUs, or a machine's
#: measurements given to ``cosim step`` (``manual``) or to :class:`cosim.Session` (``machine``), or
#: read by ``cosim run`` from a controller over OPC UA (``opcua``, a recipe's ``[machine]``)
RUN_KINDS = ("simulated", "manual", "machine", "opcua")
MEASURED_KINDS = ("manual", "machine", "opcua")
PENDING = ".pending"


class Folder:
    """A run or sweep folder held by this process: owned, locked, with its manifest in memory.

    Get one with :meth:`claim` (a new run or sweep, or a fresh one over an earlier one of the same
    kind) or :meth:`reopen` (resume: the manifest must be there and sound); :meth:`release` ends it.

    The folder is held by a descriptor opened once; every file is written, read back and removed
    relative to it by :mod:`cosim.writer`, and a symbolic link inside the folder is refused.

    ``run_kind`` (the manifest's ``kind``: simulated, manual or machine) is fixed at :meth:`claim`
    and written by every :meth:`save`, which refuses a manifest whose kind was changed.

    A :meth:`transaction` lands several files as one step (a manual trial and the next input): they
    are written under pending names, the manifest saved listing them with their checksums (the
    commit point), then renamed into place and the manifest saved again.  :meth:`reopen` and
    :meth:`claim` roll a committed transaction forward and remove the files of one that was not, so
    that every command sees either all of a step or none of it."""

    def __init__(self, path: Path, kind: str, manifest: dict, lock_fd: int | None, dir_fd: int | None = None,
                 run_kind: str = "simulated"):
        self.path, self.kind, self.manifest, self._lock_fd = path, kind, manifest, lock_fd
        self._fd, self._run_kind = dir_fd, run_kind
        self._subfolders: dict[str, int] = {}
        self._pending: dict[str, str] | None = None      # within a transaction: relative -> SHA-256
        self._removals: list[str] = []
        self._saving, self._placing = threading.Lock(), threading.Lock()

    @property
    def run_kind(self) -> str:
        return self._run_kind

    # -- getting hold of a folder ------------------------------------------------------------------

    @classmethod
    def claim(cls, path: Path, kind: str, provenance: dict, *, reuse=None, run_kind: str = "simulated",
              replace: bool = True, series: str | None = None) -> Folder:
        """Own, lock and start ``path`` for a new run or sweep of ``kind`` with ``provenance``;
        ``run_kind`` is what its trials come from (see :data:`RUN_KINDS`), written in this first save.

        ``reuse`` (a sweep that goes on from its finished runs) is called with the earlier folder,
        under the lock, to check it (raising ResultsError when it differs); its results then stay
        listed.  Without it, what an earlier run or sweep wrote there is removed first — unless it
        holds trials measured on a machine, which cosim never deletes — or, with ``replace`` False,
        :class:`Taken` is raised and nothing is changed.  ``series`` (the manifest's ``series``) names
        the base folder of a recipe's numbered runs (see :func:`claim_run`)."""
        from . import writer

        if run_kind not in RUN_KINDS:
            raise ValueError(f"run_kind: expected one of {RUN_KINDS} but was {run_kind!r}")
        path = Path(path)
        _check_writable_place(path, kind)
        dir_fd = writer.open_folder(path)
        lock_fd = None
        try:
            if not _exists(dir_fd, MANIFEST):
                _check_empty(dir_fd, path, kind)    # before the lock file: nothing of cosim's lands in a user's folder
            lock_fd = _lock(dir_fd, path)
            writer.check_no_links(dir_fd, path)
            earlier = _read_manifest(dir_fd, path, kind) if _exists(dir_fd, MANIFEST) else None
            if earlier is None:
                _check_empty(dir_fd, path, kind)
            folder = cls(path, kind, earlier or {"files": {}}, lock_fd, dir_fd,
                         _kind_of(earlier, path) if earlier else run_kind)
            files = {}
            if earlier is not None and reuse is not None:
                folder._roll_forward()
                reuse(folder)
                files = dict(earlier["files"])
            elif earlier is not None and not replace:
                raise Taken(path, earlier)
            elif earlier is not None:
                measured = [k for k in earlier["files"] if k.startswith("trials/")]
                if folder.run_kind in MEASURED_KINDS and measured:
                    raise ResultsError(f"{path}: holds {len(measured)} trial(s) measured on a machine (cosim step); "
                                       "cosim never deletes measurements: choose another --output (or continue "
                                       f"it with cosim step {path} --measured FILE)")
                folder._remove_listed()
            folder._remove_unlisted(files)
            folder._run_kind = run_kind
            folder.manifest = {"cosim": kind, "format": FORMAT, "kind": run_kind, "created": _now(),
                               "pid": os.getpid(), "status": "running", "fingerprint": fingerprint(provenance),
                               "provenance": canonical(provenance), "files": files}
            if series is not None:
                folder.manifest["series"] = series
            folder.save()
            _HELD.add(path)
            return folder
        except BaseException:
            for fd in (lock_fd, dir_fd):
                if fd is not None:
                    os.close(fd)
            raise

    @classmethod
    def reopen(cls, path: Path, kind: str) -> Folder:
        """Lock the existing ``kind`` folder ``path`` and read its manifest (for a resume, a step or a
        read), after rolling forward a transaction that was committed but cut short."""
        from . import writer

        path = Path(path)
        if os.path.islink(path):
            raise writer.symlink_error(path)
        if not path.is_dir():
            raise ResultsError(f"{path}: no such {kind} folder" if not path.exists() else
                               f"{path}: expected a {kind} folder but it is a file")
        dir_fd = writer.open_folder(path)
        lock_fd = None
        try:
            found = writer._kind_of(dir_fd, MANIFEST)
            if found is None:
                raise ResultsError(f"{path}: not a cosim {kind} folder (it has no {MANIFEST}; a folder written by a "
                                   f"cosim older than its manifests cannot be resumed: start it afresh)")
            if found == stat.S_IFLNK:
                raise writer.symlink_error(path / MANIFEST)
            lock_fd = _lock(dir_fd, path)
            writer.check_no_links(dir_fd, path)
            manifest = _read_manifest(dir_fd, path, kind)
            folder = cls(path, kind, manifest, lock_fd, dir_fd, _kind_of(manifest, path))
            folder._roll_forward()
            folder._remove_unlisted(manifest["files"], leftovers_only=True)
            _HELD.add(path)
            return folder
        except BaseException:
            for fd in (lock_fd, dir_fd):
                if fd is not None:
                    os.close(fd)
            raise

    def remove_unlisted(self) -> None:
        """Remove result files of cosim's naming that the manifest does not list (see _remove_unlisted)."""
        self._remove_unlisted(self.manifest["files"])

    def release(self) -> None:
        _HELD.discard(self.path)
        for fd in self._subfolders.values():
            os.close(fd)
        self._subfolders = {}
        if self._lock_fd is not None:
            os.close(self._lock_fd)      # closing the descriptor drops the flock
            self._lock_fd = None
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    # -- what the manifest says --------------------------------------------------------------------

    @property
    def provenance(self) -> dict:
        return self.manifest["provenance"]

    def check_provenance(self, provenance: dict, fresh_hint: str, labels: Mapping[str, str] | None = None) -> None:
        """ResultsError naming the first difference unless ``provenance`` is the recorded one."""
        recorded = self.manifest.get("provenance", {})
        if fingerprint(recorded) != self.manifest.get("fingerprint"):
            raise ResultsError(f"{self.path / MANIFEST}: its fingerprint does not match its own provenance (the "
                               f"manifest was edited or damaged); {fresh_hint}")
        what = difference(recorded, canonical(provenance), labels)
        if what is not None:
            raise ResultsError(f"{self.path}: {what} since these results were computed; {fresh_hint}")

    def record(self, relative: str, digest: str | None, *, save: bool = True) -> None:
        """Enter a file cosim has written (with the SHA-256 of a result file, else None)."""
        self.manifest["files"][relative] = digest
        if save:
            self.save()

    def forget(self, relative: str) -> None:
        self.manifest["files"].pop(relative, None)

    def listed(self, prefix: str = "") -> dict[str, str | None]:
        return {k: v for k, v in self.manifest["files"].items() if k.startswith(prefix)}

    def save(self, *, sync: bool = True) -> None:
        """Write the manifest (within a transaction: at its commit, not now)."""
        from . import writer

        if self._pending is not None:
            return
        if self.manifest.get("kind", self._run_kind) != self._run_kind:
            raise RuntimeError(f"a run's kind cannot change: {self._run_kind} -> {self.manifest.get('kind')}")
        self.manifest["kind"] = self._run_kind
        with self._saving:
            data, _ = strict_json(self.manifest)
            writer.write_file(self._fd, MANIFEST, data, self.path / MANIFEST, sync=sync)

    # -- files ---------------------------------------------------------------------------------------

    def _place(self, relative: str, *, create: bool) -> tuple[int | None, str]:
        """The descriptor of the folder that holds ``relative`` and its last name (None: its
        subfolder is missing).  ResultsError for a name that climbs out or is not cosim's."""
        from . import writer

        parts = relative.split("/")
        if any(p in ("", ".", "..") or "\x00" in p for p in parts) or relative.startswith("/"):
            raise ResultsError(f"{self.path / MANIFEST}: lists '{relative[:80]}', not a file inside the folder (the "
                               f"manifest was edited or damaged); {self._fresh_hint()}")
        with self._placing:
            return self._open_place(parts, create)

    def _open_place(self, parts: list[str], create: bool) -> tuple[int | None, str]:
        from . import writer

        fd = self._fd
        for depth in range(len(parts) - 1):
            key = "/".join(parts[:depth + 1])
            if key not in self._subfolders:
                sub = writer.open_subfolder(fd, parts[depth], self.path / key, create=create)
                if sub is None:
                    return None, parts[-1]
                self._subfolders[key] = sub
            fd = self._subfolders[key]
        return fd, parts[-1]

    def subfolder(self, relative: str) -> Path:
        """A folder inside this one (created), or ResultsError."""
        self._place(relative + "/x", create=True)
        return self.path / relative

    def write(self, relative: str, data: bytes, *, checksum: bool = True, save: bool = True,
              sync: bool = True) -> str:
        """Write a file atomically and enter it in the manifest once it has landed; its SHA-256."""
        from . import writer

        fd, name = self._place(relative, create=True)
        digest = sha256_bytes(data) if checksum or self._pending is not None else None
        if self._pending is not None:
            writer.write_file(fd, name + PENDING, data, self.path / (relative + PENDING))
            self._pending[relative] = digest
            if relative in self._removals:
                self._removals.remove(relative)
        else:
            writer.write_file(fd, name, data, self.path / relative, sync=sync)
        self.record(relative, digest if checksum else None, save=save)
        return digest if checksum else ""

    def remove(self, relative: str) -> None:
        """Remove a file cosim wrote and take it off the manifest (within a transaction: at its commit)."""
        from . import writer

        self.forget(relative)
        if self._pending is not None:
            self._pending.pop(relative, None)
            self._removals.append(relative)
            return
        fd, name = self._place(relative, create=False)
        if fd is not None:
            writer.remove(fd, name, self.path / relative)

    def read(self, relative: str) -> bytes:
        """The bytes of a file cosim wrote here (within a transaction, the newest, still pending)."""
        from . import writer

        fd, name = self._place(relative, create=False)
        if fd is None:
            raise FileNotFoundError(relative)
        if self._pending is not None and relative in self._pending:
            name += PENDING
        return writer.read_file(fd, name, self.path / relative)

    def verified(self, relative: str) -> bytes:
        """The bytes of a result file, after checking them against the manifest's checksum."""
        expected = self.manifest["files"].get(relative)
        target = self.path / relative
        if expected is None:
            raise ResultsError(f"{target}: not a result file listed in {MANIFEST}")
        try:
            data = self.read(relative)
        except FileNotFoundError:
            raise ResultsError(f"{target}: missing, but {MANIFEST} lists it; {self._fresh_hint()}") from None
        except OSError as exc:
            raise ResultsError(f"{target}: cannot read: {exc.strerror or exc}; {self._fresh_hint()}") from None
        if sha256_bytes(data) != expected:
            raise ResultsError(f"{target}: its contents changed since cosim wrote it (checksum mismatch); "
                               f"{self._fresh_hint()}")
        return data

    def open_for_child(self, relative: str) -> int:
        """A descriptor of the file ``relative``, created anew (``O_NOFOLLOW``, relative to the folder's
        descriptor; cosim's earlier file of that name removed first) and entered in the manifest as a
        file without checksum: for a child process (the recording) to write through, handed over with
        ``subprocess.Popen(pass_fds=...)``.  The caller closes it."""
        from . import writer

        fd, name = self._place(relative, create=True)
        out = writer.create_for_child(fd, name, self.path / relative)
        self.record(relative, None)
        return out

    def child_path(self, relative: str) -> Path:
        """The path of ``relative`` for a child process that writes by path (the recording, until it
        takes :meth:`open_for_child`): refused if a link is planted there; entered in the manifest."""
        from . import writer

        fd, name = self._place(relative, create=True)
        if writer._kind_of(fd, name) == stat.S_IFLNK:
            raise writer.symlink_error(self.path / relative)
        self.record(relative, None, save=False)
        return self.path / relative

    # -- one step, landed whole ------------------------------------------------------------------

    @contextlib.contextmanager
    def transaction(self):
        """Within it, :meth:`write` and :meth:`remove` take effect together when it ends, or not at all
        (an error, a kill): see the class docstring."""
        if self._pending is not None:
            raise RuntimeError("a transaction is open already")
        before = copy.deepcopy(self.manifest)
        self._pending, self._removals = {}, []
        try:
            yield self
        except BaseException:
            pending, self._pending = self._pending, None
            self.manifest = before
            for relative in pending:
                try:
                    fd, name = self._place(relative, create=False)
                    if fd is not None:
                        from . import writer

                        writer.remove(fd, name + PENDING, self.path / (relative + PENDING))
                except (OSError, ResultsError):
                    pass
            raise
        pending, removals = self._pending, self._removals
        self._pending, self._removals = None, []
        self.manifest["pending"] = {"files": pending, "removed": removals}
        self.save()                               # the commit point
        self._roll_forward(verify=False)          # written by this process just now

    def _roll_forward(self, *, verify: bool = True) -> None:
        """Finish a committed transaction: its pending files into place (each checked against its
        SHA-256 first, when ``verify``: after a kill, by another process), its removals done."""
        from . import writer

        pending = self.manifest.get("pending")
        if pending is None:
            return
        if not isinstance(pending, dict) or not isinstance(pending.get("files"), dict) or \
                not isinstance(pending.get("removed"), list):
            raise ResultsError(f"{self.path / MANIFEST}: its 'pending' entry is not cosim's (the manifest was "
                               f"edited or damaged); {self._fresh_hint()}")
        for relative, digest in pending["files"].items():
            fd, name = self._place(str(relative), create=True)
            where = self.path / relative
            if not verify:
                writer.rename(fd, name + PENDING, name, where)
                continue
            try:
                data = writer.read_file(fd, name + PENDING, where.with_name(name + PENDING))
            except FileNotFoundError:
                try:
                    data = writer.read_file(fd, name, where)     # renamed already, before a kill
                except FileNotFoundError:
                    data = None
                if data is None or sha256_bytes(data) != digest:
                    raise ResultsError(f"{where}: missing or changed, but {MANIFEST} lists it as landing in the "
                                       f"folder's last step; {self._fresh_hint()}") from None
                continue
            if sha256_bytes(data) != digest:
                raise ResultsError(f"{where}{PENDING}: its contents changed since cosim wrote it (checksum "
                                   f"mismatch); {self._fresh_hint()}")
            writer.rename(fd, name + PENDING, name, where)
        for relative in pending["removed"]:
            fd, name = self._place(str(relative), create=False)
            if fd is not None:
                writer.remove(fd, name, self.path / relative)
        del self.manifest["pending"]
        self.save()

    def _fresh_hint(self) -> str:
        return ("start it afresh with cosim run RECIPE --fresh --output " + str(self.path) if self.kind == "run" else
                "start it afresh with cosim sweep RECIPE --fresh --output " + str(self.path))

    # -- cleaning up ---------------------------------------------------------------------------------

    def _remove_listed(self) -> None:
        """Remove what an earlier run or sweep wrote here (and only that), for a fresh one."""
        for relative in list(self.manifest.get("files", {})):
            try:
                fd, name = self._place(relative, create=False)
            except ResultsError:
                continue                 # a hand-edited manifest cannot point outside
            if fd is not None:
                from . import writer

                writer.remove(fd, name, self.path / relative)

    def _remove_unlisted(self, listed: dict, *, leftovers_only: bool = False) -> None:
        """Remove result files of cosim's own naming that its manifest does not list: one that landed
        just before a kill, before it was entered, or a .partial or .pending one — never read back
        (``leftovers_only``: only these last two, the files of a write or a step cut short)."""
        from . import writer

        for sub, patterns in _OWN_PATTERNS.items():
            if leftovers_only:
                patterns = [p for p in patterns if p.endswith((PARTIAL, PENDING))]
            fd = self._fd if sub == "." else self._place(sub + "/x", create=False)[0]
            if fd is None:
                continue
            for name in writer.entries(fd):
                relative = name if sub == "." else f"{sub}/{name}"
                if relative not in listed and any(fnmatch.fnmatchcase(name, p) for p in patterns) and \
                        writer._kind_of(fd, name) == stat.S_IFREG:
                    writer.remove(fd, name, self.path / relative)


# --- a recipe's runs: the base folder and its numbered siblings ----------------------------------------

#: how many numbers past the highest one found a claim tries before it gives up (each taken by a
#: concurrent run, or a foreign file or folder of that name)
_CLAIM_TRIES = 64


def numbered(base: Path) -> list[tuple[int, Path]]:
    """``base`` (number 1) and its siblings ``base-2``, ``base-3``, ... that exist, by number."""
    import re

    base = Path(base)
    found = [(1, base)] if os.path.lexists(base) else []
    pattern = re.compile(re.escape(base.name) + r"-([1-9][0-9]{0,8})")
    try:
        names = os.listdir(base.parent)
    except OSError:
        names = []
    for name in names:
        match = pattern.fullmatch(name)
        if match and int(match.group(1)) >= 2:
            found.append((int(match.group(1)), base.parent / name))
    return sorted(found)


def _series_of(path: Path) -> str | None:
    """The ``series`` a run folder's manifest records (read ``O_NOFOLLOW``); None when it has none
    or the folder is not a readable cosim run."""
    from . import writer

    try:
        fd = writer.open_folder(path)
    except ResultsError:
        return None
    try:
        manifest = json.loads(writer.read_file(fd, MANIFEST, path / MANIFEST))
    except (OSError, ValueError, ResultsError):
        return None
    finally:
        os.close(fd)
    series = manifest.get("series") if isinstance(manifest, dict) and manifest.get("cosim") == "run" else None
    return series if isinstance(series, str) else None


def latest_run(base: Path) -> Path | None:
    """The latest run of the recipe whose runs go to ``base`` (``[run] output``, else
    ``runs/<name>``): the highest-numbered of ``base``, ``base-2``, ``base-3``, ... that is a run
    folder of that series (its manifest's ``series`` is ``base``'s name: a recipe named ``x-2``
    has runs of its own, not of ``x``).  ``base`` itself when no sibling is, even if it was written
    by a cosim before numbered runs; None when there is no run at all."""
    base = Path(base)
    for number, path in reversed(numbered(base)):
        if number == 1:
            return path if (path / MANIFEST).is_file() else None
        if _series_of(path) == base.name:
            return path
    return None


def claim_run(path: Path, provenance: dict, *, numbered_runs: bool, fresh: bool = False,
              run_kind: str = "simulated") -> Folder:
    """Claim the folder of a new run (``cosim run``, :func:`cosim.run`; ``run_kind`` as for
    :meth:`Folder.claim`).

    ``numbered_runs`` (the folder came from the recipe, no ``--output``): ``path`` when it holds no
    run, else the next free number beside it, ``path-2``, ``path-3``, ... (one past the highest that
    exists, so that the highest-numbered is the latest run: :func:`latest_run`).  A number is taken
    by the process that locks its folder and finds no manifest there, so two runs started together
    never share one; a folder in use, holding a run, or not cosim's is passed over.

    Otherwise (an explicit ``--output``) ``path`` holding a run or sweep is refused in one line
    naming ``--fresh`` and ``--resume``, unless ``fresh``: then the earlier run's files are removed
    (those its manifest lists, through the writer) and the new run takes the folder, and its series
    (a numbered run's stays one).  A folder of measured trials is never replaced."""
    path = Path(path)
    if not numbered_runs:
        try:   # a numbered run replaced with --fresh stays in its series (still a candidate for the latest)
            return Folder.claim(path, "run", provenance, replace=fresh, run_kind=run_kind,
                                series=_series_of(path) if fresh and os.path.isdir(path) else None)
        except Taken as exc:
            measured = [k for k in exc.manifest.get("files", {}) if str(k).startswith("trials/")]
            if _kind_of(exc.manifest, path) in MEASURED_KINDS and measured:
                raise ResultsError(f"{path}: holds {len(measured)} trial(s) measured on a machine (cosim step); "
                                   "cosim never deletes measurements: choose another --output (or continue it with "
                                   f"cosim step {path} --measured FILE)") from None
            raise ResultsError(f"{path}: holds {describe_run(exc.manifest)}; cosim never replaces a run unasked: "
                               "add --fresh (fresh=True in Python) to replace it, continue it with cosim run "
                               f"--resume {path}, or choose another --output") from None
    try:
        return Folder.claim(path, "run", provenance, replace=False, series=path.name, run_kind=run_kind)
    except (Taken, InUse):
        pass
    start = max((number for number, _ in numbered(path)), default=1) + 1
    last_error = None
    for number in range(start, start + _CLAIM_TRIES):
        candidate = path.with_name(f"{path.name}-{number}")
        if os.path.islink(candidate) or (os.path.lexists(candidate) and not os.path.isdir(candidate)):
            continue
        try:
            return Folder.claim(candidate, "run", provenance, replace=False, series=path.name,
                                run_kind=run_kind)
        except ResultsError as exc:      # taken, in use, or not cosim's (a user's files, a sweep): untouched
            last_error = exc
    raise ResultsError(f"{path}: no free numbered folder beside it ({path.name}-{start} to "
                       f"{path.name}-{start + _CLAIM_TRIES - 1} are all taken; last: {last_error}); choose --output")


def read_settled(path: Path, name: str, kind: str = "run") -> bytes:
    """The bytes of the file ``name`` at the top of the folder ``path`` (``summary.json``, the next
    input), read ``O_NOFOLLOW`` without taking the lock — after finishing a step that was committed
    but cut short (which does take it), so that a reader never sees half of one.  FileNotFoundError
    when it is not there."""
    from . import writer

    path = Path(path)
    fd = writer.open_folder(path)
    try:
        try:
            manifest = json.loads(writer.read_file(fd, MANIFEST, path / MANIFEST))
        except (FileNotFoundError, ValueError):
            manifest = None
        if isinstance(manifest, dict) and manifest.get("pending") is not None:
            Folder.reopen(path, kind).release()
        return writer.read_file(fd, name, path / name)
    finally:
        os.close(fd)


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def _exists(dir_fd: int, name: str) -> bool:
    from . import writer

    return writer._kind_of(dir_fd, name) is not None


def _kind_of(manifest: dict, path: Path) -> str:
    """The run kind a manifest records; a folder of a cosim before kinds: manual if it says so."""
    kind = manifest.get("kind")
    if kind is None:
        run = manifest.get("run")
        return "manual" if isinstance(run, dict) and run.get("manual") or manifest.get("measured") else "simulated"
    if kind not in RUN_KINDS:
        raise ResultsError(f"{path / MANIFEST}: 'kind' is {str(kind)[:40]!r}: expected one of "
                           f"{', '.join(RUN_KINDS)} (the manifest was edited or damaged); delete the folder or "
                           "choose another --output")
    if kind == "simulated" and manifest.get("measured"):
        raise ResultsError(f"{path / MANIFEST}: 'kind' reads simulated but it records measured trials (the "
                           "manifest was edited or damaged); cosim never mixes machine and simulated trials: "
                           "choose another --output")
    return kind


def _check_writable_place(path: Path, kind: str) -> None:
    from . import writer

    if os.path.islink(path):
        raise writer.symlink_error(path)
    if path.exists() and not path.is_dir():
        raise ResultsError(f"{path}: expected a folder for the {kind}'s results but it is a file")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise ResultsError(f"{path}: cannot create the {kind} folder: a parent is a file") from None
    except OSError as exc:
        raise ResultsError(f"{path}: cannot create the {kind} folder: {exc.strerror or exc}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise ResultsError(f"{path}: cannot write into the {kind} folder: permission denied")


def _check_empty(dir_fd: int, path: Path, kind: str) -> None:
    from . import writer

    others = sorted(name for name in writer.entries(dir_fd) if name != LOCK and not _own_temporary(name))
    if others:
        shown = ", ".join(others[:3]) + (f" and {len(others) - 3} more" if len(others) > 3 else "")
        raise ResultsError(f"{path}: expected a new or empty folder, or an earlier cosim {kind}'s, but it holds "
                           f"files cosim did not write ({shown}) and no {MANIFEST}; cosim never overwrites "
                           "them: choose another --output")


def _own_temporary(name: str) -> bool:
    """A temporary file of cosim's lock or manifest, left by a process killed while it wrote it."""
    return name.endswith(PARTIAL) and (name.startswith(LOCK + ".") or name.startswith(MANIFEST + "."))


def _lock(dir_fd: int, path: Path) -> int:
    """An exclusive flock on ``path/.cosim.lock``, or ResultsError naming the holder's PID."""
    from . import writer

    lock_path = path / LOCK
    fd, _ = writer.open_lock(dir_fd, LOCK, lock_path)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        holder = ""
        try:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip()
        except OSError:
            pass
        os.close(fd)
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            who = f"cosim process {holder}" if holder.isdigit() else "another cosim process"
            raise InUse(f"{path}: in use by {who}, which holds its lock; wait for it to finish or "
                               "choose another --output") from None
        raise ResultsError(f"{lock_path}: cannot lock: {exc.strerror or exc}") from None
    try:
        writer.stamp_lock(fd, lock_path)
    except BaseException:
        os.close(fd)
        raise
    return fd


def _read_manifest(dir_fd: int, path: Path, kind: str) -> dict:
    from . import writer

    where = path / MANIFEST
    try:
        manifest = json.loads(writer.read_file(dir_fd, MANIFEST, where))
    except (OSError, ValueError) as exc:
        detail = exc.strerror if isinstance(exc, OSError) else "not valid JSON"
        raise ResultsError(f"{where}: cannot read the manifest ({detail}); the folder's results cannot be "
                           "trusted: delete the folder or choose another --output") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT or \
            not isinstance(manifest.get("files"), dict) or manifest.get("cosim") not in ("run", "sweep"):
        raise ResultsError(f"{where}: not a cosim manifest of format {FORMAT}; delete the folder or choose "
                           "another --output")
    if manifest["cosim"] != kind:
        raise ResultsError(f"{path}: expected a {kind} folder but it is a cosim {manifest['cosim']} folder; "
                           "choose another --output")
    return manifest


# What cosim writes inside the subfolders of a folder it owns, listed in the manifest or not yet
# (a file that landed just before a kill, a .partial one being written, a .pending one of a step
# whose manifest was never committed).
_OWN_PATTERNS = {"trials": ("trial_*.parquet", "*" + PARTIAL, "*" + PENDING),
                 "jobs": ("p*_r*.parquet", "*" + PARTIAL, "*" + PENDING),
                 ".": ("*" + PARTIAL, "*" + PENDING)}
