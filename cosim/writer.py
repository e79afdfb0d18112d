"""The one writer of run and sweep folders: every byte cosim puts into one goes through here.

Everything is done relative to a descriptor of the folder (``openat``-style), opened once with
``O_DIRECTORY | O_NOFOLLOW``; the path above the folder may hold symbolic links (``/home -> /data``),
nothing inside it may:

- a file is written to a temporary sibling created ``O_CREAT | O_EXCL | O_NOFOLLOW`` (a name no
  one else holds, so nothing that was there is ever truncated), flushed with ``fdatasync`` and renamed
  over its name with ``os.replace(src_dir_fd=, dst_dir_fd=)`` — a rename replaces a link, it never
  writes through it, and the name is checked first so that a link planted there is refused, not
  silently swapped;
- a subfolder is made with ``mkdir(dir_fd=)`` and opened ``O_DIRECTORY | O_NOFOLLOW``;
- a file read back (a trial, the manifest) is opened ``O_NOFOLLOW`` and must be a regular file;
- a file is removed with ``unlink(dir_fd=)``, after checking that it is not a link.

A symbolic link met anywhere is :class:`SymlinkError` (exit 2), one line naming it.

Kill injection
--------------
With ``COSIM_TEST_KILL_AT=N`` in the environment, the process SIGKILLs itself at the N-th point it
passes where a kill changes what is on disk: before every write, ``fdatasync``, rename, ``mkdir``
and unlink (:func:`passing`).  The tests kill at every N in turn and check that the folder is sound
after each.  Unset, each point costs one comparison with 0.
"""

from __future__ import annotations

import errno
import os
import signal
import stat
import threading
from pathlib import Path

from .errors import ResultsError

PARTIAL = ".partial"


def _kill_at() -> int:
    try:
        return max(0, int(os.environ.get("COSIM_TEST_KILL_AT", "0")))
    except ValueError:
        return 0


KILL_AT = _kill_at()
_passed = 0
_count_lock = threading.Lock()


def passing() -> None:
    """One more write, sync, rename, mkdir or unlink: the N-th of them kills the process (see above)."""
    if KILL_AT:
        _count()


def _count() -> None:
    global _passed
    with _count_lock:
        _passed += 1
        now = _passed
    if now == KILL_AT:
        os.kill(os.getpid(), signal.SIGKILL)


class SymlinkError(ResultsError):
    """A symbolic link where cosim writes or reads back its results."""


def symlink_error(where) -> SymlinkError:
    return SymlinkError(f"{where}: is a symbolic link; cosim never writes through one, nor reads its results "
                        "from one (it could point at a file of yours): remove the link or choose another --output")


def _is_link(dir_fd: int | None, name) -> bool:
    try:
        return stat.S_ISLNK(os.stat(name, dir_fd=dir_fd, follow_symlinks=False).st_mode)
    except OSError:
        return False


def _kind_of(dir_fd: int | None, name) -> int | None:
    try:
        return stat.S_IFMT(os.stat(name, dir_fd=dir_fd, follow_symlinks=False).st_mode)
    except FileNotFoundError:
        return None


def _fail(where, exc: OSError, doing: str) -> ResultsError:
    return ResultsError(f"{where}: cannot {doing}: {exc.strerror or exc}")


# --- folders --------------------------------------------------------------------------------------


def open_folder(path: Path) -> int:
    """A descriptor of the existing folder ``path``, which must not itself be a link."""
    flags = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC
    try:
        return os.open(path, flags)
    except OSError as exc:
        if _is_link(None, path):
            raise symlink_error(path) from None
        if exc.errno == errno.ENOTDIR:
            raise ResultsError(f"{path}: expected a folder but it is a file") from None
        raise _fail(path, exc, "open the folder") from None


def open_subfolder(dir_fd: int, name: str, where: Path, *, create: bool) -> int | None:
    """A descriptor of the subfolder ``name`` of ``dir_fd`` (made first when ``create``; None when
    it is missing and not to be made)."""
    found = _kind_of(dir_fd, name)
    if found == stat.S_IFLNK:
        raise symlink_error(where)
    if found is None:
        if not create:
            return None
        passing()
        try:
            os.mkdir(name, 0o755, dir_fd=dir_fd)
        except FileExistsError:
            pass
        except OSError as exc:
            raise _fail(where, exc, "create the folder") from None
    elif found != stat.S_IFDIR:
        raise ResultsError(f"{where}: cannot read or write the folder: Not a directory (it is a file, which cosim "
                           "never overwrites: remove it or choose another --output)")
    try:
        return os.open(name, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=dir_fd)
    except OSError as exc:
        if _is_link(dir_fd, name):
            raise symlink_error(where) from None
        raise _fail(where, exc, "open the folder") from None


def entries(dir_fd: int) -> list[str]:
    return os.listdir(dir_fd)


def check_no_links(dir_fd: int, where: Path, depth: int = 1) -> None:
    """SymlinkError for the first link in the folder (and, ``depth`` levels down, its subfolders)."""
    for entry in sorted(os.scandir(dir_fd), key=lambda e: e.name):
        if entry.is_symlink():
            raise symlink_error(where / entry.name)
        if depth and entry.is_dir(follow_symlinks=False):
            sub = open_subfolder(dir_fd, entry.name, where / entry.name, create=False)
            try:
                check_no_links(sub, where / entry.name, depth - 1)
            finally:
                os.close(sub)


# --- files ----------------------------------------------------------------------------------------


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _new_file(dir_fd: int, name: str, mode: int = 0o644) -> int:
    return os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, mode, dir_fd=dir_fd)


def _temporary(dir_fd: int, name: str) -> tuple[str, int]:
    """A new temporary file beside ``name``: named by process and thread, so two writers of one name
    (two Dask workers materialising one shipped file) never share it; a leftover of a killed process
    that had this PID before is removed (it is cosim's own naming, never a user's file)."""
    partial = f"{name}.{os.getpid()}-{threading.get_ident()}{PARTIAL}"
    try:
        return partial, _new_file(dir_fd, partial)
    except FileExistsError:
        passing()
        os.unlink(partial, dir_fd=dir_fd)
        return partial, _new_file(dir_fd, partial)


def write_file(dir_fd: int, name: str, data: bytes, where: Path, *, sync: bool = True, replace: bool = True) -> None:
    """Land ``data`` as the file ``name`` of the folder ``dir_fd``: afterwards it holds its old
    contents or all of ``data``.  ``replace=False`` publishes with a hard link, which fails when the
    name exists (the lock file: two processes must never each create one)."""
    found = _kind_of(dir_fd, name)
    if found == stat.S_IFLNK:
        raise symlink_error(where)
    if found not in (None, stat.S_IFREG):
        raise ResultsError(f"{where}: cannot write: {_strerror(found)}")
    partial = None
    try:
        partial, fd = _temporary(dir_fd, name)
        try:
            passing()
            _write_all(fd, data)
            if sync:
                passing()
                os.fdatasync(fd)
        finally:
            os.close(fd)
        passing()
        if replace:
            os.replace(partial, name, src_dir_fd=dir_fd, dst_dir_fd=dir_fd)
        else:
            os.link(partial, name, src_dir_fd=dir_fd, dst_dir_fd=dir_fd, follow_symlinks=False)
            os.unlink(partial, dir_fd=dir_fd)
        partial = None
    except FileExistsError:
        raise
    except OSError as exc:
        raise _fail(where, exc, "write") from None
    finally:
        if partial is not None:
            try:
                os.unlink(partial, dir_fd=dir_fd)
            except OSError:
                pass


def rename(dir_fd: int, old: str, new: str, where: Path) -> None:
    """Rename ``old`` to ``new`` inside one folder (a pending file into place)."""
    if _is_link(dir_fd, new):
        raise symlink_error(where)
    passing()
    try:
        os.replace(old, new, src_dir_fd=dir_fd, dst_dir_fd=dir_fd)
    except OSError as exc:
        raise _fail(where, exc, "rename into place") from None


def create_for_child(dir_fd: int, name: str, where: Path) -> int:
    """A descriptor of ``name`` made anew (an earlier file of that name, cosim's, removed first),
    for a child process to write (it is not inheritable until handed over with ``pass_fds``)."""
    remove(dir_fd, name, where)
    passing()
    try:
        return _new_file(dir_fd, name)
    except OSError as exc:
        if _is_link(dir_fd, name):
            raise symlink_error(where) from None
        raise _fail(where, exc, "create") from None


def remove(dir_fd: int, name: str, where: Path) -> bool:
    """Remove the file ``name`` if it is there (a link is refused, not removed); whether it was."""
    found = _kind_of(dir_fd, name)
    if found is None:
        return False
    if found == stat.S_IFLNK:
        raise symlink_error(where)
    if found != stat.S_IFREG:
        raise ResultsError(f"{where}: cannot remove the earlier result: {_strerror(found)} (cosim removes only the "
                           "files it wrote: remove it or choose another --output)")
    passing()
    try:
        os.unlink(name, dir_fd=dir_fd)
    except FileNotFoundError:
        return False
    except OSError as exc:
        raise _fail(where, exc, "remove") from None
    return True


def read_file(dir_fd: int, name: str, where: Path) -> bytes:
    """The bytes of the regular file ``name`` (FileNotFoundError when missing; SymlinkError for a link)."""
    try:
        fd = os.open(name, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC | getattr(os, "O_NONBLOCK", 0), dir_fd=dir_fd)
    except FileNotFoundError:
        raise
    except OSError as exc:
        if exc.errno == errno.ELOOP or _is_link(dir_fd, name):
            raise symlink_error(where) from None
        raise
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            kind = stat.S_IFMT(info.st_mode)
            raise OSError(errno.EISDIR if kind == stat.S_IFDIR else errno.EINVAL, _strerror(kind))
        chunks = []
        while block := os.read(fd, 1 << 20):
            chunks.append(block)
        return b"".join(chunks)
    finally:
        os.close(fd)


def _strerror(kind: int | None) -> str:
    return "Is a directory" if kind == stat.S_IFDIR else f"it is {_what(kind)}, not a regular file"


def _what(kind: int | None) -> str:
    return {stat.S_IFDIR: "a folder", stat.S_IFIFO: "a FIFO", stat.S_IFSOCK: "a socket", stat.S_IFCHR: "a device",
            stat.S_IFBLK: "a device"}.get(kind, "not a regular file")


# --- the lock -------------------------------------------------------------------------------------


def open_lock(dir_fd: int, name: str, where: Path) -> tuple[int, bool]:
    """The lock file's descriptor and whether this call created it.  A new one is published whole
    (holding this PID) with :func:`write_file`; an existing one must be a regular file."""
    flags = os.O_RDWR | os.O_NOFOLLOW | os.O_CLOEXEC
    for _ in range(3):
        try:
            return os.open(name, flags, dir_fd=dir_fd), False
        except FileNotFoundError:
            pass
        except OSError as exc:
            if exc.errno == errno.ELOOP or _is_link(dir_fd, name):
                raise symlink_error(where) from None
            raise _fail(where, exc, "create the folder's lock") from None
        try:
            write_file(dir_fd, name, f"{os.getpid()}\n".encode(), where, replace=False)
        except FileExistsError:
            continue                  # another process made it first: open theirs
        try:
            return os.open(name, flags, dir_fd=dir_fd), True
        except FileNotFoundError:
            continue
    raise ResultsError(f"{where}: cannot create the folder's lock: it keeps appearing and disappearing")


def stamp_lock(fd: int, where: Path) -> None:
    """Write this PID into the lock file held, unless it holds something that is not a PID line (a
    file of the user's named like the lock): then refuse, leaving it as it was."""
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):
        raise ResultsError(f"{where}: expected cosim's lock file but it is {_what(stat.S_IFMT(info.st_mode))}")
    before = os.pread(fd, 64, 0)
    if info.st_nlink > 1:        # a hard link: its other name may be a user's file
        raise ResultsError(f"{where}: has {info.st_nlink} names (a hard link); cosim writes its PID only into a lock "
                           "file of its own: remove it or choose another --output")
    if info.st_size > 32 or not (before.strip() == b"" or before.strip().isdigit()):
        raise ResultsError(f"{where}: holds something other than cosim's lock (a process number); cosim never "
                           "overwrites a file it did not write: remove it or choose another --output")
    line = f"{os.getpid()}\n".encode()
    if before == line:
        return
    passing()
    os.pwrite(fd, line, 0)
    if info.st_size > len(line):
        os.ftruncate(fd, len(line))


def write_into(folder: Path, relative: str, data: bytes) -> None:
    """:func:`write_file` by the path of a run or sweep folder held by another process of this
    cosim (a sweep's worker writes its job file ``jobs/NAME``): the folder and each subfolder are
    opened ``O_NOFOLLOW`` on the way, so a link planted there since is refused, not followed."""
    parts = relative.split("/")
    if any(p in ("", ".", "..") for p in parts):
        raise ResultsError(f"{folder}: '{relative}' is not a file inside the folder")
    fds = [open_folder(folder)]
    try:
        where = Path(folder)
        for part in parts[:-1]:
            where = where / part
            fds.append(open_subfolder(fds[-1], part, where, create=True))
        write_file(fds[-1], parts[-1], data, where / parts[-1])
    finally:
        for fd in fds:
            os.close(fd)
