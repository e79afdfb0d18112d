"""gantry against closed forms built independently from eqs. (12)-(17) of Ratcliffe et al."""

from pathlib import Path

import control as ct
import numpy as np
import pytest
from fmpy.validation import validate_fmu

from cosim.fmu import build as fmu_build
from cosim.errors import PlantError, RecipeError
from cosim.plant import check_plant, open_plant

H = 0.001  # s, the paper's 1 kHz


def _roots(re, im):
    """Entries (re, im) as roots: im > 0 is the pair re +- j im."""
    out = []
    for r, i in zip(re, im):
        out += [complex(r, i), complex(r, -i)] if i > 0 else [complex(r, 0.0)]
    return np.array(out)


# The paper's zeros and poles and our gains, written out here rather than read from the FMU.
K_Z = 26.45939011799479          # makes the first Markov parameter of Z at 1 kHz 1.019e-5 (eqs. 15-17)
AXES = {
    "x": (9.032734325588838e-06,
          _roots([-500.19, -4.90e5, -10.99, -5.29], [0, 0, 169.93, 106.86]),
          _roots([0, -69.74, -10.69, -12.00], [0, 459.75, 141.62, 79.10])),
    "y": (12.642194734522144,
          _roots([-148.20, -49.24], [0, 526.52]),
          _roots([0, -78.54, -213.42], [0, 533.34, 151.47])),
    "z": (K_Z,
          _roots([-473.51, -199.02], [0, 0]),
          _roots([0, -989.06, -266.22], [0, 0, 157.81])),
}


def velocity_constant(K, zeros, poles):
    """lim s->0 of s G(s) for G = K prod(s - z) / prod(s - p) with one pole at 0."""
    return float(np.real(K * np.prod(-zeros) / np.prod(-poles[poles != 0])))


KV = velocity_constant(*AXES["z"])   # 0.02632 m/(V s)


def zoh_by_partial_fractions(K, zeros, poles, h, u):
    """Exact ZOH response of K prod(s - z)/prod(s - p) (distinct poles) as a sum of first-order modes,
    each held in closed form: x_i+ = e^{p_i h} x_i + (e^{p_i h} - 1)/p_i u, y = sum r_i x_i, with the
    residues r_i = K prod(p_i - z) / prod_{j != i}(p_i - p_j) taken straight from the zeros and poles."""
    r = np.array([K * np.prod(p - zeros) / np.prod(np.delete(p - poles, i)) for i, p in enumerate(poles)])
    a = np.exp(poles * h)
    safe = np.where(poles == 0, 1.0, poles)
    b = np.where(poles == 0, h, np.expm1(poles * h) / safe)
    x = np.zeros(len(poles), complex)
    y = np.empty(len(u))
    for n, un in enumerate(u):
        y[n] = np.real(r @ x)
        x = a * x + b * un
    return y


def positions(trial):
    return np.column_stack([trial.outputs[f"position_{a}"] for a in "xyz"])


@pytest.fixture(scope="module")
def random_input():
    rng = np.random.default_rng(7)
    return rng.standard_normal((2000, 3))


@pytest.fixture(scope="module", params=[2, 3])
def random_trial(request, random_input):
    with open_plant("gantry", fmi_version=request.param) as plant:
        return plant.run_trial(random_input)


@pytest.mark.parametrize("version", [2, 3])
def test_builds_validate_and_pass_check_plant(version):
    assert validate_fmu(str(fmu_build.build_fmu("gantry", version).path)) == []
    with open_plant("gantry", fmi_version=version) as plant:
        assert plant.input_names == ["voltage_x", "voltage_y", "voltage_z"]
        assert plant.measured_names == plant.controlled_names == ["position_x", "position_y", "position_z"]
        assert plant.step == H
        check_plant(plant)


def test_fmi2_and_fmi3_outputs_are_bit_identical(random_input):
    trials = []
    for version in (2, 3):
        with open_plant("gantry", fmi_version=version) as plant:
            trials.append(plant.run_trial(random_input))
    for name in trials[0].outputs:
        assert np.array_equal(trials[0].outputs[name], trials[1].outputs[name]), name


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_each_axis_is_the_zero_order_hold_of_its_transfer_function(random_trial, random_input, axis):
    """With the nonlinear effects off every axis equals the ZOH of G(s) at 1 ms to 1e-9 relative.

    The oracle is not ``control.c2d(tf(num, den), h, 'zoh')``: python-control turns a tf into a
    companion-form state space, which for X (7th order, a zero at -4.9e5 and poles near 460 rad/s,
    polynomial coefficients from 1 to ~1e17) is ill-conditioned; measured, that c2d is off by ~4e-7
    relative for X (~2e-9 for Y, ~1e-10 for Z). So the oracle is the closed-form modal ZOH above,
    checked against a second one, c2d of ``control.zpk`` as a state space, which is well-conditioned.
    """
    i = "xyz".index(axis)
    K, zeros, poles = AXES[axis]
    u = random_input[:, i]
    y = random_trial.outputs[f"position_{axis}"]
    expected = zoh_by_partial_fractions(K, zeros, poles, H, u)
    scale = np.max(np.abs(expected))
    assert np.max(np.abs(y - expected)) <= 1e-9 * scale
    second = ct.forced_response(ct.c2d(ct.ss(ct.zpk(zeros, poles, K)), H, "zoh"), T=random_trial.time, U=u).outputs
    assert np.max(np.abs(y - second)) <= 1e-9 * scale


def test_z_first_markov_parameter_is_that_of_eqs_15_to_17():
    """C B of the printed discrete Z model: 26.136e-4 * 0.0039 = 1.019e-5 m/V."""
    u = np.zeros((20, 3))
    u[0, 2] = 1.0
    with open_plant("gantry") as plant:
        z = plant.run_trial(u).outputs["position_z"]
    assert z[0] == 0.0
    assert z[1] == pytest.approx(26.136e-4 * 0.0039, rel=0.01)
    assert z[1] == pytest.approx(1.019e-5, rel=1e-6)   # our gain was chosen for exactly this


def test_the_three_axes_have_the_velocity_constant_of_z():
    """A 1 V step ends in a ramp of slope lim s G(s), the same on every axis (~0.0263 m/s)."""
    with open_plant("gantry") as plant:
        p = positions(plant.run_trial(np.ones((2001, 3))))
    slopes = (p[-1] - p[-2]) / H
    assert KV == pytest.approx(0.0263222, rel=1e-5)
    np.testing.assert_allclose(slopes, KV, rtol=1e-6)


def test_quantized_positions_are_multiples_of_the_resolution(random_input):
    resolution = {"x": 1e-6, "y": 2e-6, "z": 5e-7}
    params = {f"resolution_{a}": q for a, q in resolution.items()}
    with open_plant("gantry") as plant:
        exact = plant.run_trial(random_input)
    with open_plant("gantry", parameters=params) as plant:
        quantized = plant.run_trial(random_input)
    for a, q in resolution.items():
        counts = quantized.outputs[f"position_{a}"] / q
        assert np.max(np.abs(counts - np.round(counts))) < 1e-6, a
        assert np.max(np.abs(quantized.outputs[f"position_{a}"] - exact.outputs[f"position_{a}"])) <= 0.5 * q * (
            1 + 1e-9), a
        assert len(np.unique(counts.round())) > 50, a          # the axis really moved


FRICTION = {"friction_x": 0.3, "friction_y": 0.3, "friction_z": 0.3}   # V


def test_friction_holds_the_axes_under_a_voltage_below_its_level():
    u = np.full((2001, 3), 0.1)                                        # V, below the 0.3 V friction
    with open_plant("gantry") as plant:
        free = positions(plant.run_trial(u))
    with open_plant("gantry", parameters=FRICTION) as plant:
        held = positions(plant.run_trial(u))
    np.testing.assert_allclose(free[-1], 0.1 * KV * 2.0, rtol=0.05)   # ~5 mm in 2 s without friction
    assert np.all(np.abs(held[-1]) < 0.02 * np.abs(free[-1]))         # < 2 % of that with it


def test_friction_above_its_level_takes_its_voltage_off_the_drive():
    """At speed tanh(v / v_s) = 1: the ramp slope is K_v (u - V_c)."""
    with open_plant("gantry", parameters=FRICTION) as plant:
        p = positions(plant.run_trial(np.full((2001, 3), 1.0)))
    np.testing.assert_allclose((p[-1] - p[-2]) / H, KV * (1.0 - 0.3), rtol=1e-6)


def test_friction_integration_is_converged(random_input):
    """With friction on (RK4 substeps): halving the substep of a fine run changes the outputs by
    < 1e-6 relative, and so does going from the FMU's own choice of substeps to that fine run.
    The input is harsh on purpose: 0.5 V white noise against 0.3 V of friction sticks and slips
    every few samples."""
    u = 0.5 * random_input[:300]
    runs = {}
    for substeps in (None, 1000, 2000):
        params = FRICTION | ({} if substeps is None else {"rk4_substeps": substeps})
        with open_plant("gantry", parameters=params) as plant:
            runs[substeps] = positions(plant.run_trial(u))
    scale = np.max(np.abs(runs[2000]), axis=0)
    assert np.all(np.max(np.abs(runs[1000] - runs[2000]), axis=0) <= 1e-6 * scale)
    assert np.all(np.max(np.abs(runs[None] - runs[2000]), axis=0) <= 1e-6 * scale)
    assert not np.array_equal(runs[1000], runs[2000])                # RK4 really ran at both


def test_an_improper_axis_is_refused_through_the_fmi_status():
    params = {"n_zeros_z": 3, "zeros_re_z[2]": -100.0, "zeros_im_z[2]": 50.0}
    with open_plant("gantry", parameters=params) as plant:
        with pytest.raises(PlantError, match=r"axis z has 4 zeros and 4 poles: .* must be strictly proper"):
            plant.run_trial(np.zeros((5, 3)))


def test_entries_past_the_count_are_refused():
    with open_plant("gantry", parameters={"poles_re_y[4]": -3.0}) as plant:
        with pytest.raises(PlantError, match=r"n_poles_y = 3 but poles_re_y\[4\] = -3.*must be 0"):
            plant.run_trial(np.zeros((5, 3)))


def _recipe_reference(tmp_path, length: str, extra: str = ""):
    from cosim.loop import _reference
    from cosim.recipe import parse_recipe

    text = (f'[plant]\nfmu = "gantry"\nilc_enters = "input"\n[reference]\n{length}\nkind = "pick_and_place"\n'
            f'{extra}\n[learner]\nkind = "heuristic"\n')
    recipe = parse_recipe(text, Path(tmp_path) / "gantry.toml")
    with open_plant("gantry") as plant:
        t, r = _reference(recipe, plant)[:2]
    return t, r


@pytest.mark.parametrize("length", ["duration = 1.999", "samples = 2000"])
def test_pick_and_place_starts_and_ends_at_rest_at_the_origin(tmp_path, length):
    t, r = _recipe_reference(tmp_path, length)
    assert r.shape == (2000, 3) and t[-1] == pytest.approx(1.999)
    v = np.diff(r, axis=0) / H
    for end in (0, -1):
        np.testing.assert_allclose(r[end], 0.0, atol=1e-12)
        np.testing.assert_allclose(v[end], 0.0, atol=1e-9)
    # the motion itself: Z lowers 20 mm twice, Y crosses 50 mm, X moves with the 0.04 m/s conveyor
    assert r[:, 2].min() == pytest.approx(-0.02) and r[:, 1].max() == pytest.approx(0.05)
    sync = (t >= 0.9) & (t < 1.3)
    np.testing.assert_allclose(v[sync[:-1], 0], 0.04, rtol=1e-6)
    a = np.diff(v, axis=0) / H
    assert np.all(np.max(np.abs(np.diff(a, axis=0)), axis=0) < 0.1 * np.max(np.abs(a), axis=0))  # no jumps in a


def test_pick_and_place_must_end_within_the_trial(tmp_path):
    with pytest.raises(RecipeError, match=r"end must be <= the trial's last time 1.5 s but was 1.9 s"):
        _recipe_reference(tmp_path, "duration = 1.5")
