"""Nominal models: what a learner believes the plant is, kept apart from the plant itself.

A :class:`SisoModel` is a discrete LTI system ``x+ = A x + B u, y = C x + D u`` with sample time
``dt``; a :class:`NominalModel` holds one per ILC channel (the learners here are per channel).
Models come from a recipe's ``[model]`` table — a transfer function in z, or in s held by a
zero-order hold, or zeros/poles/gain in s (realized as a cascade of real sections, so high orders
stay well conditioned) — or are identified from the recipe's own plant FMU (ARX from a PRBS, or
the impulse response).

Lifted operators (the lower-triangular Toeplitz matrix T of the Markov parameters g(0..N-1)) are
applied by FFT convolution and never formed unless :meth:`SisoModel.toeplitz` is asked.

A :class:`NominalModel` also offers the Jacobian interface of :class:`cosim.fmu_model.FmuModel`
(``linearize``, ``jvp`` = T v, ``vjp`` = T' w, ``lifted``), so the gradient, Gauss-Newton and basis
learners take a linear model or an FMU alike (``[model] kind = "fmu"``, :class:`cosim.fmu_model.FmuSpec`).
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from . import status
from .errors import RecipeError
from .tables import meta


@dataclass(frozen=True)
class SisoModel:
    """A discrete SISO state-space model; ``A`` is (n, n), ``B`` (n,), ``C`` (n,), ``D`` a float."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float
    dt: float
    #: an FIR model's Markov parameters g(0..order), when the model is one (``impulse``): its state is a
    #: shift register of length ``order``, and reading g directly keeps markov() and frequency_response()
    #: O(N) and O(N log N) instead of O(order^2 N) and O(order^3) per frequency (minutes at order 1600)
    fir: np.ndarray | None = field(default=None, compare=False, repr=False)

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
        if self.fir is not None:
            g = np.zeros(n)
            g[:min(n, len(self.fir))] = self.fir[:n]
            return g
        g = np.empty(n)
        g[0] = self.D
        x = self.B.copy()
        for t in range(1, n):
            g[t] = self.C @ x
            x = self.A @ x
        return g

    def apply(self, u: np.ndarray, g: np.ndarray | None = None) -> np.ndarray:
        """T u for one channel (the trial starts at rest), by FFT convolution with the Markov parameters."""
        from scipy.signal import fftconvolve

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
        if self.fir is not None:
            # sum_k g(k) e^{-i w k}, Horner in e^{-i w}
            return np.polyval(self.fir[::-1], np.exp(-1j * np.atleast_1d(w))).astype(complex)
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

    # -- the Jacobian interface of cosim.fmu_model.FmuModel: here H = T, block diagonal, at any u --

    kind: typing.ClassVar[str] = "linear"

    @property
    def n_channels(self) -> int:
        return len(self.channels)

    def linearize(self, u: np.ndarray) -> None:
        """Nothing to do: a linear model's Jacobian is T at every input."""

    def output(self, u: np.ndarray) -> np.ndarray:
        """T u per channel (from rest)."""
        return self.jvp(u)

    def jvp(self, v: np.ndarray) -> np.ndarray:
        """H v = T v, per channel (FFT convolution with the Markov parameters)."""
        v = np.asarray(v, dtype=float)
        return np.column_stack([m.apply(v[:, c]) for c, m in enumerate(self.channels)])

    def vjp(self, w: np.ndarray) -> np.ndarray:
        """H' w = T' w, per channel: T' is T run backwards in time (w reversed, convolved, reversed)."""
        w = np.asarray(w, dtype=float)
        return np.column_stack([m.apply(w[::-1, c])[::-1] for c, m in enumerate(self.channels)])

    def lifted(self, n: int) -> np.ndarray:
        """The block-diagonal lifted T (n c x n c), channel blocks."""
        from scipy.linalg import block_diag

        return block_diag(*[m.toeplitz(n) for m in self.channels])


# --- recipe [model] tables --------------------------------------------------------------------


@dataclass(frozen=True)
class TfSpec:
    """A transfer function num/den, highest power first: in z (``domain = "z"``) or in s, held by
    a zero-order hold at the plant's step (``domain = "s"``)."""

    num: tuple[float, ...] = field(default=(1.0,), metadata=meta(doc="numerator coefficients, highest power first"))
    den: tuple[float, ...] = field(default=(1.0,), metadata=meta(doc="denominator coefficients, highest power first"))
    domain: typing.Literal["z", "s"] = field(default="z", metadata=meta(doc="z: discrete; s: continuous, ZOH"))

    def build(self, dt: float, plant=None, channel: int = 0, base_input=None) -> SisoModel:
        return _tf_model(self, dt)

    def _build(self, dt: float) -> SisoModel:
        if len(self.num) > len(self.den):
            raise RecipeError(f"[model] tf: num has {len(self.num)} coefficients but den {len(self.den)}: "
                              "expected a proper model (len(num) <= len(den))")
        if self.den[0] == 0:
            raise RecipeError("[model] tf: den[0] must be non-zero")
        try:
            A, B, C, D = tf_state_space(self.num, self.den)
        except ValueError as exc:
            raise RecipeError(f"[model] tf: num = {list(self.num)}, den = {list(self.den)}: {exc}") from None
        if self.domain == "s":
            A, B = zero_order_hold(A, B, dt)
        return SisoModel(A=A, B=B, C=C, D=D, dt=float(dt))


def tf_state_space(num, den) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """A SISO num/den (highest power first) in controllable canonical form: the realization
    ``scipy.signal.tf2ss`` and python-control give, to the bit, without importing either (1.2 s
    for python-control, which imports matplotlib).  A static gain has no state.

    Raises ValueError when the numerator's leading coefficients vanish next to the denominator's
    (SciPy's "badly conditioned" warning: the realization would be meaningless)."""
    num = np.atleast_1d(np.asarray(num, dtype=float))
    num = np.trim_zeros(num, "f") if np.any(num) else num[-1:]    # python-control drops exact leading zeros
    den = np.trim_zeros(np.atleast_1d(np.asarray(den, dtype=float)), "f")
    num, den = num / den[0], den / den[0]
    if np.allclose(num[0], 0.0, atol=1e-14):
        raise ValueError("Badly conditioned filter coefficients (numerator): the results may be meaningless")
    n = len(den) - 1
    num = np.concatenate([np.zeros(len(den) - len(num)), num])
    if n == 0:
        return np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(num[0])
    A = np.vstack([-den[1:][None, :], np.eye(n - 1, n)])
    B = np.eye(n, 1).ravel()
    C = num[1:] - num[0] * den[1:]
    return A, B, C, float(num[0])


def zero_order_hold(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The continuous x' = A x + B u sampled with its input held over ``dt`` (the matrix exponential
    of the augmented system, as python-control's and SciPy's ZOH compute it)."""
    from scipy.linalg import expm

    n = A.shape[0]
    if n == 0:
        return A.copy(), B.copy()
    augmented = np.zeros((n + 1, n + 1))
    augmented[:n, :n] = A * dt
    augmented[:n, n] = B * dt
    held = expm(augmented)
    return held[:n, :n], held[:n, n].copy()


@dataclass(frozen=True)
class ZpkSpec:
    """Zeros, poles and gain in s, as [re, im] pairs (a complex pair once, with im > 0), realized as
    a cascade of real first- and second-order sections and held by a zero-order hold."""

    zeros: tuple[tuple[float, ...], ...] = field(default=(), metadata=meta(unit="rad/s", doc="zeros as [re, im]"))
    poles: tuple[tuple[float, ...], ...] = field(default=(), metadata=meta(unit="rad/s", doc="poles as [re, im]"))
    gain: float = field(default=1.0, metadata=meta(doc="k in k prod(s - z) / prod(s - p)"))

    def build(self, dt: float, plant=None, channel: int = 0, base_input=None) -> SisoModel:
        return _zpk_model(self, dt)


@lru_cache(maxsize=128)
def _tf_model(spec: TfSpec, dt: float) -> SisoModel:
    """Models given in the recipe are pure functions of their spec: built once (a sweep's every run
    would rediscretize them)."""
    return spec._build(dt)


@lru_cache(maxsize=128)
def _zpk_model(spec: ZpkSpec, dt: float) -> SisoModel:
    A, B, C, D = zpk_state_space(spec.zeros, spec.poles, spec.gain)
    A, B = zero_order_hold(A, B, dt)
    return SisoModel(A=A, B=B, C=C, D=D, dt=float(dt))


def _factors(pairs) -> list[np.ndarray]:
    """Real polynomials in s, one per real root or complex pair."""
    out = []
    for pair in pairs:
        if len(pair) != 2:
            raise RecipeError(f"[model] zpk: expected [re, im] pairs but found {list(pair)}")
        re, im = pair
        out.append(np.array([1.0, -2 * re, re * re + im * im]) if im != 0 else np.array([1.0, -re]))
    return out


def _zpk_sections(zeros, poles) -> list[tuple[np.ndarray, np.ndarray]]:
    """prod(s - z) / prod(s - p) as real (num, den) sections, in series order, each proper."""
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
        sections.append((num, den))
    if pending:
        raise RecipeError("[model] zpk: cannot arrange the zeros into proper sections")
    return sections


def zpk_cascade(zeros, poles, gain):
    """The continuous system gain * prod(s - z) / prod(s - p) as a series of real sections (a
    python-control StateSpace; :func:`zpk_state_space` gives its matrices without python-control)."""
    import control as ct

    sections = [ct.ss(ct.tf(num, den)) for num, den in _zpk_sections(zeros, poles)]
    system = sections[0]
    for s in sections[1:]:
        system = ct.series(system, s)
    return gain * system


def zpk_state_space(zeros, poles, gain) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """A, B, C, D of :func:`zpk_cascade`, bit for bit, without importing python-control (2 s with the
    matplotlib it imports, the larger part of analysing a zpk recipe): each section in controllable
    canonical form (:func:`tf_state_space`), joined as python-control's series joins them (the later
    section's states after the earlier's), then the gain on B and D."""
    A = B = C = D = None
    for num, den in _zpk_sections(zeros, poles):
        a, b, c, d = tf_state_space(num, den)
        b, c, d = b[:, None], c[None, :], np.array([[d]])
        if A is None:
            A, B, C, D = a, b, c, d
            continue
        # python-control's StateSpace.__mul__ (section * system so far), the same products
        A = np.concatenate((np.concatenate((A, np.zeros((A.shape[0], a.shape[1]))), axis=1),
                            np.concatenate((b @ C, a), axis=1)), axis=0)
        B, C, D = np.concatenate((B, b @ D), axis=0), np.concatenate((d @ C, c), axis=1), d @ D
    if A is None:
        raise RecipeError("[model] zpk: poles is empty: expected at least one pole (a static gain is kind = \"tf\")")
    B, D = gain * B, gain * D
    return A, B.ravel(), C.ravel(), float(D.ravel()[0])


@dataclass(frozen=True)
class ArxSpec:
    """ARX(na, nb, nk) identified from the recipe's plant: a PRBS on one input at a time around the
    reference's first sample (each bit held ``hold`` samples), fitted by least squares."""

    na: int = field(default=1, metadata=meta(doc="poles", ge=0, le=50))
    nb: int = field(default=1, metadata=meta(doc="zeros + 1", ge=1, le=50))
    nk: int = field(default=1, metadata=meta(doc="input delay in samples", ge=0, le=1000))
    bits: int = field(default=6, metadata=meta(doc="PRBS shift-register length", ge=2, le=16))
    hold: int = field(default=1, metadata=meta(doc="samples each PRBS bit is held", ge=1, le=10**4))
    periods: int = field(default=2, metadata=meta(doc="PRBS repetitions", ge=1, le=1000))
    amplitude: float = field(default=0.01, metadata=meta(unit="input unit", doc="PRBS amplitude", gt=0.0))

    def build(self, dt: float, plant=None, channel: int = 0, base_input=None) -> SisoModel:
        from .identify import arx_polynomials, experiment, fit_arx, prbs

        length = (2**self.bits - 1) * self.periods * self.hold
        if length > MAX_EXPERIMENT:
            raise RecipeError(f"[model] arx: the PRBS of bits = {self.bits}, periods = {self.periods}, hold = "
                              f"{self.hold} is {length} samples: expected at most {MAX_EXPERIMENT} (fewer bits, "
                              "periods or hold)")
        if length <= self.na + self.nb + self.nk:
            raise RecipeError(f"[model] arx: the PRBS of {length} samples is too short to fit na = {self.na}, "
                              f"nb = {self.nb}, nk = {self.nk}: expected more samples than na + nb + nk")
        u = np.repeat(prbs(self.bits, self.periods, self.amplitude), self.hold)
        dy = experiment(plant, u, channel=channel, base_input=base_input)[:, channel]
        num, den = arx_polynomials(u, dy, self.na, self.nb, self.nk)
        try:    # python-control's realization, bit for bit, without its 2 s import
            if not np.any(num):
                raise ValueError("B = 0: python-control makes it a static gain")
            A, B, C, D = tf_state_space(num, den)
        except ValueError:    # B = 0 or a vanishing leading b (python-control trims it with a warning): as before
            return SisoModel.from_control(fit_arx(u, dy, self.na, self.nb, self.nk, dt))
        return SisoModel(A=A, B=B, C=C, D=D, dt=float(dt))


@dataclass(frozen=True)
class ImpulseSpec:
    """The first ``length`` Markov parameters measured on the plant (an FIR model)."""

    length: int = field(default=64, metadata=meta(doc="number of Markov parameters (a dense state of length - 1)",
                                                   ge=1, le=4096))
    amplitude: float = field(default=0.01, metadata=meta(unit="input unit", doc="impulse height", gt=0.0))

    def build(self, dt: float, plant=None, channel: int = 0, base_input=None) -> SisoModel:
        from .identify import impulse_response

        g = impulse_response(plant, self.length, self.amplitude, channel, base_input)[:, channel]
        n = self.length - 1
        A = np.eye(n, k=-1)
        B = np.zeros(n)
        if n:
            B[0] = 1.0
        return SisoModel(A=A, B=B, C=g[1:].copy(), D=float(g[0]), dt=dt, fir=np.array(g, dtype=float))


#: The longest identification experiment (samples) a [model] may ask the plant for.
MAX_EXPERIMENT = 10**6

from .fmu_model import FmuSpec  # noqa: E402

MODEL_KINDS: dict[str, type] = {"tf": TfSpec, "zpk": ZpkSpec, "arx": ArxSpec, "impulse": ImpulseSpec, "fmu": FmuSpec}


def _identifies(specs) -> bool:
    """Whether a spec runs experiments on the plant (arx, impulse) rather than being given."""
    return any(isinstance(spec, (ArxSpec, ImpulseSpec)) for spec in specs)


@status.timed(lambda specs, *_, plant=None, **__: "building the [model] section's nominal model" +
              (" (identifying it on the plant)" if plant is not None and _identifies(specs) else ""))
def build_nominal_model(specs, dt: float, n_channels: int, plant=None, base_input=None) -> NominalModel:
    """One model per channel from the parsed ``[model]`` specs (one spec serves every channel)."""
    if len(specs) == 1 and n_channels > 1:
        specs = specs * n_channels
    if len(specs) != n_channels:
        raise RecipeError(f"[model]: {len(specs)} channel models for {n_channels} channels: expected one, or one "
                          "per channel")
    models = []
    for c, spec in enumerate(specs):
        model = spec.build(dt, plant=plant, channel=c, base_input=base_input)
        if not all(np.isfinite(np.asarray(x, dtype=float)).all() for x in (model.A, model.B, model.C, model.D)):
            kind = next((k for k, cls in MODEL_KINDS.items() if isinstance(spec, cls)), type(spec).__name__)
            raise RecipeError(f"[model] channel {c} ({kind}): the model's matrices are not finite: expected a "
                              "finite model; check its keys")
        models.append(model)
    return NominalModel(channels=tuple(models), source=", ".join(type(s).__name__ for s in specs))


# --- the nominal two-mass joint of Wallén, Norrlöf & Gunnarsson (fmus/two_mass) ----------------

#: The bundled two_mass plant's defaults (fmus/two_mass/README.md), written out here on purpose:
#: the learner's nominal model never reads the FMU.
TWO_MASS_DEFAULTS: dict[str, float] = {"J_m": 0.05, "J_a": 0.1, "k": 500.0, "d": 0.5, "f_m": 0.1, "k_u": 1.0,
                                       "r_g": 1.0, "K_p": 60.0, "K_d": 4.1, "T_f": 0.002, "Ts": 0.001}


@dataclass(frozen=True)
class TwoMassLoop:
    """The nominal discrete closed loop of the two-mass joint under the PD controller F.

    Attributes
    ----------
    params : dict
        The physical and controller parameters used (defaults with the overrides applied).
    dt : float
        Sample time (= the controller's Ts).
    plant_continuous : control.StateSpace
        The joint in continuous time: (ū, τ_a) -> (y, z, z''), x = (y, ẏ, z, ż); the second input
        is a torque τ_a (N m) acting on the arm, for disturbance models (an observer's design).
    plant : control.StateSpace
        The joint alone, discrete (torque ū held over each sample, exact ZOH):
        ū -> (y, z, z''), states x = (y, ẏ, z, ż); z'' has no direct term.
    closed_loop : control.StateSpace
        r + u -> (y, z, z'', ū) with F in the loop, states (y, ẏ, z, ż, s), s the state of F.
        At rest (all zero) at the start of a trial, as the FMU.
    T_yz_continuous : control.TransferFunction
        z = T_yz(s) y, the continuous-time relation (36): r_g (d s + k) / (J_a s² + d s + k).
    """

    params: dict
    dt: float
    plant_continuous: object
    plant: object
    closed_loop: object
    T_yz_continuous: object

    OUTPUTS: typing.ClassVar[tuple[str, ...]] = ("y", "z", "z_ddot", "u_bar")

    def siso(self, output: str) -> SisoModel:
        """The closed loop from the ILC input (r + u) to one of ``OUTPUTS``."""
        if output not in self.OUTPUTS:
            raise ValueError(f"output must be one of {', '.join(self.OUTPUTS)} but was '{output}'")
        i = self.OUTPUTS.index(output)
        cl = self.closed_loop
        return SisoModel(A=np.asarray(cl.A, float), B=np.asarray(cl.B, float)[:, 0],
                         C=np.asarray(cl.C, float)[i], D=float(np.asarray(cl.D)[i, 0]), dt=self.dt)

    @property
    def T_uy(self) -> SisoModel:
        """r + u -> y (= T_ry: the ILC input is added to r)."""
        return self.siso("y")

    @property
    def T_uz(self) -> SisoModel:
        """r + u -> z (= T_rz)."""
        return self.siso("z")

    def T_yz(self, method: str = "foh") -> SisoModel:
        """A discrete approximation of z = T_yz(s) y (no exact one exists: y is a continuous signal).

        ``"foh"`` (the default) takes y piecewise linear between its samples (a triangle hold), right
        for a smooth motor angle: the error is O(h²) and there is no half-sample lag, where ``"zoh"``
        (y held) lags by h/2.  ``"tustin"`` is the paper's suggestion, also O(h²) but frequency-warped.
        """
        import control as ct

        if method not in ("foh", "zoh", "tustin"):
            raise ValueError(f"method must be 'foh', 'zoh' or 'tustin' but was '{method}'")
        return SisoModel.from_control(ct.c2d(ct.ss(self.T_yz_continuous), self.dt, method))


def two_mass_closed_loop(params: dict | None = None, dt: float = 0.001) -> TwoMassLoop:
    """The nominal closed loop of fmus/two_mass from eqs. (34) and the controller F, as documented there.

    ``params`` overrides any of J_m, J_a, k, d, f_m, k_u, r_g (the joint) and K_p, K_d, T_f, Ts (F);
    the rest keep the plant's defaults (:data:`TWO_MASS_DEFAULTS`).  ``dt`` is the model's sample
    time and must equal the controller's Ts.

    The joint, x = (y, ẏ, z, ż)::

        J_m ÿ = −f_m ẏ − r_g k (r_g y − z) − r_g d (r_g ẏ − ż) + k_u ū
        J_a z̈ =  k (r_g y − z) + d (r_g ẏ − ż)

    discretized exactly for ū held over each sample.  F on e = r + u − y, backward Euler with
    filtered derivative: D[n] = a D[n−1] + b (e[n] − e[n−1]), ū[n] = K_p e[n] + D[n], a = T_f/(T_f + Ts),
    b = K_d/(T_f + Ts), realized with the state s[n] = a D[n−1] − b e[n−1]: D[n] = s[n] + b e[n],
    s[n+1] = a s[n] + b (a − 1) e[n].
    """
    import control as ct
    from scipy.linalg import expm

    p = dict(TWO_MASS_DEFAULTS)
    for key, value in (params or {}).items():
        if key not in p:
            from .errors import did_you_mean

            raise ValueError(f"unknown two_mass parameter '{key}'{did_you_mean(key, list(p))}; "
                             f"expected any of {', '.join(p)}")
        p[key] = float(value)
    if abs(dt - p["Ts"]) > 1e-12 * p["Ts"]:
        raise ValueError(f"dt = {dt:g} s must equal the controller's sample time Ts = {p['Ts']:g} s")
    for key in ("J_m", "J_a", "k_u", "Ts"):     # divided by, or a time step: must be positive
        if not p[key] > 0:
            raise ValueError(f"{key}: expected a value > 0 but was {p[key]:g}")
    if not p["T_f"] >= 0:
        raise ValueError(f"T_f: expected a value >= 0 but was {p['T_f']:g}")
    J_m, J_a, k, d, f_m, k_u, r_g = (p[n] for n in ("J_m", "J_a", "k", "d", "f_m", "k_u", "r_g"))
    K_p, K_d, T_f, Ts = p["K_p"], p["K_d"], p["T_f"], p["Ts"]

    A = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [-r_g**2 * k / J_m, -(f_m + r_g**2 * d) / J_m, r_g * k / J_m, r_g * d / J_m],
        [0.0, 0.0, 0.0, 1.0],
        [r_g * k / J_a, r_g * d / J_a, -k / J_a, -d / J_a],
    ])
    B = np.array([0.0, k_u / J_m, 0.0, 0.0])
    C = np.vstack([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], A[3]])     # y, z, z''
    M = np.zeros((5, 5))
    M[:4, :4], M[:4, 4] = A * Ts, B * Ts
    E = expm(M)
    Ad, Bd = E[:4, :4], E[:4, 4]
    plant = ct.ss(Ad, Bd[:, None], C, np.zeros((3, 1)), Ts)

    a, b = T_f / (T_f + Ts), K_d / (T_f + Ts)
    A_f, B_f, D_f = a, b * (a - 1.0), K_p + b
    c_y = C[0]
    A_cl = np.zeros((5, 5))
    A_cl[:4, :4] = Ad - D_f * np.outer(Bd, c_y)
    A_cl[:4, 4] = Bd
    A_cl[4, :4] = -B_f * c_y
    A_cl[4, 4] = A_f
    B_cl = np.concatenate([D_f * Bd, [B_f]])[:, None]
    C_cl = np.vstack([np.hstack([C, np.zeros((3, 1))]), np.concatenate([-D_f * c_y, [1.0]])])
    D_cl = np.array([[0.0], [0.0], [0.0], [D_f]])
    if not all(np.isfinite(x).all() for x in (Ad, Bd, A_cl, B_cl, C_cl, D_cl)):
        raise ValueError("the parameters give a model that is not finite (overflow): expected physical values, "
                         f"got {', '.join(f'{k} = {v:g}' for k, v in (params or {}).items())}")
    closed = ct.ss(A_cl, B_cl, C_cl, D_cl, Ts)
    T_yz = ct.tf([r_g * d, r_g * k], [J_a, d, k])
    continuous = ct.ss(A, np.column_stack([B, [0.0, 0.0, 0.0, 1.0 / J_a]]), C, np.zeros((3, 2)))
    return TwoMassLoop(params=p, dt=Ts, plant_continuous=continuous, plant=plant, closed_loop=closed,
                       T_yz_continuous=T_yz)
