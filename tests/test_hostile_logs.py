"""Hostile and damaged logs: replay trusts nothing unchecked (issue 21, item 4).

Each file is made for real: a log written by ``rtht sim`` (the real writer), its bytes edited
(a metadata value, a CRC, the Statistics record, a message index), or real chunks appended
(zstd and lz4 bombs built with the real codecs, valid records inside). Each is replayed by the
real ``rtht replay`` in a subprocess whose address space is capped at 1 GiB (RLIMIT_AS): a path
that allocates what the file claims fails there instead of passing on a big machine. Every one
gets exit 0 and one warning line, or exit 2 and one error line; never a traceback.
"""

from __future__ import annotations

import json
import resource
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import lz4.frame
import pytest
import zstandard

from rtht.log.reader import ReadLimits, open_log
from rtht.log.schema import TOPIC_CYCLE

# Every test here replays a log in a memory-capped rtht process: the slow tier (docs/testing.md)
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "sims" / "scenarios" / "fig11-mcsmd-case1-zero-gains.yaml"
AS_LIMIT = 1 << 30  # the replay's whole address space, imports included
CYCLES = 2000
OP_CHUNK, OP_MESSAGE_INDEX, OP_STATISTICS, OP_CHUNK_INDEX = 0x06, 0x07, 0x0B, 0x08
OP_METADATA, OP_DATA_END, OP_FOOTER = 0x0C, 0x0F, 0x02
MAGIC = b"\x89MCAP0\r\n"


def _cap_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (AS_LIMIT, AS_LIMIT))


def replay(path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    """``rtht replay FILE --json`` under the 1 GiB address-space cap."""
    return subprocess.run(
        [sys.executable, "-m", "rtht.cli", "replay", str(path), "--json", *args],
        capture_output=True, text=True, cwd=REPO, preexec_fn=_cap_memory, timeout=240,
    )  # fmt: skip


def warned(proc: subprocess.CompletedProcess[str]) -> tuple[dict, str]:
    """The JSON report and the one stderr line of a replay that read the file (exit 0)."""
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rtht replay: "), proc.stderr
    return json.loads(proc.stdout), lines[0]


@pytest.fixture(scope="module")
def real(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """A 2 s log of a paper scenario, written by ``rtht sim`` (one chunk, CRCs set)."""
    out = tmp_path_factory.mktemp("hostile") / "real.mcap"
    subprocess.run(
        [sys.executable, "-m", "rtht.cli", "sim", str(SCENARIO), "--duration", "2",
         "--out", str(out)],
        check=True, capture_output=True, cwd=REPO, timeout=240,
    )  # fmt: skip
    data = out.read_bytes()
    assert open_log(out).complete
    return data


def records(data: bytes) -> list[tuple[int, int, int]]:
    """Top-level records: (offset, opcode, content length)."""
    out, p = [], 8
    while p < len(data) - 8:
        op, ln = struct.unpack_from("<BQ", data, p)
        out.append((p, op, ln))
        p += 9 + ln
    return out


def first(data: bytes, opcode: int) -> tuple[int, int]:
    return next((p, ln) for p, op, ln in records(data) if op == opcode)


def with_summary_crc(data: bytes) -> bytes:
    """The footer's summary CRC recomputed, as a hostile writer would."""
    d = bytearray(data)
    foot = len(d) - 8 - 29
    (start,) = struct.unpack_from("<Q", d, foot + 9)
    struct.pack_into("<I", d, foot + 25, zlib.crc32(d[start : foot + 25]))
    return bytes(d)


def with_data_crc(data: bytes) -> bytes:
    """The DataEnd CRC recomputed, as a hostile writer would."""
    d = bytearray(data)
    p, _ = first(data, OP_DATA_END)
    struct.pack_into("<I", d, p + 9, zlib.crc32(d[:p]))
    return bytes(d)


def write(tmp_path: Path, name: str, data: bytes) -> Path:
    path = tmp_path / f"{name}.mcap"
    path.write_bytes(data)
    return path


def cycle_record(data: bytes) -> bytes:
    """One real ``/rtht/cycle`` message record, from the log's first chunk."""
    p, ln = first(data, OP_CHUNK)
    content = data[p + 9 : p + 9 + ln]
    (clen,) = struct.unpack_from("<I", content, 28)
    (size,) = struct.unpack_from("<Q", content, 16)
    buf = zstandard.ZstdDecompressor().decompress(content[40 + clen :], max_output_size=size)
    channel = next(c.id for c in _channels(data) if c.topic == TOPIC_CYCLE)
    q = 0
    while q < len(buf):
        op, rl = struct.unpack_from("<BQ", buf, q)
        if op == 0x05 and struct.unpack_from("<H", buf, q + 9)[0] == channel:
            return bytes(buf[q : q + 9 + rl])
        q += 9 + rl
    raise AssertionError("no cycle message in the first chunk")


def _channels(data: bytes) -> list:
    import io

    from mcap.reader import make_reader

    return list(make_reader(io.BytesIO(data)).get_summary().channels.values())


def chunk(compressed: bytes, declared: int, compression: str, crc: int) -> bytes:
    """A chunk record around already compressed records."""
    name = compression.encode()
    body = (
        struct.pack("<QQQI", 0, 0, declared, crc)
        + struct.pack("<I", len(name)) + name
        + struct.pack("<Q", len(compressed)) + compressed
    )  # fmt: skip
    return struct.pack("<BQ", OP_CHUNK, len(body)) + body


def appended(data: bytes, *chunks: bytes) -> bytes:
    """The log's data section, the chunks after it, and a DataEnd with the right CRC, and a
    footer that says there is no summary: a well-formed file, every CRC in place."""
    p, _ = first(data, OP_DATA_END)
    body = data[:p] + b"".join(chunks)
    end = struct.pack("<BQI", OP_DATA_END, 4, zlib.crc32(body))
    footer = struct.pack("<BQQQI", OP_FOOTER, 20, 0, 0, 0)
    return body + end + footer + MAGIC


def zstd_of(record: bytes, total: int, *, content_size: bool = True) -> bytes:
    """``total`` bytes of copies of ``record``, zstd-compressed as one frame (streamed)."""
    reps = total // len(record)
    block = record * 4096
    co = zstandard.ZstdCompressor(level=3, write_content_size=content_size).compressobj(
        size=reps * len(record) if content_size else -1
    )
    parts = [co.compress(block) for _ in range(reps // 4096)]
    parts.append(co.compress(record * (reps % 4096)))
    parts.append(co.flush())
    return b"".join(parts)


def test_a_changed_config_byte_is_damage_and_the_config_is_not_used(real, tmp_path) -> None:
    """The issue's probe: rate 1000 -> 1080 in the metadata read as complete, dt 0.000926 s.
    Now the record fails its own CRC: replay says so and takes dt from the cycles."""
    i = real.find(b'"rate_hz":1000.0')
    assert i > 0
    path = write(tmp_path, "rate", real[:i] + b'"rate_hz":1080.0' + real[i + 16 :])
    report, line = warned(replay(path))
    assert not report["complete"]
    assert report["dt_s"] == pytest.approx(0.001, rel=1e-9)  # from t, not from the bad config
    assert report["test"]["name"] is None and report["cycles"] == CYCLES
    assert report["checks"]["metadata"] == "damaged: fails its CRC"
    assert report["checks"]["data_crc"] == "mismatch"
    (bad,) = report["damaged"]
    assert "metadata rtht.config fails its CRC: not used" in bad["reason"]
    assert "metadata rtht.config fails its CRC" in line


def test_a_config_edit_with_every_crc_recomputed_but_its_own_is_still_caught(real, tmp_path):
    i = real.find(b'"rate_hz":1000.0')
    edited = real[:i] + b'"rate_hz":1080.0' + real[i + 16 :]
    report, _ = warned(replay(write(tmp_path, "rate2", with_data_crc(edited))))
    assert report["checks"]["data_crc"] == "ok" and not report["complete"]
    assert report["checks"]["metadata"] == "damaged: fails its CRC"
    assert report["dt_s"] == pytest.approx(0.001, rel=1e-9)


def test_a_chunk_without_a_crc_is_reported_unchecked(real, tmp_path) -> None:
    p, _ = first(real, OP_CHUNK)
    d = bytearray(real)
    struct.pack_into("<I", d, p + 9 + 24, 0)
    report, line = warned(replay(write(tmp_path, "crc0", with_data_crc(bytes(d)))))
    assert not report["complete"] and report["cycles"] == CYCLES
    assert report["checks"]["chunks"] == {"verified": 0, "unchecked": 1, "damaged": 0}
    assert "1 chunk(s) without a CRC (0), read unchecked" in report["truncation"]
    assert "read unchecked" in line and report["test"]["name"]  # the config itself holds


def test_damage_outside_the_chunks_fails_the_data_section_crc(real, tmp_path) -> None:
    """A flipped byte in a message index (which replay never reads) is still seen."""
    p, ln = first(real, OP_MESSAGE_INDEX)
    d = bytearray(real)
    d[p + 9 + ln - 1] ^= 0x40
    report, line = warned(replay(write(tmp_path, "index", bytes(d))))
    assert report["checks"]["data_crc"] == "mismatch" and not report["complete"]
    assert report["checks"]["metadata"] == "ok" and report["test"]["name"]  # its own CRC holds
    assert "DataEnd CRC" in line and report["cycles"] == CYCLES


def test_a_summary_without_a_crc_is_not_used(real, tmp_path) -> None:
    d = bytearray(real)
    struct.pack_into("<I", d, len(d) - 8 - 4, 0)
    report, _ = json.loads(replay(write(tmp_path, "nosum", bytes(d))).stdout), None
    assert report["checks"]["summary_crc"] == "absent"
    assert report["checks"]["unchecked"] == ["summary (CRC 0, not used)"]


def test_statistics_claiming_a_trillion_messages_allocate_nothing(real, tmp_path) -> None:
    """The issue's probe (a traceback): counts and chunk sizes forged, the summary CRC
    recomputed so the summary is taken as verified. The counts are advisory: nothing is
    sized from them, and the mismatch is said."""
    d = bytearray(real)
    p, _ = first(real, OP_STATISTICS)
    struct.pack_into("<Q", d, p + 9, 10**12)
    counts = p + 9 + 8 + 2 + 4 * 4 + 16 + 4  # the channel_message_counts map's first entry
    struct.pack_into("<HQ", d, counts, 1, 10**12)
    q, _ = first(real, OP_CHUNK_INDEX)
    q += 9 + 32
    q += 4 + struct.unpack_from("<I", d, q)[0] + 8  # message index offsets, their length
    q += 4 + struct.unpack_from("<I", d, q)[0] + 8  # compression, compressed size
    struct.pack_into("<Q", d, q, 10**15)  # uncompressed size
    report, line = warned(replay(write(tmp_path, "stats", with_summary_crc(bytes(d)))))
    assert report["cycles"] == CYCLES and report["checks"]["summary_crc"] == "ok"
    assert report["truncation"] == f"summary counts {10**12} messages, read {3 * CYCLES + 2}"
    assert "summary counts" in line


@pytest.fixture(scope="module")
def bomb(real) -> bytes:
    """1.5 GB of real cycle records, one zstd frame (its header states the size): ~140 kB."""
    return zstd_of(cycle_record(real), 1_500_000_000)


def test_a_zstd_bomb_declaring_its_size_is_not_decompressed(real, bomb, tmp_path) -> None:
    """The issue's 101 kB bomb grew replay to 1.84 GB and read as complete."""
    size = zstandard.frame_content_size(bomb)
    path = write(tmp_path, "bomb", appended(real, chunk(bomb, size, "zstd", 0)))
    assert path.stat().st_size < 1 << 20
    report, line = warned(replay(path))
    assert report["cycles"] == CYCLES and not report["complete"]
    (bad,) = report["damaged"]
    assert f"chunk declares {size} bytes of records, over the cap" in bad["reason"]
    assert "over the cap" in line


def test_a_zstd_bomb_declaring_a_small_size_is_not_decompressed(real, bomb, tmp_path) -> None:
    """Declared 1 MiB, CRC 0, but its frame says 1.5 GB: zstd would allocate the frame's."""
    path = write(tmp_path, "liar", appended(real, chunk(bomb, 1 << 20, "zstd", 0)))
    report, _ = warned(replay(path))
    (bad,) = report["damaged"]
    size = zstandard.frame_content_size(bomb)
    assert f"zstd frame says {size} bytes, its header 1048576" in bad["reason"]
    assert report["cycles"] == CYCLES


def test_a_zstd_frame_without_its_size_stops_at_the_declared_size(real, tmp_path) -> None:
    frame = zstd_of(cycle_record(real), 300_000_000, content_size=False)
    path = write(tmp_path, "nosize", appended(real, chunk(frame, 1 << 20, "zstd", 0)))
    report, _ = warned(replay(path))
    (bad,) = report["damaged"]
    assert "does not decompress" in bad["reason"] and report["cycles"] == CYCLES


def test_an_lz4_bomb_stops_at_the_declared_size(real, tmp_path) -> None:
    rec = cycle_record(real)
    reps = 1_200_000_000 // len(rec)
    co = lz4.frame.LZ4FrameCompressor()
    block = rec * 4096
    frame = co.begin() + b"".join(co.compress(block) for _ in range(reps // 4096)) + co.flush()
    path = write(tmp_path, "lz4", appended(real, chunk(frame, 1 << 20, "lz4", 0)))
    report, _ = warned(replay(path))
    (bad,) = report["damaged"]
    assert "decompressed to 1048577 bytes or more" in bad["reason"], bad
    assert report["cycles"] == CYCLES


def test_chunks_each_under_the_cap_stop_at_the_memory_cap(real, tmp_path) -> None:
    """Eight valid 128 MiB chunks of cycle records (1 GiB of them, 8 kB compressed each),
    each within the chunk cap and with its CRC: the file is small, so its memory cap is the
    floor (256 MiB); what lies past it is damage, said, and not decompressed."""
    rec = cycle_record(real)
    reps = (128 << 20) // len(rec)
    raw_crc = zlib.crc32(rec * reps)
    frame = zstd_of(rec, reps * len(rec))
    one = chunk(frame, reps * len(rec), "zstd", raw_crc)
    path = write(tmp_path, "many", appended(real, *[one] * 8))
    assert path.stat().st_size < 4 << 20
    report, line = warned(replay(path))
    assert report["cycles"] == CYCLES + reps  # the first one fits, with the real chunk
    assert len(report["damaged"]) == 7 and not report["complete"]
    assert all("past the memory cap" in d["reason"] for d in report["damaged"])
    assert report["checks"]["decoded_bytes"] <= 256 << 20
    assert "7 region(s)" in line
    # The cap is the reader's to set: a larger one reads them all (in-process, no cap here).
    log = open_log(path, cycle_fields=["seq"], model_fields=[], sim_fields=[],
                   limits=ReadLimits(max_decoded_bytes=2 << 30))  # fmt: skip
    assert log.cycles.size == CYCLES + 8 * reps and not log.damaged


def test_chunks_that_fail_their_crc_are_not_decompressed_past_twice_the_cap(real, tmp_path):
    """Twenty 128 MiB chunks with a wrong CRC: each failed only after a full decompress and
    was charged nothing, so any number of them cost the CPU (the review's 537 kB file took
    6.5 s). What is attempted, good or bad, is bounded by twice the memory cap: past it a
    chunk is damage, not decompressed (counted in the report, not timed)."""
    rec = cycle_record(real)
    reps = (128 << 20) // len(rec)
    frame = zstd_of(rec, reps * len(rec))
    bad = chunk(frame, reps * len(rec), "zstd", zlib.crc32(rec * reps) ^ 1)
    path = write(tmp_path, "crcbombs", appended(real, *[bad] * 20))
    report, _ = warned(replay(path))
    assert report["cycles"] == CYCLES and len(report["damaged"]) == 20
    tried = [d for d in report["damaged"] if "CRC mismatch" in d["reason"]]
    assert len(tried) <= 4, [d["reason"] for d in report["damaged"]]  # 2 x 256 MiB / 128 MiB
    assert all(
        "not decompressed" in d["reason"] for d in report["damaged"] if d not in tried
    )


def test_deeply_nested_json_in_the_metadata_is_one_line(real, tmp_path) -> None:
    """The issue's probe gave a RecursionError traceback."""
    from test_replay import rewrite

    src = write(tmp_path, "src", real)
    log = open_log(src)
    deep = "[" * 100_000 + "]" * 100_000
    dst = tmp_path / "deep.mcap"
    rewrite(log, dst, metadata={**log.metadata, "test": deep, "rig": '{"a":' * 70_000 + "1"})
    report, line = warned(replay(dst))
    assert not report["complete"] and report["cycles"] == CYCLES
    assert "metadata 'test' nests 100000 levels deep, more than 64: not used" in line
    assert "metadata 'rig' nests 70000 levels deep" in line
    assert report["checks"]["metadata"] == "ok"  # the record is whole: its content is not


def test_deeply_nested_event_details_keep_their_text(real, tmp_path) -> None:
    """An event's details line nested 100 000 deep: the event is read with its whole text
    (no details), not a RecursionError."""
    from test_replay import rewrite

    src = write(tmp_path, "src", real)
    log = open_log(src)
    deep = '{"a":' * 100_000 + "1" + "}" * 100_000
    log.events.append({"t_ns": log.t0_ns, "level": 4, "name": "fault.odd", "text": "odd\n" + deep,
                       "details": {}})  # fmt: skip
    dst = tmp_path / "deep-event.mcap"
    rewrite(log, dst)
    proc = replay(dst)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    report = json.loads(proc.stdout)
    (odd,) = [e for e in report["events"] if e["name"] == "fault.odd"]
    assert odd["text"] == "odd\n" + deep and report["complete"]


def test_a_chunk_record_over_the_cap_is_not_read_whole(real, tmp_path) -> None:
    """A chunk whose record alone is over the chunk cap is passed by in blocks (for the
    DataEnd CRC) and reported; the pass never holds it (here: a 1 kB cap on a real log)."""
    path = write(tmp_path, "capped", real)
    log = open_log(path, limits=ReadLimits(max_chunk_bytes=1000))
    (bad,) = log.damaged
    assert bad.reason.startswith("chunk record of ") and "over the cap of 1000" in bad.reason
    assert log.cycles.size == 0 and not log.complete
    assert log.checks["data_crc"] == "ok" and log.checks["chunks"]["damaged"] == 1
