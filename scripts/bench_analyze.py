"""The analyze-against-run table of `cosim bench` alone: python scripts/bench_analyze.py [--repeats K] [RECIPE...]."""

import argparse

from cosim.bench import bench_analyze, machine

parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("names", nargs="*", help="recipe file names in recipes/ (default: every run recipe)")
parser.add_argument("--repeats", type=int, default=1)
args = parser.parse_args()
print(machine())
if not args.names:
    for line in bench_analyze(False, repeats=args.repeats):
        print(line, flush=True)
else:
    for i, name in enumerate(args.names):      # one recipe at a time: each row as soon as it is measured
        lines = bench_analyze(False, repeats=args.repeats, names=[name])
        for line in (lines[:2] if i == 0 else []) + lines[2:-1]:
            print(line, flush=True)
