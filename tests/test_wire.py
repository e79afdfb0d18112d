"""The isolated child's protocol (cosim.fmu.wire): what it carries comes back bit for bit, and
anything that is not a well-formed message within its bound is refused before it is used — a pickle
is never unpickled, so the code it carries never runs."""

from __future__ import annotations

import pickle
import struct

import numpy as np
import pytest

from cosim.fmu import wire


def roundtrip(value, limit=1 << 30):
    reader = wire.FrameReader(kinds=wire.REQUESTS)
    data = wire.frame(wire.RUN, value)
    for at in range(0, len(data), 7):            # bytes arrive in pieces
        assert reader.next(limit) is None
        reader.feed(data[at:at + 7])
    kind, got = reader.next(limit)
    assert kind == wire.RUN and reader.buffer == bytearray()
    return got


def test_values_come_back_exactly_floats_bit_for_bit():
    u = np.random.default_rng(1).standard_normal((257, 3))
    u[0, 0], u[1, 1], u[2, 2] = np.nan, -0.0, np.inf
    got = roundtrip({"u": u, "t0": 0.1 + 0.2, "names": ["a", "ü[2]"], "n": -2**63, "ok": True, "none": None,
                     "nested": [[1.5, 2], {"x": 5e-324}]})
    assert got["u"].tobytes() == u.tobytes() and got["u"].shape == (257, 3) and got["u"].flags.writeable
    assert struct.pack("<d", got["t0"]) == struct.pack("<d", 0.1 + 0.2)
    assert got["names"] == ["a", "ü[2]"] and got["n"] == -2**63 and got["ok"] is True and got["none"] is None
    assert got["nested"] == [[1.5, 2], {"x": 5e-324}]


class Marker:
    """Unpickling this would create a file: proof by effect that nothing is unpickled."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


@pytest.mark.parametrize("bad, says", [
    (b"", None),
    (b"garbage that is no header at all", r"bytes b'garbage ' where a message's header belongs"),
    (wire.HEADER.pack(wire.MAGIC, 99, 0), r"unknown type 99"),
    (wire.HEADER.pack(wire.MAGIC, wire.OK, 2**40), r"a message of 1099511627776 bytes where at most 1000 are expected"),
    (wire.HEADER.pack(wire.MAGIC, wire.OK, 5) + b"S\xff\xff\xff\xff", r"a text of 4294967295 bytes"),
    (wire.HEADER.pack(wire.MAGIC, wire.OK, 5) + b"L\xff\xff\xff\x7f", r"a count of 2147483647 items in 0 bytes"),
    (wire.HEADER.pack(wire.MAGIC, wire.OK, 3) + b"NNN", r"2 bytes after the end"),
    (wire.HEADER.pack(wire.MAGIC, wire.OK, 10) + b"A\x01\x10\x00\x00\x00" + b"\0" * 4, r"runs past the end"),
    (wire.HEADER.pack(wire.MAGIC, wire.OK, 10) + b"A\x03" + b"\0" * 8, r"an array of 3 dimensions"),
    (wire.HEADER.pack(wire.MAGIC, wire.OK, 3) + b"S\x01\x00", r"runs past the end"),
    (wire.HEADER.pack(wire.MAGIC, wire.OK, 6) + b"S\x01\x00\x00\x00\xc3", r"not UTF-8"),
    (wire.HEADER.pack(wire.MAGIC, wire.OK, 1) + b"X", r"unknown field tag b'X'"),
    (wire.HEADER.pack(wire.MAGIC, wire.OK, 51) + b"L\x01\x00\x00\x00" * 10 + b"N", r"nested too deep"),
], ids=["empty", "garbage", "type", "oversized", "text-length", "count", "trailing", "truncated-array",
        "ndim", "truncated-text", "utf8", "tag", "deep"])
def test_a_malformed_message_is_refused(bad, says):
    reader = wire.FrameReader()
    reader.feed(bad)
    if says is None:
        assert reader.next(1000) is None
        return
    with pytest.raises(wire.ProtocolError, match=says):
        reader.next(1000)


def test_a_pickle_is_refused_at_its_first_byte_and_never_unpickled(tmp_path):
    marker = tmp_path / "unpickled"
    data = pickle.dumps(("ok", Marker(str(marker))))
    reader = wire.FrameReader()
    reader.feed(data[:1])
    with pytest.raises(wire.ProtocolError, match=r"a Python pickle where a message's header belongs"):
        reader.next(1 << 20)
    reader.feed(data[1:])
    with pytest.raises(wire.ProtocolError):
        reader.next(1 << 20)
    assert not marker.exists()


def test_text_from_the_child_is_one_capped_line_without_control_characters():
    assert wire.clean_text("a\nb\tc\x1b[31mred\x07\u202eevil\x00") == "a b c[31mredevil"
    long = wire.clean_text("x" * 5000)
    assert len(long) == wire.LINE_CAP and long.endswith("…")


# --- a child that lies: a Python double of cosim.fmu.child speaking the protocol --------------------

DOUBLE = """
import socket, sys
import numpy as np
from cosim.fmu import wire
s = socket.socket(fileno=int(sys.argv[1]))
s.setblocking(True)
wire.send(s, wire.READY, None)
wire.receive(s)
wire.send(s, wire.SANDBOX, {layer: "active" for layer in
          ("namespaces", "filesystem", "landlock", "seccomp", "rlimits", "environment")})
opened = {"variables": {"u": [0, "Real", "input", None, [], None], "y": [1, "Real", "output", None, [], None]},
          "fmi_version": 2, "input_names": ["u"], "measured_names": ["y"], "controlled_names": ["y"],
          "recorded_names": ["y"], "parameters": {}, "step": 0.1, "start_time": 0.0, "units": {},
          "step_warnings": [], "interface": "co_simulation"}
opened.update(FORGED)
wire.send(s, wire.OK, opened)
kind, request = wire.receive(s)
wire.send(s, wire.OK, {"result": np.zeros((len(request["u"]) + EXTRA, 1)), "log": []})
wire.receive(s)
"""


def _double(forged: dict, extra: int = 0):
    import cosim.fmu.isolation as isolation
    from cosim.fmu import build

    code = "nan = float('nan')\n" + DOUBLE.replace("FORGED", repr(forged)).replace("EXTRA", str(extra))
    saved, isolation._BOOT = isolation._BOOT, code
    try:
        return isolation.IsolatedPlant(fmu=str(build.build_fmu("lti", 2).path), sandbox=None)
    finally:
        isolation._BOOT = saved


@pytest.mark.parametrize("forged, says", [
    ({"step": float("nan")}, r"step: expected a finite number > 0, got nan"),
    ({"input_names": ["not_a_variable"]}, r"input_names names 'not_a_variable', not a variable of the FMU"),
    ({"fmi_version": "2"}, r"FMI version '2'"),
    ({"variables": {"u": [0, "Real", "input", None, [], None]}, "recorded_names": ["y"]}, r"measured_names names 'y', not a variable"),
    ({"units": {"y": {"unit": "m"}}}, r"units: expected a table of at most 0 entries"),
    ({"parameters": {"u": {"nested": "table"}}}, r"parameter 'u' has a value that no parameter can have"),
    ({"step_warnings": "not a list"}, r"step_warnings: expected a list"),
    ({"interface": "scheduled_execution"}, r"interface 'scheduled_execution' other than asked for"),
], ids=["nan-step", "unknown-input", "version-type", "measured-unknown", "units", "parameter-value", "warnings",
        "interface"])
def test_a_lying_description_of_the_opened_plant_is_refused(forged, says):
    from cosim.errors import FmuFailure

    with pytest.raises(FmuFailure, match=r"broke cosim's protocol during opening it \(it sent " + says):
        _double(forged)


def test_a_trial_of_the_wrong_length_is_refused_and_nothing_of_it_used():
    from cosim.errors import FmuFailure

    plant = _double({}, extra=1)
    with pytest.raises(FmuFailure, match=r"during the trial \(it sent outputs of shape \(21, 1\) for the \(20, 1\) "
                                         r"asked for\), so it was killed"):
        plant.run_trial(np.ones(20))


def test_the_sandbox_level_names_what_is_missing():
    from cosim.fmu.sandbox import LAYERS, level

    full = {name: "active" for name in LAYERS}
    assert level(full) == ("full", [])
    assert level({**full, "seccomp": "missing: not x86-64"}) == ("partial", ["seccomp (not x86-64)"])
    assert level({"environment": "minimal", **{n: "missing: not Linux" for n in LAYERS[:-1]}})[0] == "none"
    assert level({"namespaces": "active"}) == ("partial", [f"{n} (not reported)" for n in LAYERS[1:]])
