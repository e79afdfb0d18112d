"""The package's import graph (cosim.structure): no import circle but the allowed ones, and the FMU
layer never imports the run machinery.

The graph is read from the source with ast (top-level and function-level imports, absolute and
relative), so a lazy import inside a function closes a circle as surely as one at the top.
"""

import subprocess
import sys
import textwrap

import pytest

from cosim import structure

#: The import circles issue #17 leaves to the lead engineer, each with every circle of its strongly
#: connected group as ``python -m cosim.structure`` prints them.  An import may lie on a circle only
#: if it lies on one listed here; each entry goes when its circle is broken (the test below then
#: asks for it to be removed).
ALLOWED = {
    # SweepSection/parse_sweep, run_recipe, and recipe.parse_table that the learners and the sweep use
    "loop -> recipe -> sweep -> loop": [
        "loop -> recipe -> sweep -> loop",
        "recipe -> sweep -> recipe",
        "learners -> recipe -> learners",
        "learners -> recipe -> sweep -> loop -> learners",
    ],
    # MoveL / minimum_jerk
    "references -> robot -> references": [
        "references -> robot -> references",
    ],
}

#: the run machinery, which steps a plant and must never be imported by the FMU layer
RUN_MACHINERY = ("cosim.loop", "cosim.recipe", "cosim.sweep", "cosim.learners", "cosim.log")


def _parse(text: str) -> list[str]:
    return [f"{structure.PACKAGE}.{name.strip()}" for name in text.split("->")]


def _allowed_edges() -> set[tuple[str, str]]:
    return {edge for circles in ALLOWED.values() for c in circles for edge in structure.circle_edges(_parse(c))}


@pytest.fixture(scope="module")
def graph():
    return structure.graph()


def test_no_import_circle_but_the_allowed(graph):
    allowed = _allowed_edges()
    found = structure.cycles(graph)
    unexpected = [c for c in found if not structure.circle_edges(c) <= allowed]
    assert not unexpected, "import circle(s) outside the allow-list: " + "; ".join(
        structure.format_cycle(c) for c in unexpected)


def test_allowed_circles_still_exist(graph):
    edges = {(a, b) for a, targets in graph.items() for b in targets}
    gone = [c for circles in ALLOWED.values() for c in circles if not structure.circle_edges(_parse(c)) <= edges]
    assert not gone, "allowed circle(s) broken, remove them from ALLOWED: " + "; ".join(gone)


def test_the_plant_isolation_circle_is_broken(graph):
    """Issue #17: plant <-> isolation (IsolatedPlant/FmuPlant) is gone, not allowed."""
    on_circles = {m for c in structure.cycles(graph) for m in c}
    assert not any(m.startswith("cosim.fmu") or m == "cosim.plant" for m in on_circles)


def test_fmu_never_imports_the_run_machinery(graph):
    fmu = {m: targets for m, targets in graph.items() if m == "cosim.fmu" or m.startswith("cosim.fmu.")}
    assert "cosim.fmu.plant" in fmu and "cosim.fmu.native" in fmu   # the walk found the package
    wrong = sorted(f"{m} -> {t}" for m, targets in fmu.items() for t in targets
                   if any(t == r or t.startswith(r + ".") for r in RUN_MACHINERY))
    assert not wrong, "cosim.fmu imports the run machinery (data flows recipe -> plant -> loop): " + ", ".join(wrong)


def _write(root, files: dict[str, str]) -> None:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))


def test_graph_reads_every_kind_of_import(tmp_path):
    """A made-up package: relative and absolute, top-level and function-level, ``..`` from a
    subpackage; a module's import of its own package is not an edge (Python imports it first anyway)."""
    root = tmp_path / "pkg"
    _write(root, {
        "__init__.py": "from . import a\n",
        "a.py": "from .b import thing\n",
        "b.py": "def f():\n    import pkg.sub.c\n",
        "sub/__init__.py": "from . import c, d\n",
        "sub/c.py": "def g():\n    from ..a import x\n",
        "sub/d.py": "from . import c, helper\nfrom .. import a\nimport os\nimport pkg\n",
        "e.py": "from .sub import d, missing\n",
    })
    edges = structure.graph(root, "pkg")
    assert edges == {"pkg": {"pkg.a"}, "pkg.a": {"pkg.b"}, "pkg.b": {"pkg.sub.c"},
                     "pkg.sub": {"pkg.sub.c", "pkg.sub.d"}, "pkg.sub.c": {"pkg.a"}, "pkg.sub.d": {"pkg.sub.c", "pkg.a"}, "pkg.e": {"pkg.sub.d", "pkg.sub"}}
    assert [structure.format_cycle(c, "pkg") for c in structure.cycles(edges)] == ["a -> b -> sub.c -> a"]


def test_cycles_name_every_circular_import():
    """Two circles sharing a module: both are printed, each rotated to its first module."""
    edges = {"p.x": {"p.y"}, "p.y": {"p.x", "p.z"}, "p.z": {"p.y"}, "p.w": {"p.x"}}
    assert [structure.format_cycle(c, "p") for c in structure.cycles(edges)] == ["x -> y -> x", "y -> z -> y"]
    assert structure.cycles({"p.a": {"p.b"}, "p.b": set()}) == []


def test_structure_command_prints_the_graph_and_circles():
    done = subprocess.run([sys.executable, "-m", "cosim.structure"], capture_output=True, text=True, timeout=120)
    lines = done.stdout.splitlines()
    assert "plant: fmu.opening, fmu.plant, fmu.trial" in lines
    found = [c for circles in ALLOWED.values() for c in circles]
    assert f"{len(found)} import circles:" in lines
    assert sorted(line.strip() for line in lines[lines.index(f"{len(found)} import circles:") + 1:]) == sorted(found)
    assert done.returncode == 1 and done.stderr == ""
