"""Single-producer single-consumer rings of fixed-size slots in shared memory.

The loop is the only producer and never waits: when the ring is full the record is counted as
dropped (and the next record that fits carries ``Flag.LOG_OVERFLOW``), never written over unread
data. The logger is the only consumer. Indices are free-running u64 counters; ``head`` is
stored only after the slot is written and ``tail`` only after the slot is read, so on a
total-store-order CPU (x86-64) neither side ever sees a half-written slot. Ring header words:

    0 head       slots published (producer)
    1 tail       slots consumed (consumer)
    2 dropped    records refused because the ring was full (producer)
    3 epoch_ns   wall-clock time (ns) of cycle 0 of the current test (producer)
    4 test_open  id of the test whose records are being published (producer)
    5 test_done  id of the last test whose final record and events are published (producer)
    6 ready      id of the test whose logger is attached and has its file open (consumer)
    7 cancel     id of a test the loop refused: its logger removes the file (supervisor)
"""

from __future__ import annotations

import json
import struct
from typing import Any

from rtht.log.schema import CYCLE_FIELDS, CYCLE_STRUCT, SIM_STRUCT, keyword_method
from rtht.safety import Flag

from .shm import RING_HEADER_WORDS, SharedBlock

HEAD, TAIL, DROPPED, EPOCH, TEST_OPEN, TEST_DONE, READY, CANCEL = range(8)

CYCLE_SIZE = CYCLE_STRUCT.size
#: One cycle slot: the packed /rtht/cycle payload, then the packed /rtht/sim payload.
CYCLE_SLOT = (CYCLE_SIZE + SIM_STRUCT.size + 7) & ~7
EVENT_SLOT = 1024
_EVENT_HEAD = struct.Struct("<QII")  # t_ns, level, length of the utf-8 text that follows
_EVENT_TEXT = EVENT_SLOT - _EVENT_HEAD.size
_CDR = b"\x00\x01\x00\x00"
_UNCLAIMED = -2
_OVERFLOW = int(Flag.LOG_OVERFLOW)


class Ring:
    """A view of one ring in a :class:`SharedBlock`; both ends use it."""

    def __init__(self, block: SharedBlock, offset: int, capacity: int, slot: int) -> None:
        self.header = block.words(offset, RING_HEADER_WORDS)
        self.buf = block.buf
        self.base = offset + RING_HEADER_WORDS * 8
        self.capacity, self.slot, self.mask = capacity, slot, capacity - 1

    def offset(self, index: int) -> int:
        return self.base + (index & self.mask) * self.slot

    def pending(self) -> tuple[int, int]:
        """(tail, head): slots tail..head-1 are published and unread."""
        return self.header[TAIL], self.header[HEAD]

    def release(self, upto: int) -> None:
        """Consumer: slots before ``upto`` are read and may be reused."""
        self.header[TAIL] = upto


def cycle_ring(block: SharedBlock) -> Ring:
    lay = block.layout
    return Ring(block, lay.ring, lay.ring_capacity, lay.ring_slot)


def event_ring(block: SharedBlock) -> Ring:
    lay = block.layout
    return Ring(block, lay.events, lay.event_capacity, lay.event_slot)


class RingRecorder:
    """The loop's :class:`~rtht.cycle.Recorder`: ``pack_into`` the next free slot, or count a drop.

    ``Cycle.step`` calls :meth:`sim` (if the backend has truth) and then :meth:`cycle` once per
    cycle; both records share one slot, claimed in whichever comes first.
    """

    def __init__(self, ring: Ring, with_sim: bool) -> None:
        self._ring = ring
        self._hdr, self._buf = ring.header, ring.buf
        self._pack_cycle, self._pack_sim = CYCLE_STRUCT.pack_into, SIM_STRUCT.pack_into
        self._cap = ring.capacity
        self._head = ring.header[HEAD]
        self._off = _UNCLAIMED
        self._gap = False
        self.with_sim = with_sim
        self.dropped = 0

    def begin(self, test_id: int, epoch_ns: int) -> None:
        """Start a test's records: indices continue; the logger finds the epoch here."""
        hdr = self._hdr
        self._head = hdr[HEAD]
        self.dropped = 0
        self._gap = False
        hdr[DROPPED] = 0
        hdr[EPOCH] = epoch_ns
        hdr[TEST_OPEN] = test_id

    def end(self, test_id: int) -> None:
        self._hdr[TEST_DONE] = test_id

    def _claim(self) -> int:
        head = self._head
        if head - self._hdr[TAIL] >= self._cap:
            return -1
        return self._ring.base + (head & self._ring.mask) * self._ring.slot

    def sim(self, seq: int, truth: tuple[float, ...]) -> None:
        off = self._off = self._claim()
        if off >= 0:
            self._pack_sim(self._buf, off + CYCLE_SIZE, _CDR, seq, *truth)

    def _cycle(self, *fields: float) -> None:
        off = self._off
        self._off = _UNCLAIMED
        if off == _UNCLAIMED:
            off = self._claim()
        if off < 0:
            self.dropped += 1
            self._hdr[DROPPED] = self.dropped
            self._gap = True
            return
        if self._gap:  # first record after a drop says so in its flags
            self._gap = False
            fields = (*fields[:5], int(fields[5]) | _OVERFLOW, *fields[6:])
        self._pack_cycle(self._buf, off, _CDR, *fields)
        self._head += 1
        self._hdr[HEAD] = self._head

    cycle = keyword_method(CYCLE_FIELDS, "_cycle")  # the record by name (Cycle.step)


class EventWriter:
    """Loop side of the event ring: warnings, faults, state changes. Never blocks.

    Events are rare (not per cycle), so encoding JSON here is fine. A full event ring counts
    the event in ``dropped`` (reported in the status block), it does not wait.
    """

    def __init__(self, ring: Ring) -> None:
        self._ring = ring
        self.dropped = 0

    def emit(
        self, t_ns: int, level: int, name: str, text: str, details: dict[str, Any] | None = None
    ) -> bool:
        ring, hdr = self._ring, self._ring.header
        head = hdr[HEAD]
        if head - hdr[TAIL] >= ring.capacity:
            self.dropped += 1
            hdr[DROPPED] = self.dropped
            return False
        body = _event_body(name, text, details)
        off = ring.offset(head)
        _EVENT_HEAD.pack_into(ring.buf, off, t_ns, level, len(body))
        ring.buf[off + _EVENT_HEAD.size : off + _EVENT_HEAD.size + len(body)] = body
        hdr[HEAD] = head + 1
        return True


def _event_body(name: str, text: str, details: dict[str, Any] | None) -> bytes:
    """name NUL text [newline JSON], within one slot: the text is cut, the JSON kept whole
    (a fault's tripping values matter more than its prose)."""
    head = (name[:64] + "\0").encode()
    tail = ("\n" + _dumps(details)).encode() if details else b""
    if len(head) + len(tail) > _EVENT_TEXT:
        tail = ("\n" + _dumps({"details_dropped": len(tail)})).encode()
    room = _EVENT_TEXT - len(head) - len(tail)
    body = text.encode()[:room].decode(errors="ignore").encode()  # whole characters only
    return head + body + tail


def _dumps(details: dict[str, Any]) -> str:
    return json.dumps(details, sort_keys=True, separators=(",", ":"))


def decode_event_slot(buf: memoryview, off: int) -> tuple[int, int, str, str]:
    """(t_ns, level, name, message) from one event slot; message may end in a JSON line."""
    t_ns, level, n = _EVENT_HEAD.unpack_from(buf, off)
    start = off + _EVENT_HEAD.size
    raw = bytes(buf[start : start + min(n, _EVENT_TEXT)]).decode("utf-8", "replace")
    name, _, message = raw.partition("\0")
    return t_ns, level, name, message
