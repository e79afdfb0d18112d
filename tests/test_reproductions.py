"""scripts/reproductions.py at its --quick sizes: every section is computed and written, so the
script that docs/reproductions.md comes from cannot rot (about a minute)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow     # every paper's numbers again, a minute: each is asserted by its own test too
def test_reproductions_script_runs_and_writes_every_section(tmp_path):
    output = tmp_path / "docs" / "reproductions.md"
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "reproductions.py"), "--quick", "--workers", "2",
                           "--output", str(output)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    text = output.read_text()
    for heading in ("Butcher et al., Table 1", "The paper's numbering", "every reading of ‖ε₁₀‖₂",
                    "zero-phase filter's edges", "Tables 2 and 3", "Fig. 4", "Norrlöf & Gunnarsson, Example 1", "designs 1, 2, 3a, 3b",
                    "cases A–D", "NOILC and F-NOILC", "Fig. 7", "L' at t = 0", "Tables 2–3 on model (57)",
                    "Design 1: the δ", "Claims, paper by paper"):
        assert heading in text, heading
    for image in re.findall(r"\]\((images/[^)]+\.png)\)", text):
        assert (output.parent / image).stat().st_size > 5000, image
    assert len(re.findall(r"\]\((images/[^)]+\.png)\)", text)) == 5
    # the Table 1 rows all have numbers, the readings their three columns, Table 3 its three rows
    assert len(re.findall(r"^\| (standard|forgetting|decreasing|low-pass)[^|]*\| 0\.\d{4} \| 0\.\d{4} ± ", text,
                          re.M)) == 10
    assert "nan" not in text.lower().replace("nanometre", "")
    # Fig. 4's crossing is computed, near the paper's 424 Hz (model (57) is printed to 4 digits)
    crossing = float(re.search(r"first reaches 1 at ([\d.]+) Hz", text).group(1))
    assert 415 < crossing < 435
    # The standard row's documented reason, computed without Monte-Carlo error (so the same at --quick):
    # reading B's exact expectation puts all nine rows' norms within 3 of the paper's own standard error
    reading_b = re.search(r"^\| B: eq\. \(31\) as printed[^|]*\|(.*)\| (\d+) \|$", text, re.M)
    assert reading_b and reading_b.group(2) == "9", reading_b and reading_b.group(0)
    zs = [float(z) for z in re.findall(r"\(([+-]\d+\.\d)\)", reading_b.group(1))]
    assert len(zs) == 9 and max(map(abs, zs)) <= 3, zs
    # and the exact moments are those of the sweep: every row of the quick sweep within 3 of its own
    # standard error of the exact expectation (an independent check of LiftedButcher.moments on the FMU)
    draws = re.search(r"exact expectation, row by row: (.+?)\.$", text, re.M).group(1)
    sweep_z = [float(z) for z in re.findall(r" ([+-]\d+\.\d)", draws)]
    assert len(sweep_z) == 9 and max(map(abs, sweep_z)) <= 3, draws
    # every paper has its table of claims, each claim with one of the three verdicts
    claims = text[text.index("## Claims, paper by paper"):]
    assert [h for h in re.findall(r"^### (.+)$", claims, re.M)] == ["Norrlöf & Gunnarsson", "Wallén et al.",
                                                                    "Butcher et al.", "Ratcliffe et al."]
    cell = r"((?:[^|\\]|\\.)+)"                         # a cell: no unescaped |
    verdicts = [m[1] for m in re.findall(rf"^\| {cell} \| {cell} \| {cell} \|$", claims, re.M) if m[1] != "verdict"]
    assert len(verdicts) >= 20 and all(re.search(r"reproduced|explained|not attempted", v) for v in verdicts)
