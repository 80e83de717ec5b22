"""The MCAP log contract: what the loop writes is what Foxglove, mcap and replay read back."""

from __future__ import annotations

import math
import shutil
import signal
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory

from rtht.log import open_log, read_cycles, read_events, read_metadata, read_model, read_sim
from rtht.log.reader import MAGIC
from rtht.log.schema import (
    CDR_HEADER,
    CYCLE_CORE_FIELDS,
    CYCLE_SCHEMA_NAME,
    LEVEL_ERROR,
    LEVEL_INFO,
    LEVEL_WARNING,
    LOG_SCHEMA,
    LOG_SCHEMA_NAME,
    METADATA_CRC_KEY,
    METADATA_NAME,
    MODEL_SCHEMA_NAME,
    SIM_SCHEMA_NAME,
    TOPIC_CYCLE,
    TOPIC_EVENTS,
    TOPIC_MODEL,
    TOPIC_SIM,
    LogLayout,
    MessageLayout,
    cycle_layout,
    decode_event,
    decode_event_details,
    encode_event,
    metadata_crc,
    model_layout,
    sim_layout,
)
from rtht.log.writer import LogWriter

REPO = Path(__file__).resolve().parents[1]
V1_LOG = REPO / "tests" / "fixtures" / "v1-fig16-2s.mcap"  # written by the version-1 code
V1_CYCLE_FIELDS = [
    "seq",
    "t",
    "lateness",
    "compute",
    "state",
    "flags",
    "r1",
    "r2",
    "x_num",
    "v_num",
    "r_prime",
    "x_meas",
    "f_meas",
    "x2_meas",
    "u",
    "u_r2",
    "k",
    "kr",
    "y_e",
]
DT_NS = 1_000_000
T0_NS = 1_700_000_000_123_456_789  # a wall-clock-like epoch, so sec/nanosec both matter

METADATA = {
    "rig": "hal:\n  backend: sim\nlimits:\n  stroke: 0.1\n",
    "test": "duration: 3.0\ncontroller: mcsmd  # ünïcode ok\n",
}

EVENTS = [
    (LEVEL_INFO, "state", "idle -> hold", None),
    (LEVEL_INFO, "command.start", "", {"by": "cli"}),
    (LEVEL_WARNING, "warning.rt", "no SCHED_FIFO: running without RT priority", {"errno": 1}),
    (LEVEL_ERROR, "fault.stroke", "stroke limit tripped\nat actuator b", {"x": 0.1, "lim": 0.09}),
    (LEVEL_ERROR, "fault.nonfinite", "f_meas is not finite", {"f_meas": math.nan}),
]


#: The paper's two-actuator sim rig under MCSMD, as version 2 declares it: the excitation
#: inputs, the rig's other channels, the controller's fields (in that order, after the core).
PAPER_DECLARED = (
    ("r1", "m, excitation demand r1"),
    ("r2", "m, excitation demand r2"),
    ("x2_meas", "m, measured displacement of mass A"),
    ("u_r2", "m, actuator command for r2"),
    ("k", "adaptive gain K"),
    ("kr", "adaptive gain K_r"),
    ("y_e", "C_e times the tracking error"),
    ("r_prime", "m, MCSMD demand r'"),
)
PAPER_TRUTH = tuple((n, "") for n in ("x1", "x2", "f", "x_r2", "emu_x1", "emu_x2", "emu_f"))
CYCLE = cycle_layout(PAPER_DECLARED)
MODEL = model_layout(["b"])  # ROS 2 field names are lower case (the paper calls it B)
SIM = sim_layout(PAPER_TRUTH)
CYCLE_FIELDS, SIM_FIELDS = CYCLE.fields, SIM.fields
LAYOUT = LogLayout(CYCLE, MODEL, SIM)
NO_SIM = LogLayout(CYCLE, MODEL, None)


def cycle_values(n: int, seed: int = 1) -> list[tuple]:
    """Field tuples (without the CDR header) that exercise the full range of every type."""
    rng = np.random.default_rng(seed)
    floats = rng.normal(scale=1e3, size=(n, 16))
    floats[::7, 15] = math.nan  # r_prime unused
    floats[::5, 10] = math.nan  # x2_meas not instrumented
    floats[3 % n, 0] = math.inf
    rows = []
    for i in range(n):
        f = [float(v) for v in floats[i]]
        state = (i * 2_654_435_761) & 0xFFFF_FFFF
        flags = 0xFFFF_FFFF if i == 1 else i % 17
        seq = i if i != 2 else 2**64 - 1
        rows.append((seq, f[0], f[1], f[2], state, flags, *f[3:]))
    return rows


def sim_values(n: int, seed: int = 2) -> list[tuple]:
    rng = np.random.default_rng(seed)
    return [(i, *(float(v) for v in row)) for i, row in enumerate(rng.normal(size=(n, 7)))]


def same(a: object, b: object) -> bool:
    """Equality where NaN equals NaN (bit-exact round trip is what we check)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a):
        return math.isnan(b)
    return a == b


def model_values(n: int) -> list[tuple]:
    return [(i, 1e-3 * math.sin(i * 1e-2)) for i in range(n)]


def write_log(path: Path, n: int, *, with_sim: bool = True, **kw: object) -> tuple[list, list]:
    cycles, sims, models = cycle_values(n), sim_values(n), model_values(n)
    with LogWriter(path, METADATA, LAYOUT if with_sim else NO_SIM, **kw) as w:
        for i in range(n):
            t = T0_NS + i * DT_NS
            w.write_cycle(t, CYCLE.struct.pack(CDR_HEADER, *cycles[i]))
            w.write_model(t, MODEL.struct.pack(CDR_HEADER, *models[i]))
            if with_sim:
                w.write_sim(t, SIM.struct.pack(CDR_HEADER, *sims[i]))
            if i % 600 == 0 and i // 600 < len(EVENTS):
                level, name, text, details = EVENTS[i // 600]
                w.event(t, level, name, text, details)
        assert w.cycles == n
    return cycles, sims


@pytest.fixture(scope="module")
def full_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list, list]:
    path = tmp_path_factory.mktemp("log") / "nested" / "dir" / "test.mcap"
    cycles, sims = write_log(path, 3000)
    return path, cycles, sims


def test_layout_matches_contract() -> None:
    assert CYCLE.struct.size == CYCLE.dtype.itemsize == CYCLE.size == 4 + 8 * 17 + 4 * 2
    assert SIM.struct.size == SIM.dtype.itemsize == 4 + 8 * 8
    assert MODEL.struct.size == MODEL.dtype.itemsize == 4 + 8 * 2
    assert CYCLE.dtype.names == ("_cdr", *CYCLE_FIELDS)
    assert SIM.dtype.names == ("_cdr", *SIM_FIELDS)
    assert CYCLE_FIELDS[:6] == ("seq", "t", "lateness", "compute", "state", "flags")
    assert CYCLE_FIELDS[:11] == CYCLE_CORE_FIELDS and len(CYCLE_FIELDS) == 19
    # The paper's scenarios keep version 1's field names (in another order).
    assert set(CYCLE_FIELDS) == set(V1_CYCLE_FIELDS)
    assert SIM_FIELDS == ("seq", "x1", "x2", "f", "x_r2", "emu_x1", "emu_x2", "emu_f")
    assert MODEL.fields == ("seq", "b")
    # What a file's schema record says is the layout it was written with.
    for layout in (CYCLE, MODEL, SIM):
        assert MessageLayout.from_schema(layout.schema_name, layout.text) == layout


def test_ros2_decoder_round_trips_every_field(full_log: tuple[Path, list, list]) -> None:
    """The mcap_ros2 decoder (what Foxglove's ros2msg support does) reads every field by name."""
    path, cycles, sims = full_log
    got: dict[str, list] = {TOPIC_CYCLE: [], TOPIC_MODEL: [], TOPIC_SIM: [], TOPIC_EVENTS: []}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        assert reader.get_header().library.startswith("rtht ")
        schemas = {s.name: s for s in reader.get_summary().schemas.values()}
        assert set(schemas) == {
            CYCLE_SCHEMA_NAME,
            MODEL_SCHEMA_NAME,
            SIM_SCHEMA_NAME,
            LOG_SCHEMA_NAME,
        }
        assert all(s.encoding == "ros2msg" for s in schemas.values())
        channels = reader.get_summary().channels.values()
        assert {c.topic: c.message_encoding for c in channels} == {
            TOPIC_CYCLE: "cdr",
            TOPIC_MODEL: "cdr",
            TOPIC_SIM: "cdr",
            TOPIC_EVENTS: "cdr",
        }
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            got[channel.topic].append((message, decoded))
        metadata = list(reader.iter_metadata())

    # The record carries the CRC of its entries (replay checks the config it runs on).
    signed = {**METADATA, METADATA_CRC_KEY: metadata_crc(METADATA)}
    assert [(m.name, m.metadata) for m in metadata] == [(METADATA_NAME, signed)]

    assert len(got[TOPIC_CYCLE]) == len(cycles)
    for i, (message, decoded) in enumerate(got[TOPIC_CYCLE]):
        assert message.log_time == message.publish_time == T0_NS + i * DT_NS
        assert message.sequence == i
        for name, expected in zip(CYCLE_FIELDS, cycles[i], strict=True):
            assert same(getattr(decoded, name), expected), (i, name)

    assert len(got[TOPIC_SIM]) == len(sims)
    for i, (_, decoded) in enumerate(got[TOPIC_SIM]):
        for name, expected in zip(SIM_FIELDS, sims[i], strict=True):
            assert same(getattr(decoded, name), expected), (i, name)

    models = model_values(len(cycles))
    assert len(got[TOPIC_MODEL]) == len(models)
    for i, (_, decoded) in enumerate(got[TOPIC_MODEL]):
        assert (decoded.seq, decoded.b) == models[i], i

    assert len(got[TOPIC_EVENTS]) == len(EVENTS)
    for k, (message, decoded) in enumerate(got[TOPIC_EVENTS]):
        level, name, text, details = EVENTS[k]
        t = T0_NS + k * 600 * DT_NS
        assert message.log_time == t
        assert (decoded.timestamp.sec, decoded.timestamp.nanosec) == divmod(t, 10**9)
        assert decoded.level == level
        assert decoded.name == name
        assert (decoded.file, decoded.line) == ("", 0)
        assert decoded.message.startswith(text)
        got_text, got_details = decode_event_details(decoded.message)
        assert got_text == text
        assert got_details.keys() == (details or {}).keys()
        assert all(same(got_details[key], v) for key, v in (details or {}).items())


def test_numpy_decode_equals_struct_values(full_log: tuple[Path, list, list]) -> None:
    path, cycles, sims = full_log
    log = open_log(path)
    assert log.complete and log.error is None
    assert log.metadata == METADATA
    assert log.layouts == {TOPIC_CYCLE: CYCLE, TOPIC_MODEL: MODEL, TOPIC_SIM: SIM}
    assert log.cycles.dtype == CYCLE.dtype and len(log.cycles) == len(cycles)
    for name, column in zip(CYCLE_FIELDS, zip(*cycles, strict=True), strict=True):
        expected = np.array(column, dtype=CYCLE.dtype[name])
        np.testing.assert_array_equal(log.cycles[name], expected, err_msg=name)
    for name, column in zip(SIM_FIELDS, zip(*sims, strict=True), strict=True):
        np.testing.assert_array_equal(log.sim[name], np.array(column), err_msg=name)
    models = model_values(len(cycles))
    assert log.model.dtype == MODEL.dtype
    np.testing.assert_array_equal(log.model["seq"], [m[0] for m in models])
    np.testing.assert_array_equal(log.model["b"], [m[1] for m in models])
    assert log.counts == {
        TOPIC_CYCLE: len(cycles),
        TOPIC_MODEL: len(cycles),
        TOPIC_SIM: len(sims),
        TOPIC_EVENTS: len(EVENTS),
    }
    # Each record re-packs to exactly the bytes that were logged.
    for i in (0, 1, 2, 3, len(cycles) - 1):
        assert log.cycles[i].tobytes() == CYCLE.struct.pack(CDR_HEADER, *cycles[i])
        assert log.model[i].tobytes() == MODEL.struct.pack(CDR_HEADER, *models[i])

    assert [(e["level"], e["name"], e["text"]) for e in log.events] == [
        (level, name, text) for level, name, text, _ in EVENTS
    ]
    assert log.events[3]["details"] == {"x": 0.1, "lim": 0.09}
    assert math.isnan(log.events[4]["details"]["f_meas"])
    assert log.events[0]["details"] == {}
    assert [e["t_ns"] for e in log.events] == [T0_NS + k * 600 * DT_NS for k in range(5)]

    assert read_metadata(path) == METADATA
    np.testing.assert_array_equal(read_cycles(path)["seq"], log.cycles["seq"])
    assert len(read_sim(path)) == len(sims)
    assert read_model(path).tobytes() == log.model.tobytes()
    assert [e["name"] for e in read_events(path)] == [e[1] for e in EVENTS]


@pytest.mark.parametrize("name", ["", "s", "st", "sta", "stat", "state", "fault.stroke"])
@pytest.mark.parametrize("message", ["", "x", "hé", "four", 'limit\n{"x":1}'])
def test_encode_event_matches_ros2_serializer(name: str, message: str) -> None:
    """Hand-written CDR (string alignment after the uint8 level) matches mcap_ros2's encoder."""
    stamp = 1_234_567_890_987_654_321
    encoder = serialize_dynamic(LOG_SCHEMA_NAME, LOG_SCHEMA)[LOG_SCHEMA_NAME]
    sec, nanosec = divmod(stamp, 10**9)
    reference = encoder(
        {
            "timestamp": {"sec": sec, "nanosec": nanosec},
            "level": LEVEL_WARNING,
            "message": message,
            "name": name,
            "file": "",
            "line": 0,
        }
    )
    ours = encode_event(stamp, LEVEL_WARNING, name, message)
    assert ours == reference
    assert decode_event(ours) == (stamp, LEVEL_WARNING, name, message)


def test_event_details_split() -> None:
    assert decode_event_details("plain") == ("plain", {})
    assert decode_event_details("two\nlines") == ("two\nlines", {})
    assert decode_event_details("brace\n{not json") == ("brace\n{not json", {})
    assert decode_event_details("list\n[1]") == ("list\n[1]", {})
    assert decode_event_details('a\nb\n{"v": 2}') == ("a\nb", {"v": 2})


def test_refuses_to_overwrite(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(FileExistsError):
        LogWriter(path, {}, NO_SIM)
    assert path.read_bytes() == b"precious"


def test_without_sim_channel(tmp_path: Path) -> None:
    path = tmp_path / "nosim.mcap"
    write_log(path, 10, with_sim=False)
    log = open_log(path)
    assert log.complete and len(log.cycles) == 10 and len(log.model) == 10
    assert TOPIC_SIM not in log.layouts and log.counts[TOPIC_SIM] == 0
    assert len(log.sim) == 0 and log.sim.dtype.names == ("_cdr", "seq")
    assert open_log(path, sim_fields=["emu_x1"]).sim.dtype.names == ("emu_x1",)
    with LogWriter(tmp_path / "nosim2.mcap", {}, NO_SIM) as w, pytest.raises(RuntimeError):
        w.write_sim(0, SIM.struct.pack(CDR_HEADER, *sim_values(1)[0]))


def test_metadata_must_be_strings(tmp_path: Path) -> None:
    with pytest.raises(TypeError):
        LogWriter(tmp_path / "m.mcap", {"rate_hz": 1000}, NO_SIM)  # type: ignore[dict-item]


def test_close_is_idempotent(tmp_path: Path) -> None:
    w = LogWriter(tmp_path / "c.mcap", {}, NO_SIM)
    w.write_cycle(0, CYCLE.struct.pack(CDR_HEADER, *cycle_values(1)[0]))
    w.close()
    size = (tmp_path / "c.mcap").stat().st_size
    w.close()
    assert (tmp_path / "c.mcap").stat().st_size == size
    assert open_log(tmp_path / "c.mcap").complete


def test_flush_makes_everything_so_far_readable(tmp_path: Path) -> None:
    """A copy of the file taken right after flush() (writer still open) holds every cycle."""
    path, snapshot = tmp_path / "live.mcap", tmp_path / "snapshot.mcap"
    rows = cycle_values(2000)
    w = LogWriter(path, METADATA, NO_SIM)
    for i in range(1000):
        w.write_cycle(T0_NS + i * DT_NS, CYCLE.struct.pack(CDR_HEADER, *rows[i]))
    w.event(T0_NS, LEVEL_INFO, "state", "hold -> running")
    w.flush()
    for i in range(1000, 2000):  # still in the open chunk: not on disk yet
        w.write_cycle(T0_NS + i * DT_NS, CYCLE.struct.pack(CDR_HEADER, *rows[i]))
    shutil.copyfile(path, snapshot)
    w.close()

    log = open_log(snapshot)
    assert not log.complete and log.error
    assert len(log.cycles) == 1000
    np.testing.assert_array_equal(log.cycles["seq"][3:], np.arange(3, 1000))
    assert [e["name"] for e in log.events] == ["state"]
    assert log.metadata == METADATA
    assert len(open_log(path).cycles) == 2000


def test_cut_anywhere_salvages_complete_chunks(tmp_path: Path) -> None:
    """Wherever the file ends, the reader keeps exactly the chunks that are whole on disk."""
    path = tmp_path / "chunks.mcap"
    write_log(path, 3000, chunk_size=64 * 1024)
    data = path.read_bytes()
    times = T0_NS + DT_NS * np.arange(3000)
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) > 5

    cuts: dict[int, int] = {9: 0, 100: 0}  # cut offset -> cycles that must survive
    before = 0
    for chunk in chunks:
        end = chunk.chunk_start_offset + chunk.chunk_length
        after = int(np.count_nonzero(times <= chunk.message_end_time))
        cuts[chunk.chunk_start_offset + 20] = before  # chunk header cut off
        cuts[end - 1] = before  # last byte missing
        cuts[end] = after  # whole chunk, its message index missing
        before = after
    cuts[len(data) - 1] = 3000  # only the trailing magic missing

    for cut, expected in sorted(cuts.items()):
        part = tmp_path / f"cut{cut}.mcap"
        part.write_bytes(data[:cut])
        log = open_log(part)
        assert not log.complete and log.error, cut
        assert len(log.cycles) == expected, cut
        seq = log.cycles["seq"]
        assert (seq[3:] == np.arange(3, expected)).all(), cut  # cycle 2 carries seq 2**64-1
        assert log.metadata == (METADATA if cut > 100 else {}), cut
        part.unlink()


def test_not_an_mcap_file_raises(tmp_path: Path) -> None:
    path = tmp_path / "junk.mcap"
    path.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(Exception, match="magic"):
        open_log(path)


CHILD = textwrap.dedent(
    """
    import sys, time
    from rtht.log.schema import CDR_HEADER, LEVEL_INFO, LogLayout, cycle_layout, model_layout
    from rtht.log.writer import LogWriter

    path, n = sys.argv[1], int(sys.argv[2])
    layout = LogLayout(cycle_layout([("r1", "")]), model_layout(["b"]), None)
    w = LogWriter(path, {"rig": "sim"}, layout, chunk_size=8 * 1024)
    w.event(0, LEVEL_INFO, "state", "idle -> running")
    pack = layout.cycle.struct.pack
    def cycle(i):
        w.write_cycle(i * 1_000_000, pack(CDR_HEADER, i, i * 1e-3, 0.0, 0.0, 3, 0,
                      *([float(i)] * 6)))
    for i in range(n // 2):
        cycle(i)
    w.flush()
    for i in range(n // 2, n):  # some of these reach the disk as full chunks, the rest do not
        cycle(i)
    print("flushed", flush=True)
    time.sleep(60)
    """
)


def test_writer_killed_after_flush(tmp_path: Path) -> None:
    """SIGKILL a real writer process: the log has no footer, and nothing flushed is lost."""
    path, n = tmp_path / "killed.mcap", 4000
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path), str(n)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=REPO,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "flushed"
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()

    with open(path, "rb") as f, pytest.raises(Exception):  # noqa: B017 - any error will do
        make_reader(f).get_summary()  # the plain seeking reader cannot open it

    log = open_log(path)
    assert not log.complete and log.error
    count = len(log.cycles)
    assert n // 2 <= count <= n
    np.testing.assert_array_equal(log.cycles["seq"], np.arange(count))
    np.testing.assert_array_equal(log.cycles["x_num"], np.arange(count, dtype=float))
    assert log.metadata == {"rig": "sim"}
    assert [e["name"] for e in log.events] == ["state"]


@pytest.mark.parametrize("opcode", [2, 6, 7])
@pytest.mark.parametrize("length", [2**63 - 1, 2**40])
def test_a_damaged_record_length_is_damage_not_a_crash(tmp_path, opcode, length):
    path = tmp_path / "damaged.mcap"
    path.write_bytes(MAGIC + struct.pack("<BQ", opcode, length))
    data = open_log(path)
    assert not data.complete
    assert "past the end of the file" in data.error
    assert data.cycles.size == 0


# --- damaged logs (issue 14, defect 7): damage is reported by time range, never taken as data --


def _chunks(path: Path) -> list:
    with open(path, "rb") as f:
        return make_reader(f).get_summary().chunk_indexes


def _flipped(data: bytes, pos: int, bit: int = 0) -> bytes:
    b = bytearray(data)
    b[pos] ^= 1 << bit
    return bytes(b)


@pytest.fixture(scope="module")
def small_chunks(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    path = tmp_path_factory.mktemp("damage") / "small-chunks.mcap"
    write_log(path, 3000, chunk_size=16 * 1024)
    return path, _chunks(path)


def _check_salvage(log, good, lost: list[tuple[int, int]]) -> None:
    """Every record read is byte-identical to the undamaged file's, in file order; every record
    outside the ``lost`` log-time ranges is read; the damaged ranges are exactly ``lost``."""
    assert not log.complete and log.error
    assert [(d.start_ns, d.end_ns) for d in log.damaged] == lost
    times = T0_NS + DT_NS * np.arange(3000)
    inside = np.zeros(3000, bool)
    for t0, t1 in lost:
        inside |= (times >= t0) & (times <= t1)
    for got, ref in ((log.cycles, good.cycles), (log.model, good.model), (log.sim, good.sim)):
        where = {r.tobytes(): i for i, r in enumerate(ref)}
        at = np.array([where.get(r.tobytes(), -1) for r in got])
        assert (at >= 0).all(), "a record that is not in the undamaged file"
        assert (np.diff(at) > 0).all()  # in order, none twice
        assert set(np.flatnonzero(~inside)) <= set(at.tolist())  # the rest is salvaged
        assert len(at) < 3000
    kept = [e for e in good.events if not any(a <= e["t_ns"] <= b for a, b in lost)]
    assert [e for e in log.events if e in kept] == kept


def test_flips_in_chunk_payloads_are_damage_reported_by_time(small_chunks, tmp_path) -> None:
    """A seeded sweep of 20 bit flips inside compressed chunk payloads: each damaged chunk is
    skipped and reported by its time range, every chunk after it is still read, and no record
    read differs from the undamaged file's (the old reader read most of these as complete)."""
    import zstandard

    path, chunks = small_chunks
    data = path.read_bytes()
    good = open_log(path)
    rng = np.random.default_rng(14)
    for k in range(20):
        ci = chunks[int(rng.integers(len(chunks)))]
        head = ci.chunk_start_offset + 9 + 32 + len(ci.compression) + 8
        pos = int(rng.integers(head, ci.chunk_start_offset + ci.chunk_length))
        damaged = _flipped(data, pos, int(rng.integers(8)))
        try:  # does this flip change what the chunk decompresses to?
            changed = zstandard.ZstdDecompressor().decompress(
                damaged[head : ci.chunk_start_offset + ci.chunk_length],
                max_output_size=ci.uncompressed_size,
            ) != zstandard.ZstdDecompressor().decompress(
                data[head : ci.chunk_start_offset + ci.chunk_length],
                max_output_size=ci.uncompressed_size,
            )
        except zstandard.ZstdError:
            changed = True
        f = tmp_path / f"flip{k}.mcap"
        f.write_bytes(damaged)
        log = open_log(f)  # never raises on damage
        if changed:
            _check_salvage(log, good, [(ci.message_start_time, ci.message_end_time)])
            assert "CRC" in log.error or "decompress" in log.error, log.error
        else:  # pragma: no cover - a flip zstd ignores leaves the data whole
            assert log.complete and len(log.cycles) == 3000


def test_flips_in_schema_and_message_headers_are_damage_not_schema_errors(tmp_path) -> None:
    """Uncompressed chunks, so the flips hit exactly the schema record and a message's length
    field (which the old reader raised as a schema mismatch, a traceback in replay). Both are
    damage: the chunk is skipped, and the channels from the verified summary keep the rest
    of the file readable even though the damaged first chunk held the channel records."""
    path = tmp_path / "raw.mcap"
    write_log(path, 3000, chunk_size=16 * 1024, compression="none")
    data, chunks, good = path.read_bytes(), _chunks(path), open_log(path)
    first = (chunks[0].message_start_time, chunks[0].message_end_time)
    schema_at = data.index(CYCLE_SCHEMA_NAME.encode())
    assert chunks[0].chunk_start_offset < schema_at < chunks[1].chunk_start_offset
    # The 5th record of the 3rd chunk is a cycle or sim message: its 8-byte length field.
    third = chunks[2]
    rec = third.chunk_start_offset + 9 + 32 + 0 + 8
    for _ in range(4):
        rec += 9 + struct.unpack_from("<Q", data, rec + 1)[0]
    assert data[rec] == 0x05
    for pos, lost in (
        (schema_at + 3, [first]),
        (rec + 1, [(third.message_start_time, third.message_end_time)]),
    ):
        f = tmp_path / f"at{pos}.mcap"
        f.write_bytes(_flipped(data, pos, 3))
        log = open_log(f)
        _check_salvage(log, good, lost)
        assert log.damaged[0].reason == "chunk CRC mismatch"


@pytest.mark.parametrize("cut_summary", [False, True])
@pytest.mark.parametrize("byte", [7, 0])  # the length's top byte (past the end of the file), low
def test_a_damaged_chunk_length_resyncs_to_the_next_good_chunk(
    small_chunks, tmp_path, byte, cut_summary
) -> None:
    """A flipped top-level record length used to end the read ("log ends early"); the pass now
    scans for the next chunk whose framing and CRC validate and reads on from there. Without
    a summary (a truncated file) the lost range is bounded by the good chunks around it."""
    path, chunks = small_chunks
    data = path.read_bytes()
    good = open_log(path)
    victim, after = chunks[3], chunks[4]
    damaged = _flipped(data, victim.chunk_start_offset + 1 + byte, 6)
    if cut_summary:
        damaged = damaged[: chunks[-1].chunk_start_offset]  # no last chunk, no summary
    f = tmp_path / "length.mcap"
    f.write_bytes(damaged)
    log = open_log(f)
    if cut_summary:
        lost = [(chunks[2].message_end_time, after.message_start_time)]
        last = chunks[-1]
        lost_tail = (times := T0_NS + DT_NS * np.arange(3000)) >= last.message_start_time
        assert len(log.cycles) <= 3000 - int(lost_tail.sum()) + 1
        assert "ends early" in log.error
        assert [(d.start_ns, d.end_ns) for d in log.damaged] == lost
        where = {r.tobytes(): i for i, r in enumerate(good.cycles)}
        at = [where.get(r.tobytes(), -1) for r in log.cycles]
        assert -1 not in at and at == sorted(at)
        outside = (times < lost[0][0]) | ((times > lost[0][1]) & ~lost_tail)
        assert set(np.flatnonzero(outside)) <= set(at)
    else:
        _check_salvage(log, good, [(victim.message_start_time, victim.message_end_time)])
        assert f"resumed at the next good chunk, byte {after.chunk_start_offset}" in log.error


def test_a_damaged_summary_is_said(small_chunks, tmp_path) -> None:
    path, _ = small_chunks
    data = path.read_bytes()
    tail = 9 + 20 + 8
    summary_start = struct.unpack_from("<Q", data, len(data) - tail + 9)[0]
    stats = summary_start
    while data[stats] != 0x0B:  # walk the summary's records to the Statistics record
        stats += 9 + struct.unpack_from("<Q", data, stats + 1)[0]
    assert struct.unpack_from("<Q", data, stats + 9)[0] == 3000 * 3 + len(EVENTS)
    f = tmp_path / "summary.mcap"
    f.write_bytes(_flipped(data, stats + 9 + 2, 0))  # its message count
    log = open_log(f)
    assert not log.complete and "summary fails its CRC" in log.error
    assert len(log.cycles) == 3000 and not log.damaged


def test_a_wrong_schema_is_a_schema_error_not_damage(tmp_path) -> None:
    """CRC-valid messages of the wrong size: another schema, raised as one clear error."""
    from rtht.log import SchemaError

    path = tmp_path / "wrong.mcap"
    with LogWriter(path, METADATA, NO_SIM) as w:
        for i in range(100):
            w.write_cycle(T0_NS + i, CYCLE.struct.pack(CDR_HEADER, *cycle_values(1)[0])[:-8])
    with pytest.raises(SchemaError, match="schema mismatch"):
        open_log(path)


# --- version 2: the decoder comes from the file's own schema records ---------------------------


def test_a_three_dof_model_reads_back_exactly(tmp_path) -> None:
    """/rtht/model of a 3-storey shear building: seq and one displacement per DOF, by name."""
    dofs = ["floor1", "floor2", "floor3"]
    layout = LogLayout(
        cycle_layout([("xg_ddot", "m/s^2, ground acceleration")]), model_layout(dofs), None
    )
    rng = np.random.default_rng(5)
    x = rng.normal(scale=1e-2, size=(2500, 3))
    x[7, 1] = math.nan
    path = tmp_path / "building.mcap"
    with LogWriter(path, METADATA, layout, chunk_size=16 * 1024) as w:
        for i in range(2500):
            t = T0_NS + i * DT_NS
            w.write_cycle(
                t,
                layout.cycle.struct.pack(
                    CDR_HEADER, i, i * 1e-3, 0.0, 0.0, 3, 0, *x[i, :1].tolist() * 5, 0.1 * i
                ),
            )
            w.write_model(t, layout.model.struct.pack(CDR_HEADER, i, *x[i].tolist()))
    log = open_log(path)
    assert log.complete and log.error is None
    assert log.layouts[TOPIC_MODEL].fields == ("seq", *dofs)
    assert log.model.dtype.names == ("_cdr", "seq", *dofs)
    np.testing.assert_array_equal(log.model["seq"], np.arange(2500))
    for j, dof in enumerate(dofs):
        np.testing.assert_array_equal(log.model[dof], x[:, j], err_msg=dof)  # NaN too, bit-exact
    assert log.model[1234].tobytes() == layout.model.struct.pack(CDR_HEADER, 1234, *x[1234])
    np.testing.assert_array_equal(log.cycles["xg_ddot"], 0.1 * np.arange(2500))
    part = open_log(path, cycle_fields=[], model_fields=["floor3"])
    assert part.model.dtype.names == ("floor3",) and part.cycles.dtype.names == ()
    np.testing.assert_array_equal(part.model["floor3"], x[:, 2])
    assert part.counts[TOPIC_CYCLE] == part.counts[TOPIC_MODEL] == 2500
    assert read_model(path).tobytes() == log.model.tobytes()
    with pytest.raises(ValueError, match="floor4.*has: seq, floor1, floor2, floor3"):
        open_log(path, model_fields=["floor4"])


def test_fields_this_version_never_heard_of_read_by_name(tmp_path) -> None:
    """A Cycle with declared fields of other types and names (a future rig, another
    controller): the reader decodes it by the file's schema, not by anything it knows."""
    spec = [
        *cycle_layout([]).spec,
        ("oil_temp", "float32", "K, hydraulic oil"),
        ("valve_code", "int32", "servo-valve status word"),
        ("wind", "float64", "m/s, gust speed"),
        ("tick", "int64", "ns, controller clock"),
    ]
    future = MessageLayout(CYCLE_SCHEMA_NAME, "a future rig's cycle", spec)
    assert future.dtype.names[-4:] == ("oil_temp", "valve_code", "wind", "tick")
    rows = [
        (
            i,
            i * 1e-3,
            0.0,
            0.0,
            3,
            i % 5,
            1.0,
            2.0,
            3.0,
            4.0,
            5.0,
            300.5 + i,
            -i,
            i / 7,
            -(2**62) + i,
        )
        for i in range(5000)
    ]
    path = tmp_path / "future.mcap"
    with LogWriter(path, {}, LogLayout(future, model_layout(["b"]), None)) as w:
        for i, row in enumerate(rows):
            w.write_cycle(T0_NS + i * DT_NS, future.struct.pack(CDR_HEADER, *row))
    log = open_log(path)
    assert log.complete and log.layouts[TOPIC_CYCLE] == future
    assert log.cycles.dtype == future.dtype
    assert log.cycles.dtype["oil_temp"] == np.float32 and log.cycles.dtype["tick"] == np.int64
    np.testing.assert_array_equal(log.cycles["valve_code"], -np.arange(5000, dtype=np.int32))
    np.testing.assert_array_equal(log.cycles["wind"], np.arange(5000) / 7)
    np.testing.assert_array_equal(log.cycles["tick"], -(2**62) + np.arange(5000))
    np.testing.assert_array_equal(
        log.cycles["oil_temp"], (300.5 + np.arange(5000)).astype(np.float32)
    )
    part = open_log(path, cycle_fields=["tick", "seq"])
    assert part.cycles.dtype.names == ("tick", "seq")
    np.testing.assert_array_equal(part.cycles["tick"], log.cycles["tick"])
    with pytest.raises(ValueError, match="unknown fields \\['k'\\].*oil_temp, valve_code, wind"):
        open_log(path, cycle_fields=["k"])


def test_a_version_1_log_reads_with_its_19_fields() -> None:
    """The fixture written by the version-1 code: its own 19-field Cycle and 8-field SimTruth,
    in version 1's order, and no /rtht/model."""
    log = open_log(V1_LOG)
    assert log.complete and log.error is None and not log.damaged
    assert log.layouts[TOPIC_CYCLE].fields == tuple(V1_CYCLE_FIELDS)
    assert log.cycles.dtype.names == ("_cdr", *V1_CYCLE_FIELDS)
    assert log.sim.dtype.names == ("_cdr", *SIM_FIELDS)
    assert TOPIC_MODEL not in log.layouts and log.model.size == 0
    assert log.counts == {TOPIC_CYCLE: 2000, TOPIC_MODEL: 0, TOPIC_SIM: 2000, TOPIC_EVENTS: 2}
    np.testing.assert_array_equal(log.cycles["seq"], np.arange(2000))
    np.testing.assert_array_equal(log.sim["seq"], np.arange(2000))
    np.testing.assert_allclose(log.cycles["t"], np.arange(2000) * 1e-3, rtol=0, atol=1e-12)
    assert log.metadata["format"] == "rtht-log-1"
    # Checked against the independent decoder (mcap_ros2), field by field.
    with open(V1_LOG, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for i, (_, _, _, m) in enumerate(reader.iter_decoded_messages(topics=[TOPIC_CYCLE])):
            if i % 97 == 0:
                for name in V1_CYCLE_FIELDS:
                    assert same(float(getattr(m, name)), float(log.cycles[name][i])), (i, name)


def _raw_log(path: Path, topic: str, schema_text: str | None, payload: bytes) -> None:
    """An MCAP file with one channel on ``topic`` whose schema is ``schema_text`` (None: the
    channel names no schema), written with mcap's own writer."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = 0
        if schema_text is not None:
            sid = w.register_schema(CYCLE_SCHEMA_NAME, "ros2msg", schema_text.encode())
        ch = w.register_channel(topic, "cdr", sid)
        for i in range(3):
            w.add_message(ch, i, payload, i, i)
        w.finish()


@pytest.mark.parametrize(
    "text, why",
    [
        ("uint64 seq\nstring name\n", "not fixed-size primitives"),
        ("uint64 seq\nfloat64[3] x\n", "not fixed-size primitives"),
        ("uint32 state\nfloat64 t\n", "CDR padding"),
        ("uint64 seq\nfloat64 t extra\n", "cannot read schema line"),
        ("# nothing but a title\n", "no fields"),
        (None, "no such schema record"),
    ],
)
def test_a_schema_rtht_cannot_decode_is_a_schema_error(tmp_path, text, why) -> None:
    from rtht.log import SchemaError

    for topic in (TOPIC_CYCLE, TOPIC_MODEL, TOPIC_SIM):
        path = tmp_path / f"{topic.rsplit('/', 1)[1]}.mcap"
        _raw_log(path, topic, text, CDR_HEADER + bytes(16))
        with pytest.raises(SchemaError, match=f"{topic}: .*{why}"):
            open_log(path)
    # On any other topic the same schema is nobody's business: the file reads.
    other = tmp_path / "other.mcap"
    _raw_log(other, "/camera", text, b"\x00" * 5)
    log = open_log(other)
    assert log.complete and log.cycles.size == 0 and log.layouts == {}
