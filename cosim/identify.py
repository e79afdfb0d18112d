"""System identification from an FMU: the experiments and fits the papers used.

- :func:`prbs` — a maximum-length pseudo-random binary sequence from an n-bit shift register,
  repeated (Butcher et al.: 10 bits, repeated).
- :func:`fit_arx` — least-squares ARX(na, nb, nk) (Norrlöf & Gunnarsson: na = nb = nk = 1).
- :func:`fit_output_error` — output-error model of given orders (simulation-error least squares,
  started from the ARX fit), for data where the equation error of ARX would bias the poles.
- :func:`experiment` — run an excitation on one input of a plant around an operating input and
  return the deviation of the measured outputs from the unexcited trial, so static effects
  (gravity, friction offsets) drop out.
- :func:`impulse_response` — Markov parameters from an impulse trial.

Models are returned as discrete ``control.TransferFunction`` objects in z with ``dt`` = the step.
"""

from __future__ import annotations

import numpy as np

# Feedback taps (1-based bit positions) of maximum-length Fibonacci shift registers.
_MLS_TAPS = {2: (2, 1), 3: (3, 2), 4: (4, 3), 5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4), 9: (9, 5),
             10: (10, 7), 11: (11, 9), 12: (12, 11, 10, 4), 13: (13, 12, 11, 8), 14: (14, 13, 12, 2),
             15: (15, 14), 16: (16, 15, 13, 4)}


def prbs(n_bits: int, periods: int = 1, amplitude: float = 1.0) -> np.ndarray:
    """Maximum-length PRBS of ``2**n_bits - 1`` samples, ``periods`` times, values +-amplitude."""
    if n_bits not in _MLS_TAPS:
        raise ValueError(f"n_bits must be one of {min(_MLS_TAPS)}..{max(_MLS_TAPS)} but was {n_bits}")
    if periods < 1:
        raise ValueError(f"periods must be >= 1 but was {periods}")
    taps = _MLS_TAPS[n_bits]
    state = [1] * n_bits
    bits = np.empty(2**n_bits - 1)
    for i in range(len(bits)):
        bits[i] = state[-1]
        feedback = 0
        for tap in taps:
            feedback ^= state[tap - 1]
        state = [feedback] + state[:-1]
    return np.tile(amplitude * (2.0 * bits - 1.0), periods)


def _regressors(u: np.ndarray, y: np.ndarray, na: int, nb: int, nk: int):
    start = max(na, nk + nb - 1)
    rows = range(start, len(y))
    phi = np.array([[-y[t - i] for i in range(1, na + 1)] + [u[t - nk - j] for j in range(nb)] for t in rows])
    return phi, y[start:]


def _z_polynomials(a: np.ndarray, b: np.ndarray, nk: int) -> tuple[np.ndarray, np.ndarray]:
    """A(q^-1) y = q^-nk B(q^-1) u as num, den in z (highest power first, padded to one length)."""
    den = np.concatenate([[1.0], a])
    num = np.concatenate([np.zeros(nk), b])
    n = max(len(den), len(num))
    den = np.concatenate([den, np.zeros(n - len(den))])
    num = np.concatenate([num, np.zeros(n - len(num))])
    return num, den


def _tf_from_polynomials(a: np.ndarray, b: np.ndarray, nk: int, dt: float):
    """A(q^-1) y = q^-nk B(q^-1) u as a transfer function in z."""
    import control as ct

    return ct.tf(*_z_polynomials(a, b, nk), dt)


def arx_polynomials(u, y, na: int, nb: int, nk: int) -> tuple[np.ndarray, np.ndarray]:
    """The least-squares ARX fit of :func:`fit_arx` as num, den in z (highest power first), without
    python-control: the model a ``[model] kind = "arx"`` builds from them (cosim.models.ArxSpec)."""
    u = np.asarray(u, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if u.shape != y.shape:
        raise ValueError(f"u has shape {u.shape} but y has {y.shape}: expected the same")
    phi, target = _regressors(u, y, na, nb, nk)
    theta, *_ = np.linalg.lstsq(phi, target, rcond=None)
    return _z_polynomials(theta[:na], theta[na:], nk)


def fit_arx(u, y, na: int, nb: int, nk: int, dt: float):
    """Least-squares ARX: ``y(t) + a_1 y(t-1) + ... = b_1 u(t-nk) + ... + b_nb u(t-nk-nb+1) + e(t)``.

    Returns the discrete transfer function in z with sample time ``dt`` (python-control).
    """
    import control as ct

    return ct.tf(*arx_polynomials(u, y, na, nb, nk), dt)


def fit_output_error(u, y, nb: int, nf: int, nk: int, dt: float):
    """Output-error model ``y = q^-nk B(q^-1)/F(q^-1) u + e``: least squares on the simulation error.

    Started from the ARX(nf, nb, nk) fit; the simulated output uses scipy's lfilter, so a trial of
    thousands of samples costs milliseconds per evaluation.
    """
    from scipy.optimize import least_squares
    from scipy.signal import lfilter

    u = np.asarray(u, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    start = fit_arx(u, y, nf, nb, nk, dt)
    den0 = np.asarray(start.den[0][0], dtype=float)
    num0 = np.asarray(start.num[0][0], dtype=float)
    f0 = den0[1:nf + 1] / den0[0]
    b0 = np.trim_zeros(num0, "f")[:nb] / den0[0]
    b0 = np.concatenate([b0, np.zeros(nb - len(b0))])

    def residual(theta):
        f, b = theta[:nf], theta[nf:]
        return lfilter(np.concatenate([np.zeros(nk), b]), np.concatenate([[1.0], f]), u) - y

    solution = least_squares(residual, np.concatenate([f0, b0]), method="lm")
    return _tf_from_polynomials(solution.x[:nf], solution.x[nf:], nk, dt)


def experiment(plant, excitation, channel: int = 0, base_input=None):
    """Excite input ``channel`` of ``plant`` by ``excitation`` on top of ``base_input``.

    Returns the measured outputs' deviation from the unexcited trial, shape ``(N, n_measured)``.
    """
    excitation = np.asarray(excitation, dtype=float).ravel()
    n = len(excitation)
    base = np.zeros((n, plant.n_inputs)) if base_input is None else np.array(base_input, dtype=float)
    if base.ndim == 1:
        base = np.tile(base, (n, 1))
    excited = base.copy()
    excited[:, channel] += excitation
    return plant.run_trial(excited).measured - plant.run_trial(base).measured


def impulse_response(plant, n_samples: int, amplitude: float = 1.0, channel: int = 0, base_input=None,
                     at: int = 0):
    """Markov parameters g(0..N-1) from input ``channel`` to every measured output, ``(N, n_measured)``.

    The impulse is applied at sample ``at``; use ``at = 1`` for plants whose initial state follows
    their first input (e.g. robot_joints starts at rest at its first reference).  The last ``at``
    Markov parameters are then not measured and are returned as zero.
    """
    impulse = np.zeros(n_samples)
    impulse[at] = amplitude
    dy = experiment(plant, impulse, channel, base_input) / amplitude
    g = np.zeros_like(dy)
    g[: n_samples - at] = dy[at:]
    return g
