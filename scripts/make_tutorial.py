"""Write docs/tutorial.ipynb from the cells below and execute it, so that its outputs are committed.

    .venv/bin/python scripts/make_tutorial.py

(tests/test_tutorial.py executes the committed notebook again, headless.)"""

from pathlib import Path

import nbformat
from nbclient import NotebookClient

DOCS = Path(__file__).resolve().parent.parent / "docs"

CELLS = [
    ("md", """# cosim from Python: a tutorial

This notebook runs an ILC recipe, plots its convergence, changes the learner, asks whether a design
will converge, and runs a short parameter sweep — all through the Python API of `cosim`
(`cosim.load_recipe`, `cosim.run`, `cosim.analyze`, `cosim.sweep`). Every function takes a recipe file,
a `dict` of the same tables, or a loaded recipe. The sizes are kept small so that the notebook runs in
well under a minute (it is executed by the test suite)."""),
    ("code", """import tempfile
from pathlib import Path

import matplotlib.pyplot as plt

import cosim
from cosim.errors import RecipeError

RECIPES = Path("..") / "recipes"
OUT = Path(tempfile.mkdtemp(prefix="cosim-tutorial-"))   # run folders go here, not into docs/"""),
    ("md", """## 1. Run a recipe

`two_mass_heuristic` is the flexible two-mass joint of Wallén et al. (2009) with the heuristic update
$u_{k+1} = Q(u_k + \\kappa\\, q^{\\delta} e_k)$, learning from the measured motor angle. `cosim.run` returns
a `Run`: its metrics are a pandas DataFrame, one row per trial."""),
    ("code", """recipe = cosim.load_recipe(RECIPES / "two_mass_heuristic.toml")
run = cosim.run(recipe, trials=6, output=OUT / "heuristic", rerun=False)
print(run)
run.metrics[["trial", "e_rms", "z_rms", "e_V2"]]"""),
    ("md", """Trial $k$'s signals are a DataFrame too (`r[c]`, `u[c]`, `y[c]`, `e[c]`, ... per channel $c$):"""),
    ("code", """last = run.trial(5)
fig, ax = plt.subplots(figsize=(7, 2.5))
ax.plot(last["time"], last["r[0]"], label="r")
ax.plot(last["time"], last["y[0]"], "--", label="y (trial 5)")
ax.set_xlabel("t [s]"); ax.legend();"""),
    ("md", """## 2. Plot the convergence"""),
    ("code", """fig, ax = plt.subplots(figsize=(7, 3))
ax.semilogy(run.metrics["trial"], run.metrics["e_rms"], "o-", label="learning error r - y")
ax.semilogy(run.metrics["trial"], run.metrics["z_rms"], "s-", label="controlled error r - z")
ax.set_xlabel("trial k"); ax.set_ylabel("RMS [rad]"); ax.legend();"""),
    ("md", """## 3. Change the learner

A recipe is a dict of tables: change a key and run again. Here the learning gain is halved; the
same checks and one-line errors apply as for a TOML file (try `kapa` instead of `kappa`)."""),
    ("code", """tables = dict(recipe.raw, learner={**recipe.raw["learner"], "kappa": 0.5}, run={"name": "half_gain"})
half = cosim.run(cosim.load_recipe(tables, base=RECIPES), trials=6, output=OUT / "half", rerun=False)
fig, ax = plt.subplots(figsize=(7, 3))
for label, r in (("kappa = 1", run), ("kappa = 0.5", half)):
    ax.semilogy(r.metrics["trial"], r.metrics["e_rms"], "o-", label=label)
ax.set_xlabel("trial k"); ax.set_ylabel("learning RMS"); ax.legend();"""),
    ("code", """try:
    cosim.load_recipe(dict(recipe.raw, learner={"kind": "heuristic", "kapa": 1.0}))
except RecipeError as exc:
    print(exc)"""),
    ("md", """## 4. Will it converge? `cosim.analyze`

The report of `cosim analyze --json`, as data: per channel, the spectral radius `rho` of the lifted
ILC system (Theorem 1 of Norrlöf & Gunnarsson: stable iff < 1), its largest singular value `sigma`
(monotone convergence if < 1) and the frequency condition (11). For Example 1, with $L = \\kappa q$ and
$Q = 1$, $H = I - \\kappa T$ is lower triangular with diagonal $1 - 0.09516\\,\\kappa$: at $\\kappa = 1$,
$\\rho = 0.90484$, and the $\\kappa$ ranges of Theorem 1 and of (11) are about 21 and 2."""),
    ("code", """report = cosim.analyze(RECIPES / "norrlof_example1.toml")
entry = report["channels"][0][0]
{key: entry[key] for key in ("rho", "sigma", "frequency", "kappa_stable", "kappa_monotone", "verdict")}"""),
    ("md", """## 5. A short sweep

`cosim.sweep` runs a grid of recipe keys (and Monte-Carlo runs); its statistics are a DataFrame.
Norrlöf & Gunnarsson's Example 1 is monotone for $\\kappa < 2$ (try 3: stable in the limit, but its
error grows for several trials first, and the run's divergence check stops it):"""),
    ("code", """sweep = cosim.sweep(RECIPES / "norrlof_example1.toml", runs=1, grid={"learner.kappa": [0.5, 1.0, 1.9]},
                    trials=8, output=OUT / "sweep")
stats = sweep.stats
table = stats.pivot(index="trial", columns="label", values="norm2")
table.plot(logy=True, marker="o", figsize=(7, 3), ylabel="||e_k||_2");
table.round(4)"""),
    ("md", """The machine, at last: `cosim.Session(recipe, output)` gives `session.next_input()` to apply and takes
`session.record(measured)` after each experiment (see the guide's page *Manual iterations on a machine*, docs/manual.md)."""),
]


def build() -> nbformat.NotebookNode:
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_markdown_cell(src) if kind == "md" else nbformat.v4.new_code_cell(src)
                for kind, src in CELLS]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    return nb


if __name__ == "__main__":
    nb = build()
    NotebookClient(nb, timeout=120, kernel_name="python3", resources={"metadata": {"path": str(DOCS)}}).execute()
    nbformat.write(nb, DOCS / "tutorial.ipynb")
    print(DOCS / "tutorial.ipynb")
