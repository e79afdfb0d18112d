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


class LearningOperator:
    """L per channel: ``"lead"`` kappa q^delta, or ``"inverse"`` kappa T^-1 of the nominal model."""

    def __init__(self, problem: Problem, kind: str, kappa, delta, learner: str):
        c = problem.n_channels
        self.kind = kind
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
            else:
                out[:, ch] = self.kappa[ch] * self.inverses[ch](e[:, ch])
        return out

    def frequency_response(self, ch: int, w: np.ndarray) -> np.ndarray:
        if self.kind == "lead":
            return self.kappa[ch] * np.exp(1j * w * self.delta[ch])
        from ..lifted import model_response     # the model's own response, its solves stacked

        return self.kappa[ch] / model_response(self.models[ch], w)
