"""A system of FMUs as a plant (cosim.fmu.system, master, ssp): the master algorithms against
independent computations (scipy's dlsim of the same difference equations), the ILC signal at a
system input and on a connection, multirate hold, SSP against the inline table, and the loop
running a system recipe."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from cosim.errors import PlantError
from cosim.fmu.ssp import SystemSpec, read_system_file, system_from_table, write_ssp
from cosim.fmu.system import SystemPlant

from system_fmus import integer_output, strictly_proper

HERE = Path(__file__).resolve().parent
# a: first order with direct feedthrough, y = (0.5 + 0.1 q^-1) / (1 - 0.8 q^-1) u;  b: lti's default
# 0.09516 q^-1 / (1 - 0.9048 q^-1) (strictly proper), both at the lti step of 0.1 s
A = {"num[0]": 0.5, "num[1]": 0.1, "den[1]": -0.8}
A_TF = (np.array([0.5, 0.1]), np.array([1.0, -0.8]))
B_TF = (np.array([0.09516]), np.array([1.0, -0.9048]))   # = 0.09516 / (z - 0.9048)
N = 80
U = np.random.default_rng(3).normal(size=N)


def dlsim(tf, u):
    return signal.dlsim((*tf, 1.0), u)[1][:, 0]


def series(master="gauss-seidel", **b):
    return system_from_table({"components": {"a": {"fmu": "lti", "parameters": A}, "b": {"fmu": "lti", **b}},
                              "connections": ["a.y -> b.u"], "inputs": ["a.u"], "outputs": ["b.y"],
                              "master": master}, "[plant.system]", HERE)


def test_gauss_seidel_series_is_the_product_of_the_transfer_functions_and_blockwise_equals_samplewise():
    with SystemPlant(series()) as plant:
        assert plant.input_names == ["a.u"] and plant.measured_names == ["b.y"] and plant.step == 0.1
        whole = plant.run_trial(U)
        plant.blockwise = False
        by_sample = plant.run_trial(U)
    expected = dlsim(B_TF, dlsim(A_TF, U))
    assert np.max(np.abs(whole.measured[:, 0] - expected)) <= 1e-14
    assert np.max(np.abs(whole.outputs["a.y"] - dlsim(A_TF, U))) <= 1e-14
    for name in whole.outputs:   # one native call per component = the master's own sample loop, bit for bit
        assert np.array_equal(whole.outputs[name], by_sample.outputs[name]), name


def test_jacobi_passes_the_value_a_source_had_before_this_samples_input():
    """Jacobi: b.u[n] = a's output at t_n with a's input of sample n - 1 still applied."""
    with SystemPlant(series("jacobi")) as plant:
        trial = plant.run_trial(U)
    ya = dlsim(A_TF, U)
    exchanged = ya.copy()
    exchanged[1:] += 0.5 * (U[:-1] - U[1:])          # a's feedthrough 0.5 u, one sample old
    assert np.max(np.abs(trial.outputs["a.y"] - ya)) <= 1e-14
    assert np.max(np.abs(trial.measured[:, 0] - dlsim(B_TF, exchanged))) <= 1e-14
    with SystemPlant(series("gauss-seidel")) as plant:   # and Gauss–Seidel differs by exactly that
        gs = plant.run_trial(U)
    assert np.max(np.abs(gs.measured[:, 0] - trial.measured[:, 0])) > 1e-3


def closed_loop(plant_fmu, gain=2.0, **extra):
    """P (strictly proper lti) under the feedback u_P = -K y + w, the ILC signal w added onto c.y -> p.u."""
    return system_from_table({
        "components": {"p": {"fmu": str(plant_fmu), "isolate": "never", **extra},
                       "c": {"fmu": "lti", "parameters": {"num[0]": -gain, "num[1]": 0.0, "den[1]": 0.0}}},
        "connections": ["p.y -> c.u", "c.y -> p.u"], "outputs": ["p.y"]}, "[plant.system]", HERE)


def test_a_feedback_loop_through_a_component_without_feedthrough_is_ordered_and_exact(tmp_path):
    fmu = strictly_proper(tmp_path)
    with SystemPlant(closed_loop(fmu), inputs=["c.y"], ilc_enters="connection") as plant:
        assert plant._order is None          # a loop between components: stepped sample by sample
        trial = plant.run_trial(U)
    # y[n+1] = 0.9048 y[n] + 0.09516 (-2 y[n] + w[n])
    expected = dlsim((np.array([0.09516]), np.array([1.0, -(0.9048 - 2 * 0.09516)])), U)
    assert np.max(np.abs(trial.measured[:, 0] - expected)) <= 1e-14
    assert np.max(np.abs(trial.outputs["c.y"] - (-2.0 * expected))) <= 1e-14   # c.y carries -K y, w added after


def test_the_same_loop_without_declared_dependencies_is_an_algebraic_loop():
    # lti's modelDescription declares no dependencies: by FMI, y depends on u, so p.y -> c.u -> c.y -> p.u closes
    with pytest.raises(PlantError) as caught:
        SystemPlant(closed_loop("lti"), inputs=["c.y"], ilc_enters="connection")
    message = str(caught.value)
    assert "\n" not in message
    assert "algebraic loop: " in message
    loop = message.split("algebraic loop: ")[1].split(" (")[0].split(" -> ")
    assert loop[0] == loop[-1] and set(loop) == {"p.y", "c.u", "c.y", "p.u"}, message


def test_a_slower_component_holds_its_input_over_its_step():
    """b steps at 0.2 s (two lti steps of Ts = 0.1 s inside one communication step, input held)."""
    with SystemPlant(series(step=0.2)) as plant:
        assert plant._factor == {"a": 1, "b": 2}
        whole = plant.run_trial(U)
        plant.blockwise = False
        by_sample = plant.run_trial(U)
    ya = dlsim(A_TF, U)
    held = np.repeat(ya[::2], 2)[:N]                  # b reads a at its own instants 0, 2, 4 ...
    yb = dlsim(B_TF, held)
    expected = np.repeat(yb[::2], 2)[:N]              # and its output is held between them
    assert np.max(np.abs(whole.measured[:, 0] - expected)) <= 1e-14
    assert np.array_equal(whole.measured, by_sample.measured)


def test_the_ilc_signal_added_onto_a_connection_equals_it_at_the_destination_input():
    """w added onto a.y -> b.u is the same as b driven by a.y + w (computed independently)."""
    w = np.cos(np.arange(N) * 0.3)
    for end in ("b.u", "a.y"):         # the connection's destination or its source names it
        with SystemPlant(series(), inputs=[end], ilc_enters="connection") as plant:
            trial = plant.run_trial(w)     # no reference given: a.u takes 0, so a.y = 0
        assert np.max(np.abs(trial.measured[:, 0] - dlsim(B_TF, w))) <= 1e-14, end


def test_system_errors_are_one_line_each(tmp_path):
    def error(spec, **kw):
        with pytest.raises(PlantError) as caught:
            SystemPlant(spec, **kw)
        assert "\n" not in str(caught.value)
        return str(caught.value)

    base = {"components": {"a": {"fmu": "lti"}, "b": {"fmu": "lti"}}, "inputs": ["a.u"], "outputs": ["b.y"]}

    def spec(**kw):
        return system_from_table({**base, **kw}, "[plant.system]", HERE)

    assert "no component 'bb' (did you mean 'b'?)" in error(spec(connections=["a.y -> bb.u"]))
    assert "component 'b' has no variable 'uu' (did you mean 'u'?)" in error(spec(connections=["a.y -> b.uu"]))
    assert "expected an input but 'y' of component 'b' has causality output" in error(spec(connections=["a.y -> b.y"]))
    assert ("component 'b' steps at 0.25 s, which is not an integer multiple of the system step 0.1 s"
            in error(system_from_table({**base, "connections": ["a.y -> b.u"],
                                        "components": {"a": {"fmu": "lti"}, "b": {"fmu": "lti", "step": 0.25}}},
                                       "[plant.system]", HERE)))
    two = system_from_table({"components": {"m": {"fmu": "two_mass"}, "n": {"fmu": "two_mass"}},
                             "connections": ["m.motor_torque -> n.r"], "inputs": ["m.r"], "outputs": ["n.arm_angle"]},
                            "[plant.system]", HERE)
    assert "incompatible units: m.motor_torque is in 'N.m' but n.r expects 'rad'" in error(two)
    ints = system_from_table({"components": {"a": {"fmu": str(integer_output(tmp_path)), "isolate": "never"},
                                             "b": {"fmu": "lti"}},
                              "connections": ["a.mode -> b.u"], "inputs": ["a.u"], "outputs": ["b.y"]},
                             "[plant.system]", HERE)
    assert "incompatible types: a.mode is an Integer but b.u is a Real" in error(ints)
    assert "set [plant] ilc_enters = \"connection\"" in error(spec(connections=["a.y -> b.u"]), inputs=["b.u"])


def test_an_ssp_archive_and_the_inline_table_give_identical_trials_and_fmpy_reads_the_archive(tmp_path):
    from fmpy.ssp.ssd import read_ssd

    inline = series()
    archive = write_ssp(tmp_path / "series.ssp", inline, name="series")
    ssd = read_ssd(str(archive))            # FMPy's reader validates against the SSP 1.0 schema
    assert [e.name for e in ssd.system.elements] == ["a", "b"]
    assert [(c.startElement, c.startConnector, c.endElement, c.endConnector) for c in ssd.system.connections] == \
        [(None, "a_u", "a", "u"), ("a", "y", "b", "u"), ("b", "y", None, "b_y")]
    read = read_system_file(str(archive), tmp_path, "[plant] system")
    assert read.inputs == ("a.u",) and read.outputs == ("b.y",) and read.connections == ((("a", "y"), ("b", "u")),)
    assert dict(read.components[0].parameters) == A
    # the same description as a bare .ssd beside its resources folder
    import zipfile

    folder = tmp_path / "unpacked"
    zipfile.ZipFile(archive).extractall(folder)
    (folder / "SystemStructure.ssd").rename(folder / "series.ssd")
    bare = read_system_file("unpacked/series.ssd", tmp_path, "[plant] system")
    assert bare.connections == read.connections and bare.components[1].fmu == str(folder / "resources" / "b.fmu")
    with SystemPlant(inline) as one, SystemPlant(read, step=0.1, isolate="never") as other, \
            SystemPlant(bare, step=0.1, isolate="never") as third:
        x, y, z = one.run_trial(U), other.run_trial(U), third.run_trial(U)
    for name in x.outputs:
        assert np.array_equal(x.outputs[name], y.outputs[name]) and np.array_equal(x.outputs[name], z.outputs[name])


def test_ssp_parameters_keep_their_types(tmp_path):
    spec = series()
    typed = SystemSpec(components=(spec.components[0].__class__(name="a", fmu="lti", parameters={
        **A, "order": 1, "discrete": True}), spec.components[1]), connections=spec.connections, inputs=spec.inputs,
        outputs=spec.outputs)
    read = read_system_file(str(write_ssp(tmp_path / "typed.ssp", typed)), tmp_path, "[plant] system")
    params = read.components[0].parameters
    assert params == {**A, "order": 1, "discrete": True}
    assert type(params["order"]) is int and type(params["discrete"]) is bool and type(params["num[0]"]) is float


RECIPE = """[run]
trials = 3
[plant]
{system}
ilc_input = ["a.u"]
ilc_enters = "input"
isolate = "never"
step = 0.1
[reference]
samples = 40
kind = "point_to_point"
[learner]
kind = "heuristic"
"""

INLINE = """[plant.system]
connections = ["a.y -> b.u"]
outputs = ["b.y"]
[plant.system.components.a]
fmu = "lti"
parameters = { "num[0]" = 0.5, "num[1]" = 0.1, "den[1]" = -0.8 }
[plant.system.components.b]
fmu = "lti"
"""


def test_cosim_run_on_the_ssp_and_on_the_inline_recipe_gives_the_same_trials(tmp_path):
    import pandas as pd

    from cosim.cli import main

    write_ssp(tmp_path / "series.ssp", series())
    (tmp_path / "inline.toml").write_text(RECIPE.format(system="").replace("[plant]\n\n", "[plant]\n")
                                          .replace("[reference]", INLINE + "[reference]"))
    (tmp_path / "ssp.toml").write_text(RECIPE.format(system='system = "series.ssp"'))
    runs = {}
    for name in ("inline", "ssp"):
        # kappa = 1 on a series of DC gain 3 grows its error over these 3 trials: every trial ran, and
        # the run says that its learning is not converging (exit 5)
        assert main(["run", str(tmp_path / f"{name}.toml"), "--output", str(tmp_path / name), "--no-rerun", "-q"]) == 5
        runs[name] = pd.read_parquet(tmp_path / name / "trials")
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        assert summary["plant"]["measured"] == ["b.y"] and summary["trials_done"] == 3
    assert runs["inline"].columns.tolist() == runs["ssp"].columns.tolist()
    for column in runs["inline"].columns:
        assert np.array_equal(runs["inline"][column].to_numpy(), runs["ssp"][column].to_numpy()), column
    trial0 = runs["inline"][runs["inline"].trial == 0]
    assert np.max(np.abs(trial0["y[0]"].to_numpy() - dlsim(B_TF, dlsim(A_TF, trial0["u[0]"].to_numpy())))) <= 1e-14


CONNECTION = """[run]
trials = 3
[plant]
ilc_input = ["b.u"]
ilc_enters = "connection"
[plant.system]
connections = ["a.y -> b.u"]
inputs = ["a.u"]
outputs = ["b.y"]
[plant.system.components.a]
fmu = "lti"
parameters = { "num[0]" = 0.5, "num[1]" = 0.1, "den[1]" = -0.8 }
[plant.system.components.b]
fmu = "lti"
[reference]
samples = 40
kind = "point_to_point"
[learner]
kind = "heuristic"
"""


def test_with_ilc_on_a_connection_the_loop_feeds_r_to_the_system_input_and_u_onto_the_connection(tmp_path):
    """y_k = B (A r + u_k): r enters at a.u, the learner's u_k is added onto a.y -> b.u."""
    import pandas as pd

    from cosim.cli import main

    (tmp_path / "c.toml").write_text(CONNECTION)
    assert main(["run", str(tmp_path / "c.toml"), "--output", str(tmp_path / "run"), "--no-rerun", "-q"]) == 0
    trials = pd.read_parquet(tmp_path / "run" / "trials")
    assert sorted(set(trials.trial)) == [0, 1, 2]
    for k in range(3):
        t = trials[trials.trial == k]
        r, u, y = (t[c].to_numpy() for c in ("r[0]", "u[0]", "y[0]"))
        if k == 0:
            assert np.all(u == 0)                      # trial 0: no ILC signal; the reference alone moves the system
        else:
            assert np.max(np.abs(u)) > 0
        assert np.max(np.abs(y - dlsim(B_TF, dlsim(A_TF, r) + u))) <= 1e-14


@pytest.mark.parametrize("case", ["loop", "loop_multirate", "jacobi", "jacobi_multirate"])
def test_the_native_system_loop_gives_the_python_masters_values_bit_for_bit(case, tmp_path):
    """One C call per trial over both components (cosim.fmu.system_native) = the Python master."""
    if "loop" in case:
        spec = closed_loop(strictly_proper(tmp_path), **({"step": 0.2} if "multirate" in case else {}))
        kw = dict(inputs=["c.y"], ilc_enters="connection")
    else:
        spec, kw = series("jacobi", **({"step": 0.2} if "multirate" in case else {})), {}
    with SystemPlant(spec, **kw) as plant:
        if plant._native() is None:
            pytest.skip("the native library is unavailable (no C compiler)")
        fast = plant.run_trial(U)
        plant.native = False
        slow = plant.run_trial(U)
    assert np.max(np.abs(slow.measured)) > 0.1
    for name in fast.outputs:
        assert np.array_equal(fast.outputs[name], slow.outputs[name]), name


def test_a_failing_component_in_the_native_system_loop_is_named_as_in_the_python_master(tmp_path):
    sys.path.insert(0, str(HERE))
    from faulty import build_faulty

    fmu = build_faulty("error_step", tmp_path)
    spec = system_from_table({"components": {"a": {"fmu": str(fmu), "isolate": "never",
                                                   "parameters": {"fail_trial": 1, "fail_step": 20, "fail_status": 3}},
                                             "b": {"fmu": "lti"}},
                              "connections": ["a.y -> b.u"], "inputs": ["a.u"], "outputs": ["b.y"],
                              "master": "jacobi"}, "[plant.system]", HERE)
    messages = []
    for native in (True, False):
        with SystemPlant(spec) as plant:
            plant.native = native
            plant.run_trial(U[:50])     # trial 0 of this extraction's library: no fault
            with pytest.raises(PlantError) as caught:
                plant.run_trial(U[:50])  # trial 1: doStep 20, from t = 2 s, fails
        messages.append(str(caught.value))
    assert messages[0] == messages[1], messages
    assert messages[0].startswith("error_step.fmu: fmi2DoStep failed with status 3 (error) (in the step from t = 2 s "
                                  "to 2.1 s)"), messages[0]


def test_an_in_trial_policy_drives_the_system_sample_by_sample():
    """feedback.input(n) / observe(n, y) as for one FMU: u[n] = U[n] - 0.3 y[n-1], checked by recursion."""
    class Policy:
        def __init__(self):
            self.last = 0.0

        def input(self, n):
            return np.array([U[n] - 0.3 * self.last])

        def observe(self, n, y):
            self.last = float(y[0])

    with SystemPlant(series()) as plant:
        trial = plant.run_trial(np.zeros(N), feedback=Policy())
    u, ya, yb = np.zeros(N), np.zeros(N), np.zeros(N)
    for n in range(N):
        if n > 0:
            yb[n] = 0.9048 * yb[n - 1] + 0.09516 * ya[n - 1]
        u[n] = U[n] - 0.3 * (yb[n - 1] if n > 0 else 0.0)
        ya[n] = (0.8 * ya[n - 1] + 0.1 * u[n - 1] if n > 0 else 0.0) + 0.5 * u[n]
    assert np.max(np.abs(trial.inputs[:, 0] - u)) <= 1e-14
    assert np.max(np.abs(trial.measured[:, 0] - yb)) <= 1e-14


def test_no_feedthrough_states_what_the_modelDescription_leaves_out(tmp_path):
    """The loop refused above runs once p.y is declared free of feedthrough, as the patched FMU does."""
    with SystemPlant(closed_loop("lti", no_feedthrough=["y"]), inputs=["c.y"], ilc_enters="connection") as stated, \
            SystemPlant(closed_loop(strictly_proper(tmp_path)), inputs=["c.y"], ilc_enters="connection") as declared:
        a, b = stated.run_trial(U), declared.run_trial(U)
    assert np.array_equal(a.measured, b.measured)
    with pytest.raises(PlantError, match=r"no_feedthrough: 'yy' is not one of its Real outputs \(did you mean 'y'\?\)"):
        SystemPlant(closed_loop("lti", no_feedthrough=["yy"]), inputs=["c.y"], ilc_enters="connection")


def test_a_system_runs_provenance_holds_every_components_fmu(tmp_path):
    """A run or sweep folder is reused only when what made it is unchanged: for a system that is every
    component's FMU, bundled ones too (a changed second component must not pass as the same run)."""
    from cosim.folders import sha256_file
    from cosim.fmu import build as fmu_build
    from cosim.loop import run_provenance
    from cosim.recipe import load_recipe
    from cosim.sweep import sweep_provenance, sweep_points

    (tmp_path / "r.toml").write_text(CONNECTION.replace('[plant.system.components.b]\nfmu = "lti"',
                                                        '[plant.system.components.b]\nfmu = "lti"\nfmi_version = 3'))
    recipe = load_recipe(tmp_path / "r.toml")
    expected = {"a": sha256_file(fmu_build.build_fmu("lti", 2).path),
                "b": sha256_file(fmu_build.build_fmu("lti", 3).path)}
    assert expected["a"] != expected["b"]
    from cosim.loop import prepare
    from cosim.sweep import _check_points

    prepared = prepare(recipe)
    prepared.plant.close()
    digests = run_provenance(recipe, prepared)["inputs"]
    assert digests == {"FMU bundled plant 'lti' (FMI 2.0)": expected["a"],
                       "FMU bundled plant 'lti' (FMI 3.0)": expected["b"]}
    points = sweep_points(recipe)
    assert sweep_provenance(recipe, points, _check_points(recipe, points, None, None), None, None)["inputs"] == digests
