"""The package's own import graph: which cosim module imports which, and any import circle.

Run ``python -m cosim.structure`` to print each module under ``cosim/`` with the cosim modules it
imports (at the top level or inside a function, absolute or relative), then every circle found. The
graph is read from the source with :mod:`ast`, so nothing is imported and a lazy import inside a
function counts as much as one at the top: a circle hidden in a function is still a circle.
``tests/test_structure.py`` builds the same graph with the same functions.

An edge ``a -> b`` means module ``a`` names ``b`` in an import statement; ``from .pkg import name``
is an edge to ``pkg.name`` when that is a module and to ``pkg`` otherwise. A package's
``__init__`` is the node named by the package (``cosim.fmu``).

One kind of import is left out: a module's import of a package it belongs to (``from . import
Problem`` in ``cosim/learners/basis.py``).  Python imports every package of a module before the
module itself, so that edge is there for every module and cannot change the order in which anything
is imported; counting it would make every package that gathers its own modules (``cosim.learners``
importing its learners so that they register) a circle.  Every other import counts.
"""
from __future__ import annotations

import ast
import sys
from pathlib import Path

PACKAGE = "cosim"
ROOT = Path(__file__).resolve().parent


def modules(root: Path = ROOT, package: str = PACKAGE) -> dict[str, Path]:
    """Every module of the package, by dotted name.

    Parameters
    ----------
    root : Path
        The package's folder.
    package : str
        The package's import name.

    Returns
    -------
    dict
        Dotted module name to its source file; a package is named by its ``__init__.py``.
    """
    found = {}
    for path in sorted(root.rglob("*.py")):
        parts = path.relative_to(root).with_suffix("").parts
        if any(p.startswith(".") or p == "__pycache__" for p in parts):
            continue
        if parts[-1] == "__init__":
            parts = parts[:-1]
        found[".".join((package, *parts))] = path
    return found


def _is_package(name: str, known: dict[str, Path]) -> bool:
    path = known.get(name)
    return path is not None and path.name == "__init__.py"


def _absolute(node: ast.ImportFrom, module: str, known: dict[str, Path]) -> str:
    """The absolute name an ``ImportFrom`` imports from, resolving ``.`` and ``..``."""
    if node.level == 0:
        return node.module or ""
    base = module.split(".")
    if not _is_package(module, known):
        base = base[:-1]                     # a plain module's ``.`` is its package
    if node.level > 1:
        base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports(module: str, known: dict[str, Path]) -> set[str]:
    """The package modules one module imports, anywhere in its source.

    Parameters
    ----------
    module : str
        The dotted name of a module in ``known``.
    known : dict
        The package's modules, as :func:`modules` returns them.

    Returns
    -------
    set of str
        The dotted names of the package modules it imports (itself excluded).
    """
    tree = ast.parse(known[module].read_text(), filename=str(known[module]))
    targets = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                targets.add(_nearest(alias.name, known))
        elif isinstance(node, ast.ImportFrom):
            source = _absolute(node, module, known)
            for alias in node.names:
                child = f"{source}.{alias.name}"
                targets.add(child if child in known else _nearest(source, known))
    targets.discard(None)
    parts = module.split(".")
    ancestors = {".".join(parts[:i]) for i in range(1, len(parts))}   # imported before the module anyway
    return targets - ancestors - {module}


def _nearest(name: str, known: dict[str, Path]) -> str | None:
    """The longest prefix of ``name`` that is a package module (``None`` outside the package)."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in known:
            return candidate
        parts.pop()
    return None


def graph(root: Path = ROOT, package: str = PACKAGE) -> dict[str, set[str]]:
    """The package's import graph.

    Returns
    -------
    dict
        Each module's dotted name to the set of package modules it imports.
    """
    known = modules(root, package)
    return {name: imports(name, known) for name in known}


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The import circles, enough of them to hold every import that lies on some circle.

    The modules on circles are found as the strongly connected groups of the graph (Tarjan's
    algorithm). Inside a group every import lies on a circle; for each one not yet shown, the shortest
    circle through it is added, so the list names each circular import at least once. Each circle is
    a closed path (the last element equals the first) rotated to start at its first module in
    alphabetical order.

    Parameters
    ----------
    edges : dict
        An import graph, as :func:`graph` returns it.

    Returns
    -------
    list of list of str
        The circles, sorted.
    """
    found, shown = [], set()
    for group in _groups(edges):
        for v in sorted(group):
            for w in sorted(edges.get(v, set()) & group):
                if (v, w) in shown:
                    continue
                circle = _rotate([v, *_path(w, v, group, edges)])
                shown.update(zip(circle, circle[1:]))
                found.append(circle)
    return sorted(found)


def circle_edges(circle: list[str]) -> set[tuple[str, str]]:
    """The imports ``(a, b)`` along a closed path ``[a, b, ..., a]``."""
    return set(zip(circle, circle[1:]))


def _groups(edges: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected groups of two or more modules (Tarjan's algorithm, iterative)."""
    index, low, stack, on_stack, groups = {}, {}, [], set(), []
    for root in sorted(edges):
        if root in index:
            continue
        work = [(root, iter(sorted(edges.get(root, ()))))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, successors = work[-1]
            w = next(successors, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(edges.get(w, ())))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                group = set()
                while True:
                    u = stack.pop()
                    on_stack.discard(u)
                    group.add(u)
                    if u == v:
                        break
                if len(group) > 1:
                    groups.append(group)
    return groups


def _path(source: str, target: str, group: set[str], edges: dict[str, set[str]]) -> list[str]:
    """The shortest import path from ``source`` to ``target`` inside ``group`` (both ends included)."""
    previous = {source: None}
    frontier = [source]
    while frontier and target not in previous:
        following = []
        for v in frontier:
            for w in sorted(edges.get(v, set()) & group):
                if w not in previous:
                    previous[w] = v
                    following.append(w)
        frontier = following
    if target not in previous:
        raise AssertionError(f"no path {source} -> {target}")   # impossible inside a strong group
    path = [target]
    while path[-1] != source:
        path.append(previous[path[-1]])
    return path[::-1]


def _rotate(circle: list[str]) -> list[str]:
    """A closed path ``[a, ..., a]`` (or open ``[a, ...]``) restarted at its alphabetically first module."""
    ring = circle[:-1] if circle[0] == circle[-1] and len(circle) > 1 else circle
    start = ring.index(min(ring))
    ring = ring[start:] + ring[:start]
    return ring + [ring[0]]


def outside(edges: dict[str, set[str]], allowed: list[str], package: str = PACKAGE) -> list[str]:
    """The circles of ``edges`` with an import on no ``allowed`` circle, as ``a -> b -> a``.

    Parameters
    ----------
    edges : dict
        An import graph, as :func:`graph` returns it.
    allowed : list of str
        Tolerated circles as :func:`format_cycle` writes them (``loop -> recipe -> loop``).
    """
    tolerated = {edge for text in allowed
                 for edge in circle_edges([f"{package}.{name.strip()}" for name in text.split("->")])}
    return [format_cycle(c, package) for c in cycles(edges) if not circle_edges(c) <= tolerated]


def format_cycle(circle: list[str], package: str = PACKAGE) -> str:
    """A circle as ``a -> b -> a``, module names without the package prefix."""
    prefix = package + "."
    return " -> ".join(name[len(prefix):] if name.startswith(prefix) else name for name in circle)


def report(edges: dict[str, set[str]], package: str = PACKAGE) -> str:
    """The text ``python -m cosim.structure`` prints: each module's imports, then the circles."""
    prefix = package + "."

    def short(name: str) -> str:
        return name[len(prefix):] if name.startswith(prefix) else name

    lines = []
    for name in sorted(edges):
        targets = ", ".join(sorted(short(t) for t in edges[name])) or "-"
        lines.append(f"{short(name)}: {targets}")
    found = cycles(edges)
    lines.append("")
    lines.append(f"{len(found)} import circle{'s' if len(found) != 1 else ''}" + (":" if found else ""))
    lines.extend("  " + format_cycle(c, package) for c in found)
    return "\n".join(lines)


def main() -> int:
    """Print the package's import graph and its circles; exit 1 when there is a circle."""
    edges = graph()
    print(report(edges))
    return 1 if cycles(edges) else 0


if __name__ == "__main__":
    sys.exit(main())
