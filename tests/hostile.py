"""The harness of the hostile-input corpus: run cosim as a careless or hostile user would, then check
that it answered as a trustworthy tool must.

Every case of the corpus (``tests/test_hostile_*.py``) asserts, through :func:`assert_refused` or
:func:`assert_ok`:

- the exit code (see ``cosim.errors``: 2 user error, 3 diverged, 4 the FMU failed, 130/143 stopped);
- a single line on stderr, starting ``cosim: ``, with no traceback and no ``internal error``;
- with a :class:`TreeGuard`, nothing written, changed or deleted outside the run and cache folders;
- with :func:`assert_trials_intact`, every completed trial file readable and holding its own trial.

:func:`cli` calls ``cosim.cli.main`` in this process (milliseconds a case); :func:`cosim_process`
starts the real ``python -m cosim`` (for signals, hangs and anything that may kill a process).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pyarrow.parquet as pq

from cosim.cli import main

ROOT = Path(__file__).resolve().parent.parent


@dataclass
class Outcome:
    code: int
    out: str
    err: str

    @property
    def err_lines(self) -> list[str]:
        return [line for line in self.err.splitlines() if line.strip()]


def cli(argv: list[str], cwd: Path | None = None) -> Outcome:
    """``cosim ARGV`` in this process (from ``cwd``), with stdout and stderr captured."""
    out, err = io.StringIO(), io.StringIO()
    old = Path.cwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main([str(a) for a in argv])
            except SystemExit as exc:          # argparse's own exit, as the real command would end
                code = exc.code if isinstance(exc.code, int) else 1
    finally:
        os.chdir(old)
    return Outcome(code, out.getvalue(), err.getvalue())


def cosim_process(argv: list[str], cwd: Path | None = None, timeout: float = 120, env: dict | None = None,
                  **popen) -> Outcome:
    """The real command, ``python -m cosim ARGV``, in its own process."""
    full_env = {**os.environ, **(env or {})}
    result = subprocess.run([sys.executable, "-m", "cosim", *[str(a) for a in argv]], cwd=cwd, env=full_env,
                            capture_output=True, text=True, timeout=timeout, **popen)
    return Outcome(result.returncode, result.stdout, result.stderr)


def assert_one_line(outcome: Outcome) -> str:
    """The stderr of a failed command: exactly one line, from cosim, no traceback, no internal error."""
    lines = outcome.err_lines
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}:\n{outcome.err}"
    line = lines[0]
    assert line.startswith("cosim: "), line
    assert "Traceback" not in outcome.err and "internal error" not in line, outcome.err
    return line


def assert_refused(outcome: Outcome, code: int = 2, match: str | None = None) -> str:
    """A refusal: ``code``, one clean line on stderr, and (optionally) ``match`` (a regex) in it."""
    import re

    line = assert_one_line(outcome)
    assert outcome.code == code, f"exit {outcome.code}, expected {code}: {line}"
    if match is not None:
        assert re.search(match, line), f"{match!r} not in: {line}"
    return line


def assert_ok(outcome: Outcome) -> None:
    assert outcome.code == 0, f"exit {outcome.code}: {outcome.err}"
    assert "Traceback" not in outcome.err and "internal error" not in outcome.err, outcome.err


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class TreeGuard:
    """What a command did to the files under ``roots``, outside the folders it may write (``allowed``).

    ``with TreeGuard(tmp_path, allowed=[tmp_path / "runs"]) as guard: ...`` then ``guard.assert_untouched()``."""

    def __init__(self, *roots: Path, allowed: list[Path] = ()):
        self.roots = [Path(r).resolve() for r in roots]
        self.allowed = [Path(a).resolve() for a in allowed]
        self.before: dict[Path, str] = {}

    def _snapshot(self) -> dict[Path, str]:
        files = {}
        for root in self.roots:
            for dirpath, dirnames, filenames in os.walk(root):
                here = Path(dirpath)
                if any(here == a or a in here.parents for a in self.allowed):
                    dirnames[:] = []
                    continue
                for name in filenames:
                    path = here / name
                    try:
                        files[path] = _digest(path) if path.is_file() else "special"
                    except OSError:
                        files[path] = "unreadable"
        return files

    def __enter__(self) -> TreeGuard:
        self.before = self._snapshot()
        return self

    def __exit__(self, *exc) -> None:
        self.after = self._snapshot()

    def changes(self) -> list[str]:
        after = getattr(self, "after", None) or self._snapshot()
        out = [f"deleted {p}" for p in self.before if p not in after]
        out += [f"created {p}" for p in after if p not in self.before]
        out += [f"changed {p}" for p in self.before if p in after and after[p] != self.before[p]]
        return sorted(out)

    def assert_untouched(self) -> None:
        changes = self.changes()
        assert not changes, "files outside the run and cache folders were touched:\n" + "\n".join(changes)


def assert_trials_intact(run_dir: Path, count: int | None = None) -> int:
    """Every ``trials/trial_<k>.parquet`` reads back, holds only trial k, and k runs 0..n-1 without a gap.

    Returns the number of trials; with ``count``, asserts it."""
    files = sorted((Path(run_dir) / "trials").glob("trial_*.parquet"))
    for k, path in enumerate(files):
        assert path.name == f"trial_{k:05d}.parquet", f"trial files have a gap at {k}: {path.name}"
        column = pq.read_table(path, columns=["trial"]).column("trial").to_pylist()
        assert column and set(column) == {k}, f"{path} holds trial(s) {sorted(set(column))}, not {k}"
    if count is not None:
        assert len(files) == count, f"{len(files)} trial files in {run_dir}, expected {count}"
    return len(files)


def write_recipe(folder: Path, text: str, name: str = "recipe.toml") -> Path:
    """A recipe file in ``folder`` (created)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(text)
    return path


# A small recipe on the lti plant (Norrlöf's Example 1): a trial takes microseconds.
SMALL_RECIPE = """\
[run]
trials = {trials}

[plant]
fmu = "lti"
ilc_enters = "input"

[reference]
samples = 101
kind = "point_to_point"
positions = [0.0, 1.0, 0.0]
start = 0.5
move_time = 3.0
dwell = 2.0

[learner]
kind = "heuristic"
kappa = 1.0
delta = 1
"""
