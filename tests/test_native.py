"""The native paths (cosim.fmu.native) against their Python counterparts: same numbers, same errors."""

import subprocess
import sys

import numpy as np
import pytest

from cosim.fmu import build as fmu_build, native
from cosim.errors import BuildError, PlantError
from cosim.learners import norm_optimal
from cosim.models import ZpkSpec
from cosim.plant import open_plant

GANTRY = {  # recipes/gantry_fnoilc.toml's [model]: X (12) and Z (14)
    "x": ZpkSpec(gain=9.032734325588838e-06, zeros=((-500.19, 0.0), (-4.90e5, 0.0), (-10.99, 169.93), (-5.29, 106.86)),
                 poles=((0.0, 0.0), (-69.74, 459.75), (-10.69, 141.62), (-12.00, 79.10))),
    "z": ZpkSpec(gain=26.45939011799479, zeros=((-473.51, 0.0), (-199.02, 0.0)),
                 poles=((0.0, 0.0), (-989.06, 0.0), (-266.22, 157.81))),
}


def _input(plant, n):
    rng = np.random.default_rng(7)
    u = 0.01 * np.cumsum(rng.standard_normal((n, plant.n_inputs)), axis=0) / np.sqrt(n)
    return u + 0.05 * np.sin(2 * np.pi * np.arange(n)[:, None] / n)


def _assert_same_trial(a, b):
    for name in ("time", "inputs", "measured", "controlled"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.outputs.keys() == b.outputs.keys()
    for name in a.outputs:
        assert np.array_equal(a.outputs[name], b.outputs[name]), name


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", fmu_build.bundled_plants())
def test_native_and_python_trials_are_bit_identical(name, version):
    assert native.library() is not None, native._REASON
    with open_plant(name, fmi_version=version) as plant:
        u = _input(plant, 400)
        fast = plant.run_trial(u)
        assert plant._stepper is not None                   # the native path ran
        plant.native = False
        slow = plant.run_trial(u)
        plant.native = True
        again = plant.run_trial(u, t0=0.25)                 # another start time: time = t0 + n h
        plant.native = False
        again_slow = plant.run_trial(u, t0=0.25)
    assert np.isfinite(fast.measured).all()
    _assert_same_trial(fast, slow)
    _assert_same_trial(again, again_slow)
    assert again.time[3] == 0.25 + 3 * plant.step


@pytest.mark.parametrize("version", [2, 3])
def test_an_fmi_error_mid_trial_reads_the_same_through_both_paths(version):
    with open_plant("two_mass", fmi_version=version) as plant:
        u = np.zeros(50)
        u[7] = np.nan
        messages = []
        for use_native in (True, False):
            plant.native = use_native
            with pytest.raises(PlantError) as info:
                plant.run_trial(u)
            messages.append(str(info.value))
        assert messages[0] == messages[1]
        setter = "fmi2SetReal" if version == 2 else "fmi3SetFloat64"
        assert f"{setter} failed with status 3 (error) (at trial time t = 0.007 s)" in messages[0]
        assert "r must be finite but was nan" in messages[0]
        plant.native = True
        u[7] = 0.0
        after = plant.run_trial(u)                           # the next trial starts clean
        plant.native = False
        _assert_same_trial(after, plant.run_trial(u))


def test_without_the_native_library_trials_fall_back_to_python_with_one_notice(monkeypatch):
    with open_plant("two_mass") as plant:
        u = _input(plant, 300)
        reference = plant.run_trial(u)

    def no_compiler():
        raise BuildError("no C compiler found (looked for $CC, cc, gcc, clang)")

    monkeypatch.setattr(native, "_load", no_compiler)
    monkeypatch.setattr(native, "_LIB", native._UNSET)
    monkeypatch.setattr(native, "_WARNED", False)
    with open_plant("two_mass") as plant:
        with pytest.warns(RuntimeWarning, match=r"native stepper is unavailable \(no C compiler found.*Python loop"):
            first = plant.run_trial(u)
        assert plant._stepper is None
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("error")                   # one notice only
            second = plant.run_trial(u)
            m = GANTRY["z"].build(0.001)
            channel = norm_optimal._Channel(m, 200, 1000.0, 0.01, 1.0, 1e-12)   # numpy fallbacks
    _assert_same_trial(first, reference)
    _assert_same_trial(second, reference)
    ref_beta, ref_gamma, ref_lam = _reference_riccati(m, 200, 1000.0, 0.01)
    assert _rel(channel.beta, ref_beta) < 1e-12 and _rel(channel.lam, ref_lam) < 1e-12


# --- F-NOILC's recursions ------------------------------------------------------------------------


def _reference_riccati(model, n, q, r):
    """Ratcliffe et al. (2), (5)-(9) written out sample by sample (the code before issue 8)."""
    A, B, C = model.A, model.B[:, None], model.C[None, :]
    nx = A.shape[0]
    beta, gamma, lam = np.zeros((n, nx, nx)), np.zeros((n, nx)), np.zeros((n, nx))
    K = np.zeros((nx, nx))
    for t in range(n - 1, -1, -1):
        if t < n - 1:
            BK = B.T @ K
            K = A.T @ K @ A + q * C.T @ C - (A.T @ K @ B) @ np.linalg.solve(BK @ B + r, BK @ A)
        alpha = np.linalg.inv(np.eye(nx) + K @ B @ B.T / r)
        beta[t] = alpha @ A.T
        gamma[t] = (alpha @ C.T * q).ravel()
        lam[t] = np.linalg.solve(B.T @ K @ B + r, B.T @ K @ A).ravel()
    return beta, gamma, lam


def _reference_xi(beta, gamma, e):
    xi = np.zeros_like(gamma)
    for t in range(len(e) - 2, -1, -1):
        xi[t] = beta[t] @ xi[t + 1] + gamma[t] * e[t + 1]
    return xi


def _rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


@pytest.mark.parametrize("axis, q", [("x", 100.0), ("z", 1000.0)])
def test_fnoilc_recursions_equal_the_sample_by_sample_reference(axis, q):
    model, n, r = GANTRY[axis].build(0.001), 1500, 0.01
    ref = _reference_riccati(model, n, q, r)
    lib = native.library()
    assert lib is not None
    for beta, gamma, lam in (native.fnoilc_riccati(lib, model.A, model.B, model.C, q, r, n),
                             norm_optimal.riccati_pass(model.A, model.B, model.C, q, r, n)):
        nx = model.A.shape[0]
        assert beta.shape == (n, nx, nx) and (nx == 7 or axis != "x")
        assert _rel(beta, ref[0]) < 1e-12
        assert _rel(gamma, ref[1]) < 1e-12
        assert _rel(lam, ref[2]) < 1e-12
    e = np.random.default_rng(3).standard_normal(n)
    xi_ref = _reference_xi(ref[0], ref[1], e)
    xi_c, xi_np = np.empty_like(xi_ref), np.empty_like(xi_ref)
    native.fnoilc_xi(lib, ref[0], ref[1], e, xi_c)
    norm_optimal.xi_recursion(ref[0], ref[1], e, xi_np)
    assert _rel(xi_c, xi_ref) < 1e-12
    assert _rel(xi_np, xi_ref) < 1e-12
    assert not xi_ref[-1].any() and np.abs(xi_ref[0]).max() > 0
    channel = norm_optimal._Channel(model, n, q, r, 1.0, 1e-12)   # what the learner uses
    channel.predictive(e)
    assert _rel(channel.beta, ref[0]) < 1e-12 and _rel(channel.xi, xi_ref) < 1e-12


@pytest.mark.slow     # a minute of benchmarks: they measure speed, the suite checks behaviour
def test_bench_quick_runs_and_prints_its_ratios():
    result = subprocess.run([sys.executable, "-m", "cosim", "bench", "--quick"], capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr
    out = result.stdout
    assert out.startswith("cosim bench --quick: ") and "cores" in out.splitlines()[0]
    for name in fmu_build.bundled_plants():
        assert any(line.startswith(name) and line.rstrip().endswith("identical") and "x" in line
                   for line in out.splitlines()), name
    assert "native/C" in out
    import re

    assert re.search(r"^\s+2000\s+.*\d+\.\dx$", out, re.M)              # F-NOILC vs lifted NOILC at N = 2000
    # the logging share: whole `cosim run` processes with and without --no-rerun, wall and CPU
    assert re.search(r"^two_mass_heuristic\.toml +\d+\.\d\d +\d+\.\d\d +-?\d+\.\d % +\d+\.\d\d +\d+\.\d\d +-?\d+\.\d %$",
                     out, re.M), out
    assert "Butcher Table 1 sweep" in out
    assert re.search(r"^gantry_fnoilc  N = 2000, 3 channels: native .* ms, python .* ms: +\d+\.\dx", out, re.M)


# --- F-NOILC's in-trial state feedback and observer ------------------------------------------------

RECIPES = __import__("pathlib").Path(__file__).resolve().parent.parent / "recipes"


def _fnoilc_run(version, use_native, monkeypatch):
    """The gantry F-NOILC recipe (10 trials) on FMI ``version``, natively or through the Python policy:
    per trial the loop's signals and the policy's recorded state estimates, and how many native calls."""
    import dataclasses

    from cosim.learners.norm_optimal import FastNormOptimal
    from cosim.loop import open_recipe_plant, run_recipe
    from cosim.recipe import load_recipe

    recipe = load_recipe(RECIPES / "gantry_fnoilc.toml")
    recipe = dataclasses.replace(recipe, plant=dataclasses.replace(recipe.plant, fmi_version=version))
    policies, signals, calls = [], [], []
    in_trial, run_fnoilc = FastNormOptimal.in_trial, native.Stepper.run_fnoilc

    def spy_policy(self, k, u):
        policies.append(in_trial(self, k, u))
        return policies[-1]

    def spy_native(self, *args):
        calls.append(1)
        return run_fnoilc(self, *args)

    monkeypatch.setattr(FastNormOptimal, "in_trial", spy_policy)
    monkeypatch.setattr(native.Stepper, "run_fnoilc", spy_native)
    with open_recipe_plant(recipe) as plant:
        plant.native = use_native
        run_recipe(recipe, store=False, plant=plant,
                   on_trial=lambda k, s: signals.append({n: v.copy() for n, v in s.items()}))
    monkeypatch.undo()
    return signals, [p.x_trial for p in policies], len(calls)


def _close(a, b, tol):
    scale = np.linalg.norm(b)
    return np.linalg.norm(a - b) <= tol * scale if scale else np.array_equal(a, b)


@pytest.mark.parametrize("version", [2, 3])
def test_native_in_trial_fnoilc_equals_the_python_policy_on_the_gantry(version, monkeypatch):
    """Same inputs, outputs, errors and state estimates to 1e-12 relative (not bit for bit: numpy's
    BLAS sums the policy's dot products in another order than the C loop; measured: u, y ~1e-15,
    x_hat ~4e-13 through the nearly deadbeat observer)."""
    assert native.library() is not None, native._REASON
    fast, x_fast, calls = _fnoilc_run(version, True, monkeypatch)
    slow, x_slow, none = _fnoilc_run(version, False, monkeypatch)
    assert (calls, none) == (10, 0) and len(fast) == len(slow) == 10
    for k in range(10):
        for name in ("u", "y", "e", "z"):
            assert _close(fast[k][name], slow[k][name], 1e-12), (k, name)
        for a, b in zip(x_fast[k], x_slow[k]):
            assert _close(a, b, 1e-12), (k, "x_trial")
    assert np.array_equal(fast[0]["u"], slow[0]["u"]) and np.array_equal(fast[0]["y"], slow[0]["y"])
    assert not np.array_equal(fast[3]["u"], fast[2]["u"])                # it learns
    assert fast[-1]["e"].std() < 0.2 * fast[0]["e"].std()


def _gantry_trial_one():
    """The gantry F-NOILC learner after a real trial 0 and its update, and the plant it ran on."""
    from cosim.loop import prepare
    from cosim.recipe import load_recipe

    prepared = prepare(load_recipe(RECIPES / "gantry_fnoilc.toml"))
    plant, learner = prepared.plant, prepared.learner
    u = learner.initial_input()
    trial = plant.run_trial(u, t0=0.0, feedback=learner.in_trial(0, u))
    return plant, learner, learner.update(0, u, prepared.reference - trial.measured, trial)


def test_native_in_trial_policy_adds_the_offset_replays_bit_identically_and_reports_errors_alike():
    from cosim.loop import _Offset

    plant, learner, u = _gantry_trial_one()
    try:
        offset = 0.01 * np.sin(np.linspace(0, 5, len(u)))[:, None] * np.arange(1, 4)
        runs = {}
        for use_native in (True, False):
            plant.native = use_native
            policy = learner.in_trial(1, u)
            runs[use_native] = (plant.run_trial(offset + u, t0=0.0, feedback=_Offset(policy, offset)), policy)
        (a, pa), (b, pb) = runs[True], runs[False]
        assert _close(a.inputs, b.inputs, 1e-12) and _close(a.measured, b.measured, 1e-12)
        assert np.array_equal(a.inputs, offset + pa.u) and np.array_equal(b.inputs, offset + pb.u)
        assert not np.allclose(a.inputs, offset + u)                     # the policy did act
        again = learner.in_trial(1, u)                                    # what --resume does
        again.replay(a.measured)
        assert np.array_equal(again.u, pa.u)
        assert all(np.array_equal(x, y) for x, y in zip(again.x_trial, pa.x_trial))
        assert all(np.array_equal(x, y) for x, y in zip(again.x_hat, pa.x_hat))
        bad = u.copy()
        bad[7, 1] = np.nan
        messages = []
        for use_native in (True, False):
            plant.native = use_native
            with pytest.raises(PlantError) as info:
                plant.run_trial(bad, t0=0.0, feedback=learner.in_trial(1, bad))
            messages.append(str(info.value))
        assert messages[0] == messages[1] and "(at trial time t = 0.007 s)" in messages[0]
    finally:
        plant.close()


def test_without_the_native_library_the_policy_runs_sample_by_sample(monkeypatch):
    plant, learner, u = _gantry_trial_one()
    try:
        reference = plant.run_trial(u, t0=0.0, feedback=learner.in_trial(1, u))
        monkeypatch.setattr(native, "library", lambda: None)
        policy = learner.in_trial(1, u)
        assert policy.native_plan() is None
        slow = plant.run_trial(u, t0=0.0, feedback=policy)
        assert _close(slow.inputs, reference.inputs, 1e-12) and not np.array_equal(slow.inputs, u)
    finally:
        plant.close()


@pytest.mark.parametrize("version", [2, 3])
def test_a_trial_longer_than_a_chunk_is_bit_identical_to_one_call_and_to_python(version, monkeypatch):
    """A native trial runs in chunks of native.CHUNK samples (so signals are handled in between); the
    FMU keeps its state across calls and sample n depends only on n, so any chunking gives the same
    bits as one call and as the Python loop."""
    with open_plant("two_mass", fmi_version=version) as plant:
        n = 2 * native.CHUNK + 123                               # three chunks, the last one short
        u = _input(plant, n)
        chunked = plant.run_trial(u)
        monkeypatch.setattr(native, "CHUNK", n)                  # the whole trial in one call
        whole = plant.run_trial(u)
        monkeypatch.setattr(native, "CHUNK", 7)                  # chunk edges everywhere
        odd = plant.run_trial(u)
        plant.native = False
        slow = plant.run_trial(u)
    _assert_same_trial(chunked, whole)
    _assert_same_trial(odd, whole)
    _assert_same_trial(slow, whole)


def test_the_in_trial_policy_in_chunks_is_bit_identical_to_one_call(monkeypatch):
    """F-NOILC's native in-trial loop keeps its estimate in the plan's arrays between chunks."""
    monkeypatch.setattr(native, "CHUNK", 7)
    odd, x_odd, calls = _fnoilc_run(2, True, monkeypatch)      # undoes the patch when done
    whole, x_whole, _ = _fnoilc_run(2, True, monkeypatch)
    assert calls > 0
    for a, b in zip(odd, whole):
        for name in b:
            assert np.array_equal(a[name], b[name]), name
    for per_trial_odd, per_trial_whole in zip(x_odd, x_whole):       # per trial, per channel
        for a, b in zip(per_trial_odd, per_trial_whole):
            assert np.array_equal(a, b)
