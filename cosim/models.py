"""Nominal models: what a learner believes the plant is, kept apart from the plant itself.

A :class:`SisoModel` is a discrete LTI system ``x+ = A x + B u, y = C x + D u`` with sample time
``dt``; a :class:`NominalModel` holds one per ILC channel (the learners here are per channel).
Models come from a recipe's ``[model]`` table — a transfer function in z, or in s held by a
zero-order hold, or zeros/poles/gain in s (realized as a cascade of real sections, so high orders
stay well conditioned) — or are identified from the recipe's own plant FMU (ARX from a PRBS, or
the impulse response).

Lifted operators (the lower-triangular Toeplitz matrix T of the Markov parameters g(0..N-1)) are
applied by FFT convolution and never formed unless :meth:`SisoModel.toeplitz` is asked.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import fftconvolve

from .errors import RecipeError


@dataclass(frozen=True)
class SisoModel:
    """A discrete SISO state-space model; ``A`` is (n, n), ``B`` (n,), ``C`` (n,), ``D`` a float."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float
    dt: float

    @classmethod
    def from_control(cls, system, dt: float | None = None) -> SisoModel:
        """From a python-control system (discrete, or continuous and then held over ``dt`` by a ZOH)."""
        import control as ct

        if system.ninputs != 1 or system.noutputs != 1:
            raise ValueError(f"expected a SISO model but it has {system.ninputs} inputs and {system.noutputs} outputs")
        if not system.isdtime(strict=True):
            if dt is None:
                raise ValueError("a continuous-time model needs the sample time dt for its zero-order hold")
            system = ct.c2d(ct.ss(system), dt, "zoh")
        ss = ct.ss(system)
        return cls(A=np.asarray(ss.A, float), B=np.asarray(ss.B, float).ravel(), C=np.asarray(ss.C, float).ravel(),
                   D=float(np.asarray(ss.D).ravel()[0]), dt=float(ss.dt))

    @property
    def order(self) -> int:
        return self.A.shape[0]

    def markov(self, n: int) -> np.ndarray:
        """Impulse response g(0), ..., g(n-1): g(0) = D, g(t) = C A^(t-1) B."""
        g = np.empty(n)
        g[0] = self.D
        x = self.B.copy()
        for t in range(1, n):
            g[t] = self.C @ x
            x = self.A @ x
        return g

    def apply(self, u: np.ndarray, g: np.ndarray | None = None) -> np.ndarray:
        """T u for one channel (the trial starts at rest), by FFT convolution with the Markov parameters."""
        u = np.asarray(u, dtype=float)
        g = self.markov(len(u)) if g is None else g
        return fftconvolve(g, u)[: len(u)]

    def toeplitz(self, n: int) -> np.ndarray:
        """The dense lifted matrix T (n x n, lower triangular)."""
        from scipy.linalg import toeplitz

        g = self.markov(n)
        return toeplitz(g, np.zeros(n))

    def frequency_response(self, w: np.ndarray) -> np.ndarray:
        """T(e^{i w}) at normalized frequencies w (rad/sample)."""
        n = self.order
        out = np.empty(len(w), dtype=complex)
        for i, wi in enumerate(np.atleast_1d(w)):
            z = np.exp(1j * wi)
            out[i] = self.D + (self.C @ np.linalg.solve(z * np.eye(n) - self.A, self.B) if n else 0.0)
        return out

    def transfer_function(self):
        import control as ct

        return ct.tf(ct.ss(self.A, self.B[:, None], self.C[None, :], self.D, self.dt))

    def delay(self, tol: float = 1e-12) -> int:
        """Samples before the impulse response becomes non-zero (relative to its largest entry)."""
        g = self.markov(max(64, 4 * self.order + 4))
        big = np.max(np.abs(g))
        nonzero = np.nonzero(np.abs(g) > tol * big)[0]
        return int(nonzero[0]) if len(nonzero) else 0


@dataclass(frozen=True)
class NominalModel:
    """One :class:`SisoModel` per ILC channel."""

    channels: tuple[SisoModel, ...]
    source: str = ""

    def __getitem__(self, c: int) -> SisoModel:
        return self.channels[c]

    def __len__(self) -> int:
        return len(self.channels)


# --- recipe [model] tables --------------------------------------------------------------------


def _meta(unit: str = "", doc: str = "", **checks) -> dict:
    return {"unit": unit, "doc": doc, **checks}


@dataclass(frozen=True)
class TfSpec:
    """A transfer function num/den, highest power first: in z (``domain = "z"``) or in s, held by
    a zero-order hold at the plant's step (``domain = "s"``)."""

    num: tuple[float, ...] = field(default=(1.0,), metadata=_meta(doc="numerator coefficients, highest power first"))
    den: tuple[float, ...] = field(default=(1.0,), metadata=_meta(doc="denominator coefficients, highest power first"))
    domain: typing.Literal["z", "s"] = field(default="z", metadata=_meta(doc="z: discrete; s: continuous, ZOH"))

    def build(self, dt: float, plant=None, channel: int = 0, base_input=None) -> SisoModel:
        import control as ct

        if len(self.num) > len(self.den):
            raise RecipeError(f"[model] tf: num has {len(self.num)} coefficients but den {len(self.den)}: "
                              "expected a proper model (len(num) <= len(den))")
        if self.den[0] == 0:
            raise RecipeError("[model] tf: den[0] must be non-zero")
        system = ct.tf(list(self.num), list(self.den), dt if self.domain == "z" else 0)
        return SisoModel.from_control(system, dt)


@dataclass(frozen=True)
class ZpkSpec:
    """Zeros, poles and gain in s, as [re, im] pairs (a complex pair once, with im > 0), realized as
    a cascade of real first- and second-order sections and held by a zero-order hold."""

    zeros: tuple[tuple[float, ...], ...] = field(default=(), metadata=_meta(unit="rad/s", doc="zeros as [re, im]"))
    poles: tuple[tuple[float, ...], ...] = field(default=(), metadata=_meta(unit="rad/s", doc="poles as [re, im]"))
    gain: float = field(default=1.0, metadata=_meta(doc="k in k prod(s - z) / prod(s - p)"))

    def build(self, dt: float, plant=None, channel: int = 0, base_input=None) -> SisoModel:
        return SisoModel.from_control(zpk_cascade(self.zeros, self.poles, self.gain), dt)


def _factors(pairs) -> list[np.ndarray]:
    """Real polynomials in s, one per real root or complex pair."""
    out = []
    for pair in pairs:
        if len(pair) != 2:
            raise RecipeError(f"[model] zpk: expected [re, im] pairs but found {list(pair)}")
        re, im = pair
        out.append(np.array([1.0, -2 * re, re * re + im * im]) if im != 0 else np.array([1.0, -re]))
    return out


def zpk_cascade(zeros, poles, gain):
    """The continuous system gain * prod(s - z) / prod(s - p) as a series of real sections."""
    import control as ct

    num_f, den_f = _factors(zeros), _factors(poles)
    if len(sum(map(list, num_f), [])) - len(num_f) > len(sum(map(list, den_f), [])) - len(den_f):
        raise RecipeError("[model] zpk: more zeros than poles (improper model)")
    # pair each denominator section with numerator coefficients of at most its own degree
    num_f.sort(key=len, reverse=True)
    den_f.sort(key=len, reverse=True)
    sections, pending = [], list(num_f)
    for den in den_f:
        num = np.array([1.0])
        while pending and len(num) + len(pending[0]) - 1 <= len(den):
            num = np.polymul(num, pending.pop(0))
        sections.append(ct.ss(ct.tf(num, den)))
    if pending:
        raise RecipeError("[model] zpk: cannot arrange the zeros into proper sections")
    system = sections[0]
    for s in sections[1:]:
        system = ct.series(system, s)
    return gain * system


@dataclass(frozen=True)
class ArxSpec:
    """ARX(na, nb, nk) identified from the recipe's plant: a PRBS on one input at a time around the
    reference's first sample (each bit held ``hold`` samples), fitted by least squares."""

    na: int = field(default=1, metadata=_meta(doc="poles", ge=0))
    nb: int = field(default=1, metadata=_meta(doc="zeros + 1", ge=1))
    nk: int = field(default=1, metadata=_meta(doc="input delay in samples", ge=0))
    bits: int = field(default=6, metadata=_meta(doc="PRBS shift-register length", ge=2, le=16))
    hold: int = field(default=1, metadata=_meta(doc="samples each PRBS bit is held", ge=1))
    periods: int = field(default=2, metadata=_meta(doc="PRBS repetitions", ge=1))
    amplitude: float = field(default=0.01, metadata=_meta(unit="input unit", doc="PRBS amplitude", gt=0.0))

    def build(self, dt: float, plant=None, channel: int = 0, base_input=None) -> SisoModel:
        from .identify import experiment, fit_arx, prbs

        u = np.repeat(prbs(self.bits, self.periods, self.amplitude), self.hold)
        dy = experiment(plant, u, channel=channel, base_input=base_input)[:, channel]
        return SisoModel.from_control(fit_arx(u, dy, self.na, self.nb, self.nk, dt))


@dataclass(frozen=True)
class ImpulseSpec:
    """The first ``length`` Markov parameters measured on the plant (an FIR model)."""

    length: int = field(default=64, metadata=_meta(doc="number of Markov parameters", ge=1))
    amplitude: float = field(default=0.01, metadata=_meta(unit="input unit", doc="impulse height", gt=0.0))

    def build(self, dt: float, plant=None, channel: int = 0, base_input=None) -> SisoModel:
        from .identify import impulse_response

        g = impulse_response(plant, self.length, self.amplitude, channel, base_input)[:, channel]
        n = self.length - 1
        A = np.eye(n, k=-1)
        B = np.zeros(n)
        if n:
            B[0] = 1.0
        return SisoModel(A=A, B=B, C=g[1:].copy(), D=float(g[0]), dt=dt)


MODEL_KINDS: dict[str, type] = {"tf": TfSpec, "zpk": ZpkSpec, "arx": ArxSpec, "impulse": ImpulseSpec}


def build_nominal_model(specs, dt: float, n_channels: int, plant=None, base_input=None) -> NominalModel:
    """One model per channel from the parsed ``[model]`` specs (one spec serves every channel)."""
    if len(specs) == 1 and n_channels > 1:
        specs = specs * n_channels
    if len(specs) != n_channels:
        raise RecipeError(f"[model]: {len(specs)} channel models for {n_channels} channels: expected one, or one "
                          "per channel")
    models = []
    for c, spec in enumerate(specs):
        models.append(spec.build(dt, plant=plant, channel=c, base_input=base_input))
    return NominalModel(channels=tuple(models), source=", ".join(type(s).__name__ for s in specs))
