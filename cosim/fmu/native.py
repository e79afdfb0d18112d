"""cosim's compiled inner loops: whole trials over an FMU's own function pointers, F-NOILC's recursions,
and whole trials under F-NOILC's in-trial state feedback (:class:`FnoilcPlan`).

The C sources live in ``cosim/fmu/_native/``.  On first use they are compiled with the machine's C
compiler (:func:`cosim.fmu.build.find_compiler`) into the same cache as the bundled FMUs
(``<cache>/native/``), named by a content hash of the source and the compile command, under the
same file lock as FMU builds — so a fresh install needs no extra step and an edited source is
rebuilt on next use.  The library is loaded with :mod:`ctypes`.

Where it cannot be built or loaded (no compiler, say), :func:`library` returns ``None`` after one
:class:`RuntimeWarning`, and every caller falls back to its Python loop: slower, same results.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

from ..errors import BuildError

SOURCE_DIR = Path(__file__).resolve().parent / "_native"
_SUFFIX = ".dll" if sys.platform == "win32" else (".dylib" if sys.platform == "darwin" else ".so")

_UNSET = object()
_LIB = _UNSET          # the loaded library, None once it failed (then _REASON says why)
_REASON = ""
_WARNED = False

_DOUBLES = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
_I64P = ctypes.POINTER(ctypes.c_int64)
_INTP = ctypes.POINTER(ctypes.c_int)
_VP = ctypes.c_void_p


#: the compiler flags (part of a compiled file's content hash: other flags, another file)
FLAGS = ("-std=c99", "-O2")


def _compile(source: Path, target: Path, shared: bool, libs: tuple[str, ...] = ()) -> Path:
    """Compile one C file into ``target`` (content-addressed by the caller), atomically."""
    from .build import _locked, find_compiler, seal, sealed

    cc = find_compiler()
    flags = [*FLAGS, "-Wall"] + (["-fPIC", "-shared"] if shared else [])
    with _locked(target.parent / f".{target.stem}.lock"):
        if target.exists() and sealed(target):
            return target
        with tempfile.TemporaryDirectory(prefix="cosim-native-") as tmp:
            out = Path(tmp) / target.name
            cmd = [*cc.split(), *flags, str(source), "-o", str(out), *libs]
            result = subprocess.run(cmd, capture_output=True, text=True)
            if result.returncode != 0:
                first = next((ln for ln in result.stderr.splitlines() if "error" in ln), result.stderr.strip()[:300])
                raise BuildError(f"compiling {source.name} failed: {first}")
            for stale in target.parent.glob(f"{target.name.split('-')[0]}-*{target.suffix}"):
                stale.unlink(missing_ok=True)
            partial = target.with_name(target.name + ".partial")
            partial.write_bytes(out.read_bytes())
            partial.chmod(0o755)
            os.replace(partial, target)
            seal(target)
    return target


def _artifact(stem: str, suffix: str, shared: bool, libs: tuple[str, ...] = ()) -> Path:
    from .build import cache_root, find_compiler

    source = SOURCE_DIR / f"{stem}.c"
    h = hashlib.sha256(source.read_bytes())
    h.update(f"{find_compiler()}|{FLAGS}|{shared}|{libs}|{sys.platform}".encode())
    target = cache_root() / "native" / f"{stem}-{h.hexdigest()[:16]}{suffix}"
    from .build import sealed

    return target if target.exists() and sealed(target) else _compile(source, target, shared, libs)


def _load() -> ctypes.CDLL:
    """Build (if needed) and load the native library, declaring its functions' argument types."""
    lib = ctypes.CDLL(str(_artifact("stepper", _SUFFIX, shared=True)))
    # The two trial calls take their arrays as plain addresses (Stepper checks dtype, layout and shape
    # first): numpy's ndpointer check on every call cost more than a two_mass trial's 2000 steps leave
    # room for, and no Python code runs during the argument conversion, so a Ctrl-C lands between
    # chunks as a KeyboardInterrupt rather than inside an argument as a ctypes.ArgumentError.
    stepper_args = [_VP] * 6 + [ctypes.c_size_t, _VP, ctypes.c_size_t, _VP, _VP, ctypes.c_int64, ctypes.c_double,
                                ctypes.c_double, ctypes.c_int64, ctypes.c_int64, _I64P, _INTP]
    for name in ("cosim_run_fmi2", "cosim_run_fmi3"):
        fn = getattr(lib, name)
        fn.argtypes, fn.restype = stepper_args, ctypes.c_int
    lib.cosim_fnoilc_riccati.argtypes = [_DOUBLES, _DOUBLES, _DOUBLES, ctypes.c_double, ctypes.c_double,
                                         ctypes.c_int64, ctypes.c_int, _DOUBLES, _DOUBLES, _DOUBLES, _DOUBLES]
    lib.cosim_fnoilc_riccati.restype = None
    lib.cosim_fnoilc_xi.argtypes = [_DOUBLES, _DOUBLES, _DOUBLES, ctypes.c_int64, ctypes.c_int, _DOUBLES]
    lib.cosim_fnoilc_xi.restype = None
    policy_args = [_VP] * 6 + [ctypes.c_size_t, _VP, ctypes.c_size_t, _VP, _VP, _VP, ctypes.c_int64, ctypes.c_double,
                               ctypes.c_double, _VP, ctypes.c_int, ctypes.c_int, _VP, _VP, ctypes.c_int64,
                               ctypes.c_int64, _I64P, _INTP]
    for name in ("cosim_fnoilc_trial_fmi2", "cosim_fnoilc_trial_fmi3"):
        fn = getattr(lib, name)
        fn.argtypes, fn.restype = policy_args, ctypes.c_int
    lib.cosim_fnoilc_replay.argtypes = [_DOUBLES, ctypes.c_size_t, ctypes.c_int64, ctypes.POINTER(FnoilcChannel),
                                        ctypes.c_int, ctypes.c_int, _DOUBLES, _DOUBLES]
    lib.cosim_fnoilc_replay.restype = None
    return lib


def library() -> ctypes.CDLL | None:
    """The native library, or ``None`` (after one warning) where it cannot be built or loaded."""
    global _LIB, _REASON, _WARNED
    if _LIB is _UNSET:
        try:
            _LIB = _load()
        except Exception as exc:   # no compiler, a failed build, an unloadable file: degrade, never fail
            _LIB, _REASON = None, str(exc)
    if _LIB is None and not _WARNED:
        _WARNED = True
        warnings.warn(f"cosim: the native stepper is unavailable ({_REASON}); trials and F-NOILC's recursions "
                      "run through the Python loop instead (same results, slower)", RuntimeWarning, stacklevel=2)
    return _LIB


def driver() -> Path:
    """The C baseline program of ``cosim bench`` (built like the library; raises BuildError)."""
    libs = () if sys.platform == "darwin" else ("-ldl",)
    return _artifact("driver", ".exe" if sys.platform == "win32" else "", shared=False, libs=libs)


def address(fn) -> int:
    """The address of a ctypes function pointer (e.g. ``fmu.dll.fmi2DoStep``)."""
    return ctypes.cast(fn, ctypes.c_void_p).value


# --- the calls ------------------------------------------------------------------------------------

#: samples per native call: a trial runs in chunks of this many, returning to Python in between so that
#: Ctrl-C and SIGTERM are handled within one chunk (10 000 samples: 0.3 ms of lti, 0.13 s of
#: robot_joints, the slowest bundled plant at 12.6 µs a sample; the call itself costs ~2 µs)
CHUNK = 10_000

FMI_CALLS = {2: ("fmi2SetReal", "fmi2ExitInitializationMode", "fmi2GetReal", "fmi2DoStep"),
             3: ("fmi3SetFloat64", "fmi3ExitInitializationMode", "fmi3GetFloat64", "fmi3DoStep")}


class Stepper:
    """Steps whole trials of one FMU instance natively. ``dll`` is fmpy's loaded library."""

    def __init__(self, lib: ctypes.CDLL, fmi_version: int, dll, component, vr_in, vr_out):
        names = FMI_CALLS[fmi_version]
        self._run_fn = lib.cosim_run_fmi2 if fmi_version == 2 else lib.cosim_run_fmi3
        self._fnoilc_fn = lib.cosim_fnoilc_trial_fmi2 if fmi_version == 2 else lib.cosim_fnoilc_trial_fmi3
        set_, exit_, get, step = (address(getattr(dll, n)) for n in names)
        self._pointers = (set_, get, step, exit_)
        self._component = component
        self._vr_in, self._vr_out = vr_in, vr_out          # ctypes arrays of unsigned int (kept alive)
        self._names = names
        self._fail_sample, self._fail_call = ctypes.c_int64(), ctypes.c_int()
        # the constant leading arguments and the failure out-parameters, bound once per instance
        self._lead = (*self._pointers, component, ctypes.addressof(vr_in), len(vr_in), ctypes.addressof(vr_out),
                      len(vr_out))
        self._fail_refs = (ctypes.byref(self._fail_sample), ctypes.byref(self._fail_call))

    def run(self, u: np.ndarray, out: np.ndarray, t0: float, h: float, chunk: int | None = None,
            begin: int = 0, end: int | None = None) -> tuple[int, int, str]:
        """Run one trial from the initialization mode on, ``chunk`` samples a call (default
        :data:`CHUNK`); returns (status, failing sample, FMI call).  Between calls Python runs: a
        signal's handler raises there, with the trial half done (the next trial resets the FMU).
        ``begin``/``end``: only samples begin .. end-1 (an FMU whose state was restored at ``begin``)."""
        chunk = chunk or CHUNK
        n = len(u)
        for a, rows, width, what in ((u, n, len(self._vr_in), "u"), (out, n, len(self._vr_out), "out")):
            if a.dtype != np.float64 or not a.flags.c_contiguous or a.shape != (rows, width):
                raise ValueError(f"Stepper.run: {what} must be C-contiguous float64 of shape {(rows, width)}, "
                                 f"not {a.dtype} {a.shape}")
        u_at, out_at = u.ctypes.data, out.ctypes.data
        status = 0
        end = n if end is None else end
        for first in range(begin, end, chunk):
            status = self._run_fn(*self._lead, u_at, out_at, n, t0, h, first, min(end, first + chunk),
                                  *self._fail_refs)
            if status:
                break
        return self._outcome(status)

    def run_fnoilc(self, plan: FnoilcPlan, applied: np.ndarray, out: np.ndarray, t0: float,
                   h: float, chunk: int | None = None) -> tuple[int, int, str]:
        """Run one trial under ``plan``'s in-trial policy: ``applied`` (N, n_in) receives the inputs set,
        ``out`` the recorded outputs, the plan's arrays the policy's u and state estimates.  In chunks,
        as :meth:`run` (the policy's estimate lives in the plan's arrays between calls)."""
        chunk = chunk or CHUNK
        n = len(applied)
        arrays = [(plan.offset, (n, len(plan.channels)), "offset"), (applied, (n, len(self._vr_in)), "applied"),
                  (out, (n, len(self._vr_out)), "out"), (plan.u_prev, plan.u.shape, "u_prev"), (plan.u, plan.u.shape, "u")]
        for a, shape, what in arrays:
            if a.dtype != np.float64 or not a.flags.c_contiguous or a.shape != shape:
                raise ValueError(f"Stepper.run_fnoilc: {what} must be C-contiguous float64 of shape {shape}, "
                                 f"not {a.dtype} {a.shape}")
        offset, applied_at, out_at, u_prev, u = (a.ctypes.data for a, _, _ in arrays)
        channels = ctypes.addressof(plan.channels)
        status = 0
        for begin in range(0, n, chunk):
            status = self._fnoilc_fn(*self._lead, offset, applied_at, out_at, n, t0, h, channels,
                                     len(plan.channels), int(plan.first), u_prev, u, begin, min(n, begin + chunk),
                                     *self._fail_refs)
            if status:
                break
        return self._outcome(status)

    def _outcome(self, status: int) -> tuple[int, int, str]:
        if status == 0:
            return 0, -1, ""
        return status, self._fail_sample.value, self._names[self._fail_call.value]


class FnoilcChannel(ctypes.Structure):
    """cosim_fnoilc_channel of stepper.c: one channel's matrices and arrays, by address."""

    _fields_ = [("nx", ctypes.c_int64)] + [(name, _VP) for name in (
        "A", "B", "C", "Lo", "omega", "lam", "xi", "x_prev", "x_trial", "x_hat", "work")]


class FnoilcPlan:
    """F-NOILC's in-trial policy (a linear time-varying state feedback with its observer) described for
    the native loops: per channel the arrays of ``norm_optimal._Policy``, which the C code reads and
    writes in place (``u``, ``x_trial``, ``x_hat``).  ``offset`` (N, c) is added to ``u`` to make the
    applied input (the reference, when the ILC signal enters there; zeros otherwise).

    ``channels``: dicts with A (nx, nx), B, C, Lo, omega (nx,), lam, xi, x_prev, x_trial (N, nx), x_hat (nx,),
    all C-contiguous float64 (checked); the plan keeps them alive."""

    def __init__(self, lib, channels: list[dict], u_prev: np.ndarray, u: np.ndarray, first: bool,
                 offset: np.ndarray | None = None):
        self.lib, self.first = lib, bool(first)
        self.u_prev, self.u = _contiguous(u_prev, "u_prev"), _contiguous(u, "u")
        n, c = self.u.shape
        if self.u_prev.shape != (n, c) or len(channels) != c:
            raise ValueError(f"FnoilcPlan: {len(channels)} channels, u {self.u.shape}, u_prev {self.u_prev.shape}")
        self.offset = np.zeros((n, c)) if offset is None else np.ascontiguousarray(offset, dtype=np.float64)
        if self.offset.shape != (n, c):
            raise ValueError(f"FnoilcPlan: offset of shape {self.offset.shape}, expected {(n, c)}")
        self._keep = []
        self.channels = (FnoilcChannel * c)()
        for slot, ch in zip(self.channels, channels):
            nx = len(ch["x_hat"])
            shapes = {"A": (nx, nx), "B": (nx,), "C": (nx,), "Lo": (nx,), "omega": (nx,), "lam": (n, nx),
                      "xi": (n, nx), "x_prev": (n, nx), "x_trial": (n, nx), "x_hat": (nx,)}
            slot.nx = nx
            for name, shape in shapes.items():
                a = _contiguous(ch[name], name)
                if a.shape != shape:
                    raise ValueError(f"FnoilcPlan: {name} has shape {a.shape}, expected {shape}")
                self._keep.append(a)
                setattr(slot, name, a.ctypes.data)
            work = np.empty(nx)
            self._keep.append(work)
            slot.work = work.ctypes.data

    @property
    def n_channels(self) -> int:
        return len(self.channels)

    def replay(self, measured: np.ndarray) -> None:
        """Run the policy over recorded measured outputs (N, >= c), without a plant."""
        measured = np.ascontiguousarray(measured, dtype=np.float64)
        if measured.ndim != 2 or len(measured) != len(self.u) or measured.shape[1] < self.n_channels:
            raise ValueError(f"FnoilcPlan.replay: measured of shape {measured.shape} for u {self.u.shape}")
        self.lib.cosim_fnoilc_replay(measured, measured.shape[1], len(self.u), self.channels, self.n_channels,
                                     int(self.first), self.u_prev, self.u)


def _contiguous(a: np.ndarray, name: str) -> np.ndarray:
    """The array itself (the C code may write into it): it must already be C-contiguous float64."""
    if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous):
        raise ValueError(f"FnoilcPlan: {name} must be a C-contiguous float64 array")
    return a


def fnoilc_riccati(lib, A, B, C, q: float, r: float, n: int):
    """beta (n, nx, nx), gamma (n, nx), lam (n, nx) of F-NOILC's offline pass, in C."""
    nx = A.shape[0]
    beta, gamma, lam = np.empty((n, nx, nx)), np.empty((n, nx)), np.empty((n, nx))
    work = np.empty(4 * nx * nx + 4 * nx)
    lib.cosim_fnoilc_riccati(np.ascontiguousarray(A, float), np.ascontiguousarray(np.ravel(B), float),
                             np.ascontiguousarray(np.ravel(C), float), float(q), float(r), n, nx,
                             beta, gamma, lam, work)
    return beta, gamma, lam


def fnoilc_xi(lib, beta: np.ndarray, gamma: np.ndarray, e: np.ndarray, xi: np.ndarray) -> None:
    """xi(t) = beta(t) xi(t+1) + gamma(t) e(t+1) into ``xi`` (n, nx), in C."""
    n, nx = gamma.shape
    lib.cosim_fnoilc_xi(beta, gamma, np.ascontiguousarray(e, float), n, nx, xi)
