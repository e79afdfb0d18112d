"""Heuristic ILC: Norrlöf & Gunnarsson's Algorithm 1."""

from __future__ import annotations

import typing
from dataclasses import dataclass, field

import numpy as np

from ..filters import shift_ahead, zero_phase_lowpass
from .operators import q_response
from .protocol import Problem, Stateless, initial_input, per_channel
from .registry import register


@register
class Heuristic(Stateless):
    """Heuristic (P-type) ILC, Algorithm 1 of Norrlöf & Gunnarsson (2002).

    Update law, per channel::

        u_{k+1}(t) = Q(q) ( u_k(t) + kappa e_k(t + delta) ),     L(q) = kappa q^delta

    with Q either 1 or a zero-phase low-pass Q(q) = Qbar(q) Qbar(1/q), Qbar a Butterworth filter of
    order ``q_order`` and cut-off ``q_cutoff`` (fraction of the Nyquist frequency).

    Index convention: sample t of u_{k+1} learns from sample t + delta of e_k; the last ``delta``
    samples of e_k would be read past the end of the trial and count as zero.

    Convergence (LTI plant T_u): stable iff rho(Q (I - L T_u)) < 1 (Theorem 1); monotone in the
    2-norm if |1 - L(e^{iw}) T_u(e^{iw})| < |Q(e^{iw})|^{-1} for all w (condition (11)).  With Q = 1
    and delta the plant's delay, Theorem 1 reduces to |1 - kappa g(delta)| < 1, g the impulse response.
    """

    name: typing.ClassVar[str] = "heuristic"

    @dataclass(frozen=True)
    class Params:
        kappa: float | tuple[float, ...] = field(default=1.0, metadata={"doc": "learning gain, per channel or one"})
        delta: int | tuple[int, ...] = field(default=1, metadata={"doc": "lead of L in samples", "ge": 0,
                                                                         "le": 10**8})
        q_cutoff: float | None = field(default=None, metadata={
            "doc": "cut-off of Qbar as a fraction of Nyquist, in (0, 1); absent: Q = 1", "gt": 0.0, "lt": 1.0})
        q_order: int = field(default=2, metadata={"doc": "order of the Butterworth Qbar", "ge": 1, "le": 12})
        u0: typing.Literal["zero", "reference"] = field(default="zero", metadata={"doc": "first input u_0"})

    def __init__(self, problem: Problem, params: Params):
        self.problem = problem
        self.params = params
        c = problem.n_channels
        self.kappa = per_channel(params.kappa, c, "[learner] kappa")
        self.delta = per_channel(params.delta, c, "[learner] delta")

    def initial_input(self) -> np.ndarray:
        return initial_input(self.problem, self.params.u0)

    def update(self, k: int, u: np.ndarray, e: np.ndarray, trial=None) -> np.ndarray:
        nxt = np.empty_like(u)
        for ch in range(u.shape[1]):
            nxt[:, ch] = u[:, ch] + self.kappa[ch] * shift_ahead(e[:, ch], self.delta[ch])
        if self.params.q_cutoff is not None:
            nxt = zero_phase_lowpass(nxt, self.params.q_order, self.params.q_cutoff)
        return nxt

    def frequency_response(self, ch: int, w: np.ndarray):
        """Q(e^{iw}) (zero-phase: |Qbar|^2) and L(e^{iw}) = kappa e^{i w delta}."""
        return (q_response(self.params.q_cutoff, self.params.q_order, w),
                self.kappa[ch] * np.exp(1j * w * self.delta[ch]))

    def lead(self, ch: int) -> int | None:
        """delta, when L is a pure lead and Q = 1 (then kappa bounds have closed forms)."""
        return self.delta[ch] if self.params.q_cutoff is None else None
