"""Integer and Boolean connections, SSP transformations and unit conversions between components.

The components are two instances of the test-only plant ``tests/typed_fmus/typed``
(tests/system_fmus.typed_fmu): ``cnt`` counts, ``count = stride k`` (Integer), ``odd`` (Boolean) and
``level = 100 count`` (Real) after k steps, none depending on an input; ``gain`` adds what it is
sent, ``y = g x + (on ? n : 0) + u`` from an Integer ``n``, a Boolean ``on`` and Reals ``x`` and
``u`` (g = 2).  Connected ``cnt.count -> gain.n``, ``cnt.odd -> gain.on``, ``cnt.level -> gain.x``,
every sample k of ``gain.y`` is the hand computation below, for FMI 2.0 and 3.0 (where Integer is
Int32) and across them, both masters; an .ssp adds a unit conversion (its connector says ``level``
is in mm, ``x`` is in m), a LinearTransformation and the two mapping transformations, each applied
as SSP 1.0 orders them.
"""

import dataclasses
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.errors import CosimError, PlantError, RecipeError
from cosim.fmu.ssp import Transformation, UnitDefinition, read_system_file, system_from_table, write_ssp
from cosim.fmu.system import SystemPlant

from hostile import assert_refused, cli, write_recipe
from system_fmus import typed_fmu

G, STRIDE, N = 2.0, 3, 9
U = np.linspace(0.0, 1.0, N)
K = STRIDE * np.arange(N)                    # counter's count at sample k
METRE = (0, 1, 0, 0, 0, 0, 0, 0)


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    folder = tmp_path_factory.mktemp("typed")
    return {v: (typed_fmu(folder, v),) * 2 for v in (2, 3)}


def table(counter, gain, connections=("cnt.count -> gain.n", "cnt.odd -> gain.on", "cnt.level -> gain.x"), **extra):
    return system_from_table({"components": {"cnt": {"fmu": str(counter), "parameters": {"stride": STRIDE}},
                                             "gain": {"fmu": str(gain)}},
                              "connections": list(connections), "inputs": ["gain.u"], "outputs": ["gain.y"],
                              **extra}, "[plant.system]", Path("."))


@pytest.mark.parametrize("version", [2, 3])
def test_integer_and_boolean_connections_equal_the_hand_computation(fmus, version):
    counter, gain = fmus[version]
    want = G * (100.0 * K) + np.where(K % 2 == 1, K, 0) + U
    for master in ("gauss-seidel", "jacobi"):
        with SystemPlant(table(counter, gain, master=master), isolate="never") as plant:
            with pytest.warns(UserWarning, match="stepped sample by sample by the Python master: connection "
                              "cnt.count -> gain.n carries an Int"):   # the run says why, once
                assert plant._native() is None
            trial = plant.run_trial(U)
            assert np.array_equal(trial.measured[:, 0], want), master
            assert np.array_equal(trial.outputs["cnt.count"], K)          # the integers are recorded too
            assert np.array_equal(trial.outputs["cnt.odd"], (K % 2).astype(float))
    # an FMI 2.0 Integer into an FMI 3.0 Int32, and the Boolean across versions
    with SystemPlant(table(fmus[2][0], fmus[3][1]), isolate="never") as plant:
        assert np.array_equal(plant.run_trial(U).measured[:, 0], want)


def test_an_ssp_unit_conversion_linear_and_mapping_transformations_equal_the_hand_computation(fmus, tmp_path):
    counter, gain = fmus[2]
    level, count, odd = (("cnt", "level"), ("gain", "x")), (("cnt", "count"), ("gain", "n")), \
        (("cnt", "odd"), ("gain", "on"))
    spec = dataclasses.replace(
        table(counter, gain),
        transformations={level: Transformation("linear", factor=2.5, offset=0.25),
                         count: Transformation("integer", mapping=((3, 40), (6, -6))),
                         odd: Transformation("boolean", mapping=((True, False), (False, True)))},
        unit_definitions={"mm": UnitDefinition("mm", METRE, 0.001), "m": UnitDefinition("m", METRE)},
        connector_units={("cnt", "level"): "mm"})
    from fmpy.ssp.ssd import read_ssd

    archive = write_ssp(tmp_path / "s.ssp", spec)
    read_ssd(str(archive))      # FMPy's reader validates it against the SSP 1.0 schema: typed connectors, units
    back = read_system_file(str(archive), tmp_path, "[plant] system")
    assert back.transformations == spec.transformations and back.connector_units == spec.connector_units
    x = 2.5 * (100.0 * K * 0.001) + 0.25     # mm -> m, then target = factor * source + offset
    n = np.array([{3: 40, 6: -6}.get(k, k) for k in K])
    want = G * x + np.where(K % 2 == 0, n, 0) + U    # `on` is `odd` inverted
    with SystemPlant(back, isolate="never") as plant:
        assert np.array_equal(plant.run_trial(U).measured[:, 0], want)
    # suppressUnitConversion: the linear transformation alone
    with SystemPlant(dataclasses.replace(back, suppress_units=frozenset({level})), isolate="never") as plant:
        assert np.array_equal(plant.run_trial(U).measured[:, 0], G * (2.5 * 100.0 * K + 0.25) + np.where(
            K % 2 == 0, n, 0) + U)
    # a Real-only system: Gauss-Seidel converts whole trials at once, Jacobi sample by sample
    real_only = dataclasses.replace(back, connections=(level,), transformations={level: back.transformations[level]})
    for master in ("gauss-seidel", "jacobi"):
        with SystemPlant(dataclasses.replace(real_only, master=master), isolate="never") as plant:
            assert np.array_equal(plant.run_trial(U).measured[:, 0], G * x + U), master
    # isolated, both components in one child: the conversion is still applied (by this process's master)
    with SystemPlant(real_only, isolate="always") as plant:
        assert np.array_equal(plant.run_trial(U).measured[:, 0], G * x + U)
    # without a conversion a Real connection passes its value unchanged, and the C loop may step it
    with SystemPlant(table(counter, gain, connections=["cnt.level -> gain.x"]), isolate="never") as plant:
        assert np.array_equal(plant.run_trial(U).measured[:, 0], G * 100.0 * K + U)
        assert plant._native() is not None


def refusal(fmus, tmp_path, case):
    counter, gain = fmus[2]
    base = table(counter, gain)
    count = (("cnt", "count"), ("gain", "n"))
    level = (("cnt", "level"), ("gain", "x"))
    if case == "integer to real":
        return SystemPlant(table(counter, gain, ["cnt.count -> gain.x"]), isolate="never")
    if case == "real to integer":
        return SystemPlant(table(counter, gain, ["cnt.level -> gain.n"]), isolate="never")
    if case == "ILC onto an integer":
        return SystemPlant(base, inputs=["gain.n"], ilc_enters="connection", isolate="never")
    if case == "isolated":
        return SystemPlant(base, isolate="always")
    if case == "linear on an integer":
        return SystemPlant(dataclasses.replace(base, transformations={count: Transformation("linear", 2.0)}),
                           isolate="never")
    if case == "incompatible units":
        units = {"s": UnitDefinition("s", (0, 0, 1, 0, 0, 0, 0, 0)), "m": UnitDefinition("m", METRE)}
        return SystemPlant(dataclasses.replace(base, unit_definitions=units,
                                               connector_units={("cnt", "level"): "s"}, converts_units=True),
                           isolate="never")
    if case == "undefined unit":
        return SystemPlant(dataclasses.replace(base, connector_units={("cnt", "level"): "furlong"},
                                               converts_units=True), isolate="never")
    path = write_ssp(tmp_path / "bad.ssp", dataclasses.replace(base, transformations={level: Transformation("linear")}))
    with zipfile.ZipFile(path) as z:
        text = z.read("SystemStructure.ssd").decode()
    bad = tmp_path / "bad2.ssp"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(bad, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "SystemStructure.ssd":
                data = text.replace('factor="1.0"', 'factor="twice"').encode()
            dst.writestr(info, data)
    return read_system_file(str(bad), tmp_path, "[plant] system")


REFUSED = {
    "integer to real": "connection cnt.count -> gain.x: incompatible types: cnt.count is an Integer but gain.x is a "
                       "Real; SSP 1.0 defines no conversion",
    "real to integer": "connection cnt.level -> gain.n: incompatible types: cnt.level is a Real but gain.n is an "
                       "Integer",
    "ILC onto an integer": "ilc_input 'gain.n': the connection it names carries an Integer; an ILC input must take "
                           "real values",
    "isolated": "connection cnt.count -> gain.n: component 'cnt' runs in a child process of its own, which carries "
                "Real values only",
    "linear on an integer": "connection cnt.count -> gain.n: a linear transformation applies to Real connections but "
                            "this one carries an Integer",
    "incompatible units": "connection cnt.level -> gain.x: incompatible units: cnt.level is in 's' (s) but gain.x "
                          "expects 'm' (m): different dimensions",
    "undefined unit": "connection cnt.level -> gain.x: incompatible units: cnt.level is in 'furlong' but gain.x "
                      "expects 'm', and no unit definition says what 'furlong' is",
    "bad transformation": "connection cnt.level -> gain.x: LinearTransformation factor: expected a finite number but "
                          "was 'twice'",
}


@pytest.mark.parametrize("case", list(REFUSED))
def test_a_connection_cosim_cannot_carry_as_described_is_refused_in_one_line(fmus, tmp_path, case):
    with pytest.raises(CosimError) as info:
        refusal(fmus, tmp_path, case).close()
    assert isinstance(info.value, RecipeError if case == "bad transformation" else PlantError)
    text = str(info.value)
    assert REFUSED[case] in text and "\n" not in text, text


def test_incompatible_units_end_a_run_with_one_line_naming_the_connection(fmus, tmp_path):
    counter, gain = fmus[2]
    spec = dataclasses.replace(table(counter, gain), connector_units={("cnt", "level"): "s"},
                               unit_definitions={"s": UnitDefinition("s", (0, 0, 1, 0, 0, 0, 0, 0)),
                                                 "m": UnitDefinition("m", METRE)})
    write_ssp(tmp_path / "s.ssp", spec)
    recipe = write_recipe(tmp_path, '[run]\ntrials = 1\n[plant]\nsystem = "s.ssp"\nisolate = "never"\n'
                                    '[reference]\nsamples = 5\nkind = "point_to_point"\n'
                                    '[learner]\nkind = "heuristic"\n')
    assert_refused(cli(["run", recipe, "--output", tmp_path / "run", "--no-rerun", "-q"]),
                   match=r"recipe\.toml: \[plant\] .*connection cnt\.level -> gain\.x: incompatible units")


def test_libcosim_carries_the_integer_and_boolean_connections_the_same(fmus):
    """libcosim (libcosimpy) connects the same Integer, Boolean and Real variables: its output after
    the step from t_k, which it computes from the values it passed at t_k, is cosim's output at
    sample k (cosim records after setting sample k's inputs; tests/test_system_libcosim.py)."""
    libcosim = pytest.importorskip("libcosimpy.CosimExecution", reason="libcosimpy is not importable here")
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.FATAL)
    counter, gain = fmus[2]
    with SystemPlant(table(counter, gain, master="jacobi"), isolate="never") as plant:
        ours = plant.run_trial(U).measured[:, 0]
        execution = libcosim.CosimExecution.from_step_size(round(plant.step * 1e9))
        index = {name: execution.add_local_slave(CosimLocalSlave(fmu_path=str(comp.path), instance_name=name))
                 for name, comp in plant.components.items()}
        execution.integer_initial_value(index["cnt"], plant.components["cnt"].variables["stride"].vr, STRIDE)

        def ref(comp, var):
            return index[comp], plant.components[comp].variables[var].vr

        # libcosimpy 0.0.6's connect_integer_variables calls a wrapper it names __connect_int_variables
        connect_integer = getattr(execution, "_CosimExecution__connect_int_variables", None)
        if connect_integer is None:
            assert execution.connect_integer_variables(*ref("cnt", "count"), *ref("gain", "n")) == 0
        else:
            assert connect_integer(execution._CosimExecution__ptr, *ref("cnt", "count"), *ref("gain", "n")) == 0
        assert execution.connect_boolean_variables(*ref("cnt", "odd"), *ref("gain", "on")) == 0
        assert execution.connect_real_variables(*ref("cnt", "level"), *ref("gain", "x")) == 0
    override = CosimManipulator.create_override()
    execution.add_manipulator(override)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    theirs = []
    for k in range(N - 1):
        override.slave_real_values(*ref("gain", "u")[:1], [ref("gain", "u")[1]], [float(U[k])])
        assert execution.step(1)
        theirs.append(observer.last_real_values(*ref("gain", "y")[:1], [ref("gain", "y")[1]])[0])
    assert np.array_equal(ours[:-1], np.array(theirs))
