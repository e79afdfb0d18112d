"""FMI 3 array parameters: matrices set from a recipe whole (flat row-major or nested) or element by
element, with the structural parameters that size them.

``tests/array_fmus/statespace`` is an FMI 3.0 FMU of our own: x[k+1] = A x[k] + B u[k],
y[k] = C x[k] + D u[k], x[0] = 0, one sample per communication step, with A (n x n), B (n x nu),
C (ny x n), D (ny x nu) array parameters sized by the structural parameters n, nu, ny (default 3).
Its outputs are compared with python-control's simulation of the same discrete-time system
(control.forced_response): both evaluate the same sums in double precision, so they agree to
rounding (measured: 2.7e-15 at 3 x 3, 3.4e-15 at n = 4); 1e-9 leaves room for any summation order, not for a wrong
element (every element is O(1) and moves the outputs by O(1)).

Element names are cosim's: zero-based indices, one per dimension, ``A[1,2]`` (row 1, column 2);
values are row-major, the order in which FMI 3.0 serializes arrays."""

import os
import shutil
import tomllib
from pathlib import Path

import control
import numpy as np
import pytest

from cosim.fmu import build as fmu_build
from cosim.cli import main
from cosim.errors import PlantError
from cosim.loop import run_recipe
from cosim.plant import FmuPlant
from cosim.recipe import load_recipe
from cosim.results import read_trial

SOURCES = Path(__file__).resolve().parent / "array_fmus"
TOLERANCE = 1e-9   # see the module docstring
STEP = 0.1
RNG = np.random.default_rng(7)
A3 = np.array([[0.5, 0.2, -0.1], [0.0, 0.7, 0.3], [0.1, -0.2, 0.6]])
B3, C3, D3 = RNG.standard_normal((3, 3)), RNG.standard_normal((3, 3)), RNG.standard_normal((3, 3))
INPUTS, OUTPUTS = ["u[0]", "u[1]", "u[2]"], ["y[0]", "y[1]", "y[2]"]


@pytest.fixture(scope="module")
def ss_fmu(tmp_path_factory):
    """The FMI 3.0 build of statespace, from a copy of fmus/common plus the test-only plant."""
    root = tmp_path_factory.mktemp("ss-sources")
    shutil.copytree(fmu_build.source_root() / "common", root / "common")
    shutil.copytree(SOURCES / "statespace", root / "statespace")
    old = os.environ.get("COSIM_FMU_SOURCES")
    os.environ["COSIM_FMU_SOURCES"] = str(root)
    try:
        built = fmu_build.build_fmu("statespace", 3)
    finally:
        if old is None:
            os.environ.pop("COSIM_FMU_SOURCES")
        else:
            os.environ["COSIM_FMU_SOURCES"] = old
    target = root / "statespace.fmu"
    shutil.copyfile(built.path, target)
    return target


def reference(A, B, C, D, u: np.ndarray) -> np.ndarray:
    """python-control's response of the discrete-time (A, B, C, D), x[0] = 0, shape (N, ny)."""
    sys = control.ss(A, B, C, D, STEP)
    return np.atleast_2d(control.forced_response(sys, T=np.arange(len(u)) * STEP, U=u.T).outputs).reshape(
        np.shape(C)[0], len(u)).T


def test_the_model_description_declares_matrices_sized_by_structural_parameters(ss_fmu):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(ss_fmu)) == []
    md = {v.name: v for v in read_model_description(str(ss_fmu)).modelVariables}
    for name, dims in (("A", ("n", "n")), ("B", ("n", "nu")), ("C", ("ny", "n")), ("D", ("ny", "nu"))):
        assert md[name].causality == "parameter" and md[name].shape == (3, 3)
        assert tuple(d.variable.name for d in md[name].dimensions) == dims
    assert md["A"].start.split()[:3] == ["0.5", "0.1", "0.0"]   # row 0 first: row-major


def elementwise(name: str, M: np.ndarray) -> dict:
    return {f"{name}[{i},{j}]": float(M[i, j]) for i in range(M.shape[0]) for j in range(M.shape[1])}


FORMS = {
    "flat": {"A": A3.ravel().tolist(), "B": B3.ravel().tolist(), "C": C3.ravel().tolist(), "D": D3.ravel().tolist()},
    "nested": {"A": A3.tolist(), "B": B3.tolist(), "C": C3.tolist(), "D": D3.tolist()},
    "elements": {**elementwise("A", A3), **elementwise("B", B3), **elementwise("C", C3), **elementwise("D", D3)},
    "mixed": {"A": np.eye(3).tolist(), **elementwise("A", A3), "B": B3.tolist(), "C": C3.ravel().tolist(),
              **elementwise("D", D3)},   # elements named beside the whole array override it
}


@pytest.mark.parametrize("form", FORMS, ids=list(FORMS))
def test_matrices_set_flat_nested_or_by_element_reach_the_fmu(ss_fmu, form):
    u = RNG.standard_normal((80, 3))
    expected = reference(A3, B3, C3, D3, u)
    with FmuPlant(ss_fmu, inputs=INPUTS, measured=OUTPUTS, controlled=OUTPUTS, parameters=FORMS[form]) as plant:
        for _ in range(2):   # the second trial goes through reset and the parameters again
            y = plant.run_trial(u).measured
            assert np.max(np.abs(y - expected)) <= TOLERANCE


def test_one_element_alone_changes_only_itself(ss_fmu):
    """Without the whole array, the FMU's own values (its start values) keep the other elements."""
    u = RNG.standard_normal((60, 3))
    A = np.array([[0.5, 0.1, 0.0], [0.0, 0.6, 0.2], [0.1, 0.0, 0.7]])   # statespace's start values
    A[1, 2] = -0.4
    with FmuPlant(ss_fmu, inputs=INPUTS, measured=OUTPUTS, controlled=OUTPUTS, parameters={"A[1,2]": -0.4}) as plant:
        y = plant.run_trial(u).measured
    assert np.max(np.abs(y - reference(A, np.eye(3), np.eye(3), np.zeros((3, 3)), u))) <= TOLERANCE


def plant_system(n: int):
    """A stable n-state, 2-input, 1-output system."""
    rng = np.random.default_rng(n)
    A = np.diag(np.linspace(0.9, 0.5, n)) + np.diag(np.full(n - 1, 0.2), 1)
    return A, rng.standard_normal((n, 2)), rng.standard_normal((1, n)), np.array([[0.3, -0.1]])


@pytest.mark.parametrize("n", [2, 4])
def test_a_new_size_and_the_matrices_it_sizes_in_one_call_in_any_order(ss_fmu, n):
    A, B, C, D = plant_system(n)
    u = RNG.standard_normal((60, 2))
    params = {"A": A.tolist(), "B": B.ravel().tolist(), "C": C.tolist(), "D": D.tolist(), "n": n, "nu": 2, "ny": 1}
    with FmuPlant(ss_fmu, inputs=["u[0]", "u[1]"], measured=["y[0]"], controlled=["y[0]"],
                  parameters=params) as plant:   # the sizes come last, and are still set first
        assert plant.recorded_names == ["y[0]"]
        y = plant.run_trial(u).measured
    assert np.max(np.abs(y - reference(A, B, C, D, u))) <= TOLERANCE


RECIPE = """
[run]
trials = 3

[plant]
fmu = "{fmu}"
isolate = "{isolate}"
ilc_enters = "input"
ilc_input = ["u[0]"]
measured = ["y[0]"]
controlled = ["y[0]"]

[plant.parameters]
{parameters}

[reference]
samples = 60
kind = "one_minus_cosine"

[learner]
kind = "heuristic"
kappa = 0.5
delta = 1
"""


def toml_matrix(M) -> str:
    return "[" + ", ".join("[" + ", ".join(repr(float(x)) for x in row) + "]" for row in np.atleast_2d(M)) + "]"


@pytest.mark.parametrize("n,isolate", [(2, "never"), (4, "always")], ids=["n2", "n4_isolated"])
def test_a_recipe_sets_the_sizes_and_matrices_and_every_trial_is_the_exact_response(ss_fmu, tmp_path, n, isolate):
    A, B, C, D = plant_system(n)
    B, D = B[:, :1], D[:, :1]
    lines = [f"A = {toml_matrix(A)}", f"B = {B.ravel().tolist()}", f'"C[0,0]" = {float(C[0, 0])!r}',
             f"C = {toml_matrix(C)}", f"D = {toml_matrix(D)}", f"n = {n}", "nu = 1", "ny = 1"]
    path = tmp_path / "ss.toml"
    path.write_text(RECIPE.format(fmu=ss_fmu, isolate=isolate, parameters="\n".join(lines)))
    result = run_recipe(load_recipe(path), output=tmp_path / "run")
    assert result.status == "completed" and len(result.metrics) == 3, result.message
    for k in range(3):
        trial = read_trial(tmp_path / "run", k)
        assert np.max(np.abs(trial["y"] - reference(A, B, C, D, trial["u"]))) <= TOLERANCE


BAD = {
    "nested shape": ("A = [[1.0, 2.0], [3.0, 4.0]]",
                     "parameter 'A' has shape 3 x 3 (n x n, n = 3) but the value has shape 2 x 2 (give 9 numbers "
                     "row-major, or a nested list of shape 3 x 3)"),
    "flat length": ("A = [1.0, 2.0, 3.0, 4.0]",
                    "parameter 'A' has shape 3 x 3 (n x n, n = 3) but the value has shape 4 (give 9 numbers "
                    "row-major, or a nested list of shape 3 x 3)"),
    "new size": ("n = 4\nA = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]",
                 "parameter 'A' has shape 4 x 4 (n x n, n = 4) but the value has shape 3 x 3 (give 16 numbers "
                 "row-major, or a nested list of shape 4 x 4)"),
    "ragged": ("B = [[1.0, 2.0, 3.0], [4.0, 5.0]]",
               "parameter 'B' has shape 3 x 3 (n x nu, n = 3, nu = 3) but the value is a ragged nested list (rows "
               "of different lengths)"),
    "index range": ('"A[1,3]" = 1.0',
                    "variable 'A' has shape 3 x 3 (n x n, n = 3), index [1,3] is out of range (use A[0,0] .. A[2,2])"),
    "index count": ('"A[0]" = 1.0',
                    "variable 'A' is an array of shape 3 x 3 (n x n, n = 3): name an element by 2 zero-based "
                    "indices, e.g. 'A[0,0]', but 'A[0]' has 1"),
    "element value": ('"D[2,2]" = "x"', "parameter 'D[2,2]' is a Real: expected a number but was 'x'"),
    "no such array": ("AA = 1.0", "no variable 'AA' to use as parameter (did you mean 'A'?); "
                                  "parameter/structuralParameter variables are: n, nu, ny, A, B, C, D"),
}


@pytest.mark.parametrize("case", BAD, ids=list(BAD))
def test_a_wrong_shape_or_index_is_one_line_with_exit_code_2(ss_fmu, tmp_path, capsys, case):
    parameters, message = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(RECIPE.format(fmu=ss_fmu, isolate="never", parameters=parameters))
    assert main(["run", str(path), "--output", str(tmp_path / "run"), "-q"]) == 2
    err = capsys.readouterr().err
    assert err == f"cosim: error: {path}: [plant] statespace.fmu: {message}\n"
    assert not (tmp_path / "run").exists()


def test_a_suggested_element_name_is_one_that_works(ss_fmu):
    with pytest.raises(PlantError, match=r"e\.g\. 'A\[0,0\]'"):
        FmuPlant(ss_fmu, parameters={"A[4]": 1.0})
    with pytest.raises(PlantError, match=r"did you mean 'A\[1,2\]'\?"):
        FmuPlant(ss_fmu, parameters={"A[1,2": 1.0})
    with FmuPlant(ss_fmu, parameters={"A[0,0]": 1.0, "A[1,2]": 1.0}) as plant:
        assert plant.parameters == {"A[0,0]": 1.0, "A[1,2]": 1.0}


def test_inspect_prints_the_matrices_ready_to_paste(ss_fmu, capsys):
    assert main(["inspect", str(ss_fmu)]) == 0
    table = capsys.readouterr().out.split("# paste into a recipe:\n", 1)[1]
    lines = table.splitlines()
    assert "# A = [[0.5, 0.1, 0.0], [0.0, 0.6, 0.2], [0.1, 0.0, 0.7]]   # Float64 array 3 x 3 (n x n), row-major, " \
           "fixed" in lines
    uncommented = [line[2:] if line.startswith(("# [plant.parameters]", "# n ", "# nu ", "# ny ", "# A ", "# B ",
                                                "# C ", "# D ")) else line for line in lines]
    pasted = tomllib.loads("\n".join(uncommented))
    params = pasted["plant"]["parameters"]
    assert params["B"] == np.eye(3).tolist() and params["n"] == 3
    u = RNG.standard_normal((40, 3))
    with FmuPlant(ss_fmu, inputs=INPUTS, measured=OUTPUTS, controlled=OUTPUTS, parameters=params) as plant:
        y = plant.run_trial(u).measured
    A = np.array(params["A"])
    assert np.max(np.abs(y - reference(A, np.eye(3), np.eye(3), np.zeros((3, 3)), u))) <= TOLERANCE
