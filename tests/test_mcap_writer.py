"""rtht's own MCAP writer: what it writes is what mcap's readers (seeking and streaming, CRCs
checked) and rtht's salvaging reader read back, chunk by chunk and index by index."""

from __future__ import annotations

import io
import shutil
import struct
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import StreamReader, get_chunk_data_stream
from mcap.writer import CompressionType

from rtht.log.mcap_writer import MAGIC, ChunkedWriter
from rtht.log.reader import open_log
from rtht.log.schema import CDR_HEADER, LogLayout, cycle_layout, model_layout
from rtht.log.writer import LogWriter

COMPRESSIONS = [CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE]
T0 = 1_700_000_000_000_000_000
CHUNK = 4096

# (channel id, log_time, publish_time, sequence, data), in the order written.
Written = list[tuple[int, int, int, int, bytes]]


def _payload(i: int, size: int) -> bytes:
    return np.random.default_rng(i).integers(0, 256, size, dtype=np.uint8).tobytes()


def write_sample(path: Path, compression: CompressionType) -> tuple[Written, dict]:
    """Two schemas, four channels (one registered after messages, one schemaless, one with
    metadata), two metadata records (one between chunks), payloads of 0..300 bytes, three
    messages per cycle sharing a log time, many small chunks."""
    written: Written = []
    with open(path, "wb") as f:
        w = ChunkedWriter(f, chunk_size=CHUNK, compression=compression)
        w.start(profile="ros2", library="test")
        s1 = w.register_schema("pkg/msg/A", "ros2msg", b"float64 x")
        s2 = w.register_schema("pkg/msg/B", "ros2msg", b"uint8[] raw")
        a = w.register_channel("/a", "cdr", s1)
        b = w.register_channel("/b", "cdr", s2, {"unit": "m", "ünï": "cödé"})
        c = w.register_channel("/c", "cdr", 0)
        w.add_metadata("config", {"rig": "sim", "text": "line1\nline2"})
        d = 0
        for i in range(600):
            t = T0 + i * 1_000_000
            if i == 300:
                d = w.register_channel("/d", "json", s1)
                w.add_metadata("midway", {"i": str(i)})
            chans = [(a, 100), (b, 150 + i % 7), (c, 0 if i % 5 == 0 else 200)]
            if d:
                chans.append((d, 300))
            for seq_base, (ch, size) in enumerate(chans):
                data = _payload(i * 10 + seq_base, size)
                seq = (i * 4 + seq_base) & 0xFFFF_FFFF
                w.add_message(ch, t, data, t + 17, seq)
                written.append((ch, t, t + 17, seq, data))
        w.finish()
    ids = {"/a": a, "/b": b, "/c": c, "/d": d}
    return written, ids


@pytest.fixture(scope="module", params=COMPRESSIONS, ids=lambda c: c.name.lower())
def sample(request, tmp_path_factory) -> tuple[Path, Written, dict, CompressionType]:
    path = tmp_path_factory.mktemp("mcapw") / f"{request.param.name}.mcap"
    written, ids = write_sample(path, request.param)
    return path, written, ids, request.param


KINDS = {0x03: Schema, 0x04: Channel, 0x0B: Statistics, 0x08: ChunkIndex, 0x0D: MetadataIndex}


def _tuple(msg: Message) -> tuple[int, int, int, int, bytes]:
    return (msg.channel_id, msg.log_time, msg.publish_time, msg.sequence, bytes(msg.data))


def _stream_records(path: Path, **kw: object) -> list:
    with open(path, "rb") as f:
        return list(StreamReader(f, validate_crcs=True, **kw).records)


def test_seeking_reader_reads_every_message_in_order(sample) -> None:
    path, written, ids, _ = sample
    topics = {v: k for k, v in ids.items()}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for order in (True, False):
            got = list(reader.iter_messages(log_time_order=order))
            assert [_tuple(m) for _, _, m in got] == written
            assert all(ch.topic == topics[m.channel_id] for _, ch, m in got)
            assert [s.name if s else None for s, ch, _ in got[:3]] == [
                "pkg/msg/A",
                "pkg/msg/B",
                None,
            ]
        # Filtering by topic goes through the chunk indexes' per-channel message indexes.
        only_d = [_tuple(m) for _, _, m in reader.iter_messages(topics=["/d"])]
        assert only_d == [m for m in written if m[0] == ids["/d"]]
        header = reader.get_header()
        assert (header.profile, header.library) == ("ros2", "test")


def test_summary_statistics_and_indexes(sample) -> None:
    path, written, ids, compression = sample
    data = path.read_bytes()
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        metadata = list(reader.iter_metadata())
    assert summary is not None and summary.statistics is not None
    stats = summary.statistics
    assert stats.message_count == len(written)
    per_channel: dict[int, int] = {}
    for ch, *_ in written:
        per_channel[ch] = per_channel.get(ch, 0) + 1
    assert stats.channel_message_counts == per_channel
    assert (stats.schema_count, stats.channel_count, stats.metadata_count) == (2, 4, 2)
    assert stats.attachment_count == 0
    assert stats.message_start_time == written[0][1]
    assert stats.message_end_time == written[-1][1]
    assert sorted(summary.schemas) == [1, 2] and sorted(summary.channels) == [1, 2, 3, 4]
    assert summary.channels[ids["/b"]].metadata == {"unit": "m", "ünï": "cödé"}
    assert summary.channels[ids["/c"]].schema_id == 0

    # Every chunk in the file has its chunk index, and the index describes it exactly.
    chunks = [r for r in _stream_records(path, emit_chunks=True) if isinstance(r, Chunk)]
    assert len(chunks) == stats.chunk_count == len(summary.chunk_indexes) > 10
    name = {CompressionType.ZSTD: "zstd", CompressionType.LZ4: "lz4"}.get(compression, "")
    biggest = max(31 + len(m[4]) for m in written)
    for i, (ci, chunk) in enumerate(zip(summary.chunk_indexes, chunks, strict=True)):
        assert data[ci.chunk_start_offset] == 0x06
        (length,) = struct.unpack_from("<Q", data, ci.chunk_start_offset + 1)
        assert ci.chunk_length == 9 + length
        assert (ci.message_start_time, ci.message_end_time) == (
            chunk.message_start_time,
            chunk.message_end_time,
        )
        assert ci.compression == chunk.compression == name
        assert ci.compressed_size == len(chunk.data)
        assert ci.uncompressed_size == chunk.uncompressed_size
        if i < len(chunks) - 1:  # closed once past chunk_size, by the record that passed it
            assert CHUNK < chunk.uncompressed_size <= CHUNK + max(biggest, 400)
            nxt = summary.chunk_indexes[i + 1].chunk_start_offset
            # chunk, its message indexes, then (maybe) a top-level metadata record: nothing else
            gap = nxt - (ci.chunk_start_offset + ci.chunk_length + ci.message_index_length)
            assert gap == 0 or data[nxt - gap] == 0x0C
        stream, size = get_chunk_data_stream(chunk, validate_crc=True)
        assert chunk.uncompressed_crc == zlib.crc32(stream.read(size)) != 0
    times = [m[1] for m in written]
    assert summary.chunk_indexes[0].message_start_time == times[0]
    assert summary.chunk_indexes[-1].message_end_time == times[-1]

    # The metadata index points at the metadata records; both read back.
    assert [(m.name, m.metadata) for m in metadata] == [
        ("config", {"rig": "sim", "text": "line1\nline2"}),
        ("midway", {"i": "300"}),
    ]
    assert [mi.name for mi in summary.metadata_indexes] == ["config", "midway"]
    for mi in summary.metadata_indexes:
        assert data[mi.offset] == 0x0C
        (length,) = struct.unpack_from("<Q", data, mi.offset + 1)
        assert mi.length == 9 + length


def test_summary_crc_offsets_and_data_crc(sample) -> None:
    """The footer's summary CRC and the summary offsets (mcap's reader checks neither), and the
    data-section CRC (checked by the stream reader, so it must be set)."""
    path, *_ = sample
    data = path.read_bytes()
    assert data[:8] == data[-8:] == MAGIC
    footer_at = len(data) - 8 - (9 + 20)
    assert data[footer_at] == 0x02
    summary_start, offsets_start, crc = struct.unpack_from("<QQI", data, footer_at + 9)
    assert 0 < summary_start < offsets_start < footer_at
    assert crc == zlib.crc32(data[summary_start : footer_at + 9 + 16]) != 0

    records = _stream_records(path, emit_chunks=True)
    data_end = next(r for r in records if isinstance(r, DataEnd))
    assert data_end.data_section_crc == zlib.crc32(data[: summary_start - 13]) != 0
    offsets = [r for r in records if isinstance(r, SummaryOffset)]
    assert [o.group_opcode for o in offsets] == [0x03, 0x04, 0x0B, 0x08, 0x0D]
    summary = [r for r in records[records.index(data_end) + 1 :] if not isinstance(r, Footer)]
    at = summary_start
    for o in offsets:
        assert o.group_start == at  # the groups tile the summary, each of one opcode
        end, count = at + o.group_length, 0
        while at < end:
            op, length = struct.unpack_from("<BQ", data, at)
            assert op == o.group_opcode
            at, count = at + 9 + length, count + 1
        assert at == end and count == sum(isinstance(r, KINDS[o.group_opcode]) for r in summary)
    assert at == offsets_start
    assert isinstance(records[-1], Footer)


def test_stream_reader_validating_crcs(sample) -> None:
    path, written, ids, _ = sample
    records = _stream_records(path)
    seen_channels: set[int] = set()
    messages = []
    for r in records:
        if isinstance(r, Channel):
            seen_channels.add(r.id)
        elif isinstance(r, Message):
            assert r.channel_id in seen_channels  # a channel comes before its messages
            messages.append(_tuple(r))
        if isinstance(r, DataEnd):
            break
    assert messages == written
    assert sum(isinstance(r, Metadata) for r in records) == 2


def test_message_indexes_point_at_their_messages(sample) -> None:
    path, written, _, _ = sample
    data = path.read_bytes()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    records = _stream_records(path, emit_chunks=True)
    seen = 0
    for i, r in enumerate(records):
        if not isinstance(r, Chunk):
            continue
        stream, size = get_chunk_data_stream(r, validate_crc=True)
        raw = stream.read(size)
        indexes = []
        for nxt in records[i + 1 :]:
            if not isinstance(nxt, MessageIndex):
                break
            indexes.append(nxt)
        # Walk the chunk's records: every message, where it is.
        at, in_chunk = 0, {}
        while at < len(raw):
            op, length = struct.unpack_from("<BQ", raw, at)
            if op == 0x05:
                ch, _, log_time = struct.unpack_from("<HIQ", raw, at + 9)
                in_chunk.setdefault(ch, []).append((log_time, at))
            at += 9 + length
        assert at == len(raw)
        # Exactly one message index per channel with messages here, listing them in order.
        assert {ix.channel_id: ix.records for ix in indexes} == in_chunk
        assert len(indexes) == len(in_chunk)
        seen += sum(len(v) for v in in_chunk.values())
    assert seen == len(written)

    # The chunk indexes' message index offsets point at those records.
    for ci in summary.chunk_indexes:
        assert ci.message_index_offsets
        for ch, offset in ci.message_index_offsets.items():
            assert data[offset] == 0x07
            assert struct.unpack_from("<H", data, offset + 9)[0] == ch
            assert (
                ci.chunk_start_offset + ci.chunk_length
                <= offset
                < ci.chunk_start_offset + ci.chunk_length + ci.message_index_length
            )


@pytest.mark.parametrize("compression", COMPRESSIONS, ids=lambda c: c.name.lower())
def test_flushed_file_is_salvaged_by_the_stream_reader(tmp_path, compression) -> None:
    path, cut = tmp_path / "live.mcap", tmp_path / "cut.mcap"
    flushed: Written = []
    with open(path, "wb") as f:
        w = ChunkedWriter(f, chunk_size=1 << 20, compression=compression)
        w.start("ros2", "test")
        schema = w.register_schema("A", "ros2msg", b"float64 x")
        ch = w.register_channel("/a", "cdr", schema)
        w.add_metadata("config", {"k": "v"})
        w.flush()  # no message yet: nothing but the header and metadata to write
        for step in range(3):
            for i in range(200):
                t = T0 + (step * 200 + i) * 1000
                w.add_message(ch, t, _payload(i, 150), t, i)
                flushed.append((ch, t, t, i, _payload(i, 150)))
            w.flush()
        w.flush()  # twice: nothing more
        size = f.tell()
        assert path.stat().st_size == size  # flush pushed it all to the OS
        for i in range(500):  # in the open chunk: not on disk
            w.add_message(ch, T0 + 10**9 + i, b"x" * 150, T0 + 10**9 + i, i)
        shutil.copyfile(path, cut)
        w.finish()
    assert cut.stat().st_size == size

    messages, chunks = [], 0
    with open(cut, "rb") as f:
        reader = StreamReader(f, validate_crcs=True)
        with pytest.raises(EndOfFile):
            for r in reader.records:
                chunks += isinstance(r, Chunk)
                if isinstance(r, Message):
                    messages.append(_tuple(r))
        assert f.tell() == size  # the end came between two records, not in one
    assert messages == flushed
    with open(path, "rb") as f:  # and the finished file holds everything
        assert sum(1 for _ in make_reader(f).iter_messages()) == len(flushed) + 500


LAYOUT = LogLayout(cycle_layout([("r1", "")]), model_layout(["b"]), None)


def _cycle(i: int) -> bytes:
    return LAYOUT.cycle.struct.pack(CDR_HEADER, i, i * 1e-3, 0.0, 0.0, 3, 0, *([float(i)] * 6))


def _model(i: int) -> bytes:
    return LAYOUT.model.struct.pack(CDR_HEADER, i, 1e-3 * i)


def test_log_writer_flush_and_abandon_salvaged_by_open_log(tmp_path) -> None:
    """LogWriter on ChunkedWriter: a copy cut at the flushed length, and the file abandon()
    leaves after more chunks reached the disk, both read to their last flushed cycle with
    mcap's stream reader and with rtht's salvaging reader."""
    path, cut = tmp_path / "log.mcap", tmp_path / "cut.mcap"
    w = LogWriter(path, {"rig": "sim"}, LAYOUT, chunk_size=8 * 1024)
    for i in range(1000):
        t = T0 + i * 1_000_000
        w.write_cycle(t, _cycle(i))
        w.write_model(t, _model(i))
    w.event(T0, 1, "state", "idle -> running")
    w.flush()
    flushed = path.stat().st_size
    shutil.copyfile(path, cut)
    for i in range(1000, 3000):  # several chunks reach the disk, the last does not
        t = T0 + i * 1_000_000
        w.write_cycle(t, _cycle(i))
        w.write_model(t, _model(i))
    assert path.stat().st_size > flushed
    w.abandon()
    assert path.stat().st_size == flushed and w.closed
    assert path.read_bytes() == cut.read_bytes()

    with open(path, "rb") as f, pytest.raises(EndOfFile):
        messages = []
        for r in StreamReader(f, validate_crcs=True).records:
            if isinstance(r, Message):
                messages.append(r)
    assert len(messages) == 2001  # cycles, models and the event

    log = open_log(path)
    assert not log.complete and log.error
    np.testing.assert_array_equal(log.cycles["seq"], np.arange(1000))
    np.testing.assert_array_equal(log.model["b"], 1e-3 * np.arange(1000))
    assert log.metadata == {"rig": "sim"}
    assert [e["name"] for e in log.events] == ["state"]


def test_log_writer_complete_log_reads_back(tmp_path) -> None:
    path = tmp_path / "full.mcap"
    with LogWriter(path, {"rig": "sim"}, LAYOUT, chunk_size=8 * 1024) as w:
        for i in range(3000):
            t = T0 + i * 1_000_000
            w.write_cycle(t, _cycle(i))
            w.write_model(t, _model(i))
    log = open_log(path)
    assert log.complete and log.error is None
    np.testing.assert_array_equal(log.cycles["seq"], np.arange(3000))
    with open(path, "rb") as f:
        stats = make_reader(f).get_summary().statistics
    assert stats.message_count == 6000 and stats.chunk_count > 5


@pytest.mark.parametrize("registered", [False, True])
def test_empty_file(tmp_path, registered) -> None:
    path = tmp_path / "empty.mcap"
    with open(path, "wb") as f:
        w = ChunkedWriter(f)
        w.start("", "test")
        if registered:
            w.register_channel("/a", "cdr", w.register_schema("A", "ros2msg", b""))
        w.flush()
        w.finish()
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert list(reader.iter_messages()) == []
        summary = reader.get_summary()
        assert list(reader.iter_metadata()) == []
    assert summary is not None and summary.statistics is not None
    stats = summary.statistics
    assert (stats.message_count, stats.chunk_count, stats.metadata_count) == (0, 0, 0)
    assert (stats.message_start_time, stats.message_end_time) == (0, 0)
    assert stats.channel_message_counts == {}
    assert summary.chunk_indexes == []
    assert len(summary.channels) == len(summary.schemas) == int(registered)
    records = _stream_records(path)
    assert not any(isinstance(r, (Chunk, Message)) for r in records)
    assert isinstance(records[-1], Footer)


def test_misuse_is_refused_and_leaves_the_chunk_whole(tmp_path) -> None:
    path = tmp_path / "misuse.mcap"
    with open(path, "wb") as f:
        w = ChunkedWriter(f, compression=CompressionType.NONE)
        with pytest.raises(RuntimeError, match="start"):
            w.register_schema("A", "", b"")
        w.start()
        ch = w.register_channel("/a", "cdr", 0)
        w.add_message(ch, 1, b"one", 1, 0)
        with pytest.raises(ValueError, match="channel 9"):
            w.add_message(9, 2, b"nope", 2, 0)
        with pytest.raises(TypeError):
            w.add_message(ch, 2, "not bytes", 2, 0)  # type: ignore[arg-type]
        with pytest.raises(struct.error):
            w.add_message(ch, 2, b"seq too big", 2, 2**32)
        w.add_message(ch, 3, b"three", 3, 1)
        w.finish()
        with pytest.raises(RuntimeError, match="finished"):
            w.add_message(ch, 4, b"late", 4, 2)
        with pytest.raises(RuntimeError, match="finished"):
            w.finish()
    with open(path, "rb") as f:
        got = [_tuple(m) for _, _, m in make_reader(f, validate_crcs=True).iter_messages()]
    assert got == [(ch, 1, 1, 0, b"one"), (ch, 3, 3, 1, b"three")]
    with pytest.raises(ValueError, match="compression"):
        ChunkedWriter(io.BytesIO(), compression="zstd")  # type: ignore[arg-type]


def test_a_chunks_time_range_leaves_no_view_of_its_index_behind():
    """A sampling profiler (a Dask worker's) may hold the frame of _time_range after it
    returned; the message index must still clear (a sweep run on Dask failed with
    "BufferError: cannot resize an array that is exporting buffers" in a CI run)."""
    from array import array

    from rtht.log import mcap_writer

    entries = array("Q", [5, 0, 9, 64, 7, 128])  # (log_time, offset) pairs
    frames = []

    def keep(frame, event, _arg):
        if event == "return" and frame.f_code is mcap_writer._time_range.__code__:
            frames.append(frame)  # as a profiler's sample would, for a while

    sys.setprofile(keep)
    try:
        assert mcap_writer._time_range([entries]) == (5, 9)
    finally:
        sys.setprofile(None)
    assert frames
    del entries[:]  # as _close_chunk does, with the frame still held
    assert len(entries) == 0
