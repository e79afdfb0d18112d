"""`cosim analyze`'s verdict against what `cosim run` then does, on SISO (lti) and MIMO (gantry, three
axes) plants: monotone designs decrease the error every trial, rho = 1 by construction (no lead, the
first Markov parameter zero) leaves it unlearned, and the verdict follows from the printed criteria."""

from pathlib import Path

import numpy as np
import pytest

from cosim.analysis import analyze_recipe, format_report
from cosim.loop import run_recipe
from cosim.recipe import parse_recipe

RECIPES = Path(__file__).resolve().parent.parent / "recipes"


def errors(recipe, tmp_path) -> np.ndarray:
    return np.array([m["e_rms"] for m in run_recipe(recipe, output=tmp_path / "out").metrics])


def example1(tmp_path, delta: int, trials: int = 15):
    text = (RECIPES / "norrlof_example1.toml").read_text().replace("delta = 1", f"delta = {delta}")
    text = text.replace("trials = 10", f"trials = {trials}\ndivergence_factor = inf")
    text += "\n[log]\nrerun = false\nplot = false\n"
    return parse_recipe(text, tmp_path / "example1.toml")


def test_siso_rho_one_by_construction_is_at_the_limit_and_the_run_does_not_learn(tmp_path):
    """delta = 0 on a plant with one sample of delay: H's diagonal is exactly 1, so rho = 1 within its
    bound ("at the limit", not "met" or "not met") and the verdict says it does not converge
    geometrically; the run's error falls ever more slowly, its trial-to-trial ratio climbing towards 1
    (a Jordan block at 1), where the design with the lead (rho = 0.905) keeps a ratio below rho."""
    rec = example1(tmp_path, 0)
    entry = analyze_recipe(rec)["channels"][0][0]
    assert entry["criteria"]["rho"]["status"] == "at the limit" and abs(entry["rho"] - 1) <= 1e-12
    assert entry["criteria"]["sigma"]["status"] == "not met"
    assert entry["verdict"] == "does not converge geometrically (rho = 1 to rounding)"
    e = errors(rec, tmp_path)
    ratios = e[1:] / e[:-1]
    assert np.all(np.diff(ratios[-6:]) > 0) and ratios[-1] > 0.88, ratios


def test_siso_monotone_design_decreases_the_error_every_trial(tmp_path):
    rec = example1(tmp_path, 1)
    report = analyze_recipe(rec)
    entry = report["channels"][0][0]
    assert entry["verdict"] == "converges monotonically" and entry["criteria"]["sigma"]["status"] == "met"
    text = format_report(report)
    assert "monotone as N -> infinity (condition (11))" in text        # the frequency condition says what it is
    assert f"verdict: converges monotonically (sigma < 1 beyond its bound at N = {entry['samples']}" in text
    e = errors(rec, tmp_path)
    assert np.all(np.diff(e) < 0) and np.all(e[1:] / e[:-1] < entry["rho"] + 1e-3), e


def test_a_sigma_above_one_is_never_called_monotone():
    """two_mass_heuristic: the N -> infinity frequency condition holds but sigma = 1.15 at N = 2001; the
    verdict may not say "monotone" (it said "converges monotonically" before issue 27)."""
    from cosim.api import load_recipe

    entry = analyze_recipe(load_recipe(RECIPES / "two_mass_heuristic.toml"))["channels"][0][0]
    assert entry["criteria"]["sigma"]["status"] == "not met" and abs(entry["sigma"] - 1.1508) < 1e-3
    assert entry["criteria"]["frequency"]["status"] == "met"
    assert "monoton" not in entry["verdict"], entry["verdict"]


def gantry(tmp_path, learner: str, trials: int = 6):
    text = (RECIPES / "gantry_noilc.toml").read_text().replace("samples = 2000", "samples = 200")
    text = text.replace('ilc_enters = "input"', 'ilc_enters = "input"\nstep = 0.01', 1)
    head, rest = text.split("[learner]", 1)
    rest = rest.split("\n", 1)[1]
    rest = "\n".join(line for line in rest.splitlines() if not line.split("=")[0].strip() in ("kind", "q", "r"))
    text = head + "[learner]\n" + learner + "\n" + rest
    text = text.replace("trials = 10", f"trials = {trials}\ndivergence_factor = inf")
    text += "\n[log]\nrerun = false\nplot = false\n"
    return parse_recipe(text, tmp_path / "gantry.toml")


@pytest.mark.slow
def test_mimo_noilc_is_monotone_on_every_axis_and_so_is_the_run(tmp_path):
    rec = gantry(tmp_path, 'kind = "noilc"\nq = [100.0, 100.0, 1000.0]\nr = [0.01, 0.01, 0.01]')
    report = analyze_recipe(rec)
    assert len(report["channels"]) == 3
    for entries in report["channels"]:
        assert [e["verdict"] for e in entries] == ["converges monotonically"] * 2, entries
    e = errors(rec, tmp_path)
    assert np.all(np.diff(e) < 0), e


@pytest.mark.slow
def test_mimo_rho_one_by_construction_on_every_axis(tmp_path):
    rec = gantry(tmp_path, 'kind = "heuristic"\nkappa = 1.0\ndelta = 0')
    report = analyze_recipe(rec)
    for entries in report["channels"]:
        assert entries[0]["criteria"]["rho"]["status"] == "at the limit", entries[0]["criteria"]
        assert entries[0]["verdict"] == "does not converge geometrically (rho = 1 to rounding)"
    e = errors(rec, tmp_path)
    assert e[-1] / e[-2] > e[2] / e[1], e            # slowing down, not geometric
