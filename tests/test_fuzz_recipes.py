"""Property-based fuzzing of recipes: whatever TOML value lands in whatever key, cosim answers with a
user error naming the recipe (exit 2), or runs -- never with an internal error (exit 1).

Arbitrary TOML values (strings with NUL and unicode, huge, negative, NaN and infinite floats, integers
beyond 64 bits, booleans, dates, lists, nested tables) replace every key of every section of the
bundled recipes, an entry of their lists, or are added as unknown keys; the recipe is then checked
(``recipe_from_dict``) and made concrete (``loop.prepare``: the plant opened, reference, model and
learner built), and on the fast ``lti`` plant also run for two trials.

Profiles: ``ci`` (the default, derandomized so CI is stable, well under a minute) and ``thorough``
(``COSIM_FUZZ_PROFILE=thorough``, thousands of examples, random).
"""

from __future__ import annotations

import copy
import math
import os
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cosim.errors import CosimError
from cosim.loop import prepare, run_recipe
from cosim.recipe import recipe_from_dict

ROOT = Path(__file__).resolve().parent.parent
RECIPES = {p.stem: tomllib.loads(p.read_text()) for p in sorted((ROOT / "recipes").glob("*.toml"))}

settings.register_profile("ci", max_examples=300, deadline=None, derandomize=True, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.register_profile("thorough", max_examples=3000, deadline=None, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
PROFILE = os.environ.get("COSIM_FUZZ_PROFILE", "ci")

scalars = st.one_of(
    st.booleans(),
    st.integers(),
    st.integers(min_value=-(2**80), max_value=2**80),
    st.sampled_from([0, 1, 2, -1, 4294967297, 2**31, 2**63 - 1, 2**63, 10**8, 10**8 + 1, 10**400]),
    st.floats(),   # NaN, inf and subnormals included
    st.sampled_from([0.0, -0.0, 1e-300, 1e-12, 0.5, 0.999999, 1.0, 1e300, 1.7976931348623157e308, math.inf,
                     -math.inf, math.nan]),
    st.text(max_size=12),   # NUL, control characters, any unicode
    st.sampled_from(["", "\x00", "lti", "reference", "heuristic", "lowpass", "ü\n", "../../etc/passwd"]),
    st.dates(), st.datetimes(), st.times(),
)
toml_values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4) |
                           st.dictionaries(st.text(max_size=6), inner, max_size=3), max_leaves=6)


def like(original):
    """Values of the original's own kind, so that a mutation passes the type check and reaches the deeper
    ones (ranges known only with the plant's step, filter designs, budgets, the plant's parameters)."""
    if isinstance(original, bool):
        return st.booleans()
    if isinstance(original, int):
        return st.integers(-(10**9), 10**9) | st.sampled_from([0, 1, 2, 12, 13, 20, 21, 10**8, 10**8 + 1, 2**31, 2**32 + 1])
    if isinstance(original, float):
        return (st.floats() | st.floats(-1e6, 1e6) | st.sampled_from([math.nan, math.inf, -math.inf])
                | st.sampled_from([0.0, 1e-12, 1e-300, 1e300, 0.999999, 1.0]))
    if isinstance(original, list) and original and all(isinstance(x, (int, float)) for x in original):
        return st.lists(st.floats() | st.floats(-10, 10) | st.sampled_from([math.nan, math.inf]), max_size=6)
    if isinstance(original, str):
        return st.text(max_size=8) | st.just(original + "x")
    return toml_values


@st.composite
def mutated(draw, names=tuple(RECIPES)):
    """(recipe name, what was changed, the changed recipe table)."""
    name = draw(st.sampled_from(names))
    raw = copy.deepcopy(RECIPES[name])
    section = draw(st.sampled_from(sorted(raw) + ["bogus"]))
    table = raw.setdefault(section, {})
    how = draw(st.sampled_from(["replace", "replace", "element", "add", "section"]))
    value = draw(toml_values)
    if how == "section":
        raw[section] = value                       # a whole section replaced by anything
        return name, f"[{section}] = {value!r}", raw
    keys = sorted(k for k in table) if isinstance(table, dict) else []
    if how == "add" or not keys:
        key = draw(st.text(max_size=8) | st.sampled_from(["kind", "channels", "samples", "parameters"]))
        table[key] = value
        return name, f"[{section}] {key!r} = {value!r} (added)", raw
    key = draw(st.sampled_from(keys))
    if draw(st.booleans()):
        value = draw(like(table[key]))
    if how == "element" and isinstance(table[key], list) and table[key]:
        i = draw(st.integers(0, len(table[key]) - 1))
        table[key][i] = draw(like(table[key][i])) if draw(st.booleans()) else value
        return name, f"[{section}] {key}[{i}] = {value!r}", raw
    if how == "element" and isinstance(table[key], dict) and table[key]:
        sub = draw(st.sampled_from(sorted(table[key])))
        table[key][sub] = draw(like(table[key][sub])) if draw(st.booleans()) else value
        return name, f"[{section}] {key}.{sub} = {value!r}", raw
    table[key] = value
    return name, f"[{section}] {key} = {value!r}", raw


def _nonfinite(value) -> bool:
    """Whether a NaN or an infinity hides anywhere in ``value``."""
    if isinstance(value, float):
        return not math.isfinite(value)
    if isinstance(value, list):
        return any(_nonfinite(v) for v in value)
    if isinstance(value, dict):
        return any(_nonfinite(v) for v in value.values())
    return False


def _must_refuse(raw: dict, original: dict) -> bool:
    """A NaN or infinity added anywhere a run reads must be refused up front, never run (nor 'diverge'):
    everywhere but the one key that allows inf, and a sweep's grid and cases (only cosim sweep reads them)."""
    for section, table in raw.items():
        old = original.get(section, {})
        if not isinstance(table, dict):
            if _nonfinite(table):
                return True
            continue
        for key, value in table.items():
            if (section, key) in (("run", "divergence_factor"), ("sweep", "grid"), ("sweep", "cases")):
                if section == "run" and isinstance(value, float) and math.isnan(value):
                    return True
                continue
            if isinstance(old, dict) and value == old.get(key, object()):
                continue
            if _nonfinite(value):
                return True
    return False


def _check_refusal(exc: BaseException, path: Path, what: str) -> None:
    assert isinstance(exc, CosimError), f"{what}: {type(exc).__name__}: {exc} (an internal error)"
    message = str(exc)
    assert message.strip(), f"{what}: an empty message"
    assert str(path) in message, f"{what}: the message does not name the recipe: {message}"


@pytest.fixture(autouse=True)
def small_budget(monkeypatch):
    # a small memory budget keeps the examples fast and within a CI machine's memory; it is what
    # refuses a huge samples or duration here, and so is exercised too
    monkeypatch.setenv("COSIM_MEMORY_BUDGET", "256M")


@settings(settings.get_profile(PROFILE))
@given(case=mutated())
def test_a_mutated_bundled_recipe_is_refused_cleanly_or_prepared(case):
    name, what, raw = case
    path = ROOT / "recipes" / f"{name}.toml"
    try:
        recipe = recipe_from_dict(raw, path)
        prepared = prepare(recipe, trials=2)
    except Exception as exc:  # noqa: BLE001 - the property: only a CosimError may come out
        _check_refusal(exc, path, what)
        return
    prepared.plant.close()
    assert not _must_refuse(raw, RECIPES[name]), f"{what}: a NaN or infinity was accepted"


LTI = ("norrlof_example1", "norrlof_example1_no_delay")


@settings(settings.get_profile(PROFILE))
@given(case=mutated(names=LTI))
def test_a_mutated_lti_recipe_is_refused_cleanly_or_runs_two_trials(case):
    name, what, raw = case
    path = ROOT / "recipes" / f"{name}.toml"
    try:
        recipe = recipe_from_dict(raw, path)
        prepared = prepare(recipe, trials=2)
    except Exception as exc:  # noqa: BLE001
        _check_refusal(exc, path, what)
        return
    try:
        # refused up front means before the first trial: not as a "diverged" run, nor by the FMU in trial 1
        assert not _must_refuse(raw, RECIPES[name]), f"{what}: a NaN or infinity was accepted"
        result = run_recipe(recipe, trials=2, store=False, plant=prepared.plant)
    except CosimError as exc:
        _check_refusal(exc, path, what)
        return
    finally:
        prepared.plant.close()
    assert result.status in ("completed", "converged", "diverged"), f"{what}: {result.status}: {result.message}"
