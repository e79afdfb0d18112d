"""The master algorithm of a system of FMUs: which value goes where, in which order, at every sample.

Conventions (those of one FMU in :mod:`cosim.plant`, extended to a system): system sample ``n`` is
at ``t_n = t0 + n*h``; at each sample every active component gets its driven inputs, its outputs
are read, and then every active component steps.  A component whose step is ``m*h`` is active at
the samples ``n = 0, m, 2m, ...``: it steps from ``t_n`` to ``t_{n+m}``, its inputs are held by the
FMU between its steps and its outputs are held by the master (the last value read).

**Gauss–Seidel** (the default).  At sample ``n`` the inputs take the values their sources have at
the *same* sample: the master sets and reads variables in an order computed from the connections and
the components' direct feedthrough (an output ``y`` of a component depends on its input ``u`` in
the same instant when its modelDescription lists ``u`` among ``y``'s dependencies; an output that
declares no dependencies attribute depends on every input, as FMI says).  The order is a
topological sort of the graph *source output -> destination input* (a connection) and *input ->
output* (feedthrough); a cycle in that graph is a real algebraic loop and an error naming its
variables.  A loop through a component whose output does not feed through (a mechanics FMU whose
angles depend on its state only) is broken there: that output is read before the component's
input of the same sample is set.  Without feedback loops between components, every component runs
its whole trial at once (one native call each, in topological order of the components) — the same
values as sample by sample.

**Jacobi** (``master = "jacobi"``).  At sample ``n >= 1`` every input takes the value its source had
at ``t_n`` *before* any input of sample ``n`` was set: each component's outputs are read right after
its step to ``t_n`` (with the inputs of the previous sample still applied), all connections are then
evaluated at once, the inputs set, and the outputs read again for the record.  This is the order of a
fixed-step master that exchanges values at communication points (libcosim's).  It differs from
Gauss–Seidel only where a source feeds through: a source without direct feedthrough has the same
output at ``t_n`` before and after its input of sample ``n`` is set, so both masters pass the same
value; a source ``y = D u + (state part)`` passes ``D u[n-1]`` instead of ``D u[n]``, i.e. its
feedthrough part arrives one sample late.  Sample 0 is resolved in Gauss–Seidel order, as an importer's initialization
iterates the initial values to their fixed point.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field

import numpy as np

from ..errors import PlantError


@dataclass
class Member:
    """A component as the master sees it.

    Attributes
    ----------
    name : str
        Component name.
    factor : int
        Its step in system steps (1: every sample).
    inputs : list of str
        The FMU inputs the master sets (column order of its trial input).
    outputs : list of str
        The FMU outputs the master reads (column order of its trial outputs).
    depends : dict of str to set of str
        For each output, the inputs among ``inputs`` it depends on directly.
    routes : list
        For each input: ``("out", member, output index)`` (a connection), ``("ilc", column)`` (an
        ILC input), ``("ref", channel)`` (a system input taking the reference, ``ilc_enters =
        "connection"``) or ``("const", value)`` (an undriven input at its start value).
    added : list of list of int
        For each input: the ILC columns added onto it (``ilc_enters = "connection"``).
    """

    name: str
    factor: int
    inputs: list
    outputs: list
    depends: dict
    routes: list = field(default_factory=list)
    added: list = field(default_factory=list)


def schedule(members: list[Member], label: str) -> list[tuple[str, int, list[int]]]:
    """The Gauss–Seidel order of one sample: ``("set", member, input indices)`` and ``("get", member,
    output indices)`` steps, each variable once; a cycle is an algebraic loop (PlantError naming it)."""
    nodes, edges, indeg = [], {}, {}

    def add(node):
        if node not in edges:
            edges[node], indeg[node] = [], 0
            nodes.append(node)

    for c, m in enumerate(members):
        for j in range(len(m.inputs)):
            add(("set", c, j))
        for i in range(len(m.outputs)):
            add(("get", c, i))
    for c, m in enumerate(members):
        for j, route in enumerate(m.routes):
            if route[0] == "out":
                edges[("get", route[1], route[2])].append(("set", c, j))
                indeg[("set", c, j)] += 1
        for i, name in enumerate(m.outputs):
            for j, inp in enumerate(m.inputs):
                if inp in m.depends.get(name, ()):
                    edges[("set", c, j)].append(("get", c, i))
                    indeg[("get", c, i)] += 1
    # Kahn's algorithm; among ready nodes the earliest component first, its sets before its gets, so
    # that one component's variables come in as few FMI calls as possible
    order_key = {n: (n[1], 0 if n[0] == "set" else 1, n[2]) for n in nodes}
    ready = [(order_key[n], n) for n in nodes if indeg[n] == 0]
    heapq.heapify(ready)
    order = []
    left = dict(indeg)
    while ready:
        _, n = heapq.heappop(ready)
        order.append(n)
        for nxt in edges[n]:
            left[nxt] -= 1
            if left[nxt] == 0:
                heapq.heappush(ready, (order_key[nxt], nxt))
    if len(order) < len(nodes):
        raise PlantError(f"{label}: algebraic loop: {_loop_text(members, edges, set(order))} (each output depends "
                         "directly on the input before it, so no order of the components resolves it; break it with "
                         "a component whose output does not feed through; if one does not but its FMU declares no "
                         "dependencies, list it in that component's no_feedthrough)")
    steps: list[tuple[str, int, list[int]]] = []
    for kind, c, k in order:
        if steps and steps[-1][0] == kind and steps[-1][1] == c:
            steps[-1][2].append(k)
        else:
            steps.append((kind, c, [k]))
    return steps


def _loop_text(members, edges, done) -> str:
    """``a.y -> b.u -> b.y -> a.u -> a.y``: one cycle among the nodes left over by the sort."""
    def name(node):
        kind, c, k = node
        m = members[c]
        return f"{m.name}.{m.outputs[k] if kind == 'get' else m.inputs[k]}"

    rest = [n for n in edges if n not in done]
    left = set(rest)
    start = rest[0]
    path, seen = [start], {start: 0}
    node = start
    while True:   # every leftover node has a leftover predecessor-successor chain: walk successors
        node = next(x for x in edges[node] if x in left)
        if node in seen:
            cycle = path[seen[node]:] + [node]
            break
        seen[node] = len(path)
        path.append(node)
    # start the text at an output, as one reads a loop: output -> input -> output ...
    if cycle[0][0] != "get":
        cycle = cycle[1:] + [cycle[1]]
    return " -> ".join(name(n) for n in cycle)


def component_order(members: list[Member]) -> list[int] | None:
    """Members in topological order of their connections (ignoring feedthrough), or None when some
    components feed each other back (then the system must be stepped sample by sample)."""
    after = {c: set() for c in range(len(members))}
    for c, m in enumerate(members):
        for route in m.routes:
            if route[0] == "out" and route[1] != c:
                after[c].add(route[1])
            elif route[0] == "out":
                return None   # a component feeding itself
    order, done = [], set()
    while len(order) < len(members):
        ready = [c for c in range(len(members)) if c not in done and after[c] <= done]
        if not ready:
            return None
        order.append(ready[0])
        done.add(ready[0])
    return order


def input_value(m: Member, j: int, values: list[np.ndarray], rows: tuple) -> float:
    """Input ``j`` of member ``m`` from the current output ``values`` of every member and ``rows``: the
    sample's (ILC input row, reference row)."""
    route = m.routes[j]
    u_row, r_row = rows
    kind = route[0]
    v = values[route[1]][route[2]] if kind == "out" else u_row[route[1]] if kind == "ilc" else \
        r_row[route[1]] if kind == "ref" else route[1]
    for col in m.added[j]:
        v = v + u_row[col]
    return float(v)
