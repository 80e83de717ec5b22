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

from rtht.config import ConfigError
from rtht.log.schema import FLAGS_OFFSET, LogLayout
from rtht.safety import Flag

from .shm import RING_HEADER_WORDS, SharedBlock

HEAD, TAIL, DROPPED, EPOCH, TEST_OPEN, TEST_DONE, READY, CANCEL = range(8)

#: One cycle slot: a test's whole record (LogLayout: the /rtht/cycle, /rtht/model and
#: /rtht/sim payloads, back to back). 1 KiB holds the paper's record (244 B) and a
#: numerical model of some 100 DOFs; the ring is sized once, before any test is known.
CYCLE_SLOT = 1024
EVENT_SLOT = 1024
_EVENT_HEAD = struct.Struct("<QII")  # t_ns, level, length of the utf-8 text that follows
_EVENT_TEXT = EVENT_SLOT - _EVENT_HEAD.size
_OVERFLOW = int(Flag.LOG_OVERFLOW)
_FLAGS = struct.Struct("<I")


def check_fits(layout: LogLayout) -> None:
    """A test whose record does not fit a ring slot cannot run realtime: say so at START."""
    if layout.size > CYCLE_SLOT:
        raise ConfigError(
            f"the test's log record is {layout.size} B, more than the ring's {CYCLE_SLOT} B slot "
            f"(a numerical model of {len(layout.model.fields) - 1} DOFs): too large to run "
            "realtime"
        )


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
    """The loop's :class:`~rtht.cycle.Recorder`: copy each record into the next free slot, or
    count a drop. The Cycle packs the record into its own buffer (``open``); ``begin`` makes
    that buffer the one each ``commit`` copies, so building a test never touches the ring."""

    def __init__(self, ring: Ring) -> None:
        self._ring = ring
        self._hdr, self._buf = ring.header, ring.buf
        self._cap = ring.capacity
        self._head = ring.header[HEAD]
        self._gap = False
        self._record = bytearray(0)
        self._size = 0
        self.dropped = 0

    def open(self, layout: LogLayout) -> bytearray:
        check_fits(layout)
        return bytearray(layout.size)

    def begin(self, test_id: int, epoch_ns: int, record: bytearray) -> None:
        """Start a test's records (``record``: its Cycle's buffer); indices continue; the
        logger finds the epoch here."""
        hdr = self._hdr
        self._head = hdr[HEAD]
        self._record, self._size = record, len(record)
        self.dropped = 0
        self._gap = False
        hdr[DROPPED] = 0
        hdr[EPOCH] = epoch_ns
        hdr[TEST_OPEN] = test_id

    def end(self, test_id: int) -> None:
        self._hdr[TEST_DONE] = test_id

    def commit(self, seq: int) -> None:
        head = self._head
        if head - self._hdr[TAIL] >= self._cap:
            self.dropped += 1
            self._hdr[DROPPED] = self.dropped
            self._gap = True
            return
        ring = self._ring
        off = ring.base + (head & ring.mask) * ring.slot
        self._buf[off : off + self._size] = self._record
        if self._gap:  # first record after a drop says so in its flags
            self._gap = False
            (flags,) = _FLAGS.unpack_from(self._buf, off + FLAGS_OFFSET)
            _FLAGS.pack_into(self._buf, off + FLAGS_OFFSET, flags | _OVERFLOW)
        self._head = head + 1
        self._hdr[HEAD] = self._head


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
