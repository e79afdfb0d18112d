"""cosim.iir (the run's NumPy Butterworth design and section filter) against scipy.signal, its oracle.

The designs follow the same arithmetic as SciPy's, so the coefficients are compared for equality.
The filter runs the same recursion in blocks; its outputs are compared with an extended-precision
run of the recursion (NumPy's longdouble) next to SciPy's own: for well-conditioned designs both
are within a few times SciPy's own rounding error on the same input, and on the worst designs a
recipe can ask for within 50 times it (both measured below)."""

import subprocess
import sys

import numpy as np
import pytest
from scipy import signal

from cosim import iir
from cosim.filters import zero_phase_lowpass

ORDERS = range(1, 21)
CUTOFFS = (0.001, 0.01, 0.04, 0.2, 0.5, 0.77, 0.99)


@pytest.mark.parametrize("btype", ["low", "high"])
def test_butterworth_sections_equal_scipys(btype):
    for order in ORDERS:
        for cutoff in CUTOFFS:
            ours, theirs = iir.butter_sos(order, cutoff, btype), signal.butter(order, cutoff, btype=btype, output="sos")
            assert ours.shape == theirs.shape
            np.testing.assert_array_equal(ours, theirs, err_msg=f"order {order}, cutoff {cutoff}")


def test_steady_state_and_gain_equal_scipys_to_rounding():
    for order in (1, 2, 3, 5, 8):
        for cutoff in (0.01, 0.2, 0.7):
            sos = signal.butter(order, cutoff, output="sos")
            np.testing.assert_allclose(iir.sosfilt_zi(sos), signal.sosfilt_zi(sos), rtol=1e-12, atol=1e-15)
            for w in (0.0, 0.3, np.pi):
                expected = float(np.abs(signal.sosfreqz(sos, worN=[w])[1][0]))
                assert iir.sos_gain(sos, w) == pytest.approx(expected, rel=1e-12, abs=1e-15)


def _longdouble_sosfilt(sos, x, zi=None):
    """Transposed direct form II sample by sample in extended precision: the reference result."""
    y = np.asarray(x, dtype=np.longdouble)
    for s, (b0, b1, b2, _, a1, a2) in enumerate(np.asarray(sos, dtype=np.longdouble)):
        z0, z1 = (np.longdouble(v) for v in (zi[s] if zi is not None else (0.0, 0.0)))
        out = np.empty_like(y)
        for n, v in enumerate(y):
            out[n] = b0 * v + z0
            z0, z1 = b1 * v - a1 * out[n] + z1, b2 * v - a2 * out[n]
        y = out
    return y


@pytest.mark.parametrize("order,cutoff,n", [(2, 0.04, 2001), (4, 0.01, 1000), (5, 0.3, 333), (1, 0.5, 64), (3, 0.2, 1)])
def test_filter_matches_the_recursion_to_rounding(order, cutoff, n):
    rng = np.random.default_rng(order)
    sos = signal.butter(order, cutoff, output="sos")
    x = rng.standard_normal(n)
    zi = signal.sosfilt_zi(sos) * 0.7
    exact = _longdouble_sosfilt(sos, x, zi)
    scale = float(np.max(np.abs(exact)))
    ours = iir.sosfilt(sos, x, zi=zi)
    theirs, _ = signal.sosfilt(sos, x, zi=zi)
    ours_error, theirs_error = (float(np.max(np.abs(v - exact))) for v in (ours, theirs))
    # rounding in a recursion grows with how long the section remembers (poles near z = 1): the
    # bound is SciPy's own error on the same input, or a few ulps of the output where that is smaller
    assert ours_error <= 4 * theirs_error + 16 * np.finfo(float).eps * scale, (ours_error, theirs_error)


def test_ill_conditioned_designs_stay_within_fifty_times_scipys_error():
    rng = np.random.default_rng(7)
    for order, cutoff in ((8, 0.005), (12, 0.001), (16, 0.001)):
        sos = signal.butter(order, cutoff, output="sos")
        x = rng.standard_normal(3000)
        exact = _longdouble_sosfilt(sos, x)
        scale = float(np.max(np.abs(exact)))
        ours = float(np.max(np.abs(iir.sosfilt(sos, x) - exact))) / scale
        theirs = float(np.max(np.abs(signal.sosfilt(sos, x) - exact))) / scale
        assert ours <= 50 * max(theirs, np.finfo(float).eps), (order, cutoff, ours, theirs)


def test_channels_filter_independently_and_state_per_channel():
    sos = signal.butter(3, 0.1, output="sos")
    x = np.random.default_rng(3).standard_normal((500, 3))
    zi = signal.sosfilt_zi(sos)[:, :, None] * x[0]
    ours = iir.sosfilt(sos, x, zi=zi)
    for c in range(3):
        np.testing.assert_allclose(ours[:, c], signal.sosfilt(sos, x[:, c], zi=zi[:, :, c])[0], rtol=0, atol=1e-13)


def test_steady_edges_forward_backward_equal_scipys_passes():
    x = np.cumsum(np.random.default_rng(4).standard_normal((2001, 2)), axis=0)
    sos = signal.butter(2, 0.04, output="sos")
    zi = signal.sosfilt_zi(sos)[:, :, None]
    forward, _ = signal.sosfilt(sos, x, axis=0, zi=zi * x[0])
    backward, _ = signal.sosfilt(sos, forward[::-1], axis=0, zi=zi * forward[-1])
    expected = backward[::-1]
    np.testing.assert_allclose(zero_phase_lowpass(x, 2, 0.04), expected, rtol=0,
                               atol=64 * np.finfo(float).eps * float(np.max(np.abs(expected))))


def test_a_run_of_two_mass_heuristic_imports_neither_scipy_signal_nor_pandas(tmp_path):
    """The start-up budget: a run whose recipe needs no SciPy signal tools never imports them."""
    probe = ("import runpy, sys\n"
             f"sys.argv = ['cosim', 'run', 'recipes/two_mass_heuristic.toml', '--no-rerun', '-q', '--output', "
             f"{str(tmp_path / 'out')!r}]\n"
             "try:\n    runpy.run_module('cosim', run_name='__main__')\nexcept SystemExit as e:\n    code = e.code\n"
             "print(sorted(m for m in ('scipy.signal', 'pandas', 'control', 'scipy.sparse', 'dask') if m in sys.modules))\n")
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    out = subprocess.run([sys.executable, "-c", probe], cwd=root, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"


@pytest.mark.parametrize("edges", ["even", "odd"])
def test_reflection_padded_passes_equal_scipys_sosfiltfilt(edges):
    x = np.cumsum(np.random.default_rng(5).standard_normal((151, 2)), axis=0)
    for order, cutoff in ((1, 0.3), (2, 0.04), (3, 0.06), (5, 0.2)):
        expected = signal.sosfiltfilt(signal.butter(order, cutoff, output="sos"), x, axis=0, padtype=edges)
        np.testing.assert_allclose(zero_phase_lowpass(x, order, cutoff, edges), expected, rtol=0,
                                   atol=64 * np.finfo(float).eps * float(np.max(np.abs(expected))))


def test_tf_models_and_their_polynomials_equal_python_controls():
    """cosim.models realizes a [model] tf without python-control (1.2 s to import): the same
    controllable canonical form and zero-order hold, bit for bit, and the inverse's polynomials."""
    import control as ct

    from cosim.filters import _polynomials
    from cosim.models import SisoModel, TfSpec

    rng = np.random.default_rng(11)
    for _ in range(60):
        k = int(rng.integers(1, 6))
        den = np.concatenate([[rng.uniform(0.5, 2.0)], rng.standard_normal(k - 1)])
        num = rng.standard_normal(int(rng.integers(1, k + 1)))
        for domain in ("z", "s"):
            ours = TfSpec(num=tuple(num), den=tuple(den), domain=domain)._build(0.01)
            theirs = SisoModel.from_control(ct.tf(list(num), list(den), 0.01 if domain == "z" else 0), 0.01)
            for a, b in ((ours.A, theirs.A), (ours.B, theirs.B), (ours.C, theirs.C), (ours.D, theirs.D)):
                np.testing.assert_array_equal(a, b)
            tf = theirs.transfer_function()
            expected_num = np.atleast_1d(np.squeeze(tf.num[0][0])).astype(float)
            while len(expected_num) > 1 and abs(expected_num[0]) <= 1e-12 * np.max(np.abs(expected_num)):
                expected_num = expected_num[1:]       # rounding residue of the vanished leading terms
            got_num, got_den = _polynomials(ours)
            np.testing.assert_allclose(got_den, np.atleast_1d(np.squeeze(tf.den[0][0])), rtol=1e-13, atol=1e-15)
            np.testing.assert_allclose(got_num, expected_num, rtol=1e-12, atol=1e-15 * float(np.max(np.abs(got_num))))
