"""The operators classical ILC learners share: the Q filter and its frequency response, and L as a
lead or a stable model inverse, per channel."""

from __future__ import annotations

import numpy as np

from ..errors import RecipeError
from .protocol import Problem, per_channel


def q_filter(x: np.ndarray, cutoff: float | None, order: int, edges: str = "steady") -> np.ndarray:
    """Q = 1 (``cutoff`` None) or the zero-phase Butterworth low-pass of cosim.filters."""
    from ..filters import zero_phase_lowpass

    return x if cutoff is None else zero_phase_lowpass(x, order, cutoff, edges)


def q_response(cutoff: float | None, order: int, w: np.ndarray) -> np.ndarray:
    """|Q(e^{iw})| of q_filter: 1, or |Qbar|^2 for the zero-phase Butterworth."""
    if cutoff is None:
        return np.ones_like(w)
    from ..filters import butterworth_sos

    # the sections' product at z^-1 = e^{-iw} (scipy.signal.sosfreqz's numbers without its 2 s import)
    z = np.exp(-1j * np.asarray(w, dtype=float))
    h = np.ones_like(z)
    for b0, b1, b2, _, a1, a2 in butterworth_sos(order, cutoff):
        h *= (b0 + b1 * z + b2 * z * z) / (1.0 + a1 * z + a2 * z * z)
    return np.abs(h) ** 2


def whole_trial_inverse(inverse, e: np.ndarray) -> np.ndarray:
    """A :class:`cosim.filters.StableInverse` applied as the operator q^d a(q^-1) / b(q^-1) on the trial's
    own samples at every t: its numerator reads e(t + d - j) wherever that is a sample of the trial
    (zero only past the end).  ``StableInverse`` itself leads first and filters from rest, so its
    numerator reads zero before the lead's first sample: for T = b q^-1 / (1 - a q^-1) it gives
    e(1)/b at t = 0 where (q - a)/b e(0) = (e(1) - a e(0))/b.  For a model without zeros (an FIR
    inverse) the two differ only in the first len(a) - 1 samples; with zeros the difference goes on
    through their recursion, decaying as the zeros do (the causal ones from t = 0, the others unchanged)."""
    d, n = inverse.delay, len(e)
    padded = np.concatenate([np.asarray(e, dtype=float), np.zeros(d)])
    if len(inverse.causal_den) == 1 and not len(inverse.unstable):
        return np.convolve(padded, inverse.causal_num / inverse.causal_den[0])[d:d + n] / inverse.gain
    from scipy import signal      # only here: its import is seconds, and a model without zeros needs none

    y = signal.lfilter(inverse.causal_num, inverse.causal_den, padded)[d:d + n]
    if len(inverse.unstable):
        y = y.astype(complex)
        for z in inverse.unstable:
            y = signal.lfilter([0.0, -1.0 / z], [1.0, -1.0 / z], y[::-1])[::-1]
    return np.real(y) / inverse.gain


class LearningOperator:
    """L per channel: ``"lead"`` kappa q^delta, or ``"inverse"`` kappa T^-1 of the nominal model.

    ``inverse_start`` says what the inverse reads before its lead's first sample: ``"rest"`` zero
    (:class:`cosim.filters.StableInverse`), ``"trial"`` the trial's own samples
    (:func:`whole_trial_inverse`)."""

    def __init__(self, problem: Problem, kind: str, kappa, delta, learner: str, inverse_start: str = "rest"):
        c = problem.n_channels
        self.kind = kind
        self.inverse_start = inverse_start
        self.kappa = per_channel(kappa, c, "[learner] kappa")
        self.delta = per_channel(delta, c, "[learner] delta")
        self.models = problem.require_model(learner).channels if kind == "inverse" else None
        if self.models is not None and len(self.models) != c:
            raise RecipeError(f"[learner] {learner}: the model has {len(self.models)} channels but the trial {c}")
        if self.models is not None:
            from ..filters import StableInverse

            try:
                self.inverses = [StableInverse(m) for m in self.models]
            except ValueError as exc:
                raise RecipeError(f"[learner] {learner}: {exc}") from None

    def __call__(self, e: np.ndarray) -> np.ndarray:
        from ..filters import shift_ahead

        out = np.empty_like(e)
        for ch in range(e.shape[1]):
            if self.kind == "lead":
                out[:, ch] = self.kappa[ch] * shift_ahead(e[:, ch], self.delta[ch])
            elif self.inverse_start == "trial":
                out[:, ch] = self.kappa[ch] * whole_trial_inverse(self.inverses[ch], e[:, ch])
            else:
                out[:, ch] = self.kappa[ch] * self.inverses[ch](e[:, ch])
        return out

    def frequency_response(self, ch: int, w: np.ndarray) -> np.ndarray:
        if self.kind == "lead":
            return self.kappa[ch] * np.exp(1j * w * self.delta[ch])
        from ..lifted import model_response     # the model's own response, its solves stacked

        return self.kappa[ch] / model_response(self.models[ch], w)
