"""Q filters and L operators of classical ILC, applied to whole trials (non-causal in time).

Arrays are shaped ``(N, channels)``; every operation acts per channel along axis 0.  The Butterworth
designs and the forward-backward passes a run uses come from :mod:`cosim.iir` (NumPy, scipy.signal's
numbers without its import time); scipy.signal is imported only for reflection padding and the
stable inverse.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from . import iir


def shift_ahead(e: np.ndarray, delta: int) -> np.ndarray:
    """The non-causal shift ``q^delta``: ``(q^delta e)(t) = e(t + delta)``.

    The last ``delta`` samples look past the end of the trial, where the error is unknown; they
    are filled with zero, so the update there leaves u unchanged (a standard choice: nothing is
    learned from samples that were never measured).
    """
    e = np.asarray(e, dtype=float)
    if delta < 0:
        raise ValueError(f"delta must be >= 0 but was {delta}")
    out = np.zeros_like(e)
    n = len(e)
    if delta < n:
        out[: n - delta] = e[delta:]
    return out


def butterworth_sos(order: int, cutoff: float) -> np.ndarray:
    """Second-order sections of a digital Butterworth low-pass, ``cutoff`` as a fraction of Nyquist."""
    return checked_butterworth(order, cutoff, "low")


#: How far the designed filter's gain where it should be 1 (DC for a low-pass, Nyquist for a high-pass)
#: may be off: beyond it the design lost its precision to rounding (a very low cut-off at a high order
#: puts every pole within ~1e-12 of z = 1) and the filter is not the one the recipe asked for.
FILTER_GAIN_TOLERANCE = 1e-6


def checked_butterworth(order: int, cutoff: float, btype: str = "low") -> np.ndarray:
    """A Butterworth design (second-order sections) that is stable and is what was asked for.

    Raises ValueError, saying what is wrong, when the cut-off or order are out of range or the design
    is unstable or ill-conditioned: non-finite coefficients, a pole on or outside the unit circle, the
    pass-band gain off by more than :data:`FILTER_GAIN_TOLERANCE`, or a steady state that cannot be
    solved for (what :func:`zero_phase_lowpass` starts each pass from).  Callers name their keys."""
    return _checked_design(order, cutoff, btype).copy()   # scipy's sosfilt wants a writable array


@lru_cache(maxsize=256)
def _checked_design(order: int, cutoff: float, btype: str) -> np.ndarray:
    """The design and its checks, once per (order, cut-off, type): every trial's Q filter uses it."""
    if not (isinstance(cutoff, (int, float)) and 0 < cutoff < 1):
        raise ValueError(f"cutoff must lie in (0, 1) as a fraction of the Nyquist frequency but was {cutoff}")
    if not 1 <= order <= MAX_FILTER_ORDER:
        raise ValueError(f"order must lie in [1, {MAX_FILTER_ORDER}] but was {order}")
    with np.errstate(all="ignore"):
        sos = iir.butter_sos(order, cutoff, btype)
        problem = None
        if not np.isfinite(sos).all():
            problem = "its coefficients are not finite"
        else:
            radius = max(float(np.max(np.abs(np.roots([1.0, s[4], s[5]])))) for s in sos)
            where = 0.0 if btype == "low" else np.pi
            gain = iir.sos_gain(sos, where)
            if not radius < 1.0:
                problem = f"a pole has radius {radius:.12g} (expected < 1: it is unstable)"
            elif not abs(gain - 1.0) <= FILTER_GAIN_TOLERANCE:
                problem = (f"its pass-band gain is {gain:.6g} instead of 1 (pole radius 1 - {1 - radius:.3g}: "
                           "ill-conditioned)")
            else:
                try:
                    if not np.isfinite(iir.sosfilt_zi(sos)).all():
                        problem = "its steady state is not finite (ill-conditioned)"
                except np.linalg.LinAlgError:
                    problem = "its steady state is singular (ill-conditioned)"
    sos.flags.writeable = False      # cached: shared by every caller
    if problem:
        raise ValueError(f"a Butterworth {'low' if btype == 'low' else 'high'}-pass of order {order} with cut-off "
                         f"{cutoff:g} x Nyquist cannot be designed reliably: {problem}; raise the cut-off or "
                         "lower the order")
    return sos


#: The highest Butterworth order a recipe may ask for (Q filters, disturbance shapes, reference steps).
MAX_FILTER_ORDER = 20


#: The edge treatments :func:`zero_phase_lowpass` offers.
EDGES = ("steady", "even", "odd", "zero")


def zero_phase_lowpass(x: np.ndarray, order: int, cutoff: float, edges: str = "steady") -> np.ndarray:
    """Zero-phase low-pass ``Q(q) = Qbar(q) Qbar(1/q)``: a Butterworth run forward then backward.

    Parameters
    ----------
    x : ndarray, shape (N,) or (N, channels)
    order : int
        Order of the Butterworth ``Qbar`` (the zero-phase Q has twice this order in magnitude).
    cutoff : float
        Cut-off of ``Qbar`` as a fraction of the Nyquist frequency.
    edges : {"steady", "even", "odd", "zero"}
        ``"steady"`` (the default, below); ``"even"``/``"odd"``: scipy's ``sosfiltfilt`` with that
        reflection padding (``"odd"`` is scipy's and MATLAB's filtfilt default); ``"zero"``: both
        passes start from a zero state (the trial is taken to be at rest at zero outside).  They
        differ only near the ends of the trial.

    Notes
    -----
    The edges are where a forward-backward filter goes wrong.  With ``"steady"`` each pass starts in the
    steady state of its first input value, i.e. the trial is taken to be at rest at its edge
    values before it starts and after it ends — which is what a machine between trials is.  A
    signal that starts and ends at rest therefore passes unchanged near both ends, and one that
    ends away from zero is not pulled towards zero.  scipy's default (an odd reflection about the
    end value) continues the slope instead; in ILC with L = kappa q^delta the last delta samples of
    u are never learned, the reflection amplifies that step, and the filter re-injects it every
    iteration: on Norrlöf's Example 1 with a reference that ends at 1 it raised the converged RMS
    error from 2.9e-5 to 1.0e-2 (tests/test_filters.py measures it).
    """
    x = np.asarray(x, dtype=float)
    squeeze = x.ndim == 1
    if squeeze:
        x = x[:, None]
    sos = butterworth_sos(order, cutoff)
    if edges in ("even", "odd"):
        out = _reflected_filtfilt(sos, x, edges)
    elif edges == "zero":
        out = iir.sosfilt(sos, iir.sosfilt(sos, x)[::-1])[::-1]
    elif edges == "steady":
        out = _steady_passes(sos, x)
    else:
        raise ValueError(f"edges must be one of {', '.join(EDGES)} but was {edges!r}")
    return out[:, 0] if squeeze else out


def zero_phase_lowpass_transpose(w: np.ndarray, order: int, cutoff: float, edges: str = "steady") -> np.ndarray:
    """The transpose of :func:`zero_phase_lowpass` as a linear map of the trial, applied to ``w``.

    Written with F the causal pass from rest (lower-triangular Toeplitz, so F' = R F R with R the time
    reversal) and f the pass's response to its steady start alone, ``"steady"`` is
    Q = (R F R + R f e_last')(F + f e_0'): its transpose is (R F R + e_0 f')(F + e_last (R f)'), two
    causal passes and two rank-one terms, O(N) like Q itself.  ``"zero"`` (Q = R F R F) is symmetric.
    :mod:`cosim.analysis` needs it for the singular values of Q (I - L T).  Reflected edges (``"even"``,
    ``"odd"``) are not offered.
    """
    w = np.asarray(w, dtype=float)
    squeeze = w.ndim == 1
    if squeeze:
        w = w[:, None]
    sos = butterworth_sos(order, cutoff)
    if edges == "zero":
        out = iir.sosfilt(sos, iir.sosfilt(sos, w)[::-1])[::-1]
    elif edges == "steady":
        zi = iir.sosfilt_zi(sos)
        f = iir.sosfilt(sos, np.zeros(len(w)), zi=zi)         # the steady start's own response
        z = iir.sosfilt(sos, w)
        z[-1] += f[::-1] @ w
        out = iir.sosfilt(sos, z[::-1])[::-1]
        out[0] += f @ z
    else:
        raise ValueError(f"edges must be 'steady' or 'zero' for the transpose but was {edges!r}")
    return out[:, 0] if squeeze else out


def _reflected_filtfilt(sos: np.ndarray, x: np.ndarray, padtype: str) -> np.ndarray:
    """``scipy.signal.sosfiltfilt(sos, x, axis=0, padtype=padtype)``: the trial extended at both ends by
    its reflection (``"even"``) or its point reflection about the end values (``"odd"``) over three
    times the filter's length, each pass started in the steady state of its first value, the
    extension cut off again."""
    taps = 2 * len(sos) + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    pad = 3 * taps
    if len(x) <= pad:
        raise ValueError(f"the trial has {len(x)} samples, too few for {padtype} padding of {pad} samples "
                         f"(a Butterworth of order {2 * len(sos) - int((sos[:, 2] == 0).sum())})")
    head, tail = x[pad:0:-1], x[-2:-(pad + 2):-1]
    if padtype == "odd":
        head, tail = 2 * x[0] - head, 2 * x[-1] - tail
    return _steady_passes(sos, np.concatenate([head, x, tail]))[pad:-pad]


def _steady_passes(sos: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Forward then backward through ``sos``, each pass started in the steady state of its first value."""
    zi = iir.sosfilt_zi(sos)[:, :, None]              # (sections, 2, 1): steady state for a unit input
    forward = iir.sosfilt(sos, x, zi=zi * x[0])
    return iir.sosfilt(sos, forward[::-1], zi=zi * forward[-1])[::-1]


def stable_inverse(e: np.ndarray, model) -> np.ndarray:
    """Apply the stable (possibly non-causal) inverse of a SISO model to one channel's signal.

    With the model written as ``T(q) = q^-d b0 prod(1 - z_i q^-1) / a(q^-1)`` (d its delay), the
    inverse ``q^d a(q^-1) / (b0 prod(1 - z_i q^-1))`` is applied as: a shift ahead by d (the last
    d samples count as zero), the causal filter ``a / prod over |z_i| < 1``, and for every zero
    outside the unit circle the anti-causal factor ``1/(1 - z q^-1) = -(q/z) / (1 - q/z)``, run
    backwards in time.  A zero on the unit circle has no stable inverse and is refused.
    """
    return StableInverse(model)(e)


class StableInverse:
    """:func:`stable_inverse` with the model's factorization done once (a learner applies it every trial)."""

    def __init__(self, model):
        num, den = _polynomials(model)
        self.delay = len(den) - len(num)          # relative degree: the delay in samples
        zeros = np.roots(num) if len(num) > 1 else np.array([])
        if np.any(np.abs(np.abs(zeros) - 1.0) < 1e-9):
            raise ValueError("the model has a zero on the unit circle: it has no stable inverse "
                             "(use a Q filter with a lead L, or the quadratic or noilc learner)")
        stable = zeros[np.abs(zeros) < 1]
        self.unstable = zeros[np.abs(zeros) > 1]
        self.causal_num = den / den[0]
        self.causal_den = np.real(np.poly(stable)) if len(stable) else np.array([1.0])
        self.gain = num[0] / den[0]

    def __call__(self, e: np.ndarray) -> np.ndarray:
        x = shift_ahead(np.asarray(e, dtype=float), self.delay)
        if len(self.causal_den) == 1 and not len(self.unstable):
            # a model without zeros has an FIR inverse (its denominator): a convolution, no recursion
            return np.convolve(x, self.causal_num / self.causal_den[0])[:len(x)] / self.gain
        from scipy import signal

        y = signal.lfilter(self.causal_num, self.causal_den, x)
        if len(self.unstable):
            y = y.astype(complex)
            for z in self.unstable:
                y = signal.lfilter([0.0, -1.0 / z], [1.0, -1.0 / z], y[::-1])[::-1]
        return np.real(y) / self.gain


def _polynomials(model) -> tuple[np.ndarray, np.ndarray]:
    """num, den in z (highest power first) of a SisoModel, leading zeros of num removed: den = det(zI - A),
    num = det(zI - A + B C) + (D - 1) den, the SISO state-space-to-transfer-function formula
    (``scipy.signal.ss2tf``, which python-control uses; the same numbers without their imports)."""
    A = np.atleast_2d(np.asarray(model.A, dtype=float))
    B, C = np.ravel(np.asarray(model.B, dtype=float)), np.ravel(np.asarray(model.C, dtype=float))
    D = float(np.asarray(model.D, dtype=float).ravel()[0])
    if A.size == 0:
        num, den = np.array([D]), np.array([1.0])
    else:
        den = np.poly(A)
        num = np.poly(A - np.outer(B, C)) + (D - 1.0) * den
    scale = np.max(np.abs(num)) if len(num) else 0.0
    if scale == 0.0:
        raise ValueError("the model is zero: it has no inverse")
    while len(num) > 1 and abs(num[0]) <= 1e-12 * scale:
        num = num[1:]
    return num, den
