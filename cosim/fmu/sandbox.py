"""The sandbox of an isolated FMU's child process: what a vendor's native code can reach, in layers.

:mod:`cosim.fmu.isolation` contains an FMU's crashes and hangs; this module contains what it does
on purpose.  Each layer is used where the kernel offers it, and the child reports which it got
(:func:`level`): ``full``, ``partial`` (naming each missing layer and why) or ``none``.

1. **Namespaces** (Linux, ``unshare``): a user namespace (the child's capabilities count only
   inside it), a PID namespace (the FMU sees its own processes only: it cannot signal or trace
   cosim or anything else, and when the namespace's first process ends the kernel kills every
   process in it, a ``setsid`` daemon too), an empty network namespace (no interface but a loopback
   that is down), an IPC namespace and a mount namespace whose root is a fresh ``tmpfs`` holding
   only: the system's libraries and programs (``/usr``, ``/lib*``, ``/bin``, ``/sbin``, a few files
   of ``/etc``), Python's and cosim's own files, the compiled stepper, the ``.fmu`` file and the
   recipe's ``allow_paths`` (all read-only, ``nosuid``, ``nodev``), ``/dev/null``, ``zero``,
   ``full``, ``random`` and ``urandom``, the child's folder (its extraction and log) and a private
   ``tmpfs`` (:data:`TMP_BYTES`) as ``$TMPDIR``, ``$HOME`` and ``/tmp``.  Nothing of ``$HOME``,
   the working directory or the run folder is in it.
2. **Landlock** (kernel ABI >= 1; network rules from ABI 4, signal scoping from ABI 6): file access
   limited again to the same paths, the FMU's extraction folder read-only; no TCP bind or connect;
   no signal to a process outside the sandbox.  A second wall, and the only file wall where
   namespaces are unavailable.
3. **seccomp** (a BPF filter of our own, x86-64): once the FMU's code is about to load, ``ptrace``,
   ``process_vm_*``, ``mount``/``umount2``/``pivot_root``/``chroot`` and the new mount API,
   ``unshare``/``setns``, ``kexec_*``, ``bpf``, ``perf_event_open``, ``keyctl``/``add_key``/
   ``request_key``, module loading, ``reboot``, ``swapon``, ``userfaultfd``, ``open_by_handle_at``,
   ``pidfd_getfd``, ``kcmp``, ``process_madvise``, ``io_uring_*`` (whose operations seccomp cannot
   see), ``setsid``/``setpgid`` (no escape from the process group), ``execve``/``execveat`` and every
   new process (``fork``, ``vfork``, ``clone``
   without ``CLONE_THREAD`` or with a namespace flag; ``clone3`` answers ENOSYS so that threads
   fall back to ``clone``) fail with EPERM, and ``socket`` of any family but ``AF_UNIX`` with EACCES.
   Threads stay allowed (numpy, an FMU's solver).
4. ``PR_SET_NO_NEW_PRIVS``; every capability dropped (and ``SECBIT_NOROOT`` locked);
   rlimits: address space (the memory budget, ``COSIM_MEMORY_BUDGET``, plus
   :data:`AS_OVERHEAD`), file size (:data:`FSIZE_BYTES`), processes (:data:`NPROC`), open files
   (:data:`NOFILE`), no core dumps.
5. **A minimal environment**: ``PATH``, ``LANG``, ``HOME``/``TMPDIR`` (the private folder),
   ``PYTHONPATH`` for cosim, and only the variables ``[plant] env`` names (``NAME`` passes cosim's
   value, ``NAME=value`` sets one).  Always, whatever the kernel offers.

The order in the child (:mod:`cosim.fmu.child`): the guardian is forked (outside every namespace,
so it can still kill the child's group when cosim dies), then :func:`enter_namespaces` forks twice:
a small init (PID 1 of the new namespace, which builds the filesystem view, reaps and reports the
server's end) and the server (PID 2), which opens the FMU.  :func:`lock_down` runs in the server
at the last moment before the FMU's library is loaded (after its archive is extracted, so the
extraction can be read-only): Landlock, capabilities, seccomp, rlimits.  No FMU code runs before it.

What the sandbox does not stop (README, "Threat model"): CPU side channels (Spectre and kin), the
numbers the FMU returns (checked for shape by the protocol and for finiteness where the harness
needs it, but a plausible wrong answer is the FMU's to give), resource use within the limits
(CPU time within ``[plant] timeout``, memory within the address-space limit), and the kernel's own
bugs.  Files the recipe allows are readable by the FMU.
"""

from __future__ import annotations

import ctypes
import errno
import json
import os
import signal
import struct
import sys
from dataclasses import dataclass
from pathlib import Path

#: the private temporary folder's size (a tmpfs in the child's mount namespace): what the FMU may write
TMP_BYTES = 256 << 20
#: the largest file the FMU may write (RLIMIT_FSIZE)
FSIZE_BYTES = 256 << 20
#: processes and threads in the child's user namespace (RLIMIT_NPROC; threads count)
NPROC = 256
#: open files (RLIMIT_NOFILE)
NOFILE = 1024
#: the address space beyond the memory budget: the interpreter, numpy, the libraries, thread stacks
AS_OVERHEAD = 3 << 30

LAYERS = ("namespaces", "filesystem", "landlock", "seccomp", "rlimits", "environment")

_CLONE_NEWNS, _CLONE_NEWUTS, _CLONE_NEWIPC = 0x00020000, 0x04000000, 0x08000000
_CLONE_NEWUSER, _CLONE_NEWPID, _CLONE_NEWNET = 0x10000000, 0x20000000, 0x40000000
_CLONE_NEWCGROUP, _CLONE_NEWTIME, _CLONE_THREAD = 0x02000000, 0x00000080, 0x00010000
_NAMESPACE_FLAGS = (_CLONE_NEWNS | _CLONE_NEWUTS | _CLONE_NEWIPC | _CLONE_NEWUSER | _CLONE_NEWPID | _CLONE_NEWNET
                    | _CLONE_NEWCGROUP | _CLONE_NEWTIME)

_MS_RDONLY, _MS_NOSUID, _MS_NODEV, _MS_NOEXEC = 1, 2, 4, 8
_MS_REMOUNT, _MS_BIND, _MS_REC, _MS_PRIVATE = 32, 4096, 16384, 1 << 18
_MNT_DETACH = 2
_ST_FLAGS = {1: _MS_RDONLY, 2: _MS_NOSUID, 4: _MS_NODEV, 8: _MS_NOEXEC, 1024: 1024, 2048: 2048, 4096: 1 << 21}

_PR_SET_PDEATHSIG, _PR_SET_DUMPABLE, _PR_SET_NO_NEW_PRIVS, _PR_SET_SECCOMP = 1, 4, 38, 22
_PR_SET_SECUREBITS, _PR_CAPBSET_DROP = 28, 24
_SECBITS_LOCKED_ALL = 0x3F      # NOROOT, NO_SETUID_FIXUP, KEEP_CAPS: each set and locked

_libc = None


def _c():
    global _libc
    if _libc is None:
        _libc = ctypes.CDLL(None, use_errno=True)
    return _libc


def _check(result: int, what: str) -> int:
    if result == -1:
        e = ctypes.get_errno()
        raise OSError(e, f"{what}: {os.strerror(e)}")
    return result


@dataclass
class Policy:
    """What a recipe says of an FMU's sandbox: ``[plant] sandbox``, ``env`` and ``allow_paths``.

    ``mode``: ``"auto"`` (every layer the kernel offers, the level reported), ``"require"`` (refuse
    to open the FMU below full, exit 4), ``"off"`` (isolation only: the child is not sandboxed,
    though its environment is still the minimal one)."""

    mode: str = "auto"
    env: tuple = ()
    allow_paths: tuple = ()

    def child_environment(self, base: dict) -> dict:
        """The child's environment: ``base`` (what cosim needs) and what ``env`` names, nothing else."""
        out = dict(base)
        for entry in self.env:
            name, eq, value = str(entry).partition("=")
            if eq:
                out[name] = value
            elif name in os.environ:
                out[name] = os.environ[name]
        return out


def policy_of(recipe) -> Policy:
    """The :class:`Policy` of a recipe's ``[plant]`` section (``allow_paths`` relative to the recipe)."""
    spec, base = recipe.plant, getattr(recipe, "base", None)
    paths = []
    for p in spec.allow_paths or ():
        path = Path(p).expanduser()
        full = os.path.abspath(path if path.is_absolute() or base is None else Path(base) / path)
        if not os.path.exists(full):
            from ..errors import PlantError

            raise PlantError(f"allow_paths: {full}: no such file or folder (expected a path the FMU may read)")
        paths.append(full)
    return Policy(mode=spec.sandbox, env=tuple(spec.env or ()), allow_paths=tuple(paths))


_ORDER = ("none", "partial", "full")


def sandbox_of(plant) -> dict:
    """What a plant's sandbox got, for summary.json's ``plant.sandbox``: an isolated plant's report, a
    system's per component (its level the lowest of theirs), or none for an FMU in cosim's own process."""
    components = getattr(plant, "components", None)
    if isinstance(components, dict):
        parts = {name: sandbox_of(p) for name, p in components.items()}
        lowest = min((p["level"] for p in parts.values()), key=_ORDER.index, default="none")
        return {"level": lowest, "components": parts}
    report = getattr(plant, "sandbox", None)
    if isinstance(report, dict):
        return report
    return {"level": "none", "mode": "in-process",
            "missing": ["every layer: the FMU runs in cosim's own process (a bundled plant, or [plant] isolate = "
                        "\"never\")"]}


# -- the parent's side: what the child may see ------------------------------------------------------

#: the system's files every dynamically linked program needs (each kept where present)
SYSTEM_DIRS = ("/usr", "/lib", "/lib64", "/lib32", "/libx32", "/bin", "/sbin")
SYSTEM_FILES = ("/etc/ld.so.cache", "/etc/ld.so.conf", "/etc/ld.so.conf.d", "/etc/localtime", "/etc/nsswitch.conf",
                "/etc/passwd", "/etc/group", "/etc/alternatives")
DEVICES = ("/dev/null", "/dev/zero", "/dev/full", "/dev/random", "/dev/urandom")


def _inside(path: str, folder: str) -> bool:
    return path == folder or path.startswith(folder.rstrip("/") + "/")


def readable_paths(fmu: str, policy: Policy) -> list[str]:
    """Every path the child may read: the system's, Python's, cosim's, the stepper's cache, the FMU file and
    ``allow_paths``.  A folder on ``sys.path`` that holds the working directory or ``$HOME`` is left out
    (an editable install's project folder): cosim's own package folder stands in for it."""
    import sysconfig

    from . import build as fmu_build

    import tempfile

    cwd, home = os.path.realpath(os.getcwd()), os.path.realpath(os.path.expanduser("~"))
    scratch = os.path.realpath(tempfile.gettempdir())
    python = {sys.prefix, sys.exec_prefix, sys.base_prefix, sys.base_exec_prefix,
              *(sysconfig.get_paths().get(k, "") for k in ("stdlib", "platstdlib", "purelib", "platlib")),
              *sys.path}
    keep = []
    for p in python:
        if not p or not os.path.isdir(p):
            continue
        real = os.path.realpath(p)
        if _inside(cwd, real) or _inside(home, real) or _inside(scratch, real) or real == "/":
            continue
        keep.append(real)
    package = str(Path(__file__).resolve().parent.parent)
    cache = fmu_build.cache_root() / "native"
    paths = [*SYSTEM_DIRS, *SYSTEM_FILES, *keep, package, str(cache), os.path.realpath(fmu), *policy.allow_paths]
    seen, out = set(), []
    for p in paths:
        if p not in seen and os.path.lexists(p):
            seen.add(p)
            out.append(p)
    return out


def child_plan(fmu: str, workdir: str, policy: Policy) -> dict:
    """What the child's sandbox is made of, sent to it as one JSON argument (the parent is trusted)."""
    return {"mode": policy.mode, "read": readable_paths(fmu, policy), "work": workdir,
            "tmp": os.path.join(workdir, "tmp"), "root": os.path.join(workdir, "root"),
            "memory": _memory_budget()}


def _memory_budget() -> int:
    try:
        from ..budget import memory_budget

        return int(memory_budget())
    except Exception:   # noqa: BLE001 - the default budget then
        return 4 << 30


# -- the child's side: namespaces and the filesystem view -------------------------------------------

class Report:
    """What each layer got: ``active`` or why not (kept in order, sent to the parent)."""

    def __init__(self):
        self.layers: dict[str, str] = {}

    def active(self, layer: str, what: str = "active") -> None:
        self.layers[layer] = what

    def missing(self, layer: str, why: str) -> None:
        self.layers[layer] = "missing: " + why

    def as_dict(self) -> dict:
        return dict(self.layers)


REPORT = Report()


def _write(path: str, text: str) -> None:
    fd = os.open(path, os.O_WRONLY)
    try:
        os.write(fd, text.encode())
    finally:
        os.close(fd)


def _set_pdeathsig() -> None:
    _c().prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


def enter_namespaces(plan: dict, keep_fds: tuple) -> None:
    """Enter new user, mount, PID, network and IPC namespaces and build the filesystem view; on return
    this is the server (PID 2 of the new PID namespace).  The process that called it stays behind as
    the keeper, and PID 1 is a small init: both only wait and pass the server's end on (an exit code,
    or the same signal), so cosim sees the server's end as its child's.  Where the kernel refuses, the
    report says so and this process goes on unsandboxed by namespaces."""
    if not sys.platform.startswith("linux"):
        REPORT.missing("namespaces", "not Linux")
        REPORT.missing("filesystem", "not Linux")
        return
    try:
        _unshare()
    except OSError as exc:      # refused whole (nothing changed), or the user map refused after it
        REPORT.missing("namespaces", exc.strerror or str(exc))
        REPORT.missing("filesystem", "needs the mount and user namespaces")
        return
    read_end, write_end = os.pipe()
    init = os.fork()
    if init != 0:
        os.close(write_end)
        _keep(init, read_end, keep_fds)
    os.close(read_end)
    _set_pdeathsig()                                  # the keeper gone: the namespace goes
    try:
        _build_view(plan)
        view = None
    except OSError as exc:
        view = str(exc)
    server = os.fork()
    if server != 0:
        _init(server, keep_fds)
    _set_pdeathsig()
    os.close(write_end)
    REPORT.active("namespaces", "user, mount, PID, network, IPC")
    if view is None:
        REPORT.active("filesystem", "a tmpfs root with the system's libraries, Python, the FMU read-only")
    else:
        REPORT.missing("filesystem", f"the view could not be built: {view}")


_FLAGS = _CLONE_NEWUSER | _CLONE_NEWNS | _CLONE_NEWPID | _CLONE_NEWNET | _CLONE_NEWIPC


def _unshare() -> None:
    """Enter the new namespaces, this user mapped to itself (OSError naming the step that was refused)."""
    uid, gid = os.getuid(), os.getgid()
    if _c().unshare(_FLAGS) != 0:
        e = ctypes.get_errno()
        hint = (" (unprivileged user namespaces are disabled here: sysctl kernel.unprivileged_userns_clone, "
                "user.max_user_namespaces or kernel.apparmor_restrict_unprivileged_userns)" if e == errno.EPERM else "")
        raise OSError(e, f"unshare refused: {os.strerror(e)}{hint}")
    try:
        _write("/proc/self/setgroups", "deny")
        _write("/proc/self/uid_map", f"{uid} {uid} 1")
        _write("/proc/self/gid_map", f"{gid} {gid} 1")
    except OSError as exc:   # in the new namespaces already, unmapped: no network still, nothing else promised
        raise OSError(exc.errno, f"the user namespace's id map was refused: {exc.strerror}") from None


def _close_except(keep: tuple) -> None:
    for fd in keep:
        try:
            os.close(fd)
        except OSError:
            pass


def _keep(init: int, ready: int, fds: tuple) -> None:
    """The keeper (outside the namespaces): wait for init and end as the server ended."""
    _close_except(fds)
    while True:
        try:
            _, status = os.waitpid(init, 0)
            break
        except InterruptedError:
            continue
    code = os.waitstatus_to_exitcode(status)
    if code >= 128 + 1 and code < 128 + 65:         # init's code for the server's signal
        code = -(code - 128)
    if code < 0:
        if -code not in (signal.SIGKILL, signal.SIGSTOP):      # those two have no handler to reset
            signal.signal(-code, signal.SIG_DFL)
        _c().prctl(_PR_SET_DUMPABLE, 0, 0, 0, 0)
        os.kill(os.getpid(), -code)
        os.kill(os.getpid(), signal.SIGKILL)     # a signal whose default is not to end a process
    os._exit(code)


def _init(server: int, fds: tuple) -> None:
    """PID 1 of the namespace: reap every process, and end with the server (the namespace with it)."""
    _close_except(fds)
    _c().prctl(_PR_SET_DUMPABLE, 0, 0, 0, 0)         # the server cannot open /proc/1/mem
    while True:
        try:
            pid, status = os.wait()
        except InterruptedError:
            continue
        except ChildProcessError:
            os._exit(70)
        if pid == server:
            code = os.waitstatus_to_exitcode(status)
            os._exit(128 - code if code < 0 else code)   # a signal cannot be re-raised on PID 1 from inside


def _flags_of(path: str) -> int:
    """The mount flags a bind of ``path`` must keep (a user namespace may not clear locked ones)."""
    f = os.statvfs(path).f_flag
    return sum(v for k, v in _ST_FLAGS.items() if f & k)


def _mount(source, target, fstype, flags, data=None) -> None:
    _check(_c().mount(source.encode() if source else None, target.encode(), fstype.encode() if fstype else None,
                      ctypes.c_ulong(flags), data.encode() if data else None), f"mount {target}")


def _bind(source: str, root: str, writable: bool = False, recursive: bool = True) -> None:
    """Bind ``source`` at the same path under ``root``, read-only unless ``writable``; a symbolic link is
    copied as a link (a merged /usr's /lib)."""
    target = root + source
    os.makedirs(os.path.dirname(target), exist_ok=True)
    if os.path.islink(source):
        if not os.path.lexists(target):
            os.symlink(os.readlink(source), target)
        return
    if os.path.isdir(source):
        os.makedirs(target, exist_ok=True)
    elif not os.path.exists(target):
        open(target, "a").close()
    _mount(source, target, None, _MS_BIND | (_MS_REC if recursive else 0))
    flags = _MS_REMOUNT | _MS_BIND | _MS_NOSUID | _flags_of(source) | (0 if writable else _MS_RDONLY)
    if not source.startswith("/dev/"):
        flags |= _MS_NODEV
    _mount(None, target, None, flags)


def _build_view(plan: dict) -> None:
    """The mount namespace's new root: a tmpfs with only what ``plan`` lists bound into it."""
    root, tmp, work = plan["root"], plan["tmp"], plan["work"]
    _mount(None, "/", None, _MS_REC | _MS_PRIVATE)      # nothing propagates back to cosim's mounts
    os.makedirs(root, exist_ok=True)
    os.makedirs(tmp, exist_ok=True)
    _mount("tmpfs", root, "tmpfs", _MS_NOSUID | _MS_NODEV, "mode=0755")
    _mount("tmpfs", tmp, "tmpfs", _MS_NOSUID | _MS_NODEV, f"size={TMP_BYTES},mode=0700")
    os.makedirs(root + "/tmp", exist_ok=True)            # first: what is bound below /tmp goes on top of it
    _mount(tmp, root + "/tmp", None, _MS_BIND)
    bound: list = []
    for path in sorted(plan["read"]):                   # a folder before what it holds
        if any(_inside(path, b) for b in bound):
            continue
        _bind(path, root)
        bound.append(path)
    for dev in DEVICES:
        if os.path.exists(dev):
            _bind(dev, root, writable=True, recursive=False)
    _bind(work, root, writable=True, recursive=False)   # not its submounts: the new root is one of them
    _bind(tmp, root, writable=True, recursive=False)
    old = root + "/.old-root"
    os.makedirs(old, exist_ok=True)
    _check(_c().syscall(155, root.encode(), old.encode()), "pivot_root")      # SYS_pivot_root, x86-64
    os.chdir("/")
    _check(_c().umount2(b"/.old-root", _MNT_DETACH), "umount the old root")
    os.rmdir("/.old-root")
    _mount(None, "/", None, _MS_REMOUNT | _MS_BIND | _MS_RDONLY | _MS_NOSUID | _MS_NODEV)   # the skeleton itself
    os.chdir(tmp)


# -- the server's lock-down, just before the FMU's library loads ------------------------------------

_LL_FS_EXECUTE, _LL_FS_WRITE_FILE, _LL_FS_READ_FILE, _LL_FS_READ_DIR = 1, 2, 4, 8
_LL_FS_ALL = {1: (1 << 13) - 1, 2: (1 << 14) - 1, 3: (1 << 15) - 1, 4: (1 << 15) - 1, 5: (1 << 16) - 1}
_LL_FILE_RIGHTS = _LL_FS_EXECUTE | _LL_FS_WRITE_FILE | _LL_FS_READ_FILE | (1 << 14) | (1 << 15)   # + truncate, ioctl
_LL_READ = _LL_FS_EXECUTE | _LL_FS_READ_FILE | _LL_FS_READ_DIR


def landlock_abi() -> int:
    """The kernel's Landlock ABI version (0: none)."""
    if not sys.platform.startswith("linux"):
        return 0
    r = _c().syscall(444, None, ctypes.c_size_t(0), ctypes.c_uint32(1))   # LANDLOCK_CREATE_RULESET_VERSION
    return max(0, r)


def _landlock(read: list, write: list, ring: str | list | None) -> str:
    """Restrict this process's file access to ``read`` (read and execute) and ``write`` (everything),
    the log ring to writing in place; TCP and signals outside the sandbox refused where the ABI can."""
    abi = landlock_abi()
    if abi < 1:
        raise OSError(errno.ENOSYS, "the kernel has no Landlock (or it is disabled)")
    fs_all = _LL_FS_ALL.get(abi, _LL_FS_ALL[5])
    net = 3 if abi >= 4 else 0            # BIND_TCP | CONNECT_TCP, with no rule allowing either
    scoped = 3 if abi >= 6 else 0         # abstract unix sockets, signals
    attr = struct.pack("<QQQ", fs_all, net, scoped)[: 8 if abi < 4 else 16 if abi < 6 else 24]
    buf = ctypes.create_string_buffer(attr, len(attr))
    fd = _check(_c().syscall(444, buf, ctypes.c_size_t(len(attr)), ctypes.c_uint32(0)), "landlock_create_ruleset")
    try:
        def allow(path: str, access: int) -> None:
            try:
                pfd = os.open(path, os.O_PATH | os.O_CLOEXEC)
            except OSError:
                return
            try:
                if not os.path.isdir(path):
                    access &= _LL_FILE_RIGHTS
                rule = ctypes.create_string_buffer(struct.pack("<Qi", access & fs_all, pfd), 12)
                _check(_c().syscall(445, fd, 1, rule, 0), f"landlock_add_rule {path}")
            finally:
                os.close(pfd)
        for path in read:
            allow(path, _LL_READ)
        for path in write:
            allow(path, fs_all)
        for path in [ring] if isinstance(ring, str) else ring or ():     # a hosted system's: one per component
            allow(path, _LL_FS_READ_FILE | _LL_FS_WRITE_FILE)
        _check(_c().prctl(_PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0), "PR_SET_NO_NEW_PRIVS")
        _check(_c().syscall(446, fd, 0), "landlock_restrict_self")
    finally:
        os.close(fd)
    parts = [f"ABI {abi}: files"] + (["TCP"] if net else []) + (["signals"] if scoped else [])
    return ", ".join(parts)


def _drop_capabilities() -> None:
    libc = _c()
    libc.prctl(_PR_SET_SECUREBITS, _SECBITS_LOCKED_ALL, 0, 0, 0)     # root inside gets nothing back by exec
    for cap in range(64):
        if libc.prctl(_PR_CAPBSET_DROP, cap, 0, 0, 0) != 0 and ctypes.get_errno() == errno.EINVAL:
            break
    header = struct.pack("<Ii", 0x20080522, 0)                       # _LINUX_CAPABILITY_VERSION_3, this thread
    data = ctypes.create_string_buffer(24)                           # two zeroed __user_cap_data_struct
    _check(libc.syscall(126, ctypes.create_string_buffer(header, 8), data), "capset")   # SYS_capset (x86-64)


# seccomp: a classic BPF program (struct sock_filter: u16 code, u8 jt, u8 jf, u32 k)
_AUDIT_ARCH_X86_64 = 0xC000003E
_SECCOMP_RET_ALLOW, _SECCOMP_RET_ERRNO, _SECCOMP_RET_KILL_PROCESS = 0x7FFF0000, 0x00050000, 0x80000000
_LD_W_ABS, _JEQ_K, _JSET_K, _RET_K = 0x20, 0x15, 0x45, 0x06
#: x86-64 numbers of the calls refused with EPERM (see the module docstring)
DENIED_X86_64 = {
    "ptrace": 101, "process_vm_readv": 310, "process_vm_writev": 311, "mount": 165, "umount2": 166,
    "pivot_root": 155, "chroot": 161, "open_tree": 428, "move_mount": 429, "fsopen": 430, "fsconfig": 431,
    "fsmount": 432, "fspick": 433, "mount_setattr": 442, "unshare": 272, "setns": 308, "kexec_load": 246,
    "kexec_file_load": 320, "bpf": 321, "perf_event_open": 298, "keyctl": 250, "add_key": 248,
    "request_key": 249, "init_module": 175, "finit_module": 313, "delete_module": 176, "reboot": 169,
    "swapon": 167, "swapoff": 168, "userfaultfd": 323, "open_by_handle_at": 304, "name_to_handle_at": 303,
    "pidfd_getfd": 438, "execve": 59, "execveat": 322, "fork": 57, "vfork": 58, "iopl": 172, "ioperm": 173,
    "acct": 163, "quotactl": 179, "setsid": 112, "setpgid": 109, "kcmp": 312, "process_madvise": 440,
    # io_uring runs socket and file operations where seccomp does not see them
    "io_uring_setup": 425, "io_uring_enter": 426, "io_uring_register": 427,
}
_NR_CLONE, _NR_CLONE3, _NR_SOCKET, _AF_UNIX = 56, 435, 41, 1


def seccomp_program() -> bytes:
    """The filter's instructions (x86-64)."""
    prog: list = []

    def op(code, k, jt=0, jf=0):
        prog.append(struct.pack("<HBBI", code, jt, jf, k))

    errno_of = lambda e: _SECCOMP_RET_ERRNO | e   # noqa: E731
    op(_LD_W_ABS, 4)                                         # arch
    op(_JEQ_K, _AUDIT_ARCH_X86_64, 1, 0)
    op(_RET_K, _SECCOMP_RET_KILL_PROCESS)
    op(_LD_W_ABS, 0)                                         # nr
    op(0x35, 0x40000000, 0, 1)                               # JGE: the x32 ABI is refused whole
    op(_RET_K, errno_of(errno.EPERM))
    for nr in sorted(DENIED_X86_64.values()):
        op(_JEQ_K, nr, 0, 1)
        op(_RET_K, errno_of(errno.EPERM))
    op(_JEQ_K, _NR_CLONE3, 0, 1)
    op(_RET_K, errno_of(errno.ENOSYS))
    op(_JEQ_K, _NR_CLONE, 0, 5)
    op(_LD_W_ABS, 16)                                        # clone's flags (low 32 bits)
    op(_JSET_K, _NAMESPACE_FLAGS, 2, 0)
    op(_JSET_K, _CLONE_THREAD, 0, 1)
    op(_RET_K, _SECCOMP_RET_ALLOW)                           # a thread
    op(_RET_K, errno_of(errno.EPERM))                        # a process, or a namespace
    op(_JEQ_K, _NR_SOCKET, 0, 3)
    op(_LD_W_ABS, 16)                                        # socket's family
    op(_JEQ_K, _AF_UNIX, 1, 0)
    op(_RET_K, errno_of(errno.EACCES))
    op(_RET_K, _SECCOMP_RET_ALLOW)
    return b"".join(prog)


def _seccomp() -> None:
    machine = os.uname().machine
    if machine != "x86_64":
        raise OSError(errno.ENOSYS, f"cosim's filter knows the x86-64 system calls only, not {machine}'s")
    program = seccomp_program()
    filt = ctypes.create_string_buffer(program, len(program))
    fprog = struct.pack("<H6xQ", len(program) // 8, ctypes.addressof(filt))
    _check(_c().prctl(_PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0), "PR_SET_NO_NEW_PRIVS")
    _check(_c().prctl(_PR_SET_SECCOMP, 2, ctypes.create_string_buffer(fprog, len(fprog)), 0, 0), "seccomp")


def _rlimits(memory: int) -> None:
    import resource

    for which, value in ((resource.RLIMIT_AS, memory + AS_OVERHEAD), (resource.RLIMIT_FSIZE, FSIZE_BYTES),
                         (resource.RLIMIT_NPROC, NPROC), (resource.RLIMIT_NOFILE, NOFILE),
                         (resource.RLIMIT_CORE, 0)):
        soft, hard = resource.getrlimit(which)
        value = value if hard == resource.RLIM_INFINITY else min(value, hard)
        resource.setrlimit(which, (value, value))


def lock_down(plan: dict, extracted: str | list, ring: str | list | None) -> None:
    """The last step before the FMU's library loads: Landlock (the extraction read-only), capabilities
    dropped, rlimits, seccomp.  Each layer's outcome goes into :data:`REPORT`.  A hosted system
    (:mod:`cosim.fmu.host_child`) gives every component's extraction and log ring, as lists."""
    import tempfile

    tmp = plan["tmp"]
    if not sys.platform.startswith("linux"):
        for layer in ("landlock", "seccomp", "rlimits"):
            REPORT.missing(layer, "not Linux")
        REPORT.active("environment", "minimal")
        return
    os.makedirs(tmp, exist_ok=True)                      # without a mount namespace: a folder of its own
    os.chdir(tmp)
    os.environ["TMPDIR"] = os.environ["HOME"] = tempfile.tempdir = tmp
    try:
        folders = [extracted] if isinstance(extracted, str) else list(extracted)
        what = _landlock([*plan["read"], *folders, plan["work"], *DEVICES], [tmp, "/dev/null"], ring)
        REPORT.active("landlock", what)
    except OSError as exc:
        REPORT.missing("landlock", exc.strerror or str(exc))
    try:
        _drop_capabilities()
    except OSError:
        pass        # without a user namespace there were none to drop (an unprivileged user)
    try:
        _rlimits(int(plan["memory"]))
        REPORT.active("rlimits", f"address space {(int(plan['memory']) + AS_OVERHEAD) >> 20} MiB, file size "
                                 f"{FSIZE_BYTES >> 20} MiB, {NPROC} processes, {NOFILE} files, no core")
    except (OSError, ValueError) as exc:
        REPORT.missing("rlimits", str(exc))
    try:
        _seccomp()
        REPORT.active("seccomp", "no ptrace, mount, namespaces, kexec, bpf, keyctl, exec, new processes or "
                                 "network sockets")
    except OSError as exc:
        REPORT.missing("seccomp", exc.strerror or str(exc))
    REPORT.active("environment", "minimal")


def level(layers: dict) -> tuple[str, list[str]]:
    """(``full``/``partial``/``none``, the missing layers with why) of a report."""
    missing = [f"{name} ({why[len('missing: '):]})" for name, why in layers.items() if why.startswith("missing")]
    got = [name for name, why in layers.items() if not why.startswith("missing")]
    if not missing and all(name in layers for name in LAYERS):
        return "full", []
    if not got or got == ["environment"]:
        return "none", missing
    return "partial", missing + [f"{name} (not reported)" for name in LAYERS if name not in layers]


def describe(report: dict) -> str:
    """One line of what a plant's sandbox got (``IsolatedPlant.sandbox``)."""
    if report.get("mode") == "off":
        return "sandbox: none ([plant] sandbox = \"off\": isolated in a child process only)"
    if report["level"] == "full":
        return "sandbox: full (" + "; ".join(f"{k}: {v}" for k, v in report["layers"].items()) + ")"
    return (f"sandbox: {report['level']}; missing: {'; '.join(report['missing'])} — what a missing layer would "
            "stop, the FMU can do (README, Threat model)")


def probe(policy: Policy | None = None) -> dict:
    """What the sandbox gets on this machine, without any FMU: a child process (the interpreter only, no
    numpy) enters every layer as an isolated FMU's child would and reports; for ``cosim inspect``."""
    import subprocess
    import tempfile

    policy = policy or Policy()
    if policy.mode == "off":
        return {"level": "none", "mode": "off", "layers": {}, "missing": ['[plant] sandbox = "off"']}
    work = tempfile.mkdtemp(prefix="cosim-probe-")
    try:
        plan = child_plan(sys.executable, work, policy)
        code = "from cosim.fmu.sandbox import _probe_child; _probe_child()"
        env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "LANG": "C.UTF-8",
               "PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
        done = subprocess.run([sys.executable, "-c", code, json.dumps(plan)], capture_output=True, text=True,
                              timeout=30, env=env, cwd=work)
        try:
            layers = json.loads(done.stdout.strip().splitlines()[-1])
        except (ValueError, IndexError):
            layers = {name: f"missing: the probe failed ({(done.stderr.strip().splitlines() or ['?'])[-1]})"
                      for name in LAYERS}
    finally:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    got, missing = level(layers)
    return {"level": got, "mode": policy.mode, "layers": layers, "missing": missing}


def _probe_child() -> None:
    plan = json.loads(sys.argv[1])
    enter_namespaces(plan, keep_fds=())
    lock_down(plan, plan["work"], None)
    sys.stdout.write(json.dumps(REPORT.as_dict()) + "\n")
    sys.stdout.flush()
    os._exit(0)
