"""A chunked MCAP writer for the per-cycle hot path, written from the spec (https://mcap.dev/spec).

Why rtht has its own: ``mcap.writer.Writer.add_message`` (mcap 1.6, pure Python) costs about
5 µs per message on the development machine (200 k messages measured at 5.0 µs each): per
message it builds a ``Message`` dataclass, writes its fields one ``write2``/``write4``/``write8``
call at a time into a ``BytesIO``, seeks back to patch the record length, and updates min/max
statistics. rtht logs three messages per control cycle (``/rtht/cycle``, ``/rtht/model``,
``/rtht/sim``), so that was ~15 µs of a cycle and ``rtht sim`` fell below its 50 000 cycles/s.

:class:`ChunkedWriter` has exactly the part of that API :class:`~rtht.log.writer.LogWriter` uses,
with the same semantics (ids, chunking, ``flush`` closing the chunk, the summary), and does the
per-message work in one precompiled ``struct`` pack of the record header, two ``bytearray``
appends and two ``array('Q')`` appends for the message index; everything derived (per-channel
counts, chunk and file time ranges) is computed once per chunk from those index arrays. See
``bench/mcap_writer.py`` for the numbers.

The file it writes (a reader needs nothing rtht-specific)::

    magic, Header,
    Metadata* (top level, where add_metadata was called),
    { Chunk (Schema* Channel* Message*), MessageIndex per channel in it }*,
    DataEnd (CRC of everything before it),
    Schema*, Channel*, Statistics, ChunkIndex*, MetadataIndex*   (the summary)
    SummaryOffset per group, Footer (summary CRC), magic

Schemas and channels go into the chunk being filled, as mcap's own writer puts them, so the first
chunk holding a message on a channel (or an earlier one) holds its Channel record, and a
non-seeking reader meets it before the message. A chunk with no message is never written (its
schema and channel records stay for the next one; the summary always has them all).
"""

from __future__ import annotations

import struct
import sys
import zlib
from array import array
from collections.abc import Callable, Mapping
from typing import IO, Any, ClassVar

import numpy as np
from mcap.exceptions import UnsupportedCompressionError
from mcap.writer import CompressionType

try:
    import zstandard
except ImportError:  # pragma: no cover - zstandard is a dependency of rtht
    zstandard = None  # type: ignore[assignment]

try:
    import lz4.frame as lz4_frame
except ImportError:  # pragma: no cover - lz4 comes with mcap
    lz4_frame = None

__all__ = ["MAGIC", "ChunkedWriter", "CompressionType"]

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS = 0x06, 0x07, 0x08, 0x0B
OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0C, 0x0D, 0x0E, 0x0F

#: Message record header: opcode, content length, channel, sequence, log time, publish time.
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS = _MESSAGE_HEAD.size - 9  # content bytes before the data: 22
_pack_message_head = _MESSAGE_HEAD.pack

_RECORD_HEAD = struct.Struct("<BQ")  # opcode, content length
_CHUNK_HEAD = struct.Struct("<BQQQQI")  # ..., start, end, uncompressed size, uncompressed crc
_INDEX_HEAD = struct.Struct("<BQHI")  # ..., channel id, byte length of the entries
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_ID_U64 = struct.Struct("<HQ")  # one Map<uint16, uint64> entry
_STATISTICS = struct.Struct("<QHIIIIQQ")
_FOOTER_HEAD = struct.Struct("<BQQQ")  # opcode, length, summary start, summary offset start

# array('Q') is native-endian; MCAP is little-endian.
_NATIVE_LE = sys.byteorder == "little"

_COMPRESSION_NAMES = {
    CompressionType.NONE: "",
    CompressionType.LZ4: "lz4",
    CompressionType.ZSTD: "zstd",
}


def _str(value: str) -> bytes:
    """An MCAP String: uint32 byte length, UTF-8."""
    raw = value.encode()
    return _U32.pack(len(raw)) + raw


def _str_map(mapping: Mapping[str, str]) -> bytes:
    """An MCAP Map<string, string>: uint32 byte length, then key, value, key, value..."""
    body = b"".join(_str(k) + _str(v) for k, v in mapping.items())
    return _U32.pack(len(body)) + body


def _id_map(mapping: Mapping[int, int]) -> bytes:
    """An MCAP Map<uint16, uint64>."""
    body = b"".join(_ID_U64.pack(k, v) for k, v in mapping.items())
    return _U32.pack(len(body)) + body


def _record(opcode: int, body: bytes) -> bytes:
    return _RECORD_HEAD.pack(opcode, len(body)) + body


def _le_bytes(entries: array[int]) -> bytes:
    if _NATIVE_LE:
        return entries.tobytes()
    swapped = array(entries.typecode, entries)  # pragma: no cover - big-endian hosts
    swapped.byteswap()  # pragma: no cover
    return swapped.tobytes()  # pragma: no cover


def _time_range(indexes: list[array[int]]) -> tuple[int, int]:
    """Earliest and latest log time in message index entries. numpy, because ``min``/``max``
    over the times of a 1 MiB chunk took 0.8 ms in Python (0.13 µs a message), 0.03 ms here.
    Copies, not views of the arrays: a view lives as long as anything holds this frame (a
    sampling profiler's thread does, as a Dask worker's), and clearing an array with a live
    view is a BufferError ("cannot resize an array that is exporting buffers")."""
    times = [np.array(entries, dtype=np.uint64)[0::2] for entries in indexes]
    return min(int(t.min()) for t in times), max(int(t.max()) for t in times)


class ChunkedWriter:
    """Writes one MCAP file to ``stream``: chunked, compressed, indexed, with a summary.

    The subset of :class:`mcap.writer.Writer` that rtht uses, with its semantics: ids count from
    1 in registration order; a chunk is closed once its records pass ``chunk_size`` bytes
    (uncompressed); :meth:`flush` closes the chunk in progress and flushes the stream, so the
    file then ends on a whole chunk and its message indexes; :meth:`finish` writes the rest and
    does not close ``stream``. Offsets in the file count from the first byte :meth:`start`
    writes, so ``stream`` must be at the start of the file then. After an error from
    ``stream`` the file is not consistent: cut it back to a flushed length (see
    :meth:`rtht.log.writer.LogWriter.abandon`).
    """

    #: zstd level of the chunks: 3 is zstandard's default, the one mcap's Writer uses. Level 1
    #: compresses noise-like float data 2-3x faster to the same size, but leaves compressible
    #: data (quantized signals) ~40 % larger; see ``bench/mcap_writer.py``.
    ZSTD_LEVEL: ClassVar[int] = 3

    def __init__(
        self,
        stream: IO[bytes],
        chunk_size: int = 1 << 20,
        compression: CompressionType = CompressionType.ZSTD,
    ) -> None:
        try:
            self._compression = _COMPRESSION_NAMES[compression]
        except KeyError:
            raise ValueError(f"unknown compression {compression!r}") from None
        self._compress: Callable[[Any], bytes] | None = None
        if compression is CompressionType.ZSTD:
            if zstandard is None:  # pragma: no cover
                raise UnsupportedCompressionError("zstandard")
            self._compress = zstandard.ZstdCompressor(level=self.ZSTD_LEVEL).compress
        elif compression is CompressionType.LZ4:
            if lz4_frame is None:  # pragma: no cover
                raise UnsupportedCompressionError("lz4")
            self._compress = lz4_frame.compress
        self._stream = stream
        self._chunk_size = chunk_size
        self._pos = 0  # bytes written to the stream: the file offset of the next record
        self._data_crc = 0  # running CRC of the data section (magic included)
        self._started = self._finished = False
        # The chunk in progress: its records, and per channel its message index entries as
        # interleaved (log_time, offset) pairs. Channel ids key the dict in registration order.
        self._buf = bytearray()
        self._index: dict[int, array[int]] = {}
        # What the summary repeats: serialized Schema/Channel records, ChunkIndex and
        # MetadataIndex records as they are made.
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._channel_counts: dict[int, int] = {}
        self._message_count = 0
        self._start_time = self._end_time = 0

    # -- the hot path ------------------------------------------------------------------------

    def add_message(
        self,
        channel_id: int,
        log_time: int,
        data: bytes | bytearray | memoryview,
        publish_time: int,
        sequence: int = 0,
    ) -> None:
        """Append one message to the chunk in progress (closing it when it is full).

        ``data`` is bytes-like (a view in byte format: its length is its size).
        ``channel_id`` must be registered; times are uint64 nanoseconds, ``sequence`` uint32
        (``struct.error`` otherwise, with nothing written)."""
        head = _pack_message_head(
            OP_MESSAGE, _MESSAGE_FIELDS + len(data), channel_id, sequence, log_time, publish_time
        )
        try:
            index = self._index[channel_id]
        except KeyError:
            raise self._no_channel(channel_id) from None
        buf = self._buf
        offset = len(buf)
        buf += head
        try:
            buf += data
        except TypeError:
            del buf[offset:]  # not bytes-like: leave the chunk as it was
            raise
        index.append(log_time)
        index.append(offset)
        if len(buf) > self._chunk_size:
            self._close_chunk()

    def _no_channel(self, channel_id: int) -> Exception:
        if self._finished:
            return RuntimeError("the MCAP writer is finished")
        return ValueError(f"channel {channel_id} is not registered")

    # -- records -----------------------------------------------------------------------------

    def start(self, profile: str = "", library: str = "rtht.log.mcap_writer") -> None:
        """Write the magic and the Header record."""
        if self._started:
            raise RuntimeError("the MCAP writer is already started")
        self._started = True
        self._write(MAGIC + _record(OP_HEADER, _str(profile) + _str(library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a Schema record to the chunk in progress (and the summary); returns its id."""
        self._check_open()
        schema_id = len(self._schemas) + 1
        body = _U16.pack(schema_id) + _str(name) + _str(encoding) + _U32.pack(len(data)) + data
        record = _record(OP_SCHEMA, body)
        self._schemas.append(record)
        self._append(record)
        return schema_id

    def register_channel(
        self,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: Mapping[str, str] | None = None,
    ) -> int:
        """Add a Channel record to the chunk in progress (and the summary); returns its id.
        ``schema_id`` 0 means no schema."""
        self._check_open()
        channel_id = len(self._channels) + 1
        body = (
            _U16.pack(channel_id)
            + _U16.pack(schema_id)
            + _str(topic)
            + _str(message_encoding)
            + _str_map(metadata or {})
        )
        record = _record(OP_CHANNEL, body)
        self._channels.append(record)
        self._index[channel_id] = array("Q")
        self._append(record)
        return channel_id

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a Metadata record now, at the top level (before the chunk in progress)."""
        self._check_open()
        record = _record(OP_METADATA, _str(name) + _str_map(data))
        offset = self._pos
        self._write(record)
        self._metadata_indexes.append(
            _record(OP_METADATA_INDEX, _U64.pack(offset) + _U64.pack(len(record)) + _str(name))
        )

    def flush(self) -> None:
        """Close the chunk in progress (if it holds a message), write it and its message
        indexes out, and flush the stream (no fsync)."""
        self._check_open()
        self._close_chunk()
        self._stream.flush()

    def finish(self) -> None:
        """Write the last chunk, DataEnd, the summary, the footer and the closing magic, and
        flush the stream (which stays open). Nothing can be added afterwards."""
        self._check_open()
        self._close_chunk()
        self._finished = True
        self._index = {}  # add_message now fails (see _no_channel), in the hot path's own check
        self._write(_record(OP_DATA_END, _U32.pack(self._data_crc)))

        summary_start = self._pos
        summary = bytearray()
        offsets = bytearray()

        def group(opcode: int, records: list[bytes]) -> None:
            if records:
                start = len(summary)
                for record in records:
                    summary.extend(record)
                offsets.extend(
                    _record(
                        OP_SUMMARY_OFFSET,
                        bytes((opcode,))
                        + _U64.pack(summary_start + start)
                        + _U64.pack(len(summary) - start),
                    )
                )

        statistics = _STATISTICS.pack(
            self._message_count,
            len(self._schemas),
            len(self._channels),
            0,  # attachments
            len(self._metadata_indexes),
            len(self._chunk_indexes),
            self._start_time,
            self._end_time,
        ) + _id_map(self._channel_counts)
        group(OP_SCHEMA, self._schemas)
        group(OP_CHANNEL, self._channels)
        group(OP_STATISTICS, [_record(OP_STATISTICS, statistics)])
        group(OP_CHUNK_INDEX, self._chunk_indexes)
        group(OP_METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + len(summary)
        summary += offsets
        footer_head = _FOOTER_HEAD.pack(OP_FOOTER, 8 + 8 + 4, summary_start, summary_offset_start)
        summary_crc = zlib.crc32(footer_head, zlib.crc32(summary))
        self._stream.write(summary)
        self._stream.write(footer_head + _U32.pack(summary_crc) + MAGIC)
        self._pos += len(summary) + len(footer_head) + 4 + len(MAGIC)
        self._stream.flush()

    # -- internals ---------------------------------------------------------------------------

    def _check_open(self) -> None:
        if not self._started:
            raise RuntimeError("the MCAP writer is not started: call start() first")
        if self._finished:
            raise RuntimeError("the MCAP writer is finished")

    def _write(self, data: bytes | bytearray) -> None:
        """Write data-section bytes to the stream, keeping the offset and the data CRC."""
        self._stream.write(data)
        self._pos += len(data)
        self._data_crc = zlib.crc32(data, self._data_crc)

    def _append(self, record: bytes) -> None:
        """A Schema or Channel record into the chunk in progress (closed when full, as mcap)."""
        self._buf += record
        if len(self._buf) > self._chunk_size:
            self._close_chunk()

    def _close_chunk(self) -> None:
        """Write the chunk in progress and its message indexes, if it holds a message; derive
        the chunk's time range and the statistics from its message index entries."""
        used = [(cid, entries) for cid, entries in self._index.items() if entries]
        if not used:
            return  # only schema/channel records (or nothing): kept for the next chunk
        start, end = _time_range([entries for _, entries in used])
        records = self._buf
        uncompressed_size = len(records)
        crc = zlib.crc32(records)
        data = records if self._compress is None else self._compress(records)
        compression = _str(self._compression)
        length = 8 + 8 + 8 + 4 + len(compression) + 8 + len(data)
        head = (
            _CHUNK_HEAD.pack(OP_CHUNK, length, start, end, uncompressed_size, crc)
            + compression
            + _U64.pack(len(data))
        )
        chunk_start = self._pos
        chunk_length = 9 + length
        index_start = chunk_start + chunk_length
        index_offsets: dict[int, int] = {}
        indexes = bytearray()
        for cid, entries in used:
            index_offsets[cid] = index_start + len(indexes)
            size = len(entries) * 8
            indexes += _INDEX_HEAD.pack(OP_MESSAGE_INDEX, 2 + 4 + size, cid, size)
            indexes += _le_bytes(entries)
        self._write(head)
        self._write(data)
        self._write(indexes)

        self._chunk_indexes.append(
            _record(
                OP_CHUNK_INDEX,
                _U64.pack(start)
                + _U64.pack(end)
                + _U64.pack(chunk_start)
                + _U64.pack(chunk_length)
                + _id_map(index_offsets)
                + _U64.pack(len(indexes))
                + compression
                + _U64.pack(len(data))
                + _U64.pack(uncompressed_size),
            )
        )
        counts = self._channel_counts
        messages = 0
        for cid, entries in used:
            n = len(entries) // 2
            counts[cid] = counts.get(cid, 0) + n
            messages += n
            del entries[:]
        if self._message_count == 0:
            self._start_time, self._end_time = start, end
        else:
            self._start_time = min(self._start_time, start)
            self._end_time = max(self._end_time, end)
        self._message_count += messages
        self._buf = bytearray()
