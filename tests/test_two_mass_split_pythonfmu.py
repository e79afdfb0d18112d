"""The mechanics of the split two_mass as a foreign FMU: fmus/two_mass_mechanics/pythonfmu/ written in
Python and exported by PythonFMU, with the C mechanics' variables, matches the C mechanics under the C
controller to the rounding its integration allows."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu
from scipy.linalg import expm

from cosim.fmu import build as fmu_build

from oracles import J_m, K_d, K_p, T_f, Ts, k_u, two_mass_A
from test_two_mass_split import reference_with_correction, run_split

pytest.importorskip("pythonfmu")

SOURCE = fmu_build.source_root() / "two_mass_mechanics" / "pythonfmu" / "two_mass_mechanics_py.py"
OUTPUTS = ("motor_angle", "arm_angle", "arm_acceleration")


@pytest.fixture(scope="module")
def python_mechanics(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pythonfmu-mechanics")
    exe = shutil.which("pythonfmu") or str(Path(sys.executable).parent / "pythonfmu")
    built = subprocess.run([exe, "build", "-f", str(SOURCE), "-d", str(folder)], capture_output=True, text=True)
    assert built.returncode == 0, built.stderr
    return folder / "TwoMassMechanicsPy.fmu"


def test_it_validates_and_has_the_c_mechanics_variables(python_mechanics):
    assert validate_fmu(str(python_mechanics)) == []
    theirs = read_model_description(str(python_mechanics))
    ours = read_model_description(str(fmu_build.build_fmu("two_mass_mechanics", 2).path))

    def table(md):
        return {v.name: (v.causality, v.type, None if v.start is None else float(v.start))
                for v in md.modelVariables if v.causality != "independent"}
    assert table(theirs) == table(ours)
    assert float(theirs.defaultExperiment.stepSize) == float(ours.defaultExperiment.stepSize)
    # no direct feedthrough declared, as the C mechanics do (PythonFMU itself would leave it out)
    assert {o.variable.name: o.dependencies for o in theirs.outputs} == {name: [] for name in OUTPUTS}


def rounding_bound(r: np.ndarray) -> dict:
    """What rounding alone can make the two mechanics differ by, per output, in the closed loop on ``r``.

    Both integrate exactly (a zero-order-hold step e^{M Ts}, M = [[A, B], [0, 0]]), so they differ only
    by rounding: the C mechanics take e^{M Ts} by Taylor series after scaling to ||M Ts / 2^s_C||_1 <= 1/2
    and s_C squarings (fmus/common/linalg.c), scipy by a Pade approximant after s_py squarings, and
    each squaring can double the error: per entry at most (2^s_C + 2^s_py + 2) 5 eps ||e^{M Ts}||_1 for the
    5 x 5 matrix (the + 2: each update's own products).  That local error, times the size ||x||_1 + |u|
    of the state and torque it multiplies, enters the closed loop (mechanics and controller F) at every
    sample; the loop adds it up with the gain sum_k ||c Phi^k||_1 of each output c.  Both the loop and the
    trajectory's size come from the equations (tests/oracles.py), not from either FMU."""
    A = two_mass_A()
    B = np.array([0.0, k_u / J_m, 0.0, 0.0])
    M = np.zeros((5, 5))
    M[:4, :4], M[:4, 4] = A, B
    norm = np.abs(M * Ts).sum(axis=0).max()
    s_c = max(0, int(np.ceil(np.log2(norm / 0.5))))
    s_py = max(0, int(np.ceil(np.log2(norm / 5.371920351148152))))   # scipy's theta_13 (Al-Mohy & Higham)
    E = expm(M * Ts)
    per_unit = (2**s_c + 2**s_py + 2) * 5 * np.finfo(float).eps * np.abs(E).sum(axis=0).max()
    # closed loop X = (x, e[n-1], D[n-1]): e = r - y, D = a D[n-1] + g (e - e[n-1]), u = K_p e + D
    a, g = T_f / (T_f + Ts), K_d / (T_f + Ts)
    u_row = np.array([-K_p - g, 0, 0, 0, -g, a])           # u = u_row X + (K_p + g) r
    Phi = np.zeros((6, 6))
    Phi[:4, :4] = E[:4, :4]
    Phi[:4] += np.outer(E[:4, 4], u_row)
    Phi[4, 0] = -1.0
    Phi[5] = u_row + K_p * np.eye(6)[0]
    Gamma = np.r_[E[:4, 4] * (K_p + g), 1.0, g]
    X, size = np.zeros(6), 0.0
    for rn in r:
        u = u_row @ X + (K_p + g) * rn
        size = max(size, np.abs(X[:4]).sum() + abs(u))
        X = Phi @ X + Gamma * rn
    rows = {"motor_angle": np.eye(6)[0], "arm_angle": np.eye(6)[2], "arm_acceleration": np.r_[A[3], 0.0, 0.0],
            "torque": u_row}
    gain = dict.fromkeys(rows, 0.0)
    response = np.eye(6)[:, :4]                  # the local error enters the mechanics' state
    for _ in range(len(r)):
        for name, c in rows.items():
            gain[name] += np.abs(c @ response).sum()
        response = Phi @ response
    return {name: per_unit * size * g for name, g in gain.items()}


@pytest.fixture(scope="module")
def closed_loops(python_mechanics):
    r = reference_with_correction()
    return r, run_split(2, r), run_split(2, r, mechanics=python_mechanics)


def test_under_the_c_controller_it_matches_the_c_mechanics_to_rounding(closed_loops):
    r, ours, theirs = closed_loops
    bound = rounding_bound(r)
    for name in (*OUTPUTS, "torque"):
        key = ("ctrl." if name == "torque" else "mech.") + name
        diff = np.max(np.abs(ours[key] - theirs[key]))
        assert diff <= bound[name], (name, diff, bound[name])


def test_a_one_percent_stiffer_python_gearbox_is_far_outside_that_bound(python_mechanics, closed_loops):
    """The bound is far below what a modelling difference gives: 1 % more stiffness in the Python
    mechanics moves the arm by orders of magnitude more."""
    r, ours, _ = closed_loops
    stiffer = run_split(2, r, parameters={"k": 505.0}, mechanics=python_mechanics)
    diff = np.max(np.abs(ours["mech.arm_angle"] - stiffer["mech.arm_angle"]))
    assert diff > 1e3 * rounding_bound(r)["arm_angle"]


def test_the_swap_recipe_keeps_the_c_controller_and_takes_this_fmu(python_mechanics):
    from test_two_mass_split import check_system, recipe_table

    split, swap = recipe_table("two_mass_split.toml"), recipe_table("pythonfmu/two_mass_split_pythonfmu.toml")
    assert {k: v for k, v in swap.items() if k != "plant"} == {k: v for k, v in split.items() if k != "plant"}
    components = swap["plant"]["system"]["components"]
    assert components["ctrl"] == split["plant"]["system"]["components"]["ctrl"]
    assert components["mech"]["fmu"] == python_mechanics.name
    assert swap["plant"]["system"]["connections"] == split["plant"]["system"]["connections"]

    def variables_of(fmu):
        if fmu.endswith(".fmu"):
            return {v.name: v.causality for v in read_model_description(str(python_mechanics)).modelVariables}
        return {v.name: v.causality for v in fmu_build.load_table(fmu).variables}
    check_system(swap, variables_of)
