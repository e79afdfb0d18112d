"""The Python API (cosim.load_recipe, run, sweep, analyze, open_plant, learners.make): documented,
light to import, and giving exactly what the command line gives."""

import dataclasses
import inspect
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim.cli import main
from cosim.errors import RecipeError

RECIPES = Path(__file__).resolve().parent.parent / "recipes"
# recipes whose point is a [sweep] (Monte-Carlo statistics) are exercised by the sweep tests
# robot_joints_gauss_newton: 50 s of FMU Jacobians; the others' plant and learner kind run in a cheaper twin
# here: lpmsm_constrained in gantry_constrained, gantry_noilc (3 x 2000) in gantry_noilc_clipped,
# robot_joints_design3a in design3b, robot_joints_design2 in design2_fast, lpmsm_basis in two_mass_basis
SLOW = {"robot_joints_gauss_newton", "lpmsm_constrained", "gantry_noilc", "robot_joints_design3a",
        "robot_joints_design2", "lpmsm_basis",
        "gantry_fnoilc_fig7"}   # 60 trials of gantry_fnoilc with quantization (the FMU parameter runs in test_gantry)
BUNDLED = [pytest.param(p, marks=pytest.mark.slow) if p.stem in SLOW else p
           for p in sorted(p for p in RECIPES.glob("*.toml") if "\n[sweep]" not in "\n" + p.read_text()
                           and "\n[machine]" not in "\n" + p.read_text())]   # a machine's: tests/test_machine.py


def _documented_parameters(doc: str, heading: str = "Parameters") -> set[str]:
    """The names listed in a numpydoc "Parameters" section (``a, b : type`` lines, ``**kw``)."""
    section = re.search(heading + r"\n\s*-+\n(.*?)(?:\n\s*\n\s*[A-Z][a-z]+\n\s*-+\n|\Z)", doc, re.S)
    if not section:
        return set()
    names = set()
    for line in section.group(1).splitlines():
        if line.strip() and len(line) - len(line.lstrip()) == len(section.group(1).splitlines()[0]) - len(
                section.group(1).splitlines()[0].lstrip()):
            head = line.split(" : ")[0]
            names |= {n.strip().lstrip("*") for n in head.split(",")}
    return names


def _check_documented(name: str, obj) -> None:
    doc = inspect.getdoc(obj)
    assert doc and len(doc) > 20, f"{name} has no docstring"
    try:
        params = [p for p in inspect.signature(obj).parameters.values() if p.name not in ("self", "cls")]
    except (TypeError, ValueError):
        return
    if params:
        documented = _documented_parameters(doc)
        if dataclasses.is_dataclass(obj):      # a dataclass's fields are its attributes, in numpydoc
            documented |= _documented_parameters(doc, "Attributes")
        missing = [p.name for p in params if p.name not in documented]
        assert not missing, f"{name}: parameters {missing} are not in its docstring's Parameters section"


PUBLIC = [n for n in cosim.__all__ if n not in ("__version__", "learners")]


@pytest.mark.parametrize("name", PUBLIC)
def test_every_public_name_has_a_docstring_with_its_parameters(name):
    obj = getattr(cosim, name)
    if name in ("sweep", "compare", "export"):   # cosim.sweep is the module cosim.sweep, callable as cosim.api.sweep
        assert type(obj).__call__ is getattr(cosim.api, name) and obj.__name__ == f"cosim.{name}"
        obj = getattr(cosim.api, name)
    _check_documented(f"cosim.{name}", obj)
    if inspect.isclass(obj):
        for attr, member in vars(obj).items():
            if attr.startswith("_"):
                continue
            target = member.fget if isinstance(member, property) else member
            if callable(target):
                _check_documented(f"cosim.{name}.{attr}", target)


@pytest.mark.parametrize("name", ["make", "register", "registered_learners", "Problem"])
def test_the_learner_registry_is_documented(name):
    _check_documented(f"cosim.learners.{name}", getattr(cosim.learners, name))


def test_import_cosim_is_light():
    code = ("import sys, cosim; heavy = [m for m in ('pandas', 'scipy.signal', 'rerun', 'fmpy', 'cosim.learners') "
            "if m in sys.modules]; print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_a_dict_recipe_gets_the_toml_recipes_one_line_errors(tmp_path):
    text = '[plant]\nfmu = "two_mass"\n[reference]\nsamples = 100\nkind = "one_minus_cosine"\n[learner]\nkind = "heuristic"\nkapa = 1.0\n'
    path = tmp_path / "bad.toml"
    path.write_text(text)
    import tomllib

    with pytest.raises(RecipeError) as from_file:
        cosim.load_recipe(path)
    with pytest.raises(RecipeError) as from_dict:
        cosim.load_recipe(tomllib.loads(text))
    assert str(from_file.value) == f"{path}: [learner] (heuristic): unknown key 'kapa' (did you mean 'kappa'?); " \
        "known keys are: kappa, delta, q_cutoff, q_order, u0"
    assert str(from_dict.value) == "<dict>" + str(from_file.value)[len(str(path)):]
    with pytest.raises(RecipeError, match=r"^<dict>: unknown section \[learnr\] \(did you mean 'learner'\?\)"):
        cosim.load_recipe({"learnr": {}})
    ok = cosim.load_recipe(tomllib.loads(text.replace("kapa", "kappa")))
    assert ok.learner.params.kappa == 1.0 and ok.run.name == "recipe"


def test_learners_make_checks_its_keys_as_a_recipe_does():
    t = np.arange(50) * 0.01
    problem = cosim.learners.Problem(reference=np.sin(t)[:, None], time=t, step=0.01)
    learner = cosim.learners.make("heuristic", problem, kappa=0.5, delta=0)
    e = np.ones((50, 1))
    # heuristic with Q = 1, delta = 0: u_{k+1} = u_k + kappa e_k
    np.testing.assert_array_equal(learner.update(0, np.zeros((50, 1)), e, None), 0.5 * e)
    with pytest.raises(RecipeError, match=r"^learner 'heuristic': unknown key 'kapa' \(did you mean 'kappa'\?\)"):
        cosim.learners.make("heuristic", problem, kapa=0.5)
    with pytest.raises(RecipeError, match=r"unknown learner 'heuristc' \(did you mean 'heuristic'\?\)"):
        cosim.learners.make("heuristc", problem)
    with pytest.raises(RecipeError, match=r"^learner 'heuristic' kappa: expected"):
        cosim.learners.make("heuristic", problem, kappa="big")


@pytest.mark.parametrize("recipe", BUNDLED, ids=lambda p: p.stem)
def test_cli_and_api_give_the_same_trials(recipe, tmp_path):
    assert main(["run", str(recipe), "--trials", "2", "--output", str(tmp_path / "cli"), "--no-rerun", "-q"]) in (0, 3)
    run = cosim.run(recipe, trials=2, output=tmp_path / "api", rerun=False)
    assert run.output == tmp_path / "api"
    cli = cosim.Run(tmp_path / "cli")
    assert run.trials == cli.trials >= 1 and run.status == cli.status
    for k in range(run.trials):
        name = f"trials/trial_{k:05d}.parquet"
        assert (tmp_path / "api" / name).read_bytes() == (tmp_path / "cli" / name).read_bytes()
    frame = run.metrics
    assert list(frame["trial"]) == list(range(run.trials))
    np.testing.assert_array_equal(frame["e_rms"], [row["e_rms"] for row in cli.summary["metrics"]])
    last = run.trial(run.trials - 1)
    arrays = run.arrays(run.trials - 1)
    np.testing.assert_array_equal(last["e[0]"].to_numpy(), arrays["e"][:, 0])
    # the RMS in the metrics is that of the stored learning error
    e = np.column_stack([last[c] for c in last.columns if c.startswith("e[")])
    assert frame["e_rms"].iloc[-1] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-12)


def test_analyze_returns_the_json_report_as_data(capsys):
    recipe = RECIPES / "norrlof_example1.toml"
    assert main(["analyze", str(recipe), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert json.loads(json.dumps(cosim.analyze(recipe))) == printed


def test_sweep_api_equals_the_cli(tmp_path, capsys):
    recipe = RECIPES / "norrlof_example1.toml"
    result = cosim.sweep(recipe, runs=1, grid={"learner.kappa": [0.5, 1.0]}, trials=3, output=tmp_path / "api")
    assert main(["sweep", str(recipe), "--runs", "1", "--grid", "learner.kappa=0.5,1.0", "--trials", "3",
                 "--output", str(tmp_path / "cli"), "-q"]) == 0
    assert capsys.readouterr().out.splitlines()[:-1] == result.table.splitlines()
    from cosim import sweep as module         # still the module, after the call

    assert module.run_sweep and cosim.sweep is module and isinstance(result, cosim.Sweep)
    stats = result.stats          # one row per point and trial
    assert sorted(set(stats["point"])) == [0, 1] and len(stats) == 2 * 3 and not result.failures
