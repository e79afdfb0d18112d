"""lpmsm: the LPMSM of Butcher, Karimi & Longchamp (sec. 5.2) under its 2-DOF controller.

Checked against: a python-control model built here from the equations of fmus/lpmsm/README.md,
the paper's identification experiment and model (57), and the heuristic ILC run of its recipe.
"""

import json
import subprocess
import sys
from pathlib import Path

import control as ct
import numpy as np
import pytest
from fmpy.validation import validate_fmu
from scipy import signal

from cosim.fmu import build as fmu_build
from cosim.errors import PlantError
from cosim.identify import experiment, fit_arx, fit_output_error, prbs
from cosim.plant import check_plant, open_plant

RECIPES = Path(__file__).resolve().parent.parent / "recipes"

# The defaults of fmus/lpmsm/README.md, written out here rather than read from the FMU.
M, K_f, c_v, tau_i = 2.0, 40.0, 20.0, 1e-4
K_p, K_i, K_d, T_f, Ts = 2400.0, 66000.0, 17.0, 0.00066, 0.0005
f_1, zeta_1, f_2, zeta_2 = 115.0, 0.8, 125.0, 0.4
K_fv, K_fa, K_fj = 0.5, 0.05005, 5e-6
F_max, q = 800.0, 0.24e-9
LINEAR = {"coulomb_on": False, "cogging_on": False, "saturation_on": False, "encoder_resolution": 0.0,
          "K_fc": 0.0}

# Butcher et al. eq. (57), the closed loop identified on the real motor.
NUM_57 = [0.002008, 0.0009185, 0.01972, -0.009375]
DEN_57 = [1, -3.104, 3.739, -2.058, 0.4364]


def filtered_steps(n=8192):
    """Fig. 3-like: +25 mm three times, then -25 mm three times, through a 5 Hz Butterworth."""
    t = np.arange(n) * Ts
    raw = sum(np.where(t >= s, h, 0.0) for s, h in zip([0.1, 0.75, 1.4, 2.05, 2.7, 3.35], [0.025] * 3 + [-0.025] * 3))
    return signal.sosfilt(signal.butter(2, 5.0 / 1000.0, output="sos"), raw)


def busy_input():
    """Rest at 10 mm, a 0.5 mm PRBS (many velocity reversals), then a raw 5 mm step (saturates)."""
    return np.concatenate([np.full(200, 0.01), 0.01 + prbs(10, 2, 5e-4), np.full(300, 0.015)])


def closed_loop_model():
    """Reference r -> (position, motor force) of the linear plant and controller, built from the equations."""
    plant = ct.ss([[0, 1, 0], [0, -c_v / M, K_f / M], [0, 0, -1 / tau_i]], [[0], [0], [1 / tau_i]],
                  [[1, 0, 0], [0, 0, K_f]], [[0], [0]])
    Pd = ct.c2d(plant, Ts, "zoh")
    Pd = ct.ss(Pd.A, Pd.B, Pd.C, Pd.D, Ts, inputs="u", outputs=["y", "F"], name="P")
    w1, w2 = 2 * np.pi * f_1, 2 * np.pi * f_2
    den = np.polymul([1, 2 * zeta_1 * w1, w1**2], [1, 2 * zeta_2 * w2, w2**2])
    model = ct.ss(np.vstack([np.eye(4, k=1)[:3], -den[:0:-1]]), [[0], [0], [0], [den[-1]]], np.eye(4),
                  np.zeros((4, 1)))
    Rd, Rh = ct.c2d(model, Ts, "zoh"), ct.c2d(model, Ts / 2, "zoh")
    kff = np.array([0.0, K_fv, K_fa, K_fj])
    # reference model: r_m now, and the feedforward current on its state half a sample ahead
    R = ct.ss(Rd.A, Rd.B, np.vstack([[1, 0, 0, 0], kff @ Rh.A]), np.vstack([[0], kff @ Rh.B]), Ts,
              inputs="r", outputs=["rm", "uff"], name="R")
    pid = ct.tf([K_p], [1], Ts) + ct.tf([K_i * Ts, 0], [1, -1], Ts) + ct.tf([K_d, -K_d], [T_f + Ts, -T_f], Ts)
    C = ct.ss(pid)
    C = ct.ss(C.A, C.B, C.C, C.D, Ts, inputs="e", outputs="ufb", name="C")
    error = ct.summing_junction(["rm", "-y"], "e", dt=Ts)
    command = ct.summing_junction(["uff", "ufb"], "u", dt=Ts)
    return ct.interconnect([Pd, R, C, error, command], inplist="r", outlist=["y", "F"], dt=Ts)


def natural_frequencies_hz(poles, h=Ts):
    s = np.log(np.asarray(poles, dtype=complex)) / h
    return np.abs(s) / (2 * np.pi)


def monotone_limit_hz(G, f):
    """Lowest frequency in f where |1 - 0.85 e^{6iw} G(e^{iw})| >= 1 (inf if none)."""
    z = np.exp(2j * np.pi * f * Ts)
    bad = np.abs(1 - 0.85 * z**6 * G(z)) >= 1
    return f[np.argmax(bad)] if bad.any() else np.inf


def rel_diff(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


@pytest.mark.parametrize("version", [2, 3])
def test_fmus_validate_and_pass_check_plant(version):
    assert validate_fmu(str(fmu_build.build_fmu("lpmsm", version).path)) == []
    with open_plant("lpmsm", fmi_version=version) as plant:
        assert plant.step == Ts
        assert plant.input_names == ["position_reference"]
        assert plant.measured_names == ["encoder_position"] and plant.controlled_names == ["position"]
        check_plant(plant)


def test_fmi2_and_fmi3_builds_give_identical_outputs():
    u = busy_input()
    trials = []
    for version in (2, 3):
        with open_plant("lpmsm", fmi_version=version, parameters={"x_0": 0.01}) as plant:
            trials.append(plant.run_trial(u))
    for name in trials[0].outputs:
        assert np.array_equal(trials[0].outputs[name], trials[1].outputs[name]), name


@pytest.fixture(scope="module")
def identification():
    """The paper's experiment: 10-bit PRBS repeated 8 times (8184 samples), here 0.5 mm about 10 mm."""
    u = prbs(10, 8, 5e-4)
    assert len(u) == 8184
    with open_plant("lpmsm", parameters={"x_0": 0.01}) as plant:
        y = experiment(plant, u, base_input=np.array([0.01]))[:, 0]
    return u, y


def test_model_57_itself_lies_in_the_target_region():
    """The band 100-130 Hz and the 300 Hz bound come from the paper's own model (57)."""
    G57 = ct.tf(NUM_57, DEN_57, Ts)
    fn = natural_frequencies_hz(G57.poles())
    assert np.all((fn > 100) & (fn < 130)), fn        # 116 Hz and 125 Hz
    assert abs(G57.dcgain() - 1) < 0.02
    assert 420 < monotone_limit_hz(G57, np.arange(1.0, 1000.0)) < 430   # the paper says 424 Hz


@pytest.mark.parametrize("fit", ["arx", "output_error"])
def test_identified_closed_loop_is_like_model_57(identification, fit):
    u, y = identification
    if fit == "arx":
        G = fit_arx(u, y, 4, 4, 1, Ts)
    else:
        G = fit_output_error(u, y, 4, 4, 1, Ts)
    assert abs(G.dcgain() - 1) < 0.02
    fn = natural_frequencies_hz(G.poles())
    assert np.all((fn > 100) & (fn < 130)), fn
    f = np.arange(0.5, 300.0 + 1e-9, 0.5)
    z = np.exp(2j * np.pi * f * Ts)
    assert np.max(np.abs(1 - 0.85 * z**6 * G(z))) < 1
    # the fit explains the data: simulation error below 1 % of the response
    y_fit = ct.forced_response(G, T=np.arange(len(u)) * Ts, U=u).outputs
    assert np.sqrt(np.mean((y - y_fit) ** 2)) < 0.01 * np.sqrt(np.mean(y**2))


def test_encoder_quantization():
    r = filtered_steps(2000)
    with open_plant("lpmsm") as plant:
        quantized = plant.run_trial(r).outputs
    counts = quantized["encoder_position"] / q
    assert np.max(np.abs(counts - np.round(counts))) < 1e-4
    assert np.max(np.abs(quantized["encoder_position"] - quantized["position"])) <= 0.5 * q * (1 + 1e-6)
    moving = np.abs(quantized["position"]) > 1e-6       # at rest at 0 before the first step, 0.1 s
    assert moving.sum() > 1500
    true_counts = quantized["position"][moving] / q
    assert np.mean(np.abs(true_counts - np.round(true_counts)) > 1e-3) > 0.9   # the true position is not
    with open_plant("lpmsm", parameters={"encoder_resolution": 0.0}) as plant:
        exact = plant.run_trial(r).outputs
    assert np.array_equal(exact["encoder_position"], exact["position"])
    counts = exact["encoder_position"][moving] / q
    assert np.mean(np.abs(counts - np.round(counts)) > 1e-3) > 0.9


def test_linear_plant_equals_the_python_control_model():
    model = closed_loop_model()
    assert np.all(np.abs(model.poles()) < 1)
    n = 600
    t = np.arange(n) * Ts
    step = np.full(n, 1e-3)
    rng = np.random.default_rng(5)
    wander = np.cumsum(rng.standard_normal(n)) * 1e-5
    for r in (step, wander):
        expected = ct.forced_response(model, T=t, U=r).outputs
        with open_plant("lpmsm", parameters=LINEAR) as plant:
            out = plant.run_trial(r).outputs
        assert rel_diff(out["position"], expected[0]) < 1e-6
        assert rel_diff(out["motor_force"], expected[1]) < 1e-6
        assert np.array_equal(out["encoder_position"], out["position"])
    # unit DC gain (integral action, R(1) = 1): the 1 mm step has settled after 0.3 s
    with open_plant("lpmsm", parameters=LINEAR) as plant:
        settled = plant.run_trial(step).outputs["position"][-1]
    assert abs(settled - 1e-3) < 1e-9


def test_halving_the_rk4_substep_changes_outputs_below_1e6():
    u = busy_input()
    runs = {}
    for quant in (0.0, q):
        for n_sub in (50, 100):
            with open_plant("lpmsm", parameters={"x_0": 0.01, "n_sub": n_sub, "encoder_resolution": quant}) as plant:
                runs[quant, n_sub] = plant.run_trial(u).outputs
    coarse, fine = runs[0.0, 50], runs[0.0, 100]
    # every nonlinear effect is active: saturation reached, many velocity reversals
    assert np.max(np.abs(fine["motor_force"])) == pytest.approx(F_max, rel=1e-6)
    assert np.sum(np.diff(np.sign(np.diff(fine["position"]))) != 0) > 100
    for name in fine:
        assert rel_diff(coarse[name], fine[name]) < 1e-6, name
    # With quantization on, a one-count flip of the measurement moves the force by ~K_p q; the
    # positions still agree to 1e-6.
    for name in ("encoder_position", "position"):
        assert rel_diff(runs[q, 50][name], runs[q, 100][name]) < 1e-6, name


def test_bad_parameters_are_reported():
    with pytest.raises(PlantError, match="F_max must be > 0"):
        with open_plant("lpmsm", parameters={"F_max": 0.0}) as plant:
            plant.run_trial(np.zeros(10))
    with open_plant("lpmsm", parameters={"F_max": 0.0, "saturation_on": False}) as plant:
        assert plant.run_trial(np.zeros(10)).outputs["position"][-1] == 0.0


def test_heuristic_recipe_converges_monotonically(tmp_path):
    result = subprocess.run([sys.executable, "-m", "cosim", "run", str(RECIPES / "lpmsm_heuristic.toml"),
                             "--output", str(tmp_path), "-q", "--no-rerun"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    metrics = json.loads((tmp_path / "summary.json").read_text())["metrics"]
    e = np.array([row["e_rms"] for row in metrics])
    assert len(e) == 10
    assert np.all(np.diff(e) < 0), e
    assert e[-1] < 0.1 * e[0], e
