"""The analyze-against-run table of `cosim bench` alone: python scripts/bench_analyze.py [--repeats K] [RECIPE...]."""

import argparse

from cosim.bench import bench_analyze, machine

parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("names", nargs="*", help="recipe file names in recipes/ (default: every run recipe)")
parser.add_argument("--repeats", type=int, default=1)
args = parser.parse_args()
print(machine())
for line in bench_analyze(False, repeats=args.repeats, names=args.names or None):
    print(line, flush=True)
