"""Butterworth design and second-order-section filtering in NumPy, for the run's own path.

A run filters every trial (Q filters), shapes references and disturbances, and checks the designs
its recipe asks for.  ``scipy.signal`` does all of that, but importing it costs about 0.8 s on this
project's machines (SciPy 1.17 parses the docstrings of every function it exposes at import), which
is most of a short run's wall time.  This module is the few functions a run needs, written against
SciPy's definitions so that they give its numbers to rounding: the Butterworth prototype, its
bilinear transform and SciPy's "nearest" pairing into sections, the steady state of a cascade, and
the cascade itself.  ``tests/test_iir.py`` checks each against ``scipy.signal``, which stays the
library for everything else (analysis, identification, inverse filters, reflection padding).

Filtering runs the cascade's exact linear recursion (transposed direct form II per section, as
``scipy.signal.sosfilt``) in blocks of :data:`BLOCK` samples: within a block the output is the
block's input through the cascade's impulse response (one matrix product for all blocks and
channels) plus the response to the state the block starts in, and only the state is carried from
block to block in Python.  A 2000-sample trial takes 32 small steps instead of 2000.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

#: Samples per block of :func:`sosfilt`: the state is carried in Python once per block.
BLOCK = 64


def butter_sos(order: int, cutoff: float, btype: str = "low") -> np.ndarray:
    """A digital Butterworth low- or high-pass as second-order sections, as
    ``scipy.signal.butter(order, cutoff, btype, output="sos")``.

    Parameters
    ----------
    order : int
        Filter order (>= 1).
    cutoff : float
        The -3 dB frequency as a fraction of the Nyquist frequency, in (0, 1).
    btype : {"low", "high"}

    Returns
    -------
    ndarray, shape (ceil(order / 2), 6)
        Rows ``[b0, b1, b2, 1, a1, a2]``; the gain sits in the first section and the poles nearest
        the unit circle in the last (SciPy's ordering).
    """
    if btype not in ("low", "high"):
        raise ValueError(f"btype must be 'low' or 'high' but was {btype!r}")
    if not 0 < cutoff < 1:
        raise ValueError(f"cutoff must lie in (0, 1) as a fraction of the Nyquist frequency but was {cutoff}")
    order = int(order)
    if order < 1:
        raise ValueError(f"order must be >= 1 but was {order}")
    # analog prototype: poles on the left half of the unit circle, no zeros, unit gain
    prototype = -np.exp(1j * np.pi * np.arange(-order + 1, order, 2) / (2 * order))
    fs2 = 4.0                                            # 2 fs with the Nyquist frequency normalised to 1
    warped = fs2 * np.tan(np.pi * cutoff / 2.0)          # pre-warped analog cut-off
    if btype == "low":
        analog_poles = prototype * warped
        gain = warped ** order
        zeros = -np.ones(order)                          # the analog zeros at infinity map to z = -1
    else:
        analog_poles = warped / prototype
        gain = np.real(1.0 / np.prod(-prototype))
        gain *= np.real(fs2 ** order)                    # the analog zeros at s = 0 ...
        zeros = np.ones(order)                           # ... map to z = 1
    poles = (fs2 + analog_poles) / (fs2 - analog_poles)
    gain = gain * np.real(1.0 / np.prod(fs2 - analog_poles))
    return _pair_sections(zeros, poles, float(gain))


def _pair_sections(zeros: np.ndarray, poles: np.ndarray, gain: float) -> np.ndarray:
    """SciPy's ``zpk2sos(..., pairing="nearest")`` for real zeros and conjugate-paired poles: the pole
    nearest the unit circle first, with its conjugate (or the next real pole) and the nearest zeros;
    the sections reversed so that the last holds the poles nearest the circle; the gain in the first."""
    if len(poles) % 2:          # an odd order: a pole and a zero at the origin make the count even
        zeros, poles = np.append(zeros, 0.0), np.append(poles, 0.0)
    zeros = np.sort(np.real(zeros))
    poles = np.concatenate([np.sort_complex(poles[np.imag(poles) > 0]), np.sort(np.real(poles[np.imag(poles) == 0]))])
    sections = np.zeros((len(zeros) // 2, 6))
    for row in range(len(sections)):
        first = int(np.argmin(np.abs(1 - np.abs(poles))))
        p1, poles = poles[first], np.delete(poles, first)
        if np.imag(p1) == 0:
            reals = np.flatnonzero(np.imag(poles) == 0)
            second = int(reals[np.argmin(np.abs(np.abs(poles[reals]) - 1))])
            p2, poles = poles[second], np.delete(poles, second)
        else:
            p2 = np.conj(p1)
        z1 = int(np.argmin(np.abs(zeros - p1)))
        pair, zeros = [zeros[z1]], np.delete(zeros, z1)
        z2 = int(np.argmin(np.abs(zeros - p1)))
        pair, zeros = pair + [zeros[z2]], np.delete(zeros, z2)
        sections[row, :3] = np.real(np.poly(pair))
        sections[row, 3:] = np.real(np.poly([p1, p2]))
    sections = sections[::-1].copy()
    sections[0, :3] *= gain
    return sections


def sosfilt_zi(sos: np.ndarray) -> np.ndarray:
    """The cascade's state, shape ``(sections, 2)``, in steady state for a unit constant input: scale
    it by the first input value to start a signal at rest (``scipy.signal.sosfilt_zi``).

    Raises ``numpy.linalg.LinAlgError`` when a section has a pole at z = 1."""
    sos = np.asarray(sos, dtype=float)
    zi = np.empty((len(sos), 2))
    scale = 1.0
    for s, (b0, b1, b2, _, a1, a2) in enumerate(sos):
        state = np.array([[1.0 + a1, -1.0], [a2, 1.0]])          # I - A of the section's state update
        zi[s] = scale * np.linalg.solve(state, [b1 - a1 * b0, b2 - a2 * b0])
        scale *= (b0 + b1 + b2) / (1.0 + a1 + a2)
    return zi


def sosfilt(sos: np.ndarray, x: np.ndarray, zi: np.ndarray | None = None) -> np.ndarray:
    """The cascade of second-order sections applied along axis 0 (``scipy.signal.sosfilt`` on axis 0).

    Parameters
    ----------
    sos : ndarray, shape (sections, 6)
        Rows ``[b0, b1, b2, 1, a1, a2]``.
    x : ndarray, shape (N,) or (N, channels)
    zi : ndarray, shape (sections, 2) or (sections, 2, channels), optional
        The sections' initial states (transposed direct form II); zero when omitted.

    Returns
    -------
    ndarray, the shape of ``x``
    """
    x = np.asarray(x, dtype=float)
    squeeze = x.ndim == 1
    u = x[:, None] if squeeze else x
    n, channels = u.shape
    response, from_state, state_step, state_from_input = _block_operators(
        tuple(float(c) for c in np.asarray(sos, dtype=float).ravel()))
    blocks = -(-n // BLOCK)
    padded = np.zeros((blocks * BLOCK, channels))
    padded[:n] = u
    u = padded.reshape(blocks, BLOCK, channels)
    y = response @ u                                   # each block's own input through the impulse response
    pushed = state_from_input @ u                      # what each block's input adds to the state at its end
    state = np.zeros((len(state_step), channels))
    if zi is not None:
        zi = np.asarray(zi, dtype=float)
        state += (zi[:, :, None] if zi.ndim == 2 else zi).reshape(len(state_step), -1)
    starts = np.empty((blocks, len(state_step), channels))
    for b in range(blocks):
        starts[b] = state
        state = state_step @ state + pushed[b]
    y += from_state @ starts
    y = y.reshape(-1, channels)[:n]
    return y[:, 0] if squeeze else y


@lru_cache(maxsize=256)
def _block_operators(flat_sos: tuple) -> tuple[np.ndarray, ...]:
    """The cascade's maps over one block of :data:`BLOCK` samples, its state being every section's two
    (section 0's first): input -> output (the lower-triangular Toeplitz matrix of the impulse
    response), start state -> output, start state -> end state and input -> end state.  Found by
    running the recursion itself on a unit impulse and on each unit start state, in extended
    precision: with poles near z = 1 the block maps would otherwise carry the rounding of 64 steps
    into every sample."""
    sos = np.array(flat_sos, dtype=np.longdouble).reshape(-1, 6)
    width = 2 * len(sos)
    impulse = np.empty(BLOCK, dtype=np.longdouble)
    trajectory = np.empty((width, BLOCK), dtype=np.longdouble)     # the state after each sample of the impulse
    state = np.zeros(width, dtype=np.longdouble)
    for i in range(BLOCK):
        impulse[i], state = _advance(sos, state, 1.0 if i == 0 else 0.0)
        trajectory[:, i] = state
    from_state = np.empty((BLOCK, width), dtype=np.longdouble)
    state_step = np.empty((width, width), dtype=np.longdouble)
    for j in range(width):
        state = np.zeros(width, dtype=np.longdouble)
        state[j] = 1
        for i in range(BLOCK):
            from_state[i, j], state = _advance(sos, state, 0.0)
        state_step[:, j] = state
    # an input at sample j of a block leaves at its end the state an impulse leaves after BLOCK - j samples
    state_from_input = trajectory[:, ::-1]
    index = np.arange(BLOCK)
    lag = index[:, None] - index[None, :]
    response = np.where(lag >= 0, impulse[np.clip(lag, 0, None)], 0.0)
    operators = tuple(np.ascontiguousarray(a, dtype=float) for a in (response, from_state, state_step, state_from_input))
    for array in operators:
        array.flags.writeable = False
    return operators


def _advance(sos: np.ndarray, state: np.ndarray, u: float) -> tuple[np.longdouble, np.ndarray]:
    """One sample of the cascade (transposed direct form II per section): its output and next state."""
    state = state.copy()
    v = np.longdouble(u)
    for s, (b0, b1, b2, _, a1, a2) in enumerate(sos):
        y = b0 * v + state[2 * s]
        state[2 * s], state[2 * s + 1] = b1 * v - a1 * y + state[2 * s + 1], b2 * v - a2 * y
        v = y
    return v, state


def sos_gain(sos: np.ndarray, w: float) -> float:
    """|H(e^{iw})| of the cascade at one normalised angular frequency ``w`` (rad/sample)."""
    z = np.exp(-1j * w)
    h = 1.0 + 0j
    for b0, b1, b2, _, a1, a2 in np.asarray(sos, dtype=float):
        h *= (b0 + b1 * z + b2 * z * z) / (1.0 + a1 * z + a2 * z * z)
    return float(abs(h))
