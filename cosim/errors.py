"""One exception family for everything a user can get wrong, and the exit codes of the command line.

Every message is one line that names the file, key or variable, what was expected and what was
found; the CLI prints it and exits with the error's ``exit_code``, without a traceback.

Exit codes (README.md documents the same table):

======  ==========================================================================================
code    meaning
======  ==========================================================================================
0       done: every trial ran (or the tolerance was reached)
1       a bug in cosim (``cosim: internal error``); never the answer to bad input
2       a user error: a recipe, file, folder or option that cannot be used as given
3       the learning diverged (or its error stopped being finite); completed trials are kept
4       the FMU failed: it crashed, hung past its timeout, or returned a fatal status (or a
        [machine]'s controller: unreachable, no ready within its timeout, a start refused or lost)
5       every trial ran but the learning is not converging (cosim.verdict); trials and summary kept
130     interrupted (Ctrl-C); 143 terminated (SIGTERM) — completed trials are kept
======  ==========================================================================================
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable

EXIT_DONE = 0
EXIT_BUG = 1
EXIT_USER = 2
EXIT_DIVERGED = 3
EXIT_FMU_FAILED = 4
EXIT_NOT_CONVERGING = 5
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143


class CosimError(Exception):
    """A user-facing error: its message is the whole story."""

    exit_code = EXIT_USER


class BuildError(CosimError):
    """A bundled plant FMU could not be generated or compiled."""


class RecipeError(CosimError):
    """A recipe that cannot be run as written."""


class PlantError(CosimError):
    """An FMU could not be opened, configured or stepped as the recipe asks (a user error)."""


class FmuFailure(PlantError):
    """The FMU itself failed while it ran: a native crash, a hang past its timeout, a fatal status."""

    exit_code = EXIT_FMU_FAILED


class ResultsError(CosimError):
    """A run or sweep folder that cannot be written, or whose contents do not match what made them."""


def did_you_mean(name: str, candidates: Iterable[str]) -> str:
    """Return `` (did you mean 'x'?)`` for the closest candidate, or ``""`` when none is close.

    A candidate is close when its whole name is (difflib, cutoff 0.6), when it starts with ``name``
    or equals it up to case, or when its last component (after the last ``.``, as in Modelica's
    ``Axis1.kp``) is close to ``name``: a bare ``kp`` gets ``Axis1.kp``.
    """
    candidates = list(candidates)
    close = difflib.get_close_matches(name, candidates, n=1, cutoff=0.6)
    if not close and name:
        # an abbreviation ('ref' for 'reference') or a case slip is close too
        close = [c for c in candidates if c.lower().startswith(name.lower()) or c.lower() == name.lower()][:1]
    if not close and name:
        # a name given without its dotted path: match it against each candidate's last component
        last = {}
        for c in candidates:
            last.setdefault(c.rsplit(".", 1)[-1].lower(), c)
        exact = last.get(name.rsplit(".", 1)[-1].lower())
        near = difflib.get_close_matches(name.rsplit(".", 1)[-1].lower(), list(last), n=1, cutoff=0.6)
        close = [exact] if exact is not None else [last[near[0]]] if near else []
    return f" (did you mean '{close[0]}'?)" if close else ""
