"""Q and L operators: zero-phase edges, the non-causal shift, and the error floor a bad edge causes."""

import numpy as np
import pytest
from scipy import signal

from cosim.filters import butterworth_sos, shift_ahead, zero_phase_lowpass
from cosim.plant import open_plant
from cosim.references import PointToPoint


def test_smooth_signal_at_rest_is_unchanged_near_both_ends():
    t = np.linspace(0.0, 2.0, 2001)
    x = PointToPoint(positions=(0.0, 1.0, -0.5, 0.0), move_time=0.4, dwell=0.2, start=0.2)(t, None)
    y = zero_phase_lowpass(x, order=2, cutoff=0.2)
    edge = 200
    scale = np.max(np.abs(x))
    assert np.max(np.abs(y - x)[:edge]) < 1e-3 * scale
    assert np.max(np.abs(y - x)[-edge:]) < 1e-3 * scale


def test_zero_phase_magnitude_is_qbar_squared_and_phase_is_zero():
    """A sinusoid in the middle of a long trial comes out scaled by |Qbar|^2 and not delayed."""
    n, f = 4000, 0.05                       # f as a fraction of the sampling rate
    x = np.sin(2 * np.pi * f * np.arange(n))
    y = zero_phase_lowpass(x, order=2, cutoff=0.2)
    _, h = signal.sosfreqz(butterworth_sos(2, 0.2), worN=[2 * np.pi * f])
    mid = slice(1000, 3000)
    assert np.max(np.abs(y[mid] - abs(h[0]) ** 2 * x[mid])) < 1e-9


def test_shift_ahead_is_q_to_the_delta_with_a_zero_tail():
    e = np.arange(6.0)[:, None]
    assert shift_ahead(e, 2)[:, 0].tolist() == [2, 3, 4, 5, 0, 0]
    assert shift_ahead(e, 0)[:, 0].tolist() == e[:, 0].tolist()
    with pytest.raises(ValueError):
        shift_ahead(e, -1)


def _ilc_floor(Q, ref, trials=40):
    with open_plant("lti") as plant:        # Norrlöf's Example 1
        t = plant.time_vector(300)
        r = ref(t, None)[:, None]
        u = np.zeros_like(r)
        for _ in range(trials):
            e = r - plant.run_trial(u).measured
            u = Q(u + shift_ahead(e, 1))
    return float(np.sqrt(np.mean(e**2)))


def test_edge_handling_keeps_the_converged_error_floor_down():
    """Measured on the lti FMU: Example 1, L = q, Q = zero-phase 2nd-order Butterworth at 0.2.

    A reference that ends at 1 (not at 0) exposes the edges; scipy's default odd-reflection padding
    leaves a floor hundreds of times higher than rest-at-the-edges initial conditions."""
    ends_high = PointToPoint(positions=(0.0, 1.0), move_time=10.0, dwell=0.0, start=2.0)
    sos = butterworth_sos(2, 0.2)
    ours = _ilc_floor(lambda x: zero_phase_lowpass(x, 2, 0.2), ends_high)
    odd_padding = _ilc_floor(lambda x: signal.sosfiltfilt(sos, x, axis=0), ends_high)
    assert ours < 1e-4
    assert odd_padding > 100 * ours
