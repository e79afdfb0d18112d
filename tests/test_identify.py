"""Identification from the lti FMU: the fits recover models the papers print."""

import numpy as np
import pytest

from cosim.identify import experiment, fit_arx, fit_output_error, impulse_response, prbs
from cosim.plant import open_plant


@pytest.mark.parametrize("bits", [5, 10])
def test_prbs_is_a_maximum_length_sequence(bits):
    x = prbs(bits, periods=3)
    period = 2**bits - 1
    assert len(x) == 3 * period
    assert np.array_equal(x[:period], x[period:2 * period])
    assert np.sum(x[:period] > 0) == 2 ** (bits - 1)           # one more +1 than -1
    # two-valued autocorrelation: N at lag 0, -1 at every other lag
    one = x[:period]
    circular = np.array([one @ np.roll(one, lag) for lag in range(period)])
    assert circular[0] == period and np.all(circular[1:] == -1)


def test_arx_111_recovers_norrlof_example1_from_the_fmu():
    with open_plant("lti") as plant:
        u = prbs(10, 2)
        y = experiment(plant, u)[:, 0]
        model = fit_arx(u, y, 1, 1, 1, plant.step)
        g = impulse_response(plant, 20)[:, 0]
    num, den = model.num[0][0], model.den[0][0]
    assert np.allclose(den, [1.0, -0.9048], atol=1e-12)
    assert np.allclose(num, [0.09516], atol=1e-12) or np.allclose(num, [0.0, 0.09516], atol=1e-12)
    assert g[0] == 0 and np.isclose(g[1], 0.09516, rtol=1e-12)


def test_output_error_fit_recovers_butcher_model_57_through_noise():
    num = [0.002008, 0.0009185, 0.01972, -0.009375]
    den = [1, -3.104, 3.739, -2.058, 0.4364]
    params = {"order": 4, "Ts": 0.0005} | {f"num[{i}]": c for i, c in enumerate([0.0] + num)} \
        | {f"den[{i}]": float(c) for i, c in enumerate(den)}
    with open_plant("lti", parameters=params, step=0.0005) as plant:
        u = prbs(10, 8)
        y = experiment(plant, u)[:, 0]
    y_noisy = y + 1e-4 * np.random.default_rng(0).standard_normal(len(y))
    model = fit_output_error(u, y_noisy, 4, 4, 1, 0.0005)
    assert np.allclose(np.sort_complex(np.roots(model.den[0][0])), np.sort_complex(np.roots(den)), atol=2e-3)
    dc = np.polyval(model.num[0][0], 1) / np.polyval(model.den[0][0], 1)
    assert abs(dc - np.polyval(num, 1) / np.polyval(den, 1)) < 0.01 * abs(dc)
