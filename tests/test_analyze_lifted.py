"""`cosim analyze` of the lifted learners: their own dense maps (checked against probing), an
answer in seconds at N = 1601, criteria printed as met or not met, and verdicts that match what
`cosim run` then does."""

import subprocess
import sys
import time

import numpy as np
import pytest

from cosim.analysis import analyze_recipe, format_report, linear_maps, probe_maps
from cosim.learners import Problem, learner_class
from cosim.loop import run_recipe
from cosim.models import NominalModel, SisoModel
from cosim.recipe import parse_recipe


def recipe(tmp_path, model: str, learner: str, trials: int = 25, samples: int = 300, name: str = "r"):
    text = f"""
[run]
trials = {trials}
divergence_factor = inf
[plant]
fmu = "lti"
ilc_enters = "input"
[reference]
samples = {samples}
kind = "point_to_point"
positions = [0.0, 1.0, 0.0]
start = 2.0
move_time = {10.0 * samples / 300}
dwell = 6.0
[model]
{model}
[learner]
{learner}
[log]
rerun = false
plot = false
"""
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return parse_recipe(text, path)


@pytest.mark.parametrize("kind, params", [("quadratic", {"rho": 0.01, "lam": 0.1}), ("noilc", {"q": 2.0, "r": 0.05})])
def test_exposed_maps_are_the_probed_ones(kind, params):
    import control

    model = SisoModel.from_control(control.tf([0.1, 0.02], [1, -1.5, 0.7], 1.0))
    n = 12
    r = np.sin(np.linspace(0, 3, n))[:, None] * np.ones((1, 2))
    problem = Problem(reference=r, time=np.arange(n, dtype=float), step=1.0, model=NominalModel((model, model)))
    learner = learner_class(kind)(problem, learner_class(kind).Params(**params))
    for ch in (0, 1):
        exposed = learner.linear_maps(ch)
        probed = probe_maps(learner, ch, n, 2)
        for a, b in zip(exposed, probed):
            assert np.max(np.abs(a - b)) <= 1e-13 * max(1.0, np.max(np.abs(b)))
        # and the analysis takes them (they reproduce update())
        used = linear_maps(learner, ch, n, 2)
        assert all(np.array_equal(a, b) for a, b in zip(used, exposed))


def test_maps_that_disagree_with_the_update_are_not_used():
    import control

    model = SisoModel.from_control(control.tf([0.1], [1, -0.9], 1.0))
    n = 8
    problem = Problem(reference=np.ones((n, 1)), time=np.arange(n, dtype=float), step=1.0,
                      model=NominalModel((model,)))
    learner = learner_class("quadratic")(problem, learner_class("quadratic").Params())
    learner.linear_maps = lambda ch: (np.eye(n), np.zeros((n, n)))    # a stale formula beside the code
    A_u, A_e = linear_maps(learner, 0, n, 1)
    assert np.allclose(A_e, probe_maps(learner, 0, n, 1)[1], atol=1e-14) and np.max(np.abs(A_e)) > 0


# three quadratic designs on the lti plant (0.09516 q^-1 / (1 - 0.9048 q^-1)), each model wrong its own way
DESIGNS = {
    "monotone": ('kind = "tf"\nnum = [0.09516]\nden = [1.0, -0.99]', "converges monotonically"),
    "transient": ('kind = "tf"\nnum = [0.09516]\nden = [1.0, -0.8]', "converges, with transient growth"),
    "diverging": ('kind = "tf"\nnum = [0.04]\nden = [1.0, -0.9048]', "diverges"),
}
LEARNER = 'kind = "quadratic"\nrho = 0.0\nlam = 0.01'


@pytest.mark.parametrize("design", sorted(DESIGNS))
def test_the_verdict_is_what_the_run_does(design, tmp_path):
    model, verdict = DESIGNS[design]
    rec = recipe(tmp_path, model, LEARNER)
    report = analyze_recipe(rec)
    entry = report["channels"][0][0]
    assert entry["verdict"].startswith(verdict), entry
    e = np.array([m["e_rms"] for m in run_recipe(rec, output=tmp_path / "out").metrics])
    text = format_report(report)
    if design == "monotone":
        assert np.all(np.diff(e) < 0) and e[-1] < 0.05 * e[0], e
        assert "max singular value of Q(I - L T)     0.89" in text and "met: monotone (Theorem 2, this N)" in text
        assert "not met" not in text.split("against the nominal")[0]
    elif design == "transient":
        assert np.any(np.diff(e) > 0) and e[-1] < 0.2 * e[0], e          # grows first, converges after
        line = next(x for x in text.splitlines() if "max singular value" in x)
        assert line.endswith("not met: monotone (Theorem 2, this N) needs < 1") and entry["sigma"] > 1, line
        assert "met: stable (Theorem 1, this N) needs < 1" in text and entry["rho"] < 1
    else:
        assert e[-1] > 100 * e[0], e
        line = next(x for x in text.splitlines() if "spectral radius" in x)
        assert line.endswith("not met: stable (Theorem 1, this N) needs < 1"), line


@pytest.mark.slow     # over 8 s on two cores; run with -m slow
def test_analyze_of_a_quadratic_design_at_n_1601_answers(tmp_path):
    # the lifted learner on an impulse model of length 1601: its maps are taken whole, the nominal FIR
    # model is read from its Markov parameters, so what remains is the dense eigenvalues and SVD of H
    rec = recipe(tmp_path, 'kind = "impulse"\nlength = 1601', 'kind = "quadratic"\nrho = 0.01\nlam = 0.1',
                 samples=1601, name="n1601")
    started = time.perf_counter()
    result = subprocess.run([sys.executable, "-m", "cosim", "analyze", str(rec.path)], capture_output=True,
                            text=True)
    seconds = time.perf_counter() - started
    assert result.returncode == 0, result.stderr
    assert "N = 1601" in result.stdout and result.stdout.count("verdict: converges monotonically") == 2, \
        result.stdout
    print(f"cosim analyze at N = 1601: {seconds:.1f} s")
