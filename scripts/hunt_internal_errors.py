"""Hunt for internal errors: run ``cosim run``/``analyze``/``sweep`` over many mutated bundled recipes and
print every outcome that ends in exit 1 (``cosim: internal error``), which bad input must never reach.

Not a test (it takes minutes and its mutations are broad on purpose); tests/test_fuzz_recipes.py and
tests/test_hostile_inputs.py lock in what it found.  Usage::

    python scripts/hunt_internal_errors.py [--commands run,analyze,sweep] [--recipes lti,two_mass] [--quick]

Each case runs in this process through ``cosim.cli.main`` (milliseconds to a second each), under an
address-space limit so that a huge allocation fails at once as a MemoryError instead of swapping, and
an alarm per case so a hang is reported too.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import io
import math
import os
import resource
import signal
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cosim.cli import main  # noqa: E402

# Values a careless or hostile user might write for any key.
HOSTILE = [math.nan, math.inf, -math.inf, 0, -1, 0.0, -1.5, 1e-300, 1e300, 10**12, 2**63, 10**30, 4294967297,
           True, "", "x\x00y", "ü\n", [], [math.nan], [1e300, -1e300], [[1.0]], {}, {"a": 1}, 12, 1e-12]
# Per kind of value, extra ones (a list of numbers gets list mutations, etc.)
LIST_HOSTILE = [[0.0], [1.0, math.nan], [math.inf], [1e308, 1e308], list(range(200)), [0.0] * 3, ["a"]]


class Timeout(Exception):
    pass


def _alarm(signum, frame):
    raise Timeout()


def run_case(argv: list[str], seconds: int) -> tuple[int, str]:
    out, err = io.StringIO(), io.StringIO()
    signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(seconds)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(argv)
    except Timeout:
        return -1, "timeout"
    except SystemExit as exc:
        return int(exc.code or 0), err.getvalue()
    finally:
        signal.alarm(0)
    return code, err.getvalue()


def mutations(raw: dict, quick: bool):
    """(label, mutated recipe table): every key of every section, and a few unknown keys."""
    for section, table in raw.items():
        if not isinstance(table, dict):
            continue
        for key, value in table.items():
            values = HOSTILE + (LIST_HOSTILE if isinstance(value, list) else [])
            if quick:
                values = values[::3]
            for v in values:
                new = copy.deepcopy(raw)
                new[section][key] = v
                yield f"[{section}] {key} = {v!r}", new
            if isinstance(value, dict):
                for sub in value:
                    for v in HOSTILE[:: 3 if quick else 1]:
                        new = copy.deepcopy(raw)
                        new[section][key][sub] = v
                        yield f"[{section}] {key}.{sub} = {v!r}", new
            if isinstance(value, list) and value and all(isinstance(x, (int, float)) for x in value):
                for v in (math.nan, math.inf, 1e300, -1e300):
                    new = copy.deepcopy(raw)
                    new[section][key][0] = v
                    yield f"[{section}] {key}[0] = {v!r}", new
        for v in (1, math.nan, "x"):
            new = copy.deepcopy(raw)
            new[section]["bogus_key"] = v
            yield f"[{section}] bogus_key = {v!r}", new


def to_toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int):
        return str(value) if -(2**63) <= value < 2**63 else repr(float(value))   # TOML integers are 64-bit
    if isinstance(value, str):
        return '"' + "".join(c if c.isprintable() and c not in '"\\' else f"\\u{ord(c):04x}" for c in value) + '"'
    if isinstance(value, list):
        return "[" + ", ".join(to_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f'"{k}" = {to_toml(v)}' for k, v in value.items()) + " }"
    raise TypeError(value)


def dump(raw: dict) -> str:
    lines = []
    for section, table in raw.items():
        lines.append(f"[{section}]")
        for key, value in table.items():
            lines.append(f'"{key}" = {to_toml(value)}')
    return "\n".join(lines) + "\n"


def main_() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--commands", default="run,analyze,sweep")
    parser.add_argument("--recipes", default="")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--trace", help="append each case's label to this file before it runs (to find a crash)")
    parser.add_argument("--files", nargs="*", default=[], help="more recipe files to mutate (e.g. one with a [sweep])")
    parser.add_argument("--timeout", type=int, default=60)
    parser.add_argument("--memory-gib", type=float, default=10.0)
    args = parser.parse_args()
    limit = int(args.memory_gib * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    commands = args.commands.split(",")
    recipes = sorted(p for p in (ROOT / "recipes").glob("*.toml")     # a [machine]'s needs its controller
                     if "\n[machine]" not in "\n" + p.read_text())
    if args.recipes:
        recipes = [p for p in recipes if any(p.stem.startswith(r) for r in args.recipes.split(","))]
    recipes += [Path(f).resolve() for f in args.files]
    found, total = 0, 0
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for path in recipes:
            raw = tomllib.loads(path.read_text())
            for label, new in mutations(raw, args.quick):
                case = total     # a fresh output folder per case: no earlier case's trials in it
                if not (label.startswith("[log]") or "log" in new):
                    new["log"] = {"rerun": False, "plot": False}    # rerun's threads are not what is hunted
                recipe = tmp / path.name
                try:
                    recipe.write_text(dump(new))
                except (TypeError, UnicodeEncodeError):
                    continue
                for command in commands:
                    if command == "sweep" and "sweep" not in new:
                        continue
                    argv = {"run": ["run", recipe, "--trials", "2", "-q", "--output", tmp / f"out{case}"],
                            "analyze": ["analyze", recipe],
                            "sweep": ["sweep", recipe, "--runs", "2", "--trials", "2", "-q", "--output",
                                      tmp / f"sweep{case}"]}[command]
                    total += 1
                    if args.trace:
                        with open(args.trace, "a") as fh:
                            fh.write(f"{path.stem}: {command}: {label}\n")
                    code, err = run_case([str(a) for a in argv], args.timeout)
                    lines = [x for x in err.splitlines() if x.strip() and not x.startswith("cosim sweep: point")]
                    bad = code in (1, -1) or "Traceback" in err or (code not in (0,) and len(lines) != 1)
                    if bad:
                        found += 1
                        print(f"{path.stem}: cosim {command}: {label}: exit {code}: {err.strip()[-400:]}", flush=True)
    print(f"{found} bad outcome(s) in {total} cases", flush=True)
    return 1 if found else 0


if __name__ == "__main__":
    os.environ.setdefault("COSIM_CACHE_DIR", str(Path(tempfile.gettempdir()) / "cosim-hunt-cache"))
    raise SystemExit(main_())
