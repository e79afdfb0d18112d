"""The algorithms Butcher, Karimi & Longchamp analyse under disturbances: forgetting factor,
decreasing gain and filtered ILC.  Each has L' either a lead kappa q^delta or kappa times the
nominal model's stable inverse (``l = "inverse"``, the paper's L' = (1 + Delta) G^-1)."""

from __future__ import annotations

import typing
from dataclasses import dataclass, field

import numpy as np

from .operators import LearningOperator, q_filter, q_response
from .protocol import Problem, Stateless, initial_input
from .registry import register

_EDGES = typing.Literal["steady", "even", "odd", "zero"]
_EDGES_DOC = ("how the zero-phase Q starts and ends the trial: 'steady' (at rest at the edge values), 'even' or "
              "'odd' (scipy's reflections), 'zero' (at rest at zero); see cosim.filters.zero_phase_lowpass")


@dataclass(frozen=True)
class _LParams:
    """The keys every learner of this module shares: its L' and its first input."""

    l: typing.Literal["inverse", "lead"] = field(default="inverse", metadata={
        "doc": "L': 'inverse' (kappa G^-1 of [model]) or 'lead' (kappa q^delta)"})
    kappa: float | tuple[float, ...] = field(default=1.0, metadata={"doc": "gain of L'"})
    delta: int | tuple[int, ...] = field(default=1, metadata={"doc": "lead of L' = kappa q^delta, samples",
                                                                         "ge": 0, "le": 10**8})
    u0: typing.Literal["zero", "reference"] = field(default="zero", metadata={"doc": "first input u_0"})
    inverse_start: typing.Literal["rest", "trial"] = field(default="rest", metadata={
        "doc": "what L' = kappa G^-1 reads before its lead's first sample: 'rest' zero (the stable inverse "
               "filtered from rest), 'trial' the trial's own e(0..d-1), i.e. the operator applied at every t "
               "(Butcher et al.'s L' = G^-1(q): with G = b q^-1/(1 - a q^-1), (e(1) - a e(0))/b at t = 0)"})


@dataclass(frozen=True)
class _OptionalQ:
    """The zero-phase Q that forgetting and decreasing gain may take, keyed as the filtered learner's."""

    q_cutoff: float | None = field(default=None, metadata={
        "doc": "cut-off of the zero-phase Butterworth Qbar as a fraction of Nyquist; unset: Q = 1", "gt": 0.0,
        "lt": 1.0})
    q_order: int = field(default=5, metadata={"doc": "order of the Butterworth Qbar", "ge": 1, "le": 12})
    q_edges: _EDGES = field(default="steady", metadata={"doc": _EDGES_DOC})


class _WithL(Stateless):
    def _setup(self, problem, params):
        self.problem, self.params = problem, params
        self.L = LearningOperator(problem, params.l, params.kappa, params.delta, self.name, params.inverse_start)

    def initial_input(self) -> np.ndarray:
        return initial_input(self.problem, self.params.u0)

    def _q(self, x: np.ndarray) -> np.ndarray:
        return q_filter(x, self.params.q_cutoff, self.params.q_order, self.params.q_edges)

    def _q_response(self, w: np.ndarray) -> np.ndarray:
        return q_response(self.params.q_cutoff, self.params.q_order, w)


@register
class Forgetting(_WithL):
    """ILC with a forgetting factor, Butcher et al. eq. (38), in both variants.

    ``variant = "input"`` (forget only the previous input)::

        u_{k+1} = Q(q) [(1 - alpha) u_k + L' e_k]     i.e. Q (1 - alpha), L = L' / (1 - alpha)

    ``variant = "update"`` (forget the whole update)::

        u_{k+1} = Q(q) (1 - alpha) (u_k + L' e_k)     i.e. Q (1 - alpha), L = L'

    Q(q) is 1 unless ``q_cutoff`` is set: then the zero-phase Butterworth of the filtered learner
    (Butcher et al. section 5.2 filter all their experimental algorithms with it).

    Index convention: that of L' (a lead reads e_k(t + delta); the inverse leads by the model delay).
    Convergence: stable iff rho(Q (1 - alpha)(I - L T)) < 1, monotone if
    |Q(e^{iw})| |1 - alpha| |1 - L T(e^{iw})| < 1.  The expected error tends to Theorem 1's
    (1 - Q (1 - alpha)) / (1 - Q (1 - alpha)(1 - G L)) y_d; with Q = 1 and a perfect model (L' = G^-1)
    that is alpha/(1 + alpha) y_d (eq. 39, "input") or alpha y_d (eq. 42, "update"), and the error variance to
    sigma_d^2 + (sigma_d^2 + sigma_n^2)/(1 - alpha^2) (eq. 41) or sigma_d^2 + (1 - alpha)^2 (sigma_d^2 +
    sigma_n^2) (eq. 44).
    """

    name: typing.ClassVar[str] = "forgetting"

    @dataclass(frozen=True)
    class Params(_OptionalQ, _LParams):
        alpha: float = field(default=0.1, metadata={"doc": "forgetting factor", "ge": 0.0, "lt": 1.0})
        variant: typing.Literal["input", "update"] = field(default="input", metadata={
            "doc": "'input': (1 - alpha) u_k + L' e_k; 'update': (1 - alpha)(u_k + L' e_k)"})

    def __init__(self, problem: Problem, params: Params):
        self._setup(problem, params)

    def update(self, k: int, u: np.ndarray, e: np.ndarray, trial=None) -> np.ndarray:
        keep = 1.0 - self.params.alpha
        if self.params.variant == "input":
            return self._q(keep * u + self.L(e))
        return self._q(keep * (u + self.L(e)))

    def frequency_response(self, ch: int, w: np.ndarray):
        keep = 1.0 - self.params.alpha
        L = self.L.frequency_response(ch, w)
        return keep * self._q_response(w), (L / keep if self.params.variant == "input" else L)


@register
class DecreasingGain(_WithL):
    """ILC with a decreasing learning gain, Butcher et al. eq. (45)::

        u_{k+1} = Q(q) (u_k + L' e_k / (k + k0 + 1))

    with k the trial's index counted from 0, so ``k0`` is the paper's index of the first trial: the
    default 0 learns trial 0's error in full; Butcher et al. number their iterations from 1, so with
    ``k0 = 1`` the first update has gain 1/2 (their k = 1 in (45)).  Q(q) is 1 unless ``q_cutoff``
    is set: then the zero-phase Butterworth of the filtered learner.
    Index convention: that of L'.  Convergence: with Q = 1 and a perfect model the expected error
    tends to 0 (eq. 46) and its variance obeys the recursion (47), tending to sigma_d^2 (eq. 49) —
    the best achievable — but learning slows down as 1/k.  With a Q, each update is monotone where
    |Q(e^{iw})| |1 - L T(e^{iw})| / (k + k0 + 1) stays below 1 together with Q's own |Q| <= 1.
    """

    name: typing.ClassVar[str] = "decreasing_gain"

    @dataclass(frozen=True)
    class Params(_OptionalQ, _LParams):
        k0: int = field(default=0, metadata={"doc": "index of the first trial in the gain 1/(k + k0 + 1)", "ge": 0,
                                             "le": 10**8})

    def __init__(self, problem: Problem, params: Params):
        self._setup(problem, params)

    def gain(self, k: int) -> float:
        """The factor of L' in the update after trial k (0-based)."""
        return 1.0 / (k + self.params.k0 + 1)

    def update(self, k: int, u: np.ndarray, e: np.ndarray, trial=None) -> np.ndarray:
        return self._q(u + self.L(e) * self.gain(k))

    def frequency_response(self, ch: int, w: np.ndarray):
        """At the first trial, the first (largest) gain; later iterations only learn more slowly."""
        return self._q_response(w), self.L.frequency_response(ch, w) * self.gain(0)


@register
class Filtered(_WithL):
    """Filtered ILC, Butcher et al. section 4.4: the general law (3) with a zero-phase Q::

        u_{k+1} = Q(q) (u_k + L' e_k),    Q = Qbar(q) Qbar(1/q), Qbar Butterworth

    Index convention: that of L'.  Convergence: monotone if |Q(e^{iw})| |1 - L' T(e^{iw})| < 1
    (condition (8)); with a perfect model the expected error tends to (1 - Q) y_d (eq. 50) and the
    variance to sigma_d^2 + E[(Q d)^2] + E[(Q n)^2] (eqs. 52-53).
    """

    name: typing.ClassVar[str] = "filtered"

    @dataclass(frozen=True)
    class Params(_LParams):
        q_cutoff: float = field(default=0.2, metadata={"doc": "cut-off of Qbar as a fraction of Nyquist", "gt": 0.0,
                                                       "lt": 1.0})
        q_order: int = field(default=5, metadata={"doc": "order of the Butterworth Qbar", "ge": 1, "le": 12})
        q_edges: _EDGES = field(default="steady", metadata={"doc": _EDGES_DOC})

    def __init__(self, problem: Problem, params: Params):
        self._setup(problem, params)

    def update(self, k: int, u: np.ndarray, e: np.ndarray, trial=None) -> np.ndarray:
        return self._q(u + self.L(e))

    def frequency_response(self, ch: int, w: np.ndarray):
        return self._q_response(w), self.L.frequency_response(ch, w)
