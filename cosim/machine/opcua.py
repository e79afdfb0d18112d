"""The OPC UA client of a ``[machine]`` table: connect, check the nodes, run one repetition.

The handshake (docs/machine-opcua.md), per repetition:

1. the client reads ``start`` (true: the machine has a start pending, nothing is written) and the
   ``counter`` c0, writes the input arrays, then writes ``start = true``;
2. the machine takes the start, runs the repetition, writes the measured arrays, counts it (c0 + 1)
   and acknowledges by resetting ``start`` to false and setting ``ready`` to true;
3. the client sees ``start`` false and ``ready`` true (and the counter at c0 + 1) and reads the
   measured arrays.

A dropped connection is retried with backoff until the repetition's deadline.  After reconnecting
the counter tells what happened to the start: at c0 + 1 the repetition ran (its arrays are read);
at c0 with ``start`` still true the machine has not finished; at c0 with ``start`` false the start
never arrived and is given again.  Without a counter a start whose fate cannot be told is never
given again: the run ends (exit 4) with every completed trial kept.  Any other counter (another
client, a machine that lost its count) ends the run the same way.

asyncua is asynchronous; this client runs its own event loop in the calling thread, one call at a
time, so the trial loop stays what it is.
"""

from __future__ import annotations

import asyncio
import hashlib
import time as wallclock
from pathlib import Path

import numpy as np

from ..errors import FmuFailure, PlantError, RecipeError, did_you_mean

#: OPC UA's integer data types (node ids of ns=0), which a counter may have
_INTEGER_TYPES = {2: "SByte", 3: "Byte", 4: "Int16", 5: "UInt16", 6: "Int32", 7: "UInt32", 8: "Int64", 9: "UInt64"}
_BOOLEAN, _DOUBLE = 1, 11
#: the first wait between two polls of the handshake, and the longest (the backoff doubles up to it)
_POLL_FIRST, _POLL_MOST = 0.002, 0.02
_RETRY_FIRST, _RETRY_MOST = 0.05, 1.0


class MachineError(FmuFailure):
    """The machine failed, hung or could not be reached: exit 4, completed trials kept."""


class MachineMismatch(PlantError):
    """The machine's nodes do not match the recipe: one line per mismatch (``lines``), exit 2."""

    def __init__(self, lines: list[str] | str):
        lines = [lines] if isinstance(lines, str) else list(lines)
        self.lines = lines
        more = f" (and {len(lines) - 1} more mismatch{'es' if len(lines) > 2 else ''})" if len(lines) > 1 else ""
        super().__init__(lines[0] + more)


def _asyncua():
    try:
        import asyncua
    except ImportError:
        raise RecipeError("[machine] kind = 'opcua' needs the asyncua package: pip install 'cosim[machine]'") \
            from None
    import logging

    # asyncua logs every dropped connection and retry as a warning on stderr; a run reports what matters
    # in its own one line, so the library's own lines would only repeat it in pieces
    logging.getLogger("asyncua").setLevel(logging.CRITICAL)
    return asyncua


def _connection_errors() -> tuple[type[BaseException], ...]:
    """What a dropped or refused connection raises inside asyncua (the OS's, a timeout, a closed channel)."""
    from asyncua import ua

    errors = [OSError, asyncio.TimeoutError, ConnectionError, EOFError]
    for name in ("UaError",):
        found = getattr(ua, name, None) or getattr(getattr(ua, "uaerrors", None), name, None)
        if isinstance(found, type):
            errors.append(found)
    return tuple(errors)


def thumbprint(der: bytes | None) -> str:
    """The SHA-1 thumbprint OPC UA names a certificate by (hex), or "" for none."""
    return hashlib.sha1(der).hexdigest() if der else ""


class OpcuaMachine:
    """One OPC UA server holding a ``[machine]`` table's nodes.

    Parameters
    ----------
    section : cosim.machine.section.MachineSection
        The recipe's ``[machine]`` table.
    base : Path
        The recipe's folder: its security files are relative to it.
    where : str
        The message prefix (``recipe.toml: [machine]``).
    """

    def __init__(self, section, base: Path, where: str):
        self.section, self.base, self.where = section, Path(base), where
        self._loop = asyncio.new_event_loop()
        self._client = None
        self._nodes: dict[str, object] = {}
        self.node_ids: dict[str, str] = {}
        self.application_uri = ""
        self.certificate_thumbprint = ""
        self.writes = 0      # values written to the machine (the tests count them)
        self._secrets = self._read_secrets()

    # -- the files a secure connection needs, read once (cosim.reader records them) --------------

    def _read_secrets(self) -> dict:
        from .. import reader

        s, out = self.section, {}
        # listed in the manifest's inputs, not in the run's provenance: a rotated password or a renewed
        # client certificate changes no trial (the server's identity is what a resume checks)
        with reader.recording() as self.reads:
            for key in ("password_file", "certificate", "private_key", "server_certificate"):
                name = getattr(s, key)
                if name:
                    path = Path(name) if Path(name).is_absolute() else self.base / name
                    out[key] = reader.read(path, f"[machine] {key}", where=f"{self.where} {key}", limit=1 << 20)
        from cryptography import x509
        from cryptography.hazmat.primitives import serialization

        for key, load in (("certificate", (x509.load_pem_x509_certificate, x509.load_der_x509_certificate)),
                          ("server_certificate", (x509.load_pem_x509_certificate, x509.load_der_x509_certificate)),
                          ("private_key", (lambda d: serialization.load_pem_private_key(d, None),
                                           lambda d: serialization.load_der_private_key(d, None)))):
            data = out.get(key)
            if data is None:
                continue
            try:
                load[0 if b"-----BEGIN" in data[:64] else 1](data)
            except (ValueError, TypeError) as exc:
                what = "an unencrypted private key" if key == "private_key" else "an X.509 certificate"
                raise RecipeError(f"{self.where} {key}: {getattr(s, key)} is not {what} (PEM or DER): "
                                  f"{str(exc).splitlines()[0][:120] if str(exc) else type(exc).__name__}") from None
        if "password_file" in out:
            text = out.pop("password_file").decode("utf-8", errors="strict").splitlines()
            out["password"] = text[0] if text else ""
        return out

    # -- the event loop ----------------------------------------------------------------------------

    def _run(self, coroutine):
        return self._loop.run_until_complete(coroutine)

    def close(self) -> None:
        """Disconnect (nothing is written) and end the event loop."""
        if self._client is not None:
            try:
                self._run(asyncio.wait_for(self._client.disconnect(), 2.0))
            except Exception:  # noqa: BLE001 - a machine already gone has nothing left to close
                pass
            self._client = None
        if not self._loop.is_closed():
            self._loop.close()

    # -- connecting ----------------------------------------------------------------------------------

    def connect(self, deadline: float | None = None) -> None:
        """Connect, retrying with backoff until ``deadline`` (perf_counter seconds; default: ``timeout`` from now).

        MachineError when the server cannot be reached by then; MachineMismatch when it refuses the
        client's identity or security (retrying cannot help)."""
        deadline = deadline if deadline is not None else wallclock.perf_counter() + self.section.timeout
        wait, last = _RETRY_FIRST, None
        while True:
            try:
                self._run(self._connect(max(0.2, deadline - wallclock.perf_counter())))
                return
            except MachineMismatch:
                raise
            except Exception as exc:  # noqa: BLE001 - sorted below: refused identity, or not reachable yet
                self._drop()
                refused = _refusal(exc)
                if refused:
                    raise MachineMismatch([f"{self.where} endpoint: {self.section.endpoint} refused the client: "
                                           f"{refused}"]) from None
                last = exc
            if wallclock.perf_counter() + wait > deadline:
                raise MachineError(f"{self.where} endpoint: {self.section.endpoint} could not be reached within "
                                   f"timeout = {self.section.timeout:g} s: {_describe(last)}") from None
            wallclock.sleep(wait)
            wait = min(2 * wait, _RETRY_MOST)

    async def _connect(self, timeout: float) -> None:
        asyncua = _asyncua()
        from asyncua import ua

        s = self.section
        # a request may take the repetition's whole remaining time: a busy controller (or a loaded host) that
        # answers late is not a dropped connection, and a dropped one says so at once (a reset, a refusal)
        client = asyncua.Client(s.endpoint, timeout=timeout)
        client.session_timeout = 60_000
        if s.username:
            client.set_user(s.username)
            client.set_password(self._secrets.get("password", ""))
        client.application_uri = "urn:cosim:client"
        if s.security == "Basic256Sha256":
            from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256
            from asyncua.crypto.uacrypto import CertProperties

            def given(key):     # bytes read through cosim.reader, PEM or DER by their content
                data = self._secrets.get(key)
                return None if data is None else CertProperties(data, extension="pem" if b"-----BEGIN" in data[:64]
                                                                else "der")

            pinned = self._secrets.get("server_certificate")
            if pinned is not None:
                await self._check_pinned(pinned, timeout)
            # the session's ApplicationUri is the one the client's certificate names, as OPC UA requires
            client.application_uri = _certificate_uri(self._secrets["certificate"]) or client.application_uri
            mode = getattr(ua.MessageSecurityMode, s.mode)
            await client.set_security(SecurityPolicyBasic256Sha256, certificate=given("certificate"),
                                      private_key=given("private_key"), server_certificate=given("server_certificate"),
                                      mode=mode)
        self._client = client
        await asyncio.wait_for(client.connect(), timeout)
        if not self._nodes:
            await self._resolve()
        else:
            self._nodes = {key: client.get_node(node_id) for key, node_id in self.node_ids.items()}
        await self._identify()

    async def _check_pinned(self, pinned: bytes, timeout: float) -> None:
        """MachineMismatch unless the server's Basic256Sha256 endpoint presents the pinned certificate
        (asked in clear, as every OPC UA server answers GetEndpoints): a server that cannot decrypt what
        is sent to it would otherwise just not answer."""
        asyncua = _asyncua()
        from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

        probe = asyncua.Client(self.section.endpoint, timeout=min(timeout, 2.0))
        endpoints = await asyncio.wait_for(probe.connect_and_get_server_endpoints(), timeout)
        offered = [e.ServerCertificate for e in endpoints
                   if e.SecurityPolicyUri == SecurityPolicyBasic256Sha256.URI and e.ServerCertificate]
        expected = thumbprint(_der(pinned))
        if offered and all(thumbprint(_der(c)) != expected for c in offered):
            raise MachineMismatch([f"{self.where} server_certificate: {self.section.endpoint} presents the certificate "
                                   f"with thumbprint {thumbprint(_der(offered[0]))}, not the pinned "
                                   f"{self.section.server_certificate} ({expected}): another server, or a renewed "
                                   "certificate to check and pin"])
        if not offered:
            raise MachineMismatch([f"{self.where} security: {self.section.endpoint} offers no Basic256Sha256 "
                                   "endpoint"])

    def _drop(self) -> None:
        """Forget a broken connection (its tasks cancelled; nothing is written)."""
        client, self._client = self._client, None
        if client is None:
            return
        try:
            self._run(asyncio.wait_for(client.disconnect(), 0.5))
        except Exception:  # noqa: BLE001 - the connection is broken already
            pass
        try:     # a half-open channel's background tasks would otherwise be left pending in the loop
            client.uaclient.protocol = None
        except Exception:  # noqa: BLE001
            pass

    async def _identify(self) -> None:
        """The server's ApplicationUri and its certificate's thumbprint (recorded in the manifest)."""
        from asyncua import ua

        servers = await self._client.get_node(ua.NodeId(ua.ObjectIds.Server_ServerArray)).read_value()
        self.application_uri = str(servers[0]) if servers else ""
        certificate = getattr(getattr(self._client, "security_policy", None), "peer_certificate", None)
        if not certificate:
            endpoints = await self._client.get_endpoints()
            certificate = next((e.ServerCertificate for e in endpoints if e.ServerCertificate), None)
        if certificate is not None and not isinstance(certificate, (bytes, bytearray)):
            from cryptography.hazmat.primitives.serialization import Encoding

            certificate = certificate.public_bytes(Encoding.DER)
        self.certificate_thumbprint = thumbprint(certificate)

    async def _resolve(self) -> None:
        """Node ids of the table's nodes: bare string ids in ``namespace``, else as written."""
        from asyncua import ua

        s = self.section
        ns = None
        if s.namespace:
            uris = await self._client.get_namespace_array()
            if s.namespace not in uris:
                raise MachineMismatch([f"{self.where} namespace: the server has no namespace {s.namespace!r}"
                                       f"{did_you_mean(s.namespace, uris)}; it has {', '.join(map(repr, uris))}"])
            ns = uris.index(s.namespace)
        lines = []
        for key, text in self.node_keys().items():
            if text.startswith(("ns=", "i=", "s=", "g=", "b=", "nsu=")):
                try:
                    node_id = ua.NodeId.from_string(text)
                except Exception:  # noqa: BLE001 - asyncua's parse errors vary; the line says what is wrong
                    lines.append(f"{self.where} {key}: {text!r} is not an OPC UA node id (expected \"ns=2;s=Name\", "
                                 "\"i=1234\" or a string id with [machine] namespace)")
                    continue
            elif ns is None:
                lines.append(f"{self.where} {key}: {text!r} is a bare string id but [machine] namespace is not "
                             "given: expected the namespace URI, or a full id \"ns=2;s=...\"")
                continue
            else:
                node_id = ua.NodeId(text, ns)
            self.node_ids[key] = node_id.to_string()
            self._nodes[key] = self._client.get_node(node_id)
        if lines:
            raise MachineMismatch(lines)

    def node_keys(self) -> dict[str, str]:
        """``[machine]`` key (``input.r``, ``start`` ...) -> node id as the recipe writes it."""
        s = self.section
        return {**{f"input.{k}": v for k, v in s.input.items()}, **{f"measured.{k}": v for k, v in s.measured.items()},
                **{f"controlled.{k}": v for k, v in s.controlled.items()}, "start": s.start, "ready": s.ready,
                **({"counter": s.counter} if s.counter else {})}

    def identity(self) -> dict:
        """What the manifest records of the machine: a resume against another server is refused."""
        return {"kind": "opcua", "endpoint": self.section.endpoint, "application_uri": self.application_uri,
                "certificate_thumbprint": self.certificate_thumbprint, "nodes": dict(self.node_ids)}

    # -- the checks before trial 0 -------------------------------------------------------------------

    def check(self, samples: int, units: dict[str, str]) -> None:
        """MachineMismatch with one line per node that is missing, of another type or length, or in
        another unit than the recipe's variable (``units``: FMU variable -> unit, "" unknown)."""
        try:
            lines = self._run(self._check(samples, units))
        except MachineMismatch:
            raise
        except _connection_errors() as exc:
            raise MachineError(f"{self.where}: the connection to {self.section.endpoint} dropped while its nodes were "
                               f"checked: {_describe(exc)}") from None
        if lines:
            raise MachineMismatch(lines)

    async def _check(self, samples: int, units: dict[str, str]) -> list[str]:
        from asyncua import ua

        lines, known = [], None
        for key, node in self._nodes.items():
            shown = f"{self.where} {key}: the node {self.node_ids[key]}"
            try:
                data_type = await node.read_data_type()
                value = (await node.read_data_value()).Value
            except ua.UaStatusCodeError as exc:
                if known is None:
                    known = await self._browse_ids()
                hint = did_you_mean(self.node_ids[key], known)
                lines.append(f"{shown} is not on the server ({type(exc).__name__}){hint}")
                continue
            type_id = data_type.Identifier if data_type.NamespaceIndex == 0 else None
            is_array = value is not None and isinstance(value.Value, (list, tuple))
            if key.partition(".")[0] in ("input", "measured", "controlled"):
                if type_id != _DOUBLE or (value is not None and value.Value is not None and not is_array):
                    lines.append(f"{shown} is {_type_text(type_id, is_array)}: expected an array of Double "
                                 f"({samples} samples)")
                    continue
                length = len(value.Value) if is_array else 0
                if length != samples:
                    lines.append(f"{shown} holds {length} values: expected {samples} (one per sample of the trial)")
                name = key.partition(".")[2]
                expected = units.get(name, "")
                found = await _engineering_unit(node)
                if expected and found is not None and found != expected:
                    lines.append(f"{shown} is in {found!r} (EngineeringUnits): expected {expected!r}, the unit of "
                                 f"{name}")
            elif key in ("start", "ready"):
                if type_id != _BOOLEAN or is_array:
                    lines.append(f"{shown} is {_type_text(type_id, is_array)}: expected a Boolean")
            elif key == "counter" and (type_id not in _INTEGER_TYPES or is_array):
                lines.append(f"{shown} is {_type_text(type_id, is_array)}: expected an integer (UInt32, Int32 ...)")
        return lines

    async def _browse_ids(self, limit: int = 400) -> list[str]:
        """The string node ids under Objects (at most ``limit`` nodes), for "did you mean"."""
        found, queue = [], [self._client.nodes.objects]
        try:
            while queue and len(found) < limit:
                node = queue.pop()
                for child in await node.get_children():
                    if child.nodeid.NamespaceIndex != 0:
                        found.append(child.nodeid.to_string())
                        queue.append(child)
        except Exception:  # noqa: BLE001 - a server that does not let itself be browsed gets no hint
            pass
        return found

    # -- one repetition ------------------------------------------------------------------------------

    def run_repetition(self, k: int, table: dict[str, np.ndarray], samples: int) -> dict[str, np.ndarray]:
        """Write trial ``k``'s input arrays, start it, wait for ready and read the measured arrays.

        Returns {FMU variable: (samples,) array} of the measured and controlled nodes."""
        deadline = wallclock.perf_counter() + self.section.timeout
        state = {"started": False, "c0": None, "k": k}
        wait = _RETRY_FIRST
        while True:
            try:
                if self._client is None:
                    self._run(self._connect(max(0.2, deadline - wallclock.perf_counter())))
                return self._run(self._repetition(state, table, samples, deadline))
            except (MachineError, MachineMismatch):
                raise
            except _connection_errors() as exc:
                self._drop()
                last = exc
            if wallclock.perf_counter() + wait > deadline:
                said = "after its start was given" if state["started"] else "before its start was given"
                raise MachineError(f"{self.where}: the connection to {self.section.endpoint} dropped "
                                   f"{said} and did not come back within timeout = {self.section.timeout:g} s: "
                                   f"{_describe(last)}") from None
            wallclock.sleep(wait)
            wait = min(2 * wait, _RETRY_MOST)

    async def _write(self, key: str, variant) -> None:
        from asyncua import ua

        await self._nodes[key].write_value(ua.DataValue(variant))
        self.writes += 1

    async def _repetition(self, state: dict, table: dict, samples: int, deadline: float) -> dict:
        from asyncua import ua

        s, k = self.section, state["k"]
        start, ready = self._nodes["start"], self._nodes["ready"]
        counter = self._nodes.get("counter")
        if state["started"]:
            # reconnected after the start was given: the counter says whether the machine took it
            taken = await self._taken(state, start)
            if not taken:
                state["started"] = False
        if not state["started"]:
            if await start.read_value():
                raise MachineError(f"{self.where} start: {self.node_ids['start']} is already true (a start "
                                   "is pending on the machine, another client's?): nothing written")
            state["c0"] = int(await counter.read_value()) if counter is not None else None
            for name, values in table.items():
                await self._write(f"input.{name}", ua.Variant([float(v) for v in values], ua.VariantType.Double))
            state["started"] = None     # from here on, the start may have reached the machine
            await self._write("start", ua.Variant(True, ua.VariantType.Boolean))
            state["started"] = True
        wait = _POLL_FIRST
        while True:
            is_start, is_ready = await start.read_value(), await ready.read_value()
            count = int(await counter.read_value()) if counter is not None else None
            if count is not None and count not in (state["c0"], state["c0"] + 1):
                raise MachineError(f"{self.where} counter: {self.node_ids['counter']} went from "
                                   f"{state['c0']} to {count} during one start (another client, or a machine that "
                                   "lost its count): not started again")
            if not is_start and is_ready and (count is None or count == state["c0"] + 1):
                break
            if count == state["c0"] and not is_start and counter is not None:
                # the start was reset without the repetition being counted: the machine refused it
                raise MachineError(f"{self.where} start: the machine reset start without counting a "
                                   "repetition (it refused the start?): not started again")
            if wallclock.perf_counter() > deadline:
                raise MachineError(f"{self.where} ready: the machine did not set "
                                   f"{self.node_ids['ready']} within timeout = {s.timeout:g} s after its start; "
                                   "nothing more was written")
            await asyncio.sleep(wait)
            wait = min(2 * wait, _POLL_MOST)
        out = {}
        for key in [k_ for k_ in self._nodes if k_.startswith(("measured.", "controlled."))]:
            values = await self._nodes[key].read_value()
            name = key.partition(".")[2]
            if not isinstance(values, (list, tuple)) or len(values) != samples:
                found = f"{len(values)} values" if isinstance(values, (list, tuple)) else "no array"
                raise MachineError(f"{self.where} {key}: the machine's {self.node_ids[key]} held {found} "
                                   f"after the repetition: expected {samples}")
            out[name] = np.asarray(values, dtype=float)
        return out

    async def _taken(self, state: dict, start) -> bool:
        """After a reconnection: was trial k's start taken (True) or lost (False)?  MachineError when
        that cannot be told (no counter) — a start is never given twice by a guess."""
        k, counter = state["k"], self._nodes.get("counter")
        is_start = await start.read_value()
        if counter is None:
            if is_start:
                return True     # still pending: wait for it
            raise MachineError(f"{self.where} counter: the connection dropped after the start was given "
                               "and the machine shows start false: without [machine] counter it cannot be told "
                               "whether the repetition ran; not started again")
        count = int(await counter.read_value())
        if count == state["c0"] + 1 or (count == state["c0"] and is_start):
            return True
        if count == state["c0"]:
            return False        # the start never reached the machine: given again, once
        raise MachineError(f"{self.where} counter: {self.node_ids['counter']} reads {count} after "
                           f"reconnecting, {state['c0']} before the start: the machine lost its count or another "
                           "client started it; not started again")


def _der(data: bytes) -> bytes:
    """A certificate's DER bytes (from PEM or DER; the first of a chain)."""
    from cryptography import x509
    from cryptography.hazmat.primitives.serialization import Encoding

    if b"-----BEGIN" in data[:64]:
        return x509.load_pem_x509_certificate(data).public_bytes(Encoding.DER)
    try:
        return x509.load_der_x509_certificate(data).public_bytes(Encoding.DER)
    except ValueError:      # a chain: asyncua takes its first certificate
        from asyncua.client.client import _first_cert_from_chain

        return _first_cert_from_chain(data)


def _certificate_uri(data: bytes) -> str:
    """The URI in a certificate's subjectAltName (an OPC UA application's ApplicationUri), or ""."""
    from cryptography import x509

    try:
        cert = x509.load_pem_x509_certificate(data) if b"-----BEGIN" in data[:64] else x509.load_der_x509_certificate(data)
        names = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        uris = names.get_values_for_type(x509.UniformResourceIdentifier)
    except Exception:  # noqa: BLE001 - a certificate without one: the client's default URI is used
        return ""
    return uris[0] if uris else ""


async def _engineering_unit(node) -> str | None:
    """The DisplayName of a variable's EngineeringUnits property, or None when it has none."""
    try:
        child = await node.get_child("0:EngineeringUnits")
        info = await child.read_value()
    except Exception:  # noqa: BLE001 - no such property: the unit is not checked
        return None
    text = getattr(getattr(info, "DisplayName", None), "Text", None)
    return str(text) if text else None


def _type_text(type_id, is_array: bool) -> str:
    names = {_BOOLEAN: "Boolean", 10: "Float", _DOUBLE: "Double", 12: "String", **_INTEGER_TYPES}
    name = names.get(type_id, f"of data type {type_id}" if type_id is not None else "of a non-standard data type")
    article = "" if name.startswith("of ") else "an " if name[0] in "AEIOU" else "a "
    return f"{'an array of ' + name if is_array else article + name}"


def _refusal(exc: BaseException) -> str:
    """The reason when the server refused the client's identity or security (not a network fault)."""
    text = f"{type(exc).__name__}: {exc}"
    for marker in ("BadUserAccessDenied", "BadIdentityTokenRejected", "BadIdentityTokenInvalid",
                   "BadSecurityChecksFailed", "BadCertificate", "BadSecurityPolicyRejected",
                   "BadSecurityModeRejected", "No matching endpoints", "BadUserSignatureInvalid"):
        if marker in text:
            return text.splitlines()[0][:300]
    return ""


def _describe(exc: BaseException | None) -> str:
    if exc is None:
        return "no answer"
    text = str(exc).splitlines()[0][:200] if str(exc) else ""
    return f"{type(exc).__name__}{': ' + text if text else ''}"
