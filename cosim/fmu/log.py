"""The FMU's log, kept bounded: the first and the last lines of each trial, and a count of the rest.

An FMU may log anything, including millions of lines in one step (a tester's FMU wrote 14.7 M
lines, 809 MB).  What helps a user is how a trial began and how it ended, so :class:`FmuLog` keeps
the first :data:`HEAD` and the last :data:`TAIL` lines of each trial (``new_trial`` starts one) and
counts the lines in between, which it drops.  Memory and time per line are constant: no list
grows, no file is written line by line.

An isolated plant (:mod:`cosim.fmu.isolation`) also mirrors the log into a :class:`LogRing`, a
fixed-size file the child maps into memory: a line costs a memory copy (no system call), and the
lines survive the child's crash, hang or SIGKILL, since the kernel owns the mapped pages — the
parent reads the last line from the file after the child is gone.
"""

from __future__ import annotations

import mmap
import os
import struct
from collections import deque

HEAD = 100
TAIL = 100

_SLOT = 256                       # bytes per line in the ring: status (1), length (2), text (253)
_HEADER = struct.Struct("<QQ")    # lines logged in this trial, the trial's number (informative)
_RING_SIZE = _HEADER.size + (HEAD + TAIL) * _SLOT
_SLOT_HEAD = struct.Struct("<BH")
_COUNT = struct.Struct("<Q")


def _text(x) -> str:
    return x.decode("utf-8", "replace") if isinstance(x, bytes) else str(x)


def dropped_line(count: int) -> str:
    """``… 14 699 800 lines not kept …`` (thin spaces would be prettier; plain ones grep better)."""
    return f"… {count:,} lines not kept …".replace(",", " ")


class FmuLog:
    """The bounded log of one plant: ``(status, category, message)`` lines, head and tail of a trial.

    It reads like the list it replaces (``log[-1]``, ``len(log)``, iteration): the head, a marker
    line ``(0, "cosim", "… N lines not kept …")`` when lines were dropped, then the tail."""

    def __init__(self, ring: LogRing | None = None):
        self.ring = ring
        self.new_trial()

    def new_trial(self) -> None:
        """Forget the previous trial's lines: the bound is per trial."""
        self.head: list[tuple[int, str, str]] = []
        self.tail: deque = deque(maxlen=TAIL)
        self.count = 0
        if self.ring is not None:
            self.ring.reset()

    @property
    def dropped(self) -> int:
        return max(0, self.count - HEAD - TAIL)

    def append(self, status, category, message) -> None:
        line = (int(status), _text(category), _text(message))
        if self.count < HEAD:
            self.head.append(line)
        else:
            self.tail.append(line)
        if self.ring is not None:
            self.ring.write(self.count, line[0], line[2])
        self.count += 1

    def lines(self) -> list[tuple[int, str, str]]:
        marker = [(0, "cosim", dropped_line(self.dropped))] if self.dropped else []
        return [*self.head, *marker, *self.tail]

    def last_error(self) -> str | None:
        """The last line of status error or worse (>= 2: discard, error, fatal), or None."""
        for status, _, message in reversed(self.lines()):
            if status >= 2 and not message.startswith("… "):
                return message
        return None

    def __len__(self) -> int:
        return len(self.head) + len(self.tail) + (1 if self.dropped else 0)

    def __getitem__(self, index):
        return self.lines()[index]

    def __iter__(self):
        return iter(self.lines())


class LogRing:
    """The head and the tail of a trial's log in a fixed-size memory-mapped file (``_RING_SIZE`` bytes).

    Line ``i`` of the trial goes to head slot ``i`` (i < HEAD) or to tail slot ``(i - HEAD) % TAIL``;
    the header's counter is written after the slot, so a reader never sees a half-written line
    counted (at worst the newest line is missing).  Texts are cut to 253 bytes."""

    def __init__(self, path: str):
        self.path = path
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            os.ftruncate(fd, _RING_SIZE)
            self._map = mmap.mmap(fd, _RING_SIZE)
        finally:
            os.close(fd)      # the mapping stays valid without the descriptor (an FMU may close it anyway)

    def reset(self) -> None:
        _HEADER.pack_into(self._map, 0, 0, 0)

    def write(self, i: int, status: int, message: str) -> None:
        slot = i if i < HEAD else HEAD + (i - HEAD) % TAIL
        data = message.encode("utf-8", "replace")[:_SLOT - 3]
        at = _HEADER.size + slot * _SLOT
        self._map[at:at + 3 + len(data)] = _SLOT_HEAD.pack(status & 0xFF, len(data)) + data
        _COUNT.pack_into(self._map, 0, i + 1)


def read_ring(path: str) -> tuple[int, list[tuple[int, str]]]:
    """What a (possibly dead) child's :class:`LogRing` holds: (lines logged in the trial, the kept
    ``(status, text)`` lines in order).  A missing or short file reads as no lines."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError:
        return 0, []
    if len(data) < _RING_SIZE:
        return 0, []
    count = _HEADER.unpack_from(data, 0)[0]

    def slot(k: int) -> tuple[int, str]:
        at = _HEADER.size + k * _SLOT
        status, length = struct.unpack_from("<BH", data, at)
        return status, data[at + 3:at + 3 + min(length, _SLOT - 3)].decode("utf-8", "replace")

    lines = [slot(k) for k in range(min(count, HEAD))]
    if count > HEAD:
        kept = min(count - HEAD, TAIL)
        first = count - kept          # the index of the oldest tail line still in the ring
        lines += [slot(HEAD + (i - HEAD) % TAIL) for i in range(first, count)]
    return count, lines
