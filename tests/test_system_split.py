"""two_mass split into its controller and mechanics FMUs (fmus/two_mass_controller, _mechanics), run by
cosim's system master: recipes/two_mass_split.toml gives two_mass_heuristic's trials.

The split is exact at the controller's samples (fmus/two_mass/README.md): Gauss–Seidel reads the
mechanics' angles at t_n (no direct feedthrough), sets the controller's measured angle and reference,
reads its torque (direct feedthrough) and sets it on the mechanics before both step — the monolithic
FMU's own order within a sample.  The system is a feedback loop, so it runs in the native system loop
(or the Python master), not as whole trials per component."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from cosim.cli import main

RECIPES = Path(__file__).resolve().parent.parent / "recipes"


def test_the_split_recipe_gives_the_monolithic_trials_to_1e_12(tmp_path):
    runs = {}
    for name, recipe in (("split", RECIPES / "two_mass_split.toml"),
                         ("whole", RECIPES / "two_mass_heuristic.toml")):
        assert main(["run", str(recipe), "--trials", "3", "--output", str(tmp_path / name), "--no-rerun", "-q"]) == 0
        runs[name] = pd.read_parquet(tmp_path / name / "trials")
    split, whole = runs["split"], runs["whole"]
    assert sorted(set(split.trial)) == [0, 1, 2]
    for column in ("r[0]", "u[0]", "y[0]", "z[0]", "e[0]"):
        a, b = split[column].to_numpy(), whole[column].to_numpy()
        assert np.max(np.abs(b)) > 0 or column == "u[0]"
        assert np.max(np.abs(a - b)) <= 1e-12, (column, np.max(np.abs(a - b)))
    assert np.max(np.abs(split["u[0]"].to_numpy())) > 1e-3        # the learner did move u
    # the split's own signals: the controller's torque is the monolithic FMU's motor_torque
    assert np.max(np.abs(split["out:ctrl.torque"].to_numpy() - whole["out:motor_torque"].to_numpy())) <= 1e-12
