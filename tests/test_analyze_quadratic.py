"""The lifted quadratic learners' structure in `cosim analyze` (cosim.lifted.quadratic_bounds,
sigma_block_lanczos, NoilcStructure) against dense algebra at N = 200: every interval it states
contains the dense value, and fnoilc analysed without a factor says what noilc with one says."""

import numpy as np
import pytest

from cosim import lifted
from cosim.analysis import analyze, iteration_map, learner_maps, plant_delay
from cosim.learners import Problem, learner_class
from cosim.models import NominalModel, TfSpec

RESONANT = TfSpec(num=(0.02, 0.015), den=(1.0, -1.6, 0.8, 0.0))       # delay 2
PLANT = TfSpec(num=(0.021, 0.0145), den=(1.0, -1.6, 0.8, 0.0))      # the same poles, other gains
N = 200


@pytest.fixture(autouse=True)
def one_blas_thread():
    """Dense references of 200 x 200: OpenBLAS's threads only spin on a shared machine (20x)."""
    with lifted.single_blas_thread():
        yield


def build(kind, params, spec=RESONANT, n=N):
    model = spec.build(1.0)
    problem = Problem(reference=np.zeros((n, 1)), time=np.arange(n) * 1.0, step=1.0, ilc_enters="input",
                      model=NominalModel(channels=(model,)))
    cls = learner_class(kind)
    return cls(problem, cls.Params(**params)), model.markov(n)


@pytest.mark.parametrize("kind, params", [("noilc", {"q": 100.0, "r": 0.01}), ("noilc", {"q": 1.0, "r": 0.5}),
                                          ("quadratic", {"rho": 0.01, "lam": 0.1})])
@pytest.mark.parametrize("against", ["model", "plant"])
def test_the_structure_brackets_the_dense_sigma_and_norms(kind, params, against):
    learner, gm = build(kind, params)
    g = gm if against == "model" else PLANT.build(1.0).markov(N)
    d = plant_delay(g)
    A_u, A_e, how = learner_maps(learner, 0, N, 1)
    assert how == "structured"
    H, _ = iteration_map(A_u, A_e, g, d)
    M = H.dense()
    exact = np.linalg.norm(M, 2)
    b = lifted.quadratic_bounds(learner, 0, g, d)
    slack = lifted.roundoff(N, exact) * 10
    assert b.lo - b.delta - slack <= exact <= b.hi + b.delta + slack, (b, exact)
    assert b.A_e_norm >= np.linalg.norm(A_e.dense(), 2) * (1 - 1e-12)
    m = N - d
    D = np.zeros(N)
    D[d:] = gm[d:] - g[d:]
    from scipy.linalg import toeplitz
    lamF = M - (A_e.dense() @ toeplitz(D, np.zeros(N)))[:m, :m]
    assert np.linalg.norm(M - lamF, 2) <= b.delta * (1 + 1e-12) + slack
    if against == "model":
        assert b.delta == 0 and np.allclose(M, M.T, atol=1e-12)      # symmetric: rho = sigma
    # the block Lanczos interval (within the structure's) holds the dense sigma
    s = lifted.sigma_block_lanczos(H, max(0.0, b.lo - b.delta), b.hi + b.delta, iterations=12)
    assert abs(s.value - exact) <= s.bound, (s, exact)


def test_block_lanczos_on_a_dense_map_brackets_its_svd():
    M = np.random.default_rng(5).standard_normal((200, 200)) / 20
    exact = np.linalg.norm(M, 2)
    s = lifted.sigma_block_lanczos(lifted.dense_map(M), iterations=20, threshold=10.0)
    assert abs(s.value - exact) <= s.bound and s.bound < 1e-6 * exact


def test_fnoilc_without_a_factor_reads_as_noilc_with_one():
    """fnoilc above the dense limit goes through conjugate gradients on FFT products (no factor);
    its criteria agree with lifted noilc's (the same weights) to their bounds, status by status."""
    from cosim.lifted import NoilcStructure

    noilc, gm = build("noilc", {"q": 2.0, "r": 0.05})
    structure = NoilcStructure(noilc.problem.model, N, 2.0, 0.05)
    b = np.random.default_rng(0).standard_normal((N, 3))
    F = 0.05 * np.eye(N) + 2.0 * noilc.T[0].T @ noilc.T[0]
    assert np.max(np.abs(structure.solver(0)(b) - np.linalg.solve(F, b))) <= \
        10 * structure.condition(0) * structure.residual[0] * np.max(np.abs(np.linalg.solve(F, b)))
    g = PLANT.build(1.0).markov(N)
    w = np.linspace(np.pi / 256, np.pi, 256)
    T_freq = lifted.frequency_grid_response(g, 256)
    fast = learner_class("fnoilc")(noilc.problem, learner_class("fnoilc").Params(q=2.0, r=0.05))
    for against in (gm, g):
        a = analyze(noilc, against, np.ones(N), 0, 1, "x", T_freq, w, dense_limit=0)
        f = analyze(fast, against, np.ones(N), 0, 1, "x", T_freq, w, dense_limit=0)
        assert "conjugate gradients" in " ".join(f.notes)
        for key in ("sigma", "rho"):
            ca, cf = a.criteria[key], f.criteria[key]
            assert ca.status == cf.status, (key, ca, cf)
            if ca.value is not None:
                assert abs(ca.value - cf.value) <= ca.bound + cf.bound
        assert a.verdict == f.verdict


def test_one_blas_thread_inside_and_the_count_restored():
    controls = lifted._openblas_controls()
    if not controls:
        pytest.skip("no OpenBLAS loaded by numpy or scipy here")
    before = [int(get()) for get, _ in controls]
    with lifted.single_blas_thread():
        assert all(int(get()) == 1 for get, _ in controls)
    assert [int(get()) for get, _ in controls] == before


def test_the_basis_analysis_convolves_a_block_of_basis_functions_as_direct_sums_do():
    """The basis learner's G_p = T Psi (cosim.analysis._analyze_basis) takes every basis function at once
    through one FFT Toeplitz product: equal to the direct convolution sums, column by column, to the
    products' rounding (N |g|_1 |psi|_inf eps)."""
    rng = np.random.default_rng(7)
    n, m = 300, 4
    g = rng.standard_normal(n) * 0.9 ** np.arange(n)
    psi = rng.standard_normal((n, m))
    got = lifted.LowerToeplitz(g).matvec(psi)
    for col in range(m):
        want = np.convolve(g, psi[:, col])[:n]
        bound = n * np.sum(np.abs(g)) * np.max(np.abs(psi[:, col])) * np.finfo(float).eps
        assert np.max(np.abs(got[:, col] - want)) <= bound
