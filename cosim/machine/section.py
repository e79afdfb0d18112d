"""The ``[machine]`` table of a recipe: where the trials run when they run on a controller, not the FMU.

Parsed through :func:`cosim.tables.parse_table` like every other table, so recipes/README.md's key
table is generated from the same fields that check it.  With a ``[machine]`` table, ``cosim run``
steps its trials on the machine (cosim.machine.plant); ``[plant]`` still gives the variable names,
units, step and the model the learner may use.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, field

from ..errors import RecipeError, did_you_mean
from ..tables import meta, parse_table

#: the security policies the client speaks (asyncua's names); "none" sends everything in clear
SECURITY_POLICIES = ("none", "Basic256Sha256")


@dataclass(frozen=True)
class MachineSection:
    kind: typing.Literal["opcua"] = field(metadata=meta(doc="the machine's protocol: 'opcua' (OPC UA, asyncua)"))
    endpoint: str = field(metadata=meta(doc="the server's endpoint URL, e.g. \"opc.tcp://10.0.0.5:4840/rig\""))
    input: dict[str, str] = field(metadata=meta(
        doc="one array node per ILC input ([plant] ilc_input, by FMU variable name): the table to apply, r + u_k "
            "(ilc_enters = 'reference') or u_k ('input'), as cosim step's next_input"))
    measured: dict[str, str] = field(metadata=meta(
        doc="one array node per measured output ([plant] measured, by FMU variable name)"))
    start: str = field(metadata=meta(doc="Boolean node the client sets true to start a repetition"))
    ready: str = field(metadata=meta(
        doc="Boolean node the machine sets true, resetting start to false, once the measured arrays hold the "
            "repetition"))
    controlled: dict[str, str] = field(default_factory=dict, metadata=meta(
        doc="optional array nodes of the controlled outputs z (every one or none); without them z is recorded "
            "as not measured"))
    counter: str = field(default="", metadata=meta(
        doc="optional integer node: repetitions run so far; with it a start is never given twice, even across a "
            "dropped connection"))
    namespace: str = field(default="", metadata=meta(
        doc="namespace URI of the node ids above when they are bare string ids; a full \"ns=2;s=...\" or "
            "\"i=...\" id also works"))
    timeout: float = field(default=30.0, metadata=meta(
        unit="s", doc="the longest a repetition (and a reconnection within it) may take", gt=0.0))
    username: str = field(default="", metadata=meta(doc="user name for the server (with password_file)"))
    password_file: str = field(default="", metadata=meta(
        doc="file holding the password (its first line), relative to the recipe"))
    security: typing.Literal["none", "Basic256Sha256"] = field(default="none", metadata=meta(
        doc="security policy: 'none' or 'Basic256Sha256' (with certificate and private_key)"))
    mode: typing.Literal["Sign", "SignAndEncrypt"] = field(default="SignAndEncrypt", metadata=meta(
        doc="message security mode with Basic256Sha256"))
    certificate: str = field(default="", metadata=meta(
        doc="the client's certificate (DER or PEM), relative to the recipe; the server must trust it"))
    private_key: str = field(default="", metadata=meta(doc="the client's private key (PEM or DER, unencrypted), relative to the recipe"))
    server_certificate: str = field(default="", metadata=meta(
        doc="the server's certificate (DER or PEM), relative to the recipe: a server presenting another is refused"))
    u_min: float | tuple[float, ...] | None = field(default=None, metadata=meta(
        unit="input unit", doc="lowest value of the applied table, one or per channel (default: the learner's "
                               "u_min, if it has one); a table below it is refused before it is written"))
    u_max: float | tuple[float, ...] | None = field(default=None, metadata=meta(
        unit="input unit", doc="highest value of the applied table (default: the learner's u_max)"))
    du_max: float | tuple[float, ...] | None = field(default=None, metadata=meta(
        unit="input unit", doc="largest change of the ILC signal u_k between two samples (default: the learner's "
                               "du_max)", gt=0.0))


def parse_machine(raw: dict, where: str) -> MachineSection:
    """The ``[machine]`` table, checked (unknown keys, types, choices; security files named together)."""
    section = parse_table(MachineSection, raw, where)
    if not section.input:
        raise RecipeError(f"{where} input: expected one array node per ILC input but the table is empty")
    if not section.measured:
        raise RecipeError(f"{where} measured: expected one array node per measured output but the table is empty")
    if not section.endpoint.startswith("opc.tcp://"):
        raise RecipeError(f"{where} endpoint: expected an OPC UA address opc.tcp://HOST:PORT[/PATH] but was "
                          f"{section.endpoint!r}")
    if section.security == "Basic256Sha256" and not (section.certificate and section.private_key):
        missing = "certificate" if not section.certificate else "private_key"
        raise RecipeError(f"{where} {missing}: security = 'Basic256Sha256' needs the client's certificate and "
                          "private_key files")
    if section.security == "none" and (section.certificate or section.private_key or section.server_certificate):
        key = next(k for k in ("certificate", "private_key", "server_certificate") if getattr(section, k))
        raise RecipeError(f"{where} {key}: given with security = 'none', which uses no certificate: expected "
                          "security = 'Basic256Sha256'")
    if bool(section.username) != bool(section.password_file):
        key = "password_file" if section.username else "username"
        raise RecipeError(f"{where} {key}: expected username and password_file together")
    nodes = {**{f"input.{k}": v for k, v in section.input.items()},
             **{f"measured.{k}": v for k, v in section.measured.items()},
             **{f"controlled.{k}": v for k, v in section.controlled.items()},
             "start": section.start, "ready": section.ready, **({"counter": section.counter} if section.counter else {})}
    seen: dict[str, str] = {}
    for key, node in nodes.items():
        if not node:
            raise RecipeError(f"{where} {key}: expected a node id but the string is empty")
        if node in seen:
            raise RecipeError(f"{where} {key}: the node {node!r} is also {seen[node]}: expected a node of its own")
        seen[node] = key
    return section


def check_against_plant(section: MachineSection, plant, learn_from: str, where: str) -> None:
    """The node tables name exactly the plant's ILC inputs and measured outputs (and all or none of its
    controlled ones); a learner that learns from z needs their nodes."""
    for key, names in (("input", plant.input_names), ("measured", plant.measured_names)):
        table = getattr(section, key)
        for name in table:
            if name not in names:
                raise RecipeError(f"{where} {key}: {name!r} is not one of [plant]'s "
                                  f"{'ILC inputs' if key == 'input' else 'measured outputs'} "
                                  f"({', '.join(names)}){did_you_mean(name, names)}")
        for name in names:
            if name not in table:
                raise RecipeError(f"{where} {key}: missing the node of {name!r}: expected one per "
                                  f"{'ILC input' if key == 'input' else 'measured output'} ({', '.join(names)})")
    for name in section.controlled:
        if name not in plant.controlled_names:
            raise RecipeError(f"{where} controlled: {name!r} is not one of [plant]'s controlled outputs "
                              f"({', '.join(plant.controlled_names)}){did_you_mean(name, plant.controlled_names)}")
        if name in section.measured:
            raise RecipeError(f"{where} controlled: {name!r} is measured too: its node in [machine] measured "
                              "gives it; expected it there only")
    if not z_from_machine(section, plant) and section.controlled:
        absent = [n for n in plant.controlled_names if n not in section.controlled and n not in section.measured]
        raise RecipeError(f"{where} controlled: missing the node of {', '.join(map(repr, absent))}: expected every "
                          "controlled output or none (not measured)")
    if learn_from == "controlled" and not z_from_machine(section, plant):
        raise RecipeError(f"{where} controlled: [plant] learn_from = 'controlled' needs the machine's controlled "
                          f"outputs ({', '.join(plant.controlled_names)}): expected their nodes")


def z_from_machine(section: MachineSection, plant) -> bool:
    """Whether the machine gives every controlled output z (a measured one's node gives it too)."""
    return all(name in section.controlled or name in section.measured for name in plant.controlled_names)
