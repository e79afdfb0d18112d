"""The numbers docs/reproductions.md states for Norrlöf's design 1 (the delta), Butcher's Table 2 (model
(57) itself) and Ratcliffe's Fig. 7 (the variant's parting iterations), each recomputed here by the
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
