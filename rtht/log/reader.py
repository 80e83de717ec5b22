"""Read rtht MCAP logs into numpy arrays, fast, including logs whose writer died.

One linear pass over the file's records, in file order, with no per-message Python object:

- the top level is walked record by record (a few hundred chunks an hour); message indexes and
  the rest of the summary are skipped, except the Statistics record (to check the count);
- each chunk is decompressed once, and its records are walked; as soon as a ``/rtht/cycle``
  message follows another one, the records between them are taken as a pattern (at 1 kHz:
  ``cycle, model, sim`` or ``cycle, model``) and every later repetition of the pattern in the
  chunk is verified at once with numpy (opcode, length and channel of each record header).
  Checking every header of the run is exactly what the sequential walk would do, so the result
  is the same; the walk resumes at the first record that breaks the pattern (an event, a new
  channel);
- every run of fixed-size messages is then a strided numpy view of the decompressed chunk, and
  only the chosen fields are copied out, so memory stays proportional to the chosen channels.

The decoder comes from the file. Every Schema record (top level, in chunks, and in a verified
summary) is kept by id, and each Channel record of ``/rtht/cycle``, ``/rtht/model`` or
``/rtht/sim`` turns the schema it names into a :class:`~rtht.log.schema.MessageLayout` (its
fields in wire order, its packed numpy dtype), which is what that topic's runs are viewed with.
So a version-1 log (fixed 19-field Cycle, no Model) and a log with fields this version of rtht
never heard of read alike, each by the names its own schema gives; a schema that is not a flat
message of fixed-size primitives is a :class:`SchemaError`.

A complete file and a truncated one (no summary, no footer, maybe half a chunk at the end) go
through the same code: every chunk that is whole on disk is kept. mcap's seeking reader would buy
nothing here (replay wants every message) and cannot open a file without a footer.

Damage is never taken as data. Every chunk's ``uncompressed_crc`` (zlib.crc32 of its
decompressed records, set by the writer) is checked before any of its records is walked; a chunk
that fails it, or does not decompress, is skipped and reported by its time range
(:class:`Damage`), and the reading goes on with the next record. A damaged top-level record (a
length running past the end of the file, an unknown opcode, a record that does not parse) makes
the pass scan forward for the next chunk whose framing and CRC both validate, and resume there;
when there is none, the file ends there. When the footer's summary CRC validates, the summary
seeds the schemas and channels (so a damaged first chunk, which holds those records, loses only
its own messages) and its chunk index gives verified time ranges and catches chunks that were
never seen. A chunk with CRC 0 ("not set" in the MCAP spec) cannot be verified: it is read, all or
nothing, counted in ``LogData.unverified_chunks``, and the log is not complete.

Nothing else is trusted unchecked either (``LogData.checks``, docs/replay.md): the DataEnd CRC
is checked over the data section as it is read; the ``rtht.config`` metadata record checks
itself (its ``rtht.crc32`` entry) and one that fails (or, without one, whose DataEnd CRC fails)
is damage and not used; a summary without a CRC is not used; the Statistics counts size
nothing (the arrays grow from what was decoded); and decompression is bounded, before it
starts, by each chunk's declared size and the caps of :class:`ReadLimits`.
"""

from __future__ import annotations

import bisect
import io
import mmap
import os
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import InvalidMagic, McapError
from mcap.reader import make_reader
from mcap.records import Channel, Metadata, Schema

from rtht.errors import RthtError

from .schema import (
    CDR_HEADER,
    METADATA_CRC_KEY,
    METADATA_NAME,
    SCHEMA_ENCODING,
    TOPIC_CYCLE,
    TOPIC_EVENTS,
    TOPIC_MODEL,
    TOPIC_SIM,
    MessageLayout,
    cycle_layout,
    decode_event,
    decode_event_details,
    metadata_crc,
)

try:
    import zstandard
except ImportError:  # pragma: no cover - zstandard is a dependency
    zstandard = None  # type: ignore[assignment]

__all__ = [
    "Damage",
    "LogData",
    "ReadLimits",
    "SchemaError",
    "open_log",
    "read_cycles",
    "read_events",
    "read_metadata",
    "read_model",
    "read_sim",
]

MAGIC = b"\x89MCAP0\r\n"
OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06
OP_STATISTICS, OP_METADATA = 0x0B, 0x0C
OP_DATA_END = 0x0F  # the highest opcode of the MCAP spec; anything above it is damage here

#: The fixed-size topics, each read into one structured array by its own schema.
FIXED_TOPICS = (TOPIC_CYCLE, TOPIC_MODEL, TOPIC_SIM)

_OPLEN = struct.Struct("<BQ")  # record opcode and content length
_OPLEN_CH = struct.Struct("<QH")  # a message record's content length and channel id
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression len
_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_TIMES = struct.Struct("<QQ")  # a chunk's message start and end time
_FOOTER = struct.Struct("<QQI")  # summary start, summary offset start, summary crc
_COMPRESSIONS = (b"zstd", b"lz4", b"")
_U16 = struct.Struct("<H")
_MSG_HEAD = 9 + 2 + 4 + 8 + 8  # opcode, length, channel, sequence, log time, publish time
_CDR_LE = int(np.frombuffer(CDR_HEADER, "<u4")[0])
_PROBE = 8  # repetitions checked before trusting a pattern for the rest of the chunk

# What a cut-off or damaged tail raises while being parsed.
_DAMAGE: tuple[type[Exception], ...] = (
    McapError, struct.error, ValueError, UnicodeDecodeError, EOFError
)
if zstandard is not None:
    _DAMAGE = (*_DAMAGE, zstandard.ZstdError)


#: A chunk may declare at most this many bytes of records (rtht writes 1 MiB chunks, mcap's
#: writer 1 MiB by default); a bigger one is damage, and is not decompressed.
MAX_CHUNK_BYTES = 256 << 20
#: All chunks together may decompress to at most ``max(MIN_DECODED_BYTES, MAX_EXPANSION x the
#: file's size)``: rtht's records compress about 2:1 (sensor noise), a decompression bomb
#: 1000:1 and more.
MAX_EXPANSION = 64
MIN_DECODED_BYTES = 256 << 20


@dataclass(frozen=True)
class ReadLimits:
    """The reader's memory caps: nothing a file claims makes it allocate past them, and a
    chunk that would is damage (reported, skipped, the rest read)."""

    max_chunk_bytes: int = MAX_CHUNK_BYTES  #: one chunk's declared (and actual) records
    #: Every chunk's records together; None: ``max(MIN_DECODED_BYTES, MAX_EXPANSION * size)``.
    max_decoded_bytes: int | None = None

    def resolved(self, file_size: int) -> ReadLimits:
        if self.max_decoded_bytes is not None:
            return self
        return ReadLimits(self.max_chunk_bytes, max(MIN_DECODED_BYTES, MAX_EXPANSION * file_size))


@dataclass(frozen=True)
class Damage:
    """A stretch of the file that failed its check and was skipped: no message in it is read.

    ``start_ns``..``end_ns`` (log time, inclusive) bound the messages lost: a damaged chunk's own
    time range (from the verified chunk index when there is one, else from its header), or for
    damaged records between chunks the end of the last good chunk before and the start of the
    first good one after. None when not known (no good chunk on that side).
    """

    offset: int  #: byte offset of the first damaged record
    length: int  #: bytes skipped
    start_ns: int | None
    end_ns: int | None
    reason: str


@dataclass
class LogData:
    """Everything read from one log. ``cycles``, ``model`` and ``sim`` hold only the chosen
    fields, named and typed by the file's own schemas (``layouts``); a topic the file does not
    have is an empty array (see :func:`open_log`)."""

    cycles: np.ndarray
    sim: np.ndarray
    model: np.ndarray
    events: list[dict[str, Any]]
    metadata: dict[str, str]
    #: True when the file ends with a footer, nothing in it was damaged, and every message the
    #: summary counts was read.
    complete: bool
    #: Why the log is not complete (damage skipped, reading stopped before a footer), or None.
    error: str | None = None
    #: Messages per topic, as read.
    counts: dict[str, int] = field(default_factory=dict)
    #: Log time (ns) of the first ``/rtht/cycle`` message: places events on the model time axis.
    t0_ns: int | None = None
    #: The damaged stretches that were skipped, in file order (the rest was read).
    damaged: list[Damage] = field(default_factory=list)
    #: Chunks read without a CRC to check them against (CRC 0: the writer did not set one).
    unverified_chunks: int = 0
    #: Topic -> the layout its schema record gives, for each fixed-size topic the file has:
    #: the fields it holds (``layouts[TOPIC_MODEL].fields[1:]`` are the DOF names).
    layouts: dict[str, MessageLayout] = field(default_factory=dict)
    #: What was checked and how it came out (docs/replay.md, "What replay checks"):
    #: ``footer``; ``data_crc`` and ``summary_crc`` (``ok``, ``mismatch``, ``absent``, ...);
    #: ``chunks`` {verified, unchecked, damaged}; ``metadata`` (``ok``, ``unchecked``,
    #: ``absent``, ``damaged: why``); ``unchecked`` (what its writer left without a CRC:
    #: said, not damage); ``decoded_bytes`` (decompressed, all chunks).
    checks: dict[str, Any] = field(default_factory=dict)


class _Truncated(EOFError):
    pass


class _UnknownFields(ValueError):
    """Fields asked for that the file's schema does not have: the caller's mistake, raised as
    soon as the schema is known (never taken for damage)."""


_SEQ_ONLY = np.dtype([("_cdr", "V4"), ("seq", "<u8")])
_CORE_DTYPE = cycle_layout([]).dtype


def _absent(topic: str, fields: Sequence[str] | None) -> np.ndarray:
    """What a topic the file does not have (or whose channel was lost) reads as: no rows, with
    the fields asked for (all: those every version-2 file has, the core cycle fields or just
    ``seq``), typed as the contract types them and float64 otherwise, so that indexing a column
    of an empty read works as on a full one."""
    base = _CORE_DTYPE if topic == TOPIC_CYCLE else _SEQ_ONLY
    if fields is None:
        return np.empty(0, base)
    names = base.names or ()
    return np.empty(0, [(f, base[f] if f in names else "<f8") for f in dict.fromkeys(fields)])


class _Topic:
    """One fixed-size topic: its layout (from the file's schema record), the fields wanted from
    it and the per-chunk pieces read so far."""

    def __init__(self, layout: MessageLayout, fields: Sequence[str] | None, name: str) -> None:
        self.layout, self.name = layout, name
        self.dtype = dtype = layout.dtype
        if fields is None:
            self.out_dtype = dtype
            self.fields: tuple[str, ...] = dtype.names or ()
        else:
            unknown = [f for f in fields if f not in layout.fields]
            if unknown:
                raise _UnknownFields(
                    f"{name}: unknown fields {unknown}; this log's {layout.schema_name} has: "
                    + ", ".join(layout.fields)
                )
            self.fields = tuple(dict.fromkeys(fields))
            self.out_dtype = np.dtype([(f, dtype[f]) for f in self.fields])
        self.count = 0
        self.t0_ns: int | None = None
        self.data_len = dtype.itemsize
        # Whole records are copied as opaque bytes: numpy's structured assignment goes field
        # by field, about 7 times slower for the same bytes.
        self._record = np.dtype(f"V{dtype.itemsize}")
        # Grown from what was decoded, never from a count the file claims: resize() reallocs
        # in place (mremap for large arrays, no copy), and each record is copied once, into it.
        self.out = np.empty(0, self.out_dtype)

    def take(self, buf: bytes, start: int, stride: int, count: int) -> None:
        """Copy the chosen fields of ``count`` records at ``start + i*stride`` out of ``buf``."""
        if self.t0_ns is None:
            (self.t0_ns,) = _U64.unpack_from(buf, start - 16)  # the record's log_time
        view = np.ndarray((count,), self.dtype, buf, start, (stride,))
        if (view["_cdr"].view("<u4") != _CDR_LE).any():
            raise SchemaError(f"{self.name}: messages without the little-endian CDR header")
        need = self.count + count
        if need > len(self.out):
            self.out.resize(max(need, len(self.out) * 5 // 4, 4096), refcheck=False)
        target = self.out[self.count : need]
        if self.out_dtype is self.dtype:
            target.view(self._record)[...] = np.ndarray(
                (count,), self._record, buf, start, (stride,)
            )
        else:
            for f in self.fields:
                target[f] = view[f]
        self.count += count

    def mark(self) -> tuple[int, int | None]:
        return self.count, self.t0_ns

    def restore(self, mark: tuple[int, int | None]) -> None:
        """Forget everything taken since ``mark`` (a chunk that turned out damaged)."""
        self.count, self.t0_ns = mark

    def array(self) -> np.ndarray:
        """The records taken, trimmed to their count (the last call on this topic)."""
        self.out.resize(self.count, refcheck=False)
        return self.out


class SchemaError(RthtError, ValueError):
    """A message whose size or header does not match its schema, in a chunk whose CRC holds, or
    a schema that is not a flat fixed-size message: the file is not an rtht log this reader
    can decode (not damage, not a truncation)."""


_NOT_DAMAGE = (SchemaError, _UnknownFields)


class _BadChunk(Exception):
    """A chunk that fails its CRC or does not decompress; ``framed`` when its record framing
    is consistent, so the next top-level record is where its length says."""

    def __init__(self, reason: str, framed: bool = True) -> None:
        super().__init__(reason)
        self.framed = framed


class _Scan:
    """State of the one pass over a file."""

    def __init__(self, wanted: dict[str, Sequence[str] | None], limits: ReadLimits) -> None:
        self.wanted = wanted  # fixed-size topic -> fields to keep (None: all)
        self.max_chunk = limits.max_chunk_bytes
        self.budget = limits.max_decoded_bytes or 0  # decompressed bytes still allowed
        self.decoded = 0  # decompressed bytes of the chunks read
        # decompression attempted, good or bad (a chunk failing its CRC after a full
        # decompress costs the CPU as much): at most twice the memory cap
        self.attempt_budget = 2 * self.budget
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, str] = {}  # channel id -> topic
        self.topics: dict[int, _Topic] = {}  # channel id -> its fixed-size topic's decoder
        self.by_topic: dict[str, _Topic] = {}
        self.metadata: dict[str, str] = {}
        self.events: list[dict[str, Any]] = []
        self.n_messages = 0
        self.n_events = 0
        self.unverified = 0
        self.verified = 0
        self._zstd = zstandard.ZstdDecompressor() if zstandard is not None else None

    # -- records -----------------------------------------------------------------------------

    def schema(self, content: bytes) -> None:
        sc = Schema.read(ReadDataStream(io.BytesIO(content)))
        self.schemas[sc.id] = sc

    def channel(self, content: bytes) -> None:
        ch = Channel.read(ReadDataStream(io.BytesIO(content)))
        self.add_channel(ch.id, ch.topic, ch.schema_id)

    def add_channel(self, channel_id: int, topic: str, schema_id: int) -> None:
        self.channels[channel_id] = topic
        if topic in FIXED_TOPICS:
            self.topics[channel_id] = self._decoder(topic, schema_id)

    def _decoder(self, topic: str, schema_id: int) -> _Topic:
        """The topic's decoder, built from the schema record its channel names (the first time;
        a repeated channel record, as in the summary, must name the same layout)."""
        sc = self.schemas.get(schema_id)
        if sc is None:
            raise SchemaError(
                f"{topic}: its channel names schema {schema_id}, and no such schema record "
                "precedes it; cannot decode it"
            )
        if sc.encoding != SCHEMA_ENCODING:
            raise SchemaError(
                f"{topic}: schema {sc.name!r} is encoded as {sc.encoding!r}, not "
                f"{SCHEMA_ENCODING}; not an rtht log"
            )
        try:
            layout = MessageLayout.from_schema(sc.name, sc.data.decode())
        except ValueError as exc:  # UnicodeDecodeError too
            raise SchemaError(
                f"{topic}: schema {sc.name!r} is not a flat message of fixed-size primitives "
                f"laid out without CDR padding, which is all rtht logs hold ({exc})"
            ) from None
        have = self.by_topic.get(topic)
        if have is None:
            have = self.by_topic[topic] = _Topic(layout, self.wanted.get(topic), topic)
        elif have.layout.dtype != layout.dtype:
            raise SchemaError(
                f"{topic}: two channels with different layouts, {list(have.layout.fields)} "
                f"and {list(layout.fields)}"
            )
        return have

    def message(self, buf: bytes, p: int, end: int) -> None:
        """One message record at ``buf[p:end]`` outside a run."""
        self.n_messages += 1
        (ch,) = _U16.unpack_from(buf, p + 9)
        t = self.topics.get(ch)
        if t is not None:
            if end - p - _MSG_HEAD != t.data_len:
                raise SchemaError(
                    f"{t.name}: a message of {end - p - _MSG_HEAD} bytes where its schema "
                    f"{t.layout.schema_name} says {t.data_len}; schema mismatch"
                )
            t.take(buf, p + _MSG_HEAD, 1, 1)
        elif self.channels.get(ch) == TOPIC_EVENTS:
            self.event(buf, p, end)

    def event(self, buf: bytes, p: int, end: int) -> None:
        (log_time,) = _U64.unpack_from(buf, p + 15)
        _, level, name, message = decode_event(bytes(buf[p + _MSG_HEAD : end]))
        text, details = decode_event_details(message)
        self.events.append(
            {"t_ns": log_time, "level": level, "name": name, "text": text, "details": details}
        )
        self.n_events += 1

    def decompress(self, content: bytes) -> bytes:
        """The records of one chunk, decompressed and checked against the chunk's CRC.

        Raises :class:`_BadChunk` for anything wrong with them: nothing of a chunk is walked
        before its CRC holds. What it decompresses is bounded by the chunk's declared size,
        itself bounded by the caps (:class:`ReadLimits`), before any byte is decompressed."""
        try:
            _, _, size, crc, clen = _CHUNK_HEAD.unpack_from(content, 0)
            p = _CHUNK_HEAD.size
            compression = bytes(content[p : p + clen])
            p += clen
            (rlen,) = _U64.unpack_from(content, p)
        except struct.error:
            raise _BadChunk("chunk header cut short", framed=False) from None
        data = content[p + 8 : p + 8 + rlen]
        if p + 8 + rlen != len(content) or compression not in _COMPRESSIONS:
            raise _BadChunk("chunk header does not match its record length", framed=False)
        if size > self.max_chunk:
            raise _BadChunk(
                f"chunk declares {size} bytes of records, over the cap of {self.max_chunk} "
                "a chunk (max_chunk_bytes): not decompressed"
            )
        if size > self.budget:
            raise _BadChunk(
                f"chunk declares {size} bytes of records, past the memory cap: "
                f"{self.decoded} bytes decoded already, at most {self.decoded + self.budget} "
                "(max_decoded_bytes): not decompressed"
            )
        if compression != b"" and size > self.attempt_budget:
            raise _BadChunk(
                f"chunk declares {size} bytes of records, past what the reader decompresses "
                f"for a file (twice max_decoded_bytes, damaged chunks included): not decompressed"
            )
        if compression != b"":
            self.attempt_budget -= size
        try:
            if compression == b"zstd":
                if self._zstd is None:  # pragma: no cover
                    raise McapError("zstd chunk but zstandard is not installed")
                # A frame that states its own size is decompressed into that size, whatever
                # max_output_size says: it must state the chunk's, or none.
                frame = zstandard.frame_content_size(data)
                if frame not in (size, -1):
                    raise _BadChunk(f"chunk's zstd frame says {frame} bytes, its header {size}")
                buf = self._zstd.decompress(data, max_output_size=size)
            elif compression == b"lz4":
                buf = _lz4_bounded(data, size)
            else:
                buf = data
        except (McapError, _BadChunk):
            raise
        except Exception as exc:  # noqa: BLE001 - each codec has its own errors for bad input
            raise _BadChunk(f"chunk does not decompress ({type(exc).__name__}: {exc})") from None
        if len(buf) != size:
            more = " or more" if len(buf) > size else ""
            raise _BadChunk(f"chunk decompressed to {len(buf)} bytes{more}, its header says {size}")
        if crc == 0:
            self.unverified += 1
        elif zlib.crc32(buf) != crc:
            raise _BadChunk("chunk CRC mismatch")
        else:
            self.verified += 1
        return buf

    def chunk(self, content: bytes) -> None:
        """One chunk, all or nothing: a chunk whose records do not parse leaves no trace."""
        unverified, verified = self.unverified, self.verified
        buf = self.decompress(content)
        self.budget -= len(buf)
        self.decoded += len(buf)
        maps = (dict(self.schemas), dict(self.channels), dict(self.topics), dict(self.by_topic))
        marks = [(t, t.mark()) for t in self.by_topic.values()]
        counts = (len(self.events), self.n_messages, self.n_events)
        try:
            self.records(buf)
        except _NOT_DAMAGE:
            raise
        except _DAMAGE as exc:  # CRC 0, or a writer that wrote what it checksummed wrongly
            self.schemas, self.channels, self.topics, self.by_topic = maps
            for t, m in marks:
                t.restore(m)
            n_ev, self.n_messages, self.n_events = counts
            del self.events[n_ev:]
            self.unverified, self.verified = unverified, verified
            raise _BadChunk(f"chunk records do not parse ({type(exc).__name__}: {exc})") from None

    def records(self, buf: bytes) -> None:
        """Walk the records of one decompressed chunk; strided runs go through numpy at once."""
        n = len(buf)
        p = 0
        since: list[int] = []  # record offsets since the last cycle message
        last_cycle = -1
        cycle_ch = -1
        while p < n:
            op, ln = _OPLEN.unpack_from(buf, p)
            end = p + 9 + ln
            if end > n:
                raise McapError("record runs past the end of its chunk")
            if op == OP_MESSAGE:
                (ch,) = _U16.unpack_from(buf, p + 9)
                if ch == cycle_ch or self.channels.get(ch) == TOPIC_CYCLE:
                    cycle_ch = ch
                    if last_cycle >= 0:
                        reps = self._run(buf, since, p)
                        if reps:
                            p += reps * (p - since[0])
                            since = []
                            last_cycle = -1
                            continue
                    since = [p]
                    last_cycle = p
                elif last_cycle >= 0:
                    since.append(p)
                self.message(buf, p, end)
            else:
                if last_cycle >= 0:
                    since.append(p)
                if op == OP_CHANNEL:
                    self.channel(bytes(buf[p + 9 : end]))
                elif op == OP_SCHEMA:
                    self.schema(bytes(buf[p + 9 : end]))
            p = end

    def _run(self, buf: bytes, pattern: list[int], cur: int) -> int:
        """Repetitions of the record pattern ``pattern`` (which ends where ``cur`` begins)
        found from ``cur`` on; all their messages are taken. 0 when the pattern breaks at once."""
        if any(buf[q] != OP_MESSAGE for q in pattern):
            return 0  # only runs of messages: a new channel or schema is walked one by one
        stride = cur - pattern[0]
        m_max = (len(buf) - cur) // stride
        if m_max == 0:
            return 0
        # Each record's header as the pattern has it: opcode, length, channel (its 11 bytes).
        heads = [(q - pattern[0], buf[q], *_OPLEN_CH.unpack_from(buf, q + 1)) for q in pattern]

        def good(lo: int, hi: int) -> int:
            """Repetitions lo..hi-1 whose every header matches: how many before the first
            that does not. One typed strided view per header field, no 2-D reduction."""
            count = hi - lo
            ok = np.ones(count, bool)
            for r, op, ln, ch in heads:
                q = cur + lo * stride + r
                ok &= np.ndarray((count,), np.uint8, buf, q, (stride,)) == op
                ok &= np.ndarray((count,), "<u8", buf, q + 1, (stride,)) == ln
                ok &= np.ndarray((count,), "<u2", buf, q + 9, (stride,)) == ch
            return count if ok.all() else int(np.argmin(ok))

        reps = good(0, min(_PROBE, m_max))
        if reps == min(_PROBE, m_max) and m_max > _PROBE:
            reps = _PROBE + good(_PROBE, m_max)
        if reps == 0:
            return 0
        for r, *_ in heads:
            q = cur + r
            self.n_messages += reps
            (ch,) = _U16.unpack_from(buf, q + 9)
            topic = self.topics.get(ch)
            if topic is not None:
                (ln,) = _U64.unpack_from(buf, q + 1)
                if ln + 9 - _MSG_HEAD != topic.data_len:
                    raise SchemaError(
                        f"{topic.name}: messages of {ln + 9 - _MSG_HEAD} bytes where its schema "
                        f"{topic.layout.schema_name} says {topic.data_len}; schema mismatch"
                    )
                topic.take(buf, q + _MSG_HEAD, stride, reps)
            elif self.channels.get(ch) == TOPIC_EVENTS:
                for i in range(reps):
                    qi = q + i * stride
                    self.event(buf, qi, qi + 9 + int(_U64.unpack_from(buf, qi + 1)[0]))
        return reps


def _summary(f: Any, size: int) -> tuple[Any, str]:
    """The file's summary when its footer is in place and the footer's summary CRC holds, and
    the summary CRC's state: ``ok``, ``mismatch``, ``absent`` (CRC 0: not used, nothing in it
    is trusted unchecked), ``no summary`` (the footer says none was written) or ``no footer``."""
    tail = 9 + _FOOTER.size + 8
    if size < 8 + tail:
        return None, "no footer"
    f.seek(size - tail)
    t = f.read(tail)
    if t[-8:] != MAGIC or t[0] != OP_FOOTER or _U64.unpack_from(t, 1)[0] != _FOOTER.size:
        return None, "no footer"
    start, _, crc = _FOOTER.unpack_from(t, 9)
    if start == 0:
        return None, "no summary"
    if not 8 <= start <= size - tail:
        return None, "mismatch"  # a damaged offset
    if crc == 0:
        return None, "absent"
    f.seek(start)
    if zlib.crc32(t[:25], zlib.crc32(f.read(size - tail - start))) != crc:
        return None, "mismatch"
    try:
        f.seek(0)
        summary = make_reader(f).get_summary()
    except Exception:  # noqa: BLE001 - the scan itself will say what is wrong
        return None, "mismatch"
    return summary, "ok"


#: Records the pass reads whole (the others only go through the data section's CRC).
_READ = frozenset(
    (OP_CHUNK, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_METADATA, OP_STATISTICS, OP_DATA_END)
)
_CHUNK_SLACK = 1 << 16  # a chunk's header around its records: the compression name, times
_CRC_BLOCK = 1 << 20


def _crc_through(f: Any, n: int, crc: int) -> int:
    """``crc`` carried over the next ``n`` bytes of ``f``, read a block at a time."""
    while n > 0:
        block = f.read(min(n, _CRC_BLOCK))
        if not block:
            raise _Truncated("record cut off")
        crc = zlib.crc32(block, crc)
        n -= len(block)
    return crc


def _lz4_bounded(data: bytes, size: int) -> bytes:
    """An lz4 frame decompressed to at most ``size + 1`` bytes (one more says it is bigger)."""
    import lz4.frame

    d = lz4.frame.LZ4FrameDecompressor()
    out = d.decompress(data, max_length=size + 1)
    if len(out) <= size and not d.eof and not d.needs_input:
        out += d.decompress(b"", max_length=size + 1 - len(out))
    return out


class _Stream(McapError):
    """A top-level record that cannot be what it claims: the record stream is damaged here."""


def _chunk_at(scan: _Scan, mm: mmap.mmap, p: int, size: int) -> bool:
    """Whether a chunk record whose framing and CRC both validate starts at ``mm[p]``."""
    if p + 9 + _CHUNK_HEAD.size > size:
        return False
    (ln,) = _U64.unpack_from(mm, p + 1)
    if not _CHUNK_HEAD.size + 8 <= ln <= size - p - 9:
        return False
    (crc,) = _U32.unpack_from(mm, p + 9 + 24)
    (clen,) = _U32.unpack_from(mm, p + 9 + 28)
    q = p + 9 + _CHUNK_HEAD.size + clen
    if crc == 0 or clen > 4 or mm[q - clen : q] not in _COMPRESSIONS:
        return False  # a chunk without a CRC cannot prove it is not garbage: never resync on it
    (rlen,) = _U64.unpack_from(mm, q)
    if _CHUNK_HEAD.size + clen + 8 + rlen != ln:
        return False
    counts = scan.verified, scan.unverified
    try:
        scan.decompress(mm[p + 9 : p + 9 + ln])
    except (_BadChunk, McapError):
        return False
    finally:
        scan.verified, scan.unverified = counts  # counted when the pass reads it
    return True


def _next_chunk(scan: _Scan, mm: mmap.mmap, p: int, size: int) -> int | None:
    """Offset of the first chunk at or after ``p`` whose framing and CRC validate."""
    while (p := mm.find(b"\x06", p)) >= 0:
        if _chunk_at(scan, mm, p, size):
            return p
        p += 1
    return None


@dataclass
class _Meta:
    """The ``rtht.config`` metadata record as found: where, its entries, its own CRC check."""

    offset: int
    length: int
    entries: dict[str, str]
    #: Why its own check fails, "" when it holds, None without a CRC of its own (a record
    #: written before rtht wrote one: then the DataEnd CRC alone covers it).
    broken: str | None

    def state(self, data_crc: str) -> str:
        """``ok``, ``unchecked`` (no CRC reached it: a truncated log of an older writer) or
        ``damaged: why`` (then it is not used)."""
        if self.broken is None:
            if data_crc == "mismatch":
                return "damaged: has no CRC of its own and the data section fails its DataEnd CRC"
            return "ok" if data_crc == "ok" else "unchecked"
        return f"damaged: {self.broken}" if self.broken else "ok"


def _metadata(at: int, ln: int, content: bytes) -> _Meta | None:
    """The ``rtht.config`` record in ``content`` (None: another metadata record); a record
    that does not parse is one whose check fails."""
    try:
        md = Metadata.read(ReadDataStream(io.BytesIO(content)))
    except _DAMAGE as exc:
        return _Meta(at, 9 + ln, {}, f"a metadata record does not parse ({exc})")
    if md.name != METADATA_NAME:
        return None
    entries = dict(md.metadata)
    stored = entries.pop(METADATA_CRC_KEY, None)
    broken = None if stored is None else "" if stored == metadata_crc(entries) else "fails its CRC"
    return _Meta(at, 9 + ln, entries, broken)


def _scan(
    path: str | Path,
    *,
    messages: bool = True,
    fields: dict[str, Sequence[str] | None] | None = None,
    limits: ReadLimits | None = None,
) -> LogData:
    """The one pass: metadata, and (if ``messages``) the four topics; ``fields`` maps a
    fixed-size topic to the fields to keep (missing or None: all)."""
    wanted = {topic: (fields or {}).get(topic) for topic in FIXED_TOPICS}
    expected_messages: int | None = None
    end_error: str | None = None
    footer = False
    good: list[tuple[int, int, int]] = []  # chunks read: offset, start and end log time
    bad: list[tuple[int, int, int, int, str]] = []  # skipped chunks: offset, length, times, why
    gaps: list[tuple[int, int, str]] = []  # damaged record stream: offset, resumed at, why
    meta: _Meta | None = None
    data_crc = "not reached"  # the DataEnd record's CRC of the data section
    with open(path, "rb") as f:
        magic = f.read(8)
        if magic != MAGIC:
            raise InvalidMagic(magic)
        size = os.fstat(f.fileno()).st_size
        scan = _Scan(wanted, (limits or ReadLimits()).resolved(size))
        summary, summary_crc = _summary(f, size) if messages else (None, "not read")
        index = {ci.chunk_start_offset: ci for ci in summary.chunk_indexes} if summary else {}
        if summary is not None:
            # The schema and channel records live in the first chunk: a verified summary keeps
            # the rest of the file readable when that chunk is damaged.
            scan.schemas.update(summary.schemas)
            for cid, ch in summary.channels.items():
                scan.add_channel(cid, ch.topic, ch.schema_id)
        f.seek(8)
        mm: mmap.mmap | None = None
        data_end = False  # past DataEnd: the summary's copies of schemas and channels follow
        crc = zlib.crc32(MAGIC)  # of the data section up to ``at`` (when ``messages``)
        while True:
            at = f.tell()
            try:
                head = f.read(9)
                if not head:
                    raise _Truncated("no footer")
                if len(head) < 9:
                    raise _Truncated("record header cut off")
                op, ln = _OPLEN.unpack(head)
                if ln > size - f.tell():  # a cut-off record, or a damaged length field
                    raise _Truncated(f"record of {ln} bytes runs past the end of the file")
                if op == 0 or op > OP_DATA_END:
                    raise _Stream(f"unknown opcode 0x{op:02x}")
                if op == OP_FOOTER:
                    f.seek(ln, 1)
                    if f.read(8) != MAGIC or f.tell() != size:
                        raise _Truncated("bad magic after the footer")
                    footer = True
                    break
                if (data_end or not messages) and op not in (OP_METADATA, OP_STATISTICS):
                    f.seek(ln, 1)  # the summary's other records (and, for metadata only, all)
                    continue
                if op not in _READ or (op == OP_CHUNK and ln > scan.max_chunk + _CHUNK_SLACK):
                    # Not parsed (message indexes, attachments) or a chunk over the cap: only
                    # its CRC is needed, computed in blocks, never held whole.
                    crc = _crc_through(f, ln, zlib.crc32(head, crc))
                    if op == OP_CHUNK:
                        f.seek(at + 9)
                        t0, t1 = _TIMES.unpack(f.read(_TIMES.size))
                        f.seek(at + 9 + ln)
                        cap = scan.max_chunk
                        why = f"chunk record of {ln} bytes, over the cap of {cap} a chunk"
                        bad.append((at, 9 + ln, t0, t1, why))
                    continue
                content = f.read(ln)
                if len(content) < ln:
                    raise _Truncated("record cut off")
                if op == OP_CHUNK:
                    if messages:
                        try:
                            scan.chunk(content)
                        except _BadChunk as exc:
                            if not exc.framed:
                                raise _Stream(str(exc)) from None
                            t0, t1 = _TIMES.unpack_from(content)
                            bad.append((at, 9 + ln, t0, t1, str(exc)))
                        else:
                            t0, t1 = _TIMES.unpack_from(content)
                            good.append((at, t0, t1))
                elif op == OP_CHANNEL:
                    scan.channel(content)
                elif op == OP_SCHEMA:
                    scan.schema(content)
                elif op == OP_MESSAGE:  # a message outside chunks (an unchunked file)
                    buf = head + content
                    scan.message(buf, 0, len(buf))
                elif op == OP_METADATA:
                    if not data_end:  # the data section's, not a copy
                        meta = _metadata(at, ln, content) or meta
                elif op == OP_DATA_END:
                    (stored,) = _U32.unpack_from(content, 0)
                    data_crc = "absent" if not stored else "ok" if stored == crc else "mismatch"
                    data_end = True
                    continue
                elif op == OP_STATISTICS:
                    (expected_messages,) = _U64.unpack_from(content, 0)
                if messages:
                    crc = zlib.crc32(content, zlib.crc32(head, crc))
            except _NOT_DAMAGE:
                raise
            except _DAMAGE as exc:
                why = f"{type(exc).__name__}: {exc}"
                if mm is None:
                    mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
                nxt = _next_chunk(scan, mm, at + 1, size) if messages else None
                if nxt is None:  # a cut-off file, or damage with no good chunk after it
                    end_error = f"log ends early at byte {at} ({why})"
                    if summary_crc not in ("no footer", "not read"):  # a footer: not cut off
                        end_error = f"damaged record at byte {at} ({why}); no good chunk after it"
                    break
                gaps.append((at, nxt, why))
                crc = zlib.crc32(memoryview(mm)[at:nxt], crc)
                f.seek(nxt)
        if mm is not None:
            mm.close()
    damaged = _damage(good, bad, gaps, index, end_error is not None)
    errors = []
    metadata: dict[str, str] = {}
    meta_state = "absent" if meta is None else meta.state(data_crc)
    if meta is not None and meta_state.startswith("damaged"):
        why = f"metadata {METADATA_NAME} {meta_state[9:]}: not used"
        damaged = sorted([*damaged, Damage(meta.offset, meta.length, None, None, why)],
                         key=lambda d: d.offset)  # fmt: skip
    elif meta is not None:
        metadata = meta.entries
    if damaged:
        errors.append(
            f"{len(damaged)} damaged region(s) skipped, the rest read: "
            + "; ".join(f"byte {d.offset}: {d.reason}" for d in damaged)
        )
    if end_error is not None:
        errors.append(end_error)
    if messages:
        if data_crc == "mismatch":
            errors.append("the data section fails its DataEnd CRC")
        if summary_crc == "mismatch":
            errors.append("the summary fails its CRC: message counts not checked")
        if scan.unverified:
            errors.append(f"{scan.unverified} chunk(s) without a CRC (0), read unchecked")
    if not errors and not footer:  # pragma: no cover - the loop only ends these two ways
        errors.append("no footer")
    counted = summary_crc in ("ok", "no summary")
    if not errors and messages and counted and expected_messages not in (None, scan.n_messages):
        errors.append(f"summary counts {expected_messages} messages, read {scan.n_messages}")
    error = "; ".join(errors) or None
    topics = scan.by_topic
    arrays = {
        name: topics[name].array() if name in topics else _absent(name, wanted[name])
        for name in FIXED_TOPICS
    }
    counts = {name: topics[name].count if name in topics else 0 for name in FIXED_TOPICS}
    # What its writer left without a CRC (mcap's own writer sets no DataEnd CRC by default):
    # said, not damage. A chunk without one is another matter (above): its records are used.
    unchecked = [
        what
        for what, absent in (
            ("data section (DataEnd CRC 0)", data_crc == "absent"),
            ("summary (CRC 0, not used)", summary_crc == "absent"),
            ("metadata", meta_state == "unchecked" and messages),
        )
        if absent
    ]
    checks = {
        "footer": footer,
        "data_crc": data_crc if messages else "not read",
        "summary_crc": summary_crc,
        "chunks": {"verified": scan.verified, "unchecked": scan.unverified, "damaged": len(bad)},
        "metadata": meta_state,
        "unchecked": unchecked,
        "decoded_bytes": scan.decoded,
    }
    return LogData(
        cycles=arrays[TOPIC_CYCLE],
        sim=arrays[TOPIC_SIM],
        model=arrays[TOPIC_MODEL],
        events=scan.events,
        metadata=metadata,
        complete=error is None,
        error=error,
        counts={**counts, TOPIC_EVENTS: scan.n_events},
        t0_ns=topics[TOPIC_CYCLE].t0_ns if TOPIC_CYCLE in topics else None,
        damaged=damaged,
        unverified_chunks=scan.unverified,
        layouts={name: topics[name].layout for name in FIXED_TOPICS if name in topics},
        checks=checks,
    )


def _damage(
    good: list[tuple[int, int, int]],
    bad: list[tuple[int, int, int, int, str]],
    gaps: list[tuple[int, int, str]],
    index: dict[int, Any],
    stopped: bool,
) -> list[Damage]:
    """The damaged stretches with the log-time range of what they lost (see :class:`Damage`).

    Times come from the chunk index when the summary is verified; a damaged chunk's own header
    times (not covered by its CRC) are used only when they lie between its good neighbours."""
    offsets = [g[0] for g in good]

    def around(lo: int, hi: int) -> tuple[int | None, int | None]:
        i = bisect.bisect_left(offsets, lo)
        j = bisect.bisect_left(offsets, hi)
        return (good[i - 1][2] if i else None), (good[j][1] if j < len(good) else None)

    out = []
    for off, length, t0, t1, why in bad:
        if off in index:
            t0, t1 = index[off].message_start_time, index[off].message_end_time
        else:
            lo, hi = around(off, off + length)
            if not (t0 <= t1 and (lo is None or lo <= t0) and (hi is None or t1 <= hi)):
                t0, t1 = lo, hi  # type: ignore[assignment]
        out.append(Damage(off, length, t0, t1, why))
    for off, nxt, why in gaps:
        text = f"damaged records ({why}); resumed at the next good chunk, byte {nxt}"
        if index:
            lost = [ci for o, ci in index.items() if off <= o < nxt]
            if lost:
                t0 = min(ci.message_start_time for ci in lost)
                t1 = max(ci.message_end_time for ci in lost)
                out.append(Damage(off, nxt - off, t0, t1, f"{text}; {len(lost)} chunk(s) lost"))
            else:
                out.append(Damage(off, nxt - off, None, None, f"{text}; no chunk lost"))
        else:
            out.append(Damage(off, nxt - off, *around(off, nxt), text))
    seen = {g[0] for g in good} | {b[0] for b in bad}
    for off, ci in index.items():
        if off not in seen and not any(g <= off < n for g, n, _ in gaps):
            why = "chunk not read where the chunk index says it is (damaged record header)"
            if stopped:
                why = "chunk not read: it lies after the damaged record where reading stopped"
            out.append(
                Damage(off, ci.chunk_length, ci.message_start_time, ci.message_end_time, why)
            )
    return sorted(out, key=lambda d: d.offset)


def open_log(
    path: str | Path,
    cycle_fields: Sequence[str] | None = None,
    sim_fields: Sequence[str] | None = None,
    model_fields: Sequence[str] | None = None,
    limits: ReadLimits | None = None,
) -> LogData:
    """Read a log; ``complete`` says whether its writer finished it and every check held
    (``LogData.checks``); ``limits`` caps what decompression may allocate.

    Each topic is decoded by the file's own schema (``LogData.layouts``). ``cycle_fields`` /
    ``sim_fields`` / ``model_fields`` choose the fields to keep (default: every field, with the
    CDR header ``_cdr``, so a record re-packs to the logged bytes); an empty list reads none of
    that topic's data (its messages are still counted). A field the file's schema does not have
    is a ValueError naming the fields it has. A topic the file does not have reads as an empty
    array of the fields asked for (all: the core cycle fields, or ``seq``).
    """
    fields = {TOPIC_CYCLE: cycle_fields, TOPIC_SIM: sim_fields, TOPIC_MODEL: model_fields}
    return _scan(path, fields=fields, limits=limits)


def read_metadata(path: str | Path) -> dict[str, str]:
    """The ``rtht.config`` metadata record (without decompressing any chunk); empty when
    the record fails its own CRC."""
    return _scan(path, messages=False).metadata


def read_cycles(path: str | Path) -> np.ndarray:
    """All ``/rtht/cycle`` messages, every field of the file's Cycle schema, in file order."""
    return _scan(path).cycles


def read_model(path: str | Path) -> np.ndarray:
    """All ``/rtht/model`` messages: ``seq`` and one float64 per DOF, by DOF name (empty for a
    version-1 log, which has no such topic)."""
    return _scan(path).model


def read_sim(path: str | Path) -> np.ndarray:
    """All ``/rtht/sim`` messages, by the file's SimTruth schema (empty without a sim channel)."""
    return _scan(path).sim


def read_events(path: str | Path) -> list[dict[str, Any]]:
    """All ``/rtht/events`` as dicts: ``t_ns``, ``level``, ``name``, ``text``, ``details``."""
    return _scan(path).events
