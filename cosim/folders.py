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

Files are written atomically — to a ``.partial`` sibling, flushed with ``fsync``, then renamed — and
a result file is entered in the manifest only once it has landed, so neither a full disk nor a kill
can make a folder claim a trial that is not there.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import math
import os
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


# --- atomic writes ------------------------------------------------------------------------------------


def write_atomic(path: Path, data: bytes, *, sync: bool = True) -> None:
    """Write ``data`` to ``path`` so that ``path`` holds either its old contents or all of ``data``.

    The partial file is named by the writing process and thread: two writers of one path (two Dask
    workers materialising the same shipped FMU) each replace ``path`` whole, never each other's file."""
    partial = path.with_name(f"{path.name}.{os.getpid()}-{threading.get_ident()}{PARTIAL}")
    try:
        with open(partial, "wb") as fh:
            fh.write(data)
            fh.flush()
            if sync:
                os.fdatasync(fh.fileno())
        os.replace(partial, path)
    except OSError as exc:
        try:
            partial.unlink()
        except OSError:
            pass
        raise ResultsError(f"{path}: cannot write: {exc.strerror or exc}") from None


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


class Folder:
    """A run or sweep folder held by this process: owned, locked, with its manifest in memory.

    Get one with :meth:`claim` (a new run or sweep, or a fresh one over an earlier one of the same
    kind) or :meth:`reopen` (resume: the manifest must be there and sound); :meth:`release` ends it."""

    def __init__(self, path: Path, kind: str, manifest: dict, lock_fd: int):
        self.path, self.kind, self.manifest, self._lock_fd = path, kind, manifest, lock_fd

    # -- getting hold of a folder ------------------------------------------------------------------

    @classmethod
    def claim(cls, path: Path, kind: str, provenance: dict, *, reuse=None) -> Folder:
        """Own, lock and start ``path`` for a new run or sweep of ``kind`` with ``provenance``.

        ``reuse`` (a sweep that goes on from its finished runs) is called with the earlier folder,
        under the lock, to check it (raising ResultsError when it differs); its results then stay
        listed.  Without it, what an earlier run or sweep wrote there is removed first."""
        path = Path(path)
        _check_writable_place(path, kind)
        if not (path / MANIFEST).exists():
            _check_empty(path, kind)       # before the lock file: nothing of cosim's lands in a user's folder
        fd = _lock(path)
        try:
            earlier = _read_manifest(path, kind) if (path / MANIFEST).exists() else None
            if earlier is None:
                _check_empty(path, kind)
            files = {}
            if earlier is not None and reuse is not None:
                reuse(cls(path, kind, earlier, None))
                files = dict(earlier["files"])
            elif earlier is not None:
                _remove_listed(path, earlier)
            _remove_unlisted(path, files)
            manifest = {"cosim": kind, "format": FORMAT, "created": _now(), "pid": os.getpid(),
                        "status": "running", "fingerprint": fingerprint(provenance),
                        "provenance": canonical(provenance), "files": files}
            folder = cls(path, kind, manifest, fd)
            folder.save()
            return folder
        except BaseException:
            os.close(fd)
            raise

    @classmethod
    def reopen(cls, path: Path, kind: str) -> Folder:
        """Lock the existing ``kind`` folder ``path`` and read its manifest (for a resume)."""
        path = Path(path)
        if not path.is_dir():
            raise ResultsError(f"{path}: no such {kind} folder" if not path.exists() else
                               f"{path}: expected a {kind} folder but it is a file")
        if not (path / MANIFEST).exists():
            raise ResultsError(f"{path}: not a cosim {kind} folder (it has no {MANIFEST}; a folder written by a "
                               f"cosim older than its manifests cannot be resumed: start it afresh)")
        fd = _lock(path)
        try:
            return cls(path, kind, _read_manifest(path, kind), fd)
        except BaseException:
            os.close(fd)
            raise

    def remove_unlisted(self) -> None:
        """Remove result files of cosim's naming that the manifest does not list (see _remove_unlisted)."""
        _remove_unlisted(self.path, self.manifest["files"])

    def release(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)      # closing the descriptor drops the flock
            self._lock_fd = None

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
        data, _ = strict_json(self.manifest)
        write_atomic(self.path / MANIFEST, data, sync=sync)

    # -- files ---------------------------------------------------------------------------------------

    def subfolder(self, relative: str) -> Path:
        """A folder inside this one (created), or ResultsError."""
        target = self.path / relative
        try:
            target.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ResultsError(f"{target}: cannot create the folder: {exc.strerror or exc}") from None
        return target

    def write(self, relative: str, data: bytes, *, checksum: bool = True, save: bool = True,
              sync: bool = True) -> str:
        """Write a file atomically and enter it in the manifest once it has landed; its SHA-256."""
        target = self.path / relative
        if target.parent != self.path and not target.parent.is_dir():
            self.subfolder(str(Path(relative).parent))
        write_atomic(target, data, sync=sync)
        digest = sha256_bytes(data) if checksum else None
        self.record(relative, digest, save=save)
        return digest or ""

    def verified(self, relative: str) -> bytes:
        """The bytes of a result file, after checking them against the manifest's checksum."""
        expected = self.manifest["files"].get(relative)
        target = self.path / relative
        if expected is None:
            raise ResultsError(f"{target}: not a result file listed in {MANIFEST}")
        try:
            data = target.read_bytes()
        except FileNotFoundError:
            raise ResultsError(f"{target}: missing, but {MANIFEST} lists it; {self._fresh_hint()}") from None
        except OSError as exc:
            raise ResultsError(f"{target}: cannot read: {exc.strerror or exc}; {self._fresh_hint()}") from None
        if sha256_bytes(data) != expected:
            raise ResultsError(f"{target}: its contents changed since cosim wrote it (checksum mismatch); "
                               f"{self._fresh_hint()}")
        return data

    def _fresh_hint(self) -> str:
        return ("start it afresh with cosim run RECIPE --output " + str(self.path) if self.kind == "run" else
                "start it afresh with cosim sweep RECIPE --fresh --output " + str(self.path))


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def _check_writable_place(path: Path, kind: str) -> None:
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


def _check_empty(path: Path, kind: str) -> None:
    others = sorted(p.name for p in path.iterdir() if p.name != LOCK)
    if others:
        shown = ", ".join(others[:3]) + (f" and {len(others) - 3} more" if len(others) > 3 else "")
        raise ResultsError(f"{path}: expected a new or empty folder, or an earlier cosim {kind}'s, but it holds "
                           f"files cosim did not write ({shown}) and no {MANIFEST}; cosim never overwrites "
                           "them: choose another --output")


def _lock(path: Path) -> int:
    """An exclusive flock on ``path/.cosim.lock``, or ResultsError naming the holder's PID."""
    lock_path = path / LOCK
    try:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        raise ResultsError(f"{lock_path}: cannot create the folder's lock: {exc.strerror or exc}") from None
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
            raise ResultsError(f"{path}: in use by {who}, which holds its lock; wait for it to finish or "
                               "choose another --output") from None
        raise ResultsError(f"{lock_path}: cannot lock: {exc.strerror or exc}") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def _read_manifest(path: Path, kind: str) -> dict:
    where = path / MANIFEST
    try:
        manifest = json.loads(where.read_bytes())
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
# (a file that landed just before a kill, a .partial one being written).
_OWN_PATTERNS = {"trials": ("trial_*.parquet", "*" + PARTIAL), "jobs": ("p*_r*.parquet", "*" + PARTIAL),
                 ".": ("*" + PARTIAL,)}


def _remove_listed(path: Path, manifest: dict) -> None:
    """Remove what an earlier run or sweep wrote here (and only that), for a fresh one."""
    root = path.resolve()
    for relative in manifest.get("files", {}):
        target = path / relative
        try:
            if root not in target.resolve().parents:    # a hand-edited manifest cannot point outside
                continue
            target.unlink()
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise ResultsError(f"{target}: cannot remove the earlier result: {exc.strerror or exc}") from None


def _remove_unlisted(path: Path, listed: dict) -> None:
    """Remove result files of cosim's own naming that its manifest does not list: one that landed just
    before a kill, before it was entered, or a .partial one being written — never to be read back."""
    for sub, patterns in _OWN_PATTERNS.items():
        for pattern in patterns:
            for target in (path / sub).glob(pattern):
                relative = target.relative_to(path).as_posix()
                if relative not in listed and target.is_file() and not target.is_symlink():
                    try:
                        target.unlink()
                    except OSError:
                        pass
