"""``cosim machine serve RECIPE_OR_FMU``: an FMU served as an OPC UA machine with the handshake of a
``[machine]`` table, to test a recipe, the network and the PLC-side mapping before the real rig.

Served from a recipe, the nodes are its ``[machine]`` table's (at its endpoint, unless
``--endpoint`` says otherwise) and the repetitions carry the recipe's ``[disturbance]``: repetition
k (the counter's value when it starts) gets the same load and noise as trial k of ``cosim run``, so a
machine run of the recipe equals its simulated run.  Served from an FMU, the nodes are
``<input>.Table`` per ILC input and ``<output>.Table`` per output, ``Start``, ``Ready`` and
``Counter``, in the namespace ``urn:cosim:machine``, and ``--samples`` gives the trial length.

The machine, per repetition: it sees ``start`` true, sets ``ready`` false, reads the input arrays,
runs the FMU for one trial from its initial state, writes the measured (and controlled) arrays,
counts the repetition and resets ``start`` to false with ``ready`` true.  A table of the wrong
length is refused: ``start`` is reset without counting a repetition.  Nothing is written to disk.
"""

from __future__ import annotations

import asyncio
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import CosimError, RecipeError

DEFAULT_NAMESPACE = "urn:cosim:machine"
DEFAULT_ENDPOINT = "opc.tcp://127.0.0.1:4840/cosim"


@dataclass
class Layout:
    """What the served machine holds: node ids (as a ``[machine]`` table writes them) and the trial."""

    namespace: str
    inputs: dict[str, str]
    measured: dict[str, str]
    controlled: dict[str, str]
    start: str
    ready: str
    counter: str
    samples: int
    units: dict[str, str] = field(default_factory=dict)


def layout_of(recipe, plant, samples: int) -> Layout:
    """The recipe's ``[machine]`` nodes; with no ``[machine]`` table, the default names for the plant."""
    from ..results import ColumnNames

    units = ColumnNames.from_plant(plant).units
    m = recipe.machine if recipe is not None else None
    if m is None:
        return Layout(DEFAULT_NAMESPACE, {n: f"{n}.Table" for n in plant.input_names},
                      {n: f"{n}.Table" for n in plant.measured_names},
                      {n: f"{n}.Table" for n in plant.controlled_names if n not in plant.measured_names},
                      "Start", "Ready", "Counter", samples, units)
    return Layout(m.namespace or DEFAULT_NAMESPACE, dict(m.input), dict(m.measured), dict(m.controlled), m.start,
                  m.ready, m.counter, samples, units)


def _node_id(text: str, ns: int):
    from asyncua import ua

    if text.startswith(("ns=", "i=", "s=", "g=", "b=")):
        return ua.NodeId.from_string(text)
    return ua.NodeId(text, ns)


class SimulatedMachine:
    """An asyncua server whose repetitions are trials of ``plant``.

    Parameters
    ----------
    plant : FmuPlant
        The plant the repetitions run on (left open; the caller closes it).
    layout : Layout
        The nodes to serve.
    endpoint : str
        Where to listen (``opc.tcp://HOST:PORT/PATH``).
    disturbance, seed, step
        The recipe's ``[disturbance]`` and ``[run] seed`` (None: none is added).
    """

    def __init__(self, plant, layout: Layout, endpoint: str, disturbance=None, seed: int = 0, log=None):
        self.plant, self.layout, self.endpoint = plant, layout, endpoint
        self.disturbance, self.seed = disturbance, seed
        self.log = log or (lambda line: None)
        self.server = None
        self.nodes: dict[str, object] = {}
        self.count = 0

    async def start(self) -> None:
        import logging

        from asyncua import Server, ua

        # a client that drops its connection is what this machine is for; asyncua would log each one
        logging.getLogger("asyncua").setLevel(logging.CRITICAL)
        server = Server()
        await server.init()
        server.set_endpoint(self.endpoint)
        server.set_server_name("cosim simulated machine")
        await server.set_application_uri(f"urn:cosim:machine:{self.plant.label}")
        ns = await server.register_namespace(self.layout.namespace)
        folder = await server.nodes.objects.add_object(ua.NodeId("Machine", ns), ua.QualifiedName("Machine", ns))
        n = self.layout.samples
        groups = [("input", self.layout.inputs, True), ("measured", self.layout.measured, False),
                  ("controlled", self.layout.controlled, False)]
        for group, table, writable in groups:
            for name, text in table.items():
                node = await folder.add_variable(_node_id(text, ns), ua.QualifiedName(text, ns),
                                                 ua.Variant([0.0] * n, ua.VariantType.Double))
                await node.write_value_rank(1)
                await node.write_array_dimensions([n])
                unit = self.layout.units.get(name)
                if unit:
                    info = ua.EUInformation()
                    info.NamespaceUri = "http://www.opcfoundation.org/UA/units/un/cefact"
                    info.DisplayName = ua.LocalizedText(unit)
                    info.Description = ua.LocalizedText(unit)
                    await node.add_property(0, "EngineeringUnits", ua.Variant(info, ua.VariantType.ExtensionObject))
                if writable:
                    await node.set_writable()
                self.nodes[f"{group}.{name}"] = node
        for key, text, kind, writable in (("start", self.layout.start, ua.VariantType.Boolean, True),
                                          ("ready", self.layout.ready, ua.VariantType.Boolean, False),
                                          ("counter", self.layout.counter, ua.VariantType.UInt32, False)):
            if not text:
                continue
            value = 0 if kind == ua.VariantType.UInt32 else False
            node = await folder.add_variable(_node_id(text, ns), ua.QualifiedName(text, ns), ua.Variant(value, kind))
            if writable:
                await node.set_writable()
            self.nodes[key] = node
        await server.start()
        self.server = server

    async def stop(self) -> None:
        if self.server is not None:
            await self.server.stop()
            self.server = None

    async def serve(self) -> None:
        """Run repetitions whenever ``start`` turns true, until cancelled."""
        from asyncua import ua

        start, ready = self.nodes["start"], self.nodes["ready"]
        while True:
            if not await start.read_value():
                await asyncio.sleep(0.002)
                continue
            await ready.write_value(False)
            k = self.count
            n = self.layout.samples
            table = [await self.nodes[f"input.{name}"].read_value() for name in self.plant.input_names]
            if any(len(column) != n for column in table):
                self.log(f"repetition {k}: refused: an input table holds {[len(c) for c in table]} values, expected {n}")
                await start.write_value(False)
                await ready.write_value(True)
                continue
            u = np.column_stack([np.asarray(column, dtype=float) for column in table])
            trial = self.plant.run_trial(u, t0=0.0)
            y, z = trial.measured, trial.controlled
            if self.disturbance is not None:
                d_z, d_y, noise = self.disturbance.realizations(self.seed, 0, k, n, z.shape[1], self.plant.step)
                y, z = y + d_y + noise, z + d_z
            values = {**{name: z[:, i] for i, name in enumerate(self.plant.controlled_names)},
                      **{name: y[:, i] for i, name in enumerate(self.plant.measured_names)}}
            for key, node in self.nodes.items():
                group, _, name = key.partition(".")
                if group in ("measured", "controlled"):
                    await node.write_value(ua.Variant([float(v) for v in values[name]], ua.VariantType.Double))
            self.count += 1
            if "counter" in self.nodes:
                await self.nodes["counter"].write_value(ua.Variant(self.count, ua.VariantType.UInt32))
            await start.write_value(False)
            await ready.write_value(True)
            self.log(f"repetition {k} done")


def _open(target: str, samples: int | None, fmi: int | None):
    """(recipe or None, open plant, samples) for a recipe file or an FMU (a path or a bundled name)."""
    from ..loop import _samples, open_recipe_plant
    from ..plant import open_plant

    if target.endswith(".toml"):
        from ..recipe import load_recipe

        recipe = load_recipe(target)
        if recipe.plant.ilc_enters == "connection":
            raise RecipeError(f"{recipe.path}: [plant] ilc_enters = 'connection': a served machine takes whole input "
                              "tables; expected 'reference' or 'input'")
        plant = open_recipe_plant(recipe)
        try:
            n = samples or _samples(recipe, plant)
        except BaseException:
            plant.close()
            raise
        return recipe, plant, n
    if not samples:
        raise CosimError(f"cosim machine serve {target}: an FMU gives no trial length: expected --samples N (or a "
                         "recipe)")
    return None, open_plant(target, fmi_version=fmi), samples


def serve(target: str, endpoint: str | None = None, samples: int | None = None, fmi: int | None = None) -> int:
    """The ``cosim machine serve`` command: serve until Ctrl-C or SIGTERM."""
    recipe, plant, n = _open(target, samples, fmi)
    try:
        layout = layout_of(recipe, plant, n)
        url = endpoint or (recipe.machine.endpoint if recipe is not None and recipe.machine is not None
                           else DEFAULT_ENDPOINT)
        if not url.startswith("opc.tcp://"):
            raise CosimError(f"--endpoint: expected opc.tcp://HOST:PORT[/PATH] but was {url!r}")
        machine = SimulatedMachine(plant, layout, url, recipe.disturbance if recipe is not None else None,
                                   recipe.run.seed if recipe is not None else 0,
                                   log=lambda line: print(f"cosim machine serve: {line}", file=sys.stderr, flush=True))

        async def main():
            try:
                await machine.start()
            except OSError as exc:
                raise CosimError(f"--endpoint {url}: cannot listen there: {exc.strerror or exc}") from None
            print(f"serving {plant.label} as an OPC UA machine at {url} (namespace {layout.namespace}, {n} samples "
                  f"per repetition); Ctrl-C ends it", flush=True)
            try:
                await machine.serve()
            finally:
                await machine.stop()

        asyncio.run(main())
    finally:
        plant.close()
    return 0
