"""The analyze-against-run table of `cosim bench` alone: python scripts/bench_analyze.py [--repeats K] [RECIPE...].

Each recipe's row is printed as soon as it is measured: `cosim analyze --json` and `cosim run -q
--no-rerun` as whole processes, alternated (analyze, run, analyze, run, ...) so that a machine loaded
by others loads both alike; the medians of K of each, and their ratio (target: below 1)."""

import argparse
from pathlib import Path

from cosim.bench import bench_analyze, machine, run_recipe_names

parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("names", nargs="*", help="recipe file names in recipes/ (default: every run recipe)")
parser.add_argument("--repeats", type=int, default=3)
args = parser.parse_args()
folder = Path(__file__).resolve().parent.parent / "recipes"
names = args.names or run_recipe_names(folder)
print(machine())
faster = 0
for i, name in enumerate(names):      # one recipe at a time: each row as soon as it is measured
    lines = bench_analyze(False, repeats=args.repeats, names=[name])
    for line in (lines[:2] if i == 0 else []) + lines[2:-1]:
        print(line, flush=True)
    faster += lines[-1].startswith("1 of")
print(f"{faster} of {len(names)} recipe(s) analysed in less wall time than their run")
