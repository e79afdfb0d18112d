"""The numbers docs/reproductions.md states for Norrlöf's design 1 (the delta), Butcher's Table 2 (model
(57) itself), Ratcliffe's Fig. 7 (the variant's parting iterations) and Wallén's eq. (33) and case D with
Q != 1 (runs of the two-mass FMU against the formulas), each recomputed here by the
script's own function and compared with the printed digits: the document cannot drift from the
computation it names."""

import re
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))

import reproductions as paper  # noqa: E402

DOC = (ROOT / "docs" / "reproductions.md").read_text()
STATED = "as stated: 2nd order, 0.2, Qbar(q)Qbar(1/q)"


def test_design1_delta_table_and_its_minimum_are_the_computation():
    computed = paper.norrlof_design1_delta()
    for (reading, model), values in computed.items():
        row = re.search(rf"^\| {re.escape(reading)} \| {re.escape(model)} \|(.*)\| δ = (\d) \|$", DOC, re.M)
        assert row, (reading, model)
        printed = [float(x) for x in row.group(1).split("|")]
        assert printed == [round(v, 4) for v in values], (reading, model)
        assert int(row.group(2)) == int(np.argmin(values))
    # the paper's "minimum for delta = 5" is not the stated design's: 4 on both models
    assert [int(np.argmin(computed[STATED, m])) for m in ("(20), joints 1-2", "(21), joint 3")] == [4, 4]
    said = re.search(r"With Q as stated the minimum is at δ = (\d) on \(20\) and δ = (\d) on \(21\)", DOC)
    assert said and said.groups() == ("4", "4")


def test_table2_on_model57_is_the_stated_ratio():
    from cosim.recipe import load_recipe

    recipe = load_recipe(ROOT / "recipes" / "butcher_lpmsm.toml")
    norms = paper.table2_on_model57(recipe)
    lp, ff, dg = (norms[k][-1] for k in paper.TABLE_2)
    stated = re.search(r"Noise-free on \(57\) the decreasing gain ends (\d+)× the filter's norm .*? the forgetting "
                       r"factor ([\d.]+)×", DOC)
    assert stated, "the model (57) sentence"
    assert int(stated.group(1)) == round(dg / lp)
    assert float(stated.group(2)) == round(ff / lp, 2)
    # and the ratio is far from the paper's 1.44 for a reason the per-frequency bound states: near 1.44 only
    # between the printed frequencies, all above the reference's band
    bounds = paper.table2_frequency_bounds(recipe)
    r = bounds["decreasing gain"] / bounds["low-pass filter"]
    band = bounds["f"][(r > 1.3) & (r < 1.6)]
    printed = re.search(r"near 1\.44 only between (\d+) and (\d+) Hz", DOC)
    assert printed and (int(printed.group(1)), int(printed.group(2))) == (round(band.min()), round(band.max()))
    # and the recipe's y_d (25 mm steps through a 5 Hz filter) has almost none of its energy there: 4e-13 of it
    # above 315 Hz, so its ratio is the low-frequency one
    yd, h = paper.lpmsm_reference(recipe)
    energy = np.abs(np.fft.rfft(yd)) ** 2
    assert energy[np.fft.rfftfreq(len(yd), h) >= band.min()].sum() < 1e-9 * energy.sum()


@pytest.mark.slow     # 2 x 60 gantry trials, about 20 s
def test_fig7_variant_parts_where_the_doc_says():
    lines = paper.fig7_range_lines(paper.Sizes(False), {"phi": np.ones(3), "predicted": [0] * 3, "measured": [0] * 3,
                                                        "steps": [[2e-3, 1e-3]] * 3})
    computed = re.findall(r"([xyz]) from iteration (\d+)", lines[-2])
    printed = re.findall(r"([xyz]) from iteration (\d+)", re.search(r"The variant `recipes/gantry_fnoilc_fig7.*", DOC)
                         .group(0))
    assert computed == printed and len(computed) == 3
    assert all(20 <= int(k) <= 40 for _, k in computed)


def _doc_rows(heading: str) -> list[list[str]]:
    """The cells of the first table under ``heading`` (header and rule left out)."""
    section = DOC[DOC.index(heading):]
    table = re.search(r"^(\|.*\|\n)+", section[section.index("\n|"):].lstrip("\n"), re.M).group(0)
    return [[c.strip() for c in line.strip().strip("|").split("|")] for line in table.splitlines()[2:]]


def test_wallen_eq33_case_c_error_is_the_same_under_every_controller():
    """Eq. (33): case C's e_∞ does not depend on F; recomputed (3 controllers x 4 cases on the FMU, about 5 s)
    and held to the doc's digits, and the claim to the runs' own rounding floor."""
    result = paper.wallen_controller_f()
    controllers, rows = result["controllers"], result["rows"]
    printed = _doc_rows("### Eq. (33): case C's e_∞ under different controllers F")
    assert len(printed) == len(rows) * len(controllers)
    it = iter(printed)
    for label, by_f in rows.items():
        for F in controllers:
            v, cells = by_f[F], next(it)
            assert cells[0] == label and cells[1] == f"K_p {F[0]:g}, K_d {F[1]:g}"
            assert cells[2:5] == [f"{v['e0']:.4e}", f"{v['einf']:.6e}", f"{v['step']:.1e}"], (label, F)
            assert cells[5] == ("—" if F == controllers[0] else f"{v['diff']:.1e}"), (label, F)
    # the claim: two runs at their fixed points differ by no more than each still moves in its last iteration
    # (the iteration's rounding floor, measured, not assumed), twice for the two runs' floors adding up
    for label in ("A: ẑ = y", "C: observer of the true joint", "C: observer with k 10 % low"):
        base = rows[label][controllers[0]]
        for F in controllers[1:]:
            v = rows[label][F]
            assert v["diff"] <= 2 * (v["step"] + base["step"]), (label, F, v, base)
    # not trivially so: with the observer's model error e_∞ is 1e10 times that difference, and e_0 (before
    # learning, (1 - T_rz) r) changes with F by more than 2x
    model_error = rows["C: observer with k 10 % low"]
    assert min(v["einf"] for v in model_error.values()) > 1e10 * max(v["diff"] for v in model_error.values())
    e0 = [v["e0"] for v in rows["A: ẑ = y"].values()]
    assert max(e0) > 2 * min(e0)
    # and the contrast does depend on F: case D with Q != 1, its e_∞ differences 1e9 times the floor
    contrast = rows["D with Q ≠ 1 (contrast)"]
    for F in controllers[1:]:
        assert contrast[F]["diff"] > 1e9 * (contrast[F]["step"] + contrast[controllers[0]]["step"])
    # the claims table says the number this computation gives
    worst = max(v["diff"] for label in rows if label.startswith("C") for v in rows[label].values())
    claim = re.search(r"three controllers F, the same e_∞ to ([\d.e+-]+) rad", DOC)
    assert claim and float(claim.group(1)) == float(f"{worst:.0e}")
    assert re.search(r"^\| eq\. \(33\): case C's e_∞ \"is independent of the controller F\" \| reproduced \|", DOC,
                     re.M)


def test_wallen_case_d_with_q_is_the_lemma_3_error():
    """Case D with Q != 1 on the FMU against Section VI-D's e_∞ computed without it (lifted (28), and the
    DFT form); recomputed (60 trials and the 2001 x 2001 solve, a few seconds) and held to the doc's digits."""
    from cosim.learners.operators import q_response
    from cosim.models import two_mass_closed_loop

    result = paper.wallen_case_d_q()
    rms = result["rms"]
    printed = _doc_rows("### Case D with Q ≠ 1: the asymptotic error of Section VI-D")
    assert printed[0][1] == f"{rms['e0']:.4e}"
    assert printed[1][1] == f"{rms['run']:.6e}"
    assert printed[2][1:] == [f"{rms['lifted']:.6e}", f"{result['run_vs_lifted']:.1e}"]
    assert printed[3][1:] == [f"{rms['fft']:.6e}", f"{result['run_vs_fft']:.1e}"]
    assert [row[2] for row in printed[4:]] == [f"{v:.1e}" for v in result["run_vs_fft_inside"].values()]
    # the lifted Q, built from scipy's Butterworth, is the learner's filter to the rounding of an N-term sum
    n = len(result["r"])
    assert result["q_check"] <= n * np.finfo(float).eps * 2
    # the claim: the run is at the formula's e_∞ to what is left of its convergence — the last change over
    # (1 - rho), rho = sup |Q (1 - L T_uz)| on the unit circle the contraction per iteration — twice for the
    # lifted solve's own rounding
    q = paper.WALLEN_Q
    w = np.linspace(0, np.pi, 4001)
    T = two_mass_closed_loop().T_uz.frequency_response(w)
    rho = np.max(np.abs(q_response(q["q_cutoff"], q["q_order"], w) * (1 - q["kappa"] * np.exp(1j * w * q["delta"]) * T)))
    assert round(rho, 2) == 0.36 and "sup |Q(1 − L T_uz)| = 0.36" in DOC
    assert result["run_vs_lifted"] <= 2 * result["step"] / result["scale"] / (1 - rho)
    # Q != 1 leaves an error the iteration does not learn: far above the floor
    assert rms["run"] > 1e6 * result["step"]
    # the DFT form is the formula inside the trial: its disagreement falls away from the ends
    inside = list(result["run_vs_fft_inside"].values())
    assert result["run_vs_fft"] > inside[0] > inside[1]
    claim = re.search(r"the run is the lifted \(28\) to ([\d.e+-]+); the transfer-operator form to ([\d.e+-]+) away",
                      DOC)
    assert claim and float(claim.group(1)) == float(f"{result['run_vs_lifted']:.0e}")
    assert float(claim.group(2)) == float(f"{inside[0]:.0e}")


@pytest.mark.slow     # two eigenvalue problems of 2001 x 2001, about a minute
def test_wallen_case_d_with_q_diverges_with_the_stable_inverse_as_the_doc_says():
    """Why the case D run with Q != 1 takes a lead: with L = kappa T_uz^-1 the lifted Q (I - L T_uz) has a
    spectral radius above 1 (the doc's 8.2 and 4.5), the stable inverse's cut tail at the trial's end."""
    from cosim.filters import StableInverse
    from cosim.models import two_mass_closed_loop

    n = 2001
    T_uz = two_mass_closed_loop().T_uz
    inverse = StableInverse(T_uz)
    LT = np.column_stack([inverse(c) for c in np.eye(n)]) @ T_uz.toeplitz(n)
    Q = paper.zero_phase_matrix(paper.WALLEN_Q["q_order"], paper.WALLEN_Q["q_cutoff"], n)
    rho = [np.abs(np.linalg.eigvals(Q @ (np.eye(n) - kappa * LT))).max() for kappa in (1.0, 0.5)]
    said = re.search(r"gives ρ\(Q\(I − L T_uz\)\) = ([\d.]+) \(([\d.]+) at L = 0\.5 T_uz⁻¹\)", DOC)
    assert said and [float(x) for x in said.groups()] == [round(r, 1) for r in rho]
    assert min(rho) > 1
