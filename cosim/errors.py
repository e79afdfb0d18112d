"""One exception family for everything a user can get wrong.

Every message is one line that names the file, key or variable, what was expected and what was
found; the CLI prints it and exits with code 2, without a traceback.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class CosimError(Exception):
    """A user-facing error: its message is the whole story."""

    exit_code = 2


class BuildError(CosimError):
    """A bundled plant FMU could not be generated or compiled."""


class RecipeError(CosimError):
    """A recipe that cannot be run as written."""


class PlantError(CosimError):
    """An FMU could not be opened, configured or stepped."""


def did_you_mean(name: str, candidates: Iterable[str]) -> str:
    """Return `` (did you mean 'x'?)`` for the closest candidate, or ``""`` when none is close."""
    candidates = list(candidates)
    close = difflib.get_close_matches(name, candidates, n=1, cutoff=0.6)
    if not close and name:
        # an abbreviation ('ref' for 'reference') or a case slip is close too
        close = [c for c in candidates if c.lower().startswith(name.lower()) or c.lower() == name.lower()][:1]
    return f" (did you mean '{close[0]}'?)" if close else ""
