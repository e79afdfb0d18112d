"""What `cosim analyze` spends before and beside its criteria: the [model] realized without
python-control (its import, with the matplotlib it pulls in, was most of analysing a zpk or arx
recipe), bit for bit as python-control realizes it, and the criteria's small solves in NumPy."""

import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import numpy as np
import pytest

from cosim.analysis import _fixed_point
from cosim.identify import arx_polynomials, fit_arx
from cosim.lifted import dense_map, single_blas_thread, top_bidiagonal
from cosim.models import SisoModel, ZpkSpec, _zpk_model, tf_state_space, zpk_cascade
from hostile import assert_refused, cli

ROOT = Path(__file__).resolve().parent.parent


def _bundled_zpk_channels():
    for path in sorted((ROOT / "recipes").glob("*.toml")):
        model = tomllib.loads(path.read_text()).get("model", {})
        for channel in model.get("channels", [model]):
            if channel.get("kind") == "zpk":
                yield ZpkSpec(zeros=tuple(map(tuple, channel.get("zeros", ()))),
                              poles=tuple(map(tuple, channel.get("poles", ()))), gain=channel.get("gain", 1.0))


def _assert_same_model(ours: SisoModel, theirs: SisoModel) -> None:
    for a, b in ((ours.A, theirs.A), (ours.B, theirs.B), (ours.C, theirs.C), (ours.D, theirs.D)):
        np.testing.assert_array_equal(a, b)
    assert ours.dt == theirs.dt


def test_zpk_and_arx_models_are_python_controls_bit_for_bit():
    bundled = list(_bundled_zpk_channels())
    assert len(bundled) >= 9            # the gantry family's three axes, at least three recipes
    rng = np.random.default_rng(4)
    drawn = []
    while len(drawn) < 60:
        def pairs(k):
            return tuple((-float(abs(rng.normal(0, 200))), float(abs(rng.normal(0, 300))) * (rng.random() < 0.5))
                         for _ in range(k))
        zeros = pairs(int(rng.integers(0, 4)))
        drawn.append(ZpkSpec(zeros=zeros, poles=pairs(len(zeros) + int(rng.integers(0, 3))),
                             gain=float(rng.lognormal(0, 3))))
    checked = 0
    for spec in bundled + drawn:
        try:
            theirs = SisoModel.from_control(zpk_cascade(spec.zeros, spec.poles, spec.gain), 0.001)
        except Exception:       # no pole, or zeros python-control's cascade cannot section: refused either way
            with pytest.raises(Exception):
                _zpk_model.__wrapped__(spec, 0.001)
            continue
        _assert_same_model(_zpk_model.__wrapped__(spec, 0.001), theirs)
        checked += 1
    assert checked >= 50
    # arx: the least-squares polynomials realized as python-control realizes fit_arx's transfer function
    for na, nb, nk in ((1, 1, 1), (0, 2, 1), (2, 2, 0), (3, 1, 2), (4, 4, 1)):
        u = rng.standard_normal(400)
        y = np.convolve(u, [0.0, 0.3, 0.2, -0.1])[:400] + 0.01 * rng.standard_normal(400)
        theirs = SisoModel.from_control(fit_arx(u, y, na, nb, nk, 0.004))
        _assert_same_model(SisoModel(*tf_state_space(*arx_polynomials(u, y, na, nb, nk)), dt=0.004), theirs)


def test_the_criteria_small_solves_equal_the_dense_ones():
    rng = np.random.default_rng(2)
    for k in (1, 2, 7, 40):
        alpha, beta = rng.uniform(0.1, 2.0, k), rng.uniform(0.1, 2.0, k - 1)
        B = np.diag(alpha) + np.diag(beta, 1)
        U, S, _ = np.linalg.svd(B)
        s, last = top_bidiagonal(alpha, beta)
        assert abs(s - S[0]) <= 8 * np.finfo(float).eps * S[0]
        assert abs(abs(last) - abs(U[-1, 0])) <= 1e-12
    # u = H u + b: GMRES accepted on its true residual, as scipy's within 120 steps, refused beyond them
    with single_blas_thread():        # small dense algebra: threaded BLAS only spins on a shared machine
        for m, radius, converges in ((30, 0.9, True), (150, 0.5, True), (160, 0.999, False)):
            H = rng.standard_normal((m, m))
            H *= radius / np.max(np.abs(np.linalg.eigvals(H)))
            b = rng.standard_normal(m)
            u = _fixed_point(dense_map(H), b)
            if not converges:
                assert u is None
                continue
            assert np.linalg.norm(b - u + H @ u) <= 1e-10 * np.linalg.norm(b)
            exact = np.linalg.solve(np.eye(m) - H, b)
            assert np.linalg.norm(u - exact) <= 1e-10 * np.linalg.cond(np.eye(m) - H) * np.linalg.norm(exact)


def _recipe(path: Path, model: str) -> Path:
    path.write_text(textwrap.dedent(f"""\
        [run]
        trials = 3
        [plant]
        fmu = "lti"
        ilc_enters = "input"
        [reference]
        samples = 500
        kind = "point_to_point"
        positions = [0.0, 1.0, 0.0]
        start = 2.0
        move_time = 16.0
        dwell = 6.0
        [model]
        {model}
        [learner]
        kind = "inverse"
        q_cutoff = 0.2
        q_order = 2
        [log]
        rerun = false
        plot = false
        """))
    return path


def test_analyze_of_arx_and_zpk_designs_imports_neither_python_control_nor_matplotlib(tmp_path):
    """The start-up budget of `cosim analyze`: an arx design (an FIR inverse, N > 400) needs no
    scipy.linalg, scipy.sparse or scipy.signal either; a zpk one scipy.linalg only (its hold's expm)."""
    arx = _recipe(tmp_path / "arx.toml", 'kind = "arx"\nna = 1\nnb = 1\nnk = 1\nbits = 6\nhold = 1\namplitude = 0.01')
    zpk = _recipe(tmp_path / "zpk.toml", 'kind = "zpk"\ngain = 1.0\npoles = [[-1.0, 0.0]]')
    heavy = ("control", "matplotlib", "scipy.signal", "scipy.linalg", "scipy.sparse", "pandas")
    probe = textwrap.dedent(f"""\
        import contextlib, io, json, sys
        from cosim.cli import main
        seen = []
        for path in ({str(arx)!r}, {str(zpk)!r}):
            with contextlib.redirect_stdout(io.StringIO()) as out:
                code = main(["analyze", "--json", path])
            assert code == 0, code
            verdicts = [e["verdict"] for entries in json.loads(out.getvalue())["channels"] for e in entries]
            seen.append([sorted(m for m in {heavy!r} if m in sys.modules), verdicts])
        print(json.dumps(seen))
        """)
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    (arx_modules, arx_verdicts), (zpk_modules, zpk_verdicts) = __import__("json").loads(out.stdout.splitlines()[-1])
    assert arx_modules == [] and zpk_modules == ["scipy.linalg"], (arx_modules, zpk_modules)
    assert len(arx_verdicts) == len(zpk_verdicts) == 2 and "not analysed" not in arx_verdicts + zpk_verdicts


def test_a_zpk_model_without_poles_is_refused_in_one_line(tmp_path):
    # python-control's cascade ended in an internal error (IndexError) here
    path = _recipe(tmp_path / "gain.toml", 'kind = "zpk"\ngain = 2.0')
    assert_refused(cli(["analyze", path]), 2, r"gain\.toml: \[model\] zpk: poles is empty: expected at least one pole")
