"""The protocol between cosim and an isolated FMU's child process: framed bytes that cannot run code.

The child holds native code from someone else, which may write any bytes into the socket.  So the
parent never unpickles anything: a message is a fixed 16-byte header and a body in a small
tagged format of our own, decoded by :func:`decode` with every length checked against the bytes
left and against the bound the reader gave for *this* message, and the decoded value is then
checked field by field by the caller (:mod:`cosim.fmu.isolation`) against what it asked for.

Header (little-endian): the magic ``b"CSW1"``, the message type (one byte, :data:`REQUESTS` and
:data:`REPLIES`), three zero bytes, and the body's length (uint64).

Body: one value, each starting with a tag byte:

====  =========================================================================================
tag   value
====  =========================================================================================
``N`` None
``T`` True; ``F`` False
``I`` a signed 64-bit integer
``D`` a float64
``S`` text: uint32 byte count, then UTF-8 (at most :data:`MAX_TEXT` bytes; invalid UTF-8 refused)
``L`` a list: uint32 item count, then the items
``M`` a dict with text keys: uint32 pair count, then key (an ``S`` value) and value, in turn
``A`` a float64 array: ndim (1 byte, 1 or 2), uint32 per dimension, then the raw little-endian data
====  =========================================================================================

Nesting is at most :data:`MAX_DEPTH` deep.  Anything else — a wrong magic (a pickle starts
``\\x80``), an unknown type or tag, a length past the bound or past the frame, trailing bytes — is
a :class:`ProtocolError`, which the parent turns into one FmuFailure line and kills the child.
"""

from __future__ import annotations

import math
import struct

import numpy as np

MAGIC = b"CSW1"
HEADER = struct.Struct("<4sB3xQ")

#: parent -> child (WIRE and TRIAL: a hosted system's, see cosim.fmu.host_child; its RUN, SYSTEM and PARAMETERS
#: name the component, ``{"component": index, "args": ...}``)
OPEN, RUN, SYSTEM, PARAMETERS, CLOSE, WIRE, TRIAL = 1, 2, 3, 4, 5, 6, 7
REQUESTS = {OPEN: "open", RUN: "run", SYSTEM: "system", PARAMETERS: "parameters", CLOSE: "close", WIRE: "wire",
            TRIAL: "trial"}
#: child -> parent
READY, OK, ERROR, SANDBOX = 16, 17, 18, 19
REPLIES = {READY: "ready", OK: "ok", ERROR: "error", SANDBOX: "sandbox"}

MAX_TEXT = 1 << 20            # one text field, bytes
MAX_DEPTH = 8
#: the largest message the child ever accepts from the parent (a trial input of millions of samples)
MAX_REQUEST = 1 << 34
#: bytes a reply's log lines and error text may add to what its data needs
REPLY_SLACK = 4 << 20
#: characters kept of a line of text from the child (an error message, a log line, a warning)
LINE_CAP = 2000

_U32 = struct.Struct("<I")
_I64 = struct.Struct("<q")
_F64 = struct.Struct("<d")


class ProtocolError(Exception):
    """What came over the socket is not a well-formed message within its bounds."""


# -- encoding ---------------------------------------------------------------------------------------

def _encode(value, out: list, depth: int) -> None:
    if depth > MAX_DEPTH:
        raise ProtocolError("nested too deep")
    if value is None:
        out.append(b"N")
    elif value is True or value is False or isinstance(value, np.bool_):
        out.append(b"T" if value else b"F")
    elif isinstance(value, (int, np.integer)):
        out.append(b"I" + _I64.pack(int(value)))
    elif isinstance(value, (float, np.floating)):
        out.append(b"D" + _F64.pack(float(value)))
    elif isinstance(value, str):
        data = value.encode("utf-8", "surrogatepass")
        if len(data) > MAX_TEXT:
            raise ProtocolError(f"a text of {len(data)} bytes (at most {MAX_TEXT})")
        out.append(b"S" + _U32.pack(len(data)) + data)
    elif isinstance(value, np.ndarray) and value.dtype.kind == "f" and value.ndim in (1, 2):
        a = np.ascontiguousarray(value, dtype="<f8")
        out.append(b"A" + bytes([a.ndim]) + b"".join(_U32.pack(d) for d in a.shape))
        out.append(a.tobytes())
    elif isinstance(value, dict):
        out.append(b"M" + _U32.pack(len(value)))
        for key, item in value.items():
            if not isinstance(key, str):
                raise ProtocolError(f"a dict key {type(key).__name__}, not text")
            _encode(key, out, depth + 1)
            _encode(item, out, depth + 1)
    elif isinstance(value, (list, tuple, np.ndarray)):
        items = value.tolist() if isinstance(value, np.ndarray) else value
        out.append(b"L" + _U32.pack(len(items)))
        for item in items:
            _encode(item, out, depth + 1)
    else:
        raise ProtocolError(f"cannot send a {type(value).__name__}")


def frame(kind: int, value) -> bytes:
    """The bytes of one message of type ``kind`` carrying ``value``."""
    parts: list = []
    _encode(value, parts, 0)
    body = b"".join(parts)
    return HEADER.pack(MAGIC, kind, len(body)) + body


# -- decoding ---------------------------------------------------------------------------------------

def check_header(data, kinds, limit: int) -> tuple[int, int]:
    """(type, body length) of the header at the start of ``data``, or ProtocolError."""
    magic, kind, length = HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        what = "a Python pickle" if bytes(data[:1]) == b"\x80" else f"bytes {bytes(data[:8])!r}"
        raise ProtocolError(f"{what} where a message's header belongs")
    if kind not in kinds:
        raise ProtocolError(f"a message of unknown type {kind}")
    if length > limit:
        raise ProtocolError(f"a message of {length} bytes where at most {limit} are expected")
    return kind, length


class _Decoder:
    def __init__(self, data):
        self.data = memoryview(data)
        self.at = 0

    def take(self, n: int) -> memoryview:
        if n < 0 or self.at + n > len(self.data):
            raise ProtocolError("a field runs past the end of its message")
        piece = self.data[self.at:self.at + n]
        self.at += n
        return piece

    def count(self) -> int:
        n = _U32.unpack(self.take(4))[0]
        if n > len(self.data) - self.at:      # every item takes at least one byte
            raise ProtocolError(f"a count of {n} items in {len(self.data) - self.at} bytes")
        return n

    def value(self, depth: int = 0):
        if depth > MAX_DEPTH:
            raise ProtocolError("nested too deep")
        tag = bytes(self.take(1))
        if tag == b"N":
            return None
        if tag == b"T":
            return True
        if tag == b"F":
            return False
        if tag == b"I":
            return _I64.unpack(self.take(8))[0]
        if tag == b"D":
            return _F64.unpack(self.take(8))[0]
        if tag == b"S":
            return self.text()
        if tag == b"L":
            return [self.value(depth + 1) for _ in range(self.count())]
        if tag == b"M":
            pairs = {}
            for _ in range(self.count()):
                if bytes(self.take(1)) != b"S":
                    raise ProtocolError("a dict key that is not text")
                key = self.text()
                pairs[key] = self.value(depth + 1)
            return pairs
        if tag == b"A":
            ndim = self.take(1)[0]
            if ndim not in (1, 2):
                raise ProtocolError(f"an array of {ndim} dimensions")
            shape = tuple(_U32.unpack(self.take(4))[0] for _ in range(ndim))
            size = math.prod(shape)
            raw = self.take(8 * size)
            return np.frombuffer(raw, dtype="<f8").astype(float).reshape(shape)
        raise ProtocolError(f"an unknown field tag {tag!r}")

    def text(self) -> str:
        n = _U32.unpack(self.take(4))[0]
        if n > MAX_TEXT:
            raise ProtocolError(f"a text of {n} bytes (at most {MAX_TEXT})")
        try:
            return str(self.take(n), "utf-8")
        except UnicodeDecodeError:
            raise ProtocolError("text that is not UTF-8") from None


def decode(body) -> object:
    """The value of a message body; ProtocolError unless it is exactly one well-formed value."""
    d = _Decoder(body)
    value = d.value()
    if d.at != len(d.data):
        raise ProtocolError(f"{len(d.data) - d.at} bytes after the end of the message's value")
    return value


# -- text from the child: data, never markup ------------------------------------------------------------

_CONTROL = {c: None for c in [*range(0, 32), 127, *range(0x80, 0xA0)]}
_CONTROL.update({ord("\n"): " ", ord("\t"): " ", ord("\r"): " "})
_CONTROL.update({c: None for c in (0x200E, 0x200F, *range(0x202A, 0x202F), *range(0x2066, 0x206A))})   # bidi


def clean_text(value, cap: int = LINE_CAP) -> str:
    """``value`` as one line of at most ``cap`` characters: control and bidirectional-override characters
    removed (a newline or tab becomes a space), so a child cannot forge lines or colour a terminal."""
    text = str(value).translate(_CONTROL)
    return text if len(text) <= cap else text[:cap - 1] + "…"


# -- blocking I/O (the child's side; the parent reads incrementally, see cosim.fmu.isolation) -----------

def send(sock, kind: int, value) -> None:
    sock.sendall(frame(kind, value))


def _read_exactly(sock, n: int) -> bytes:
    chunks, left = [], n
    while left:
        piece = sock.recv(min(left, 1 << 22))
        if not piece:
            raise EOFError
        chunks.append(piece)
        left -= len(piece)
    return b"".join(chunks)


def receive(sock, kinds=REQUESTS, limit: int = MAX_REQUEST) -> tuple[int, object]:
    """The next message on a blocking socket: (type, value).  EOFError when it closes."""
    head = _read_exactly(sock, HEADER.size)
    kind, length = check_header(head, kinds, limit)
    return kind, decode(_read_exactly(sock, length))


class FrameReader:
    """Assembles one message at a time from bytes read as they arrive (the parent's non-blocking side)."""

    def __init__(self, kinds=REPLIES):
        self.kinds = kinds
        self.buffer = bytearray()

    def feed(self, data: bytes) -> None:
        self.buffer += data

    def next(self, limit: int):
        """(type, value) of a complete message in the buffer, or None for more bytes; ProtocolError
        as soon as the header or the length shows it cannot be one."""
        if len(self.buffer) < HEADER.size:
            if self.buffer and not MAGIC.startswith(bytes(self.buffer[:4])):
                check_header(bytes(self.buffer).ljust(HEADER.size, b"\0"), self.kinds, limit)
            return None
        kind, length = check_header(self.buffer, self.kinds, limit)
        end = HEADER.size + length
        if len(self.buffer) < end:
            return None
        body = bytes(self.buffer[HEADER.size:end])
        del self.buffer[:end]
        return kind, decode(body)
