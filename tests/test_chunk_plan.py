"""Which runs share a chunk (cosim.sweep.ChunkPlan): guided self-scheduling from the measured run time."""

import math

import pytest

from cosim.errors import RecipeError
from cosim.sweep import CHUNK_SECONDS, MAX_CHUNK, ChunkPlan, Point


def _points(n):
    return [Point(i, f"p{i}", {}) for i in range(n)]


def _drain(plan, seconds_per_run):
    out = []
    while (chunk := plan.take()) is not None:
        out.append(chunk)
        plan.ran(len(chunk[1]), seconds_per_run * len(chunk[1]))
    return out


def test_every_missing_run_is_planned_once_in_point_order():
    done = {(0, 3), (1, 0), (1, 1)}
    chunks = _drain(ChunkPlan(_points(3), 50, done, workers=2), 0.004)
    ran = [(p.index, r) for p, runs in chunks for r in runs]
    assert ran == [(p, r) for p in range(3) for r in range(50) if (p, r) not in done]


def test_chunks_last_about_chunk_seconds_and_shrink_near_the_end():
    workers, per_run = 2, 0.004
    plan = ChunkPlan(_points(1), 2000, set(), workers=workers)
    sizes, remaining = [], 2000
    while (chunk := plan.take()) is not None:
        n = len(chunk[1])
        # before any measurement 2 runs; then CHUNK_SECONDS' worth, at most half the rest per worker
        want = 2 if not sizes else max(1, min(int(CHUNK_SECONDS / per_run), math.ceil(remaining / (2 * workers))))
        assert n == min(want, remaining), (len(sizes), remaining)
        sizes.append(n)
        remaining -= n
        plan.ran(n, per_run * n)
    assert sizes[1] == int(CHUNK_SECONDS / per_run) == 62
    assert sizes[-1] == 1 and sorted(sizes[-6:], reverse=True) == sizes[-6:]     # a guided tail
    assert sum(sizes) == 2000


def test_a_fixed_size_and_tiny_runs():
    chunks = _drain(ChunkPlan(_points(2), 20, set(), workers=4, size=8), 1.0)
    assert [len(r) for _, r in chunks] == [8, 8, 4, 8, 8, 4]
    tiny = ChunkPlan(_points(1), 100_000, set(), workers=1)
    tiny.take()
    tiny.ran(2, 0.0)                     # runs too short to time: the largest chunk, not a division by 0
    assert len(tiny.take()[1]) == MAX_CHUNK


@pytest.mark.parametrize("chunk", [0, -3, 2.5, True])
def test_a_chunk_size_that_is_not_a_whole_number_of_runs_is_one_line(chunk, tmp_path):
    from cosim.recipe import recipe_from_dict
    from cosim.sweep import run_sweep

    recipe = recipe_from_dict({"run": {"name": "x", "trials": 1}, "plant": {"fmu": "lti"},
                               "reference": {"kind": "point_to_point", "samples": 11, "positions": [0.0, 1.0]}, "learner": {"kind": "heuristic"}}, tmp_path / "x.toml")
    with pytest.raises(RecipeError, match=r"^chunk: expected a whole number >= 1"):
        run_sweep(recipe, output=tmp_path / "s", chunk=chunk, write_outputs=False)
