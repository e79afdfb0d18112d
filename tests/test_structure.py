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

#: Import circles tolerated for now, each as ``python -m cosim.structure`` prints it.  Issue #17 left two
#: to the lead engineer, loop -> recipe -> sweep -> loop (SweepSection, parse_sweep, run_recipe) and
#: references -> robot -> references (MoveL, minimum_jerk); both were broken in 0fef4a8 (cosim.tables,
#: cosim.motion), so the list is empty.  An entry must name a circle that still exists: it goes when
#: its circle is broken.
ALLOWED: list[str] = []

#: the run machinery, which steps a plant and must never be imported by the FMU layer
RUN_MACHINERY = ("cosim.loop", "cosim.recipe", "cosim.sweep", "cosim.learners", "cosim.log")


@pytest.fixture(scope="module")
def graph():
    return structure.graph()


def _parse(text: str) -> list[str]:
    return [f"{structure.PACKAGE}.{name.strip()}" for name in text.split("->")]


def test_no_import_circle_but_the_allowed(graph):
    unexpected = structure.outside(graph, ALLOWED)
    assert not unexpected, "import circle(s) outside the allow-list: " + "; ".join(unexpected)
    edges = {(a, b) for a, targets in graph.items() for b in targets}
    gone = [c for c in ALLOWED if not structure.circle_edges(_parse(c)) <= edges]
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
                     "pkg.sub": {"pkg.sub.c", "pkg.sub.d"}, "pkg.sub.c": {"pkg.a"},
                     "pkg.sub.d": {"pkg.sub.c", "pkg.a"}, "pkg.e": {"pkg.sub.d", "pkg.sub"}}
    assert [structure.format_cycle(c, "pkg") for c in structure.cycles(edges)] == ["a -> b -> sub.c -> a"]


def test_outside_names_the_circles_not_allowed(tmp_path):
    """What the first test would say of a package with two circles, one of them allowed."""
    _write(tmp_path / "q", {"__init__.py": "", "a.py": "from . import b\n", "b.py": "def f():\n    from .c import g\n",
                            "c.py": "import q.a\n", "d.py": "from .e import x\n",
                            "e.py": "from . import d\n"})
    edges = structure.graph(tmp_path / "q", "q")
    assert structure.outside(edges, [], "q") == ["a -> b -> c -> a", "d -> e -> d"]
    assert structure.outside(edges, ["d -> e -> d"], "q") == ["a -> b -> c -> a"]
    assert structure.outside(edges, ["a -> b -> c -> a", "d -> e -> d"], "q") == []


def test_cycles_name_every_circular_import():
    """Two circles sharing a module: both are printed, each rotated to its first module."""
    edges = {"p.x": {"p.y"}, "p.y": {"p.x", "p.z"}, "p.z": {"p.y"}, "p.w": {"p.x"}}
    assert [structure.format_cycle(c, "p") for c in structure.cycles(edges)] == ["x -> y -> x", "y -> z -> y"]
    assert structure.cycles({"p.a": {"p.b"}, "p.b": set()}) == []


def test_structure_command_prints_the_graph_and_circles():
    done = subprocess.run([sys.executable, "-m", "cosim.structure"], capture_output=True, text=True, timeout=120)
    lines = done.stdout.splitlines()
    assert "plant: fmu.opening, fmu.plant, fmu.trial" in lines
    assert "fmu.opening: errors, fmu.build, fmu.isolation, fmu.loading, fmu.plant, paths, reader" in lines
    heading = next(line for line in lines if line.endswith(("import circles", "import circles:", "import circle:")))
    assert sorted(line.strip() for line in lines[lines.index(heading) + 1:]) == sorted(ALLOWED)
    assert heading.split()[0] == str(len(ALLOWED))
    assert done.returncode == (1 if ALLOWED else 0) and done.stderr == ""
