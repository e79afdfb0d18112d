"""lti configured as the papers' examples, against closed forms and python-control."""

import control as ct
import numpy as np
import pytest

from cosim.errors import PlantError
from cosim.plant import open_plant


def lti_parameters(num, den, discrete, Ts=None):
    order = len(den) - 1
    num = [0.0] * (len(den) - len(num)) + list(num)
    params = {"discrete": discrete, "order": order}
    params |= {f"num[{i}]": float(c) for i, c in enumerate(num)}
    params |= {f"den[{i}]": float(c) for i, c in enumerate(den)}
    if Ts is not None:
        params["Ts"] = Ts
    return params


@pytest.mark.parametrize("version", [2, 3])
def test_norrlof_example1_impulse_response(version):
    """T_u = 0.09516 q^-1 / (1 - 0.9048 q^-1): g(0) = 0, g(t) = 0.09516 * 0.9048^(t-1)."""
    params = lti_parameters([0.09516], [1.0, -0.9048], True, Ts=1.0)
    with open_plant("lti", fmi_version=version, parameters=params, step=1.0) as plant:
        u = np.zeros(60)
        u[0] = 1.0
        y = plant.run_trial(u).measured[:, 0]
    t = np.arange(60)
    expected = np.where(t >= 1, 0.09516 * 0.9048 ** (t - 1.0), 0.0)
    assert y[0] == 0.0
    assert np.max(np.abs(y - expected)) <= 1e-12


@pytest.mark.parametrize("version", [2, 3])
def test_butcher_continuous_plant_matches_c2d_zoh(version):
    """G(s) = 20/((s+1)(s+20)) at h = 0.1 s equals control.c2d(G, 0.1, 'zoh') to 1e-9."""
    h = 0.1
    G = ct.tf([20.0], [1.0, 21.0, 20.0])
    Gd = ct.c2d(G, h, "zoh")
    rng = np.random.default_rng(1)
    u = rng.standard_normal(301)
    with open_plant("lti", fmi_version=version, parameters=lti_parameters([20.0], [1, 21, 20], False),
                    step=h) as plant:
        trial = plant.run_trial(u)
    expected = ct.forced_response(Gd, T=trial.time, U=u).outputs
    assert np.max(np.abs(trial.measured[:, 0] - expected)) <= 1e-9 * np.max(np.abs(expected))


def test_butcher_identified_lpmsm_model_57():
    num = [0.002008, 0.0009185, 0.01972, -0.009375]
    den = [1, -3.104, 3.739, -2.058, 0.4364]
    h = 0.0005
    rng = np.random.default_rng(2)
    u = rng.standard_normal(2000)
    with open_plant("lti", parameters=lti_parameters(num, den, True, Ts=h), step=h) as plant:
        trial = plant.run_trial(u)
    expected = ct.forced_response(ct.tf(num, den, h), T=trial.time, U=u).outputs
    assert np.max(np.abs(trial.measured[:, 0] - expected)) <= 1e-9 * np.max(np.abs(expected))


def _zoh_by_partial_fractions(num, den, h, u):
    """Exact ZOH response of num/den (distinct poles) as a sum of first-order modes, each held in
    closed form: x_i+ = e^{p_i h} x_i + (e^{p_i h} - 1)/p_i u,  y = D u + sum r_i x_i."""
    from scipy.signal import residue

    r, p, k = residue(num, den)
    D = k[0] if len(k) else 0.0
    a = np.exp(p * h)
    b = (a - 1) / p
    x = np.zeros_like(p)
    y = np.empty(len(u))
    for n, un in enumerate(u):
        y[n] = D * un + np.real(r @ x)
        x = a * x + b * un
    return y


@pytest.mark.parametrize("discrete", [True, False])
def test_tenth_order_plant_with_feedthrough(discrete):
    """Order 10 with a direct term: the realization is exact, not just for low orders.

    For the continuous case python-control's c2d of a 10th-order tf is itself off by ~1e-6
    (ill-conditioned companion form), so the oracle is the closed-form modal ZOH."""
    rng = np.random.default_rng(5)
    if discrete:
        poles = 0.9 * np.exp(1j * np.linspace(0.2, 2.8, 5))
    else:
        poles = -np.linspace(0.5, 3, 5) + 1j * np.linspace(1, 6, 5)
    den = np.real(np.poly(np.concatenate([poles, poles.conj()])))
    num = rng.standard_normal(11)
    h = 0.05
    u = rng.standard_normal(400)
    with open_plant("lti", parameters=lti_parameters(num, den, discrete, Ts=h), step=h) as plant:
        y = plant.run_trial(u).measured[:, 0]
    if discrete:
        expected = ct.forced_response(ct.tf(num, den, h), T=np.arange(400) * h, U=u).outputs
    else:
        expected = _zoh_by_partial_fractions(num, den, h, u)
    assert np.max(np.abs(y - expected)) <= 1e-9 * np.max(np.abs(expected))


def test_coefficients_past_the_order_are_refused_through_the_fmi_status():
    params = lti_parameters([1.0], [1.0, -0.5], True) | {"num[4]": 0.3}
    with open_plant("lti", parameters=params) as plant:
        with pytest.raises(PlantError, match=r"num\[4\] = 0.3.*coefficients past the order must be 0"):
            plant.run_trial(np.zeros(5))


def test_discrete_plant_refuses_a_step_that_is_not_a_multiple_of_Ts():
    with open_plant("lti", step=0.15) as plant:
        with pytest.raises(PlantError, match=r"0.15 s is not a whole multiple of the sample time Ts = 0.1 s"):
            plant.run_trial(np.zeros(5))
