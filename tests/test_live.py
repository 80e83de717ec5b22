"""The Foxglove live stream (docs/live.md), end to end: real loop and logger processes, a real
WebSocket client speaking the Foxglove WebSocket protocol, and the MCAP the same run wrote.

The protocol is foxglove-sdk's: JSON ``serverInfo`` and ``advertise`` from the server, the
client's ``subscribe`` op, then binary message frames (opcode 0x01, subscription id u32,
receive timestamp u64, payload). foxglove-sdk's server negotiates the protocol under its current
name, ``foxglove.sdk.v1`` (the same messages as ``foxglove.websocket.v1``, which it no longer
accepts); the client offers both.

No assertion is about wall-clock speed; the limits only keep a broken run from hanging.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from rtht.config import LiveConfig, RigConfig, Scenario, load_yaml, validate
from rtht.cycle import rig_layout
from rtht.live import EVENT_STARTED, EVENT_WARNING, LiveStream, decimation, live_config
from rtht.log import open_log
from rtht.log.schema import TOPIC_CYCLE, TOPIC_EVENTS, TOPIC_MODEL, TOPIC_SIM
from rtht.rt.host import LoopHost
from rtht.runner import config_metadata
from rtht.safety import Flag, State

# Every test here streams from a real daemon: the slow tier (docs/testing.md)
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "sims" / "scenarios" / "fig11-mcsmd-case1-zero-gains.yaml"
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
PER_CYCLE = (TOPIC_CYCLE, TOPIC_MODEL, TOPIC_SIM)
LIMIT_S = 120.0  # generous: this VM stalls


def live_scenario(live: dict | None, duration: float = 4.0) -> Scenario:
    data = load_yaml(SCENARIO)
    data["test"]["duration"] = duration
    rig = data["rig"]
    rig["loop"] = {"rate_hz": 1000.0, "lateness_bound": 1.0, "max_consecutive_misses": 100000}
    if live is not None:
        rig["live"] = live
    return validate(Scenario, data, "live scenario")


# --- a Foxglove WebSocket client ---------------------------------------------------------------


class Client:
    """The client side of the protocol, as little of it as a viewer needs."""

    def __init__(self, url: str) -> None:
        # entered as a context manager (websockets >= 17.1 wants it; older ones allow it)
        self.ws = connect(
            url, subprotocols=SUBPROTOCOLS, open_timeout=30, max_size=None
        ).__enter__()
        self.channels: dict[int, dict] = {}  # channel id -> its advertisement
        self.server_info: dict | None = None
        self.subs: dict[int, dict] = {}  # subscription id -> channel

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _text(self, text: str) -> None:
        msg = json.loads(text)
        if msg["op"] == "serverInfo":
            self.server_info = msg
        elif msg["op"] == "advertise":
            self.channels.update({c["id"]: c for c in msg["channels"]})

    def wait_channels(self, topics, limit: float = 30.0) -> None:
        end = time.monotonic() + limit
        while not set(topics) <= {c["topic"] for c in self.channels.values()}:
            self._text(self.ws.recv(timeout=max(0.01, end - time.monotonic())))

    def subscribe_all(self) -> None:
        subs = [{"id": i + 1, "channelId": cid} for i, cid in enumerate(sorted(self.channels))]
        self.subs = {s["id"]: self.channels[s["channelId"]] for s in subs}
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def messages(self, limit: float = LIMIT_S):
        """(channel, receive timestamp, payload) of each message frame, until the server
        closes the connection (the logger ends with the test)."""
        end = time.monotonic() + limit
        while (left := end - time.monotonic()) > 0:
            try:
                frame = self.ws.recv(timeout=left)
            except (ConnectionClosed, TimeoutError):
                return
            if isinstance(frame, str):
                self._text(frame)
                continue
            if frame[0] != 0x01:  # only message data is expected here
                continue
            sub, stamp = struct.unpack_from("<IQ", frame, 1)
            yield self.subs[sub], stamp, bytes(frame[13:])


def decoder(channel: dict):
    """mcap-ros2-support's decoder for an advertised channel's schema text."""
    assert channel["encoding"] == "cdr" and channel["schemaEncoding"] == "ros2msg"
    schema = Schema(
        id=channel["id"],
        data=channel["schema"].encode(),
        encoding=channel["schemaEncoding"],
        name=channel["schemaName"],
    )
    return DecoderFactory().decoder_for(channel["encoding"], schema)


def read_log_messages(path: Path):
    """The log's messages by topic, decoded with mcap-ros2-support on the log's own schemas:
    {topic: [(raw payload, decoded, log_time)]}, and {topic: (schema name, schema text)}."""
    out: dict[str, list] = {}
    schemas: dict[str, tuple[str, str]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            schemas[channel.topic] = (schema.name, schema.data.decode())
            out.setdefault(channel.topic, []).append((message.data, decoded, message.log_time))
    return out, schemas


def fields_of(msg: SimpleNamespace) -> dict:
    return {k: v for k, v in vars(msg).items() if not k.startswith("_")}


def wait_for_event(path: Path, names: tuple[str, ...], limit: float = LIMIT_S) -> dict:
    """The first of these events in the growing log (the logger flushes it before the test)."""
    end = time.monotonic() + limit
    while time.monotonic() < end:
        if path.exists():
            try:
                events = open_log(path).events
            except Exception:  # a file mid-write: try again
                events = []
            for e in events:
                if e["name"] in names:
                    return e
        time.sleep(0.05)
    raise AssertionError(f"no {names} event in {path}")


def events(log, name):
    return [e for e in log.events if e["name"] == name]


# --- config -------------------------------------------------------------------------------------


def test_live_section_defaults_and_decimation():
    assert RigConfig().live is None  # off unless the rig file says
    rig = validate(RigConfig, {"live": {}}, "rig")
    assert rig.live == LiveConfig(host="127.0.0.1", port=8765, rate_hz=100.0)
    assert validate(RigConfig, {"live": None}, "rig").live is None
    full = validate(RigConfig, {"live": {"host": "0.0.0.0", "port": 0, "rate_hz": None}}, "rig")
    assert RigConfig.model_validate_json(full.model_dump_json()).live == full.live
    for bad in ({"port": 70000}, {"rate_hz": 0}, {"hots": "x"}, {"host": ""}):
        with pytest.raises(Exception, match="live"):
            validate(RigConfig, {"live": bad}, "rig")
    assert decimation(1000.0, 100.0) == 10
    assert decimation(4096.0, 100.0) == 41
    assert decimation(1000.0, None) == decimation(1000.0, 1000.0) == decimation(100.0, 1e3) == 1
    assert live_config({"rig": full.model_dump_json()}) == full.live
    assert live_config({"rig": RigConfig().model_dump_json()}) is None
    assert live_config({}) is None


def test_the_shipped_layout_plots_fields_the_stream_has():
    """deploy/foxglove-layout.json: every panel placed, every plotted field one of the paper
    case's /rtht/cycle fields (or the tracking-error script's), the event log on /rtht/events."""
    doc = json.loads((REPO / "deploy" / "foxglove-layout.json").read_text())

    def placed(node):
        return [node] if isinstance(node, str) else placed(node["first"]) + placed(node["second"])

    assert sorted(placed(doc["layout"])) == sorted(doc["configById"])
    sc = live_scenario(None)
    fields = set(rig_layout(sc.test, sc.rig).cycle.fields)
    (script,) = doc["userNodes"].values()
    source = script["sourceCode"]
    assert 'inputs = ["/rtht/cycle"]' in source and "m.x_num - m.x_meas" in source
    (script_topic,) = re.findall(r'output = "([^"]+)"', source)
    assert script_topic.startswith("/studio_script/")
    plotted = set()
    for pid, cfg in doc["configById"].items():
        if pid.startswith("RosOut!"):
            assert cfg["topicToRender"] == TOPIC_EVENTS
            continue
        assert pid.startswith("Plot!")
        for path in cfg["paths"]:
            topic, _, field = path["value"].rpartition(".")
            assert topic in (TOPIC_CYCLE, script_topic), path
            assert field in (fields if topic == TOPIC_CYCLE else {"error", "t"}), path
            plotted.add(field)
    assert {"x_num", "x_meas", "error", "f_meas", "k", "kr", "lateness"} <= plotted


# --- the stream against the log -----------------------------------------------------------------


@pytest.mark.parametrize("rate_hz", [100.0, None], ids=["100Hz", "full-rate"])
def test_live_messages_arrive_in_seq_order_and_equal_the_log(tmp_path, rate_hz):
    live = {"port": 0} if rate_hz == 100.0 else {"port": 0, "rate_hz": None}
    sc = live_scenario(live)
    out = tmp_path / "live.mcap"
    received: list[tuple[dict, int, bytes]] = []
    with LoopHost(sc.rig) as host:
        host.start()
        handle = host.start_test(sc.test, out, config_metadata(sc.test, sc.rig, "realtime"))
        started = wait_for_event(out, (EVENT_STARTED, EVENT_WARNING))
        assert started["name"] == EVENT_STARTED, started
        info = started["details"]
        assert info["host"] == "127.0.0.1" and info["port"] > 0  # port 0: the chosen one
        assert info["url"] == f"ws://127.0.0.1:{info['port']}"
        every = info["every"]
        assert every == (10 if rate_hz else 1)
        with Client(info["url"]) as client:
            assert client.ws.subprotocol == "foxglove.sdk.v1"
            client.wait_channels([TOPIC_CYCLE, TOPIC_MODEL, TOPIC_SIM, TOPIC_EVENTS])
            assert client.server_info is not None and client.server_info["op"] == "serverInfo"
            client.subscribe_all()
            received.extend(client.messages())  # until the logger closes the stream
        st = host.wait_test(handle)
    assert st.state == State.HOLD and st.cycle == st.planned == 4000

    logged, schemas = read_log_messages(out)
    # The same topics and schemas as the log: the advertisement is the log's schema record.
    advertised = {c["topic"]: c for c in client.channels.values()}
    assert set(advertised) == set(logged) == {*PER_CYCLE, TOPIC_EVENTS}
    for topic, ch in advertised.items():
        assert (ch["schemaName"], ch["schema"]) == schemas[topic]
        assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg"

    by_topic: dict[str, list] = {}
    for ch, stamp, payload in received:
        by_topic.setdefault(ch["topic"], []).append((stamp, payload, decoder(ch)(payload)))
    log_by_seq = {topic: {d.seq: (raw, d, t) for raw, d, t in logged[topic]} for topic in PER_CYCLE}
    for topic in PER_CYCLE:
        got = by_topic.get(topic, [])
        assert len(got) >= 20, f"{topic}: only {len(got)} live messages"
        seqs = [m.seq for _, _, m in got]
        assert all(b > a for a, b in zip(seqs, seqs[1:], strict=False)), f"{topic}: {seqs[:20]}"
        assert all(s % every == 0 for s in seqs)
        for stamp, payload, msg in got:
            raw, logged_msg, log_time = log_by_seq[topic][msg.seq]
            assert fields_of(msg) == fields_of(logged_msg)  # the decoded record, field by field
            assert payload == bytes(raw)  # the same CDR bytes
            assert stamp == log_time  # and the log's time
    # Events: each one that arrived live is one of the log's, decoded the same.
    log_events = [(bytes(raw), fields_of(d)) for raw, d, _ in logged[TOPIC_EVENTS]]
    for _, payload, msg in by_topic.get(TOPIC_EVENTS, []):
        assert (payload, fields_of(msg)) in log_events
    log = open_log(out)
    assert log.complete and log.cycles.size == 4000
    np.testing.assert_array_equal(log.cycles["seq"], np.arange(4000))


CLIENT = r"""
import json, struct, sys
from websockets.sync.client import connect
ws = connect(sys.argv[1], subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]).__enter__()
channels = {}
while "/rtht/cycle" not in {c["topic"] for c in channels.values()}:
    msg = json.loads(ws.recv())
    if msg["op"] == "advertise":
        channels.update({c["id"]: c for c in msg["channels"]})
subs = [{"id": i + 1, "channelId": cid} for i, cid in enumerate(channels)]
ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
n = 0
while True:
    frame = ws.recv()
    if isinstance(frame, bytes) and frame[0] == 1:
        n += 1
        print(n, flush=True)
"""


def test_a_client_killed_mid_stream_leaves_the_test_and_its_log_untouched(tmp_path):
    sc = live_scenario({"port": 0, "rate_hz": None}, duration=6.0)
    out = tmp_path / "killed.mcap"
    with LoopHost(sc.rig) as host:
        host.start()
        handle = host.start_test(sc.test, out, config_metadata(sc.test, sc.rig, "realtime"))
        url = wait_for_event(out, (EVENT_STARTED,))["details"]["url"]
        proc = subprocess.Popen(
            [sys.executable, "-c", CLIENT, url], stdout=subprocess.PIPE, text=True
        )
        try:
            lines = 0
            deadline = time.monotonic() + LIMIT_S
            while lines < 50 and time.monotonic() < deadline:  # streaming: kill it mid-stream
                assert proc.stdout.readline(), "the client ended before 50 messages"
                lines += 1
            assert lines == 50
            os.kill(proc.pid, signal.SIGKILL)  # no close frame, no FIN in order: just gone
        finally:
            proc.kill()
            proc.wait(30)
        # The test went on after the kill, and so does the stream: a new client gets it.
        with Client(url) as again:
            again.wait_channels([TOPIC_CYCLE])
            again.subscribe_all()
            assert next(iter(again.messages())) is not None
        st = host.wait_test(handle)
    assert st.state == State.HOLD and st.cycle == st.planned == 6000
    assert st.overflows == 0
    log = open_log(out)
    assert log.complete, log.error
    c = log.cycles
    np.testing.assert_array_equal(c["seq"], np.arange(6000))
    np.testing.assert_array_equal(log.model["seq"], np.arange(6000))
    np.testing.assert_array_equal(log.sim["seq"], np.arange(6000))
    assert not (c["flags"] & int(Flag.LOG_OVERFLOW)).any()
    assert not events(log, EVENT_WARNING)
    done = events(log, "state")[-1]["details"]
    assert done["reason"] == "complete" and done["cycles"] == 6000


def test_a_port_in_use_is_a_warning_and_the_test_goes_on(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        sc = live_scenario({"port": port}, duration=1.0)
        out = tmp_path / "busy.mcap"
        with LoopHost(sc.rig) as host:
            host.start()
            handle = host.start_test(sc.test, out, config_metadata(sc.test, sc.rig, "realtime"))
            st = host.wait_test(handle)
    assert st.state == State.HOLD and st.cycle == st.planned == 1000
    log = open_log(out)
    assert log.complete and log.cycles.size == 1000
    (warning,) = events(log, EVENT_WARNING)
    assert warning["level"] == 3 and warning["details"]["port"] == port
    assert "in use" in warning["details"]["error"]
    assert not events(log, EVENT_STARTED)


def test_a_client_that_stops_reading_never_holds_up_the_publisher():
    """foxglove-sdk drops the oldest queued messages of a client that falls behind; its
    ``log`` never waits for one. A client that subscribes and then never reads makes the
    server's socket and the client's queue fill; publishing still completes."""
    sc = live_scenario(None)
    layout = rig_layout(sc.test, sc.rig)
    stream = LiveStream.start(LiveConfig(port=0, rate_hz=None), layout, 1000.0)
    try:
        stalled = Client(stream.url)
        stalled.wait_channels([TOPIC_CYCLE, TOPIC_MODEL, TOPIC_SIM])
        stalled.subscribe_all()
        time.sleep(0.5)  # the subscription reaches the server (not a timing claim)
        record = bytearray(layout.size)
        m0, s0 = layout.model_offset, layout.sim_offset
        cycle, model, sim = record[:m0], record[m0:s0], record[s0:]
        n = 100_000  # 300k messages, ~50 MB: far past the socket buffers and the queue (3000)

        def publish() -> None:
            for k in range(n):
                stream.record(k, cycle, model, sim)

        worker = threading.Thread(target=publish, daemon=True)
        worker.start()
        worker.join(LIMIT_S)
        assert not worker.is_alive(), "publishing waited on a client that does not read"
        assert stream.sent == n and stream.error is None
        with Client(stream.url) as fresh:  # and the server still answers
            fresh.wait_channels([TOPIC_EVENTS])
        # What the stalled client gets when it reads again: what fitted in the socket buffers
        # and its queue, the rest dropped (oldest first), in order.
        got = []
        timeout = 30.0
        with contextlib.suppress(TimeoutError):
            while True:
                frame = stalled.ws.recv(timeout=timeout)
                timeout = 1.0
                if isinstance(frame, bytes) and frame[0] == 0x01:
                    sub, k = struct.unpack_from("<IQ", frame, 1)  # log_time = k
                    if stalled.subs[sub]["topic"] == TOPIC_CYCLE:
                        got.append(k)
        assert 0 < len(got) < n
        assert got == sorted(got) and got[-1] == n - 1  # in order, the newest kept
        stalled.ws.socket.shutdown(socket.SHUT_RDWR)  # gone, no close handshake to wait for
        stalled.close()
    finally:
        stream.close()


def test_rtht_serve_streams_each_test_on_the_rig_files_port(tmp_path, monkeypatch):
    """The daemon's tests stream too, from the rig file alone: each test's logger serves the
    configured port in turn (a viewer reconnects to the same address for the next test)."""
    import daemon_util

    with socket.socket() as s:  # a port free a moment ago: the rig file names it
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    plain = daemon_util.rig_file

    def with_live(tmp: Path, **kw) -> Path:
        path = plain(tmp, **kw)
        rig = load_yaml(path)
        rig["live"] = {"port": port}
        path.write_text(json.dumps(rig))
        return path

    monkeypatch.setattr(daemon_util, "rig_file", with_live)
    d = daemon_util.Served(tmp_path)
    try:
        for _ in range(2):
            log_path = Path(d.start()["log"])
            info = wait_for_event(log_path, (EVENT_STARTED, EVENT_WARNING))
            assert info["name"] == EVENT_STARTED, info
            assert info["details"]["url"] == f"ws://127.0.0.1:{port}"
            with Client(info["details"]["url"]) as client:
                client.wait_channels([TOPIC_CYCLE, TOPIC_MODEL, TOPIC_EVENTS])
                client.subscribe_all()
                seqs = [
                    struct.unpack_from("<Q", payload, 4)[0]
                    for ch, _, payload in client.messages()
                    if ch["topic"] == TOPIC_CYCLE
                ]
            assert seqs and seqs == sorted(set(seqs)) and all(k % 10 == 0 for k in seqs)
            st = d.wait_ended()
            log = open_log(log_path)
            assert log.complete
            np.testing.assert_array_equal(log.cycles["seq"], np.arange(log.cycles.size))
            assert st["ok"]
    finally:
        assert d.close() == 0, d.stderr()


SERVER = r"""
import sys
from rtht.config import LiveConfig
from rtht.live import LiveStream
from rtht.log.schema import LogLayout, cycle_layout, model_layout
layout = LogLayout(cycle_layout([]), model_layout(["x"]), None)
live = LiveStream.start(LiveConfig(host="127.0.0.1", port=0, rate_hz=100), layout, 100.0)
print(live.url, flush=True)
sys.stdin.readline()  # the test is done
live.close()
"""


def test_a_flooding_client_costs_the_journal_a_few_lines(tmp_path):
    """foxglove-sdk logs one error line per bad client message (the issue: 176 405 lines in
    2 min in the daemon's journal). The logger's stderr gets at most SDK_LINES of a kind per
    interval and one "N similar messages suppressed" line, and the count is exact: the lines
    shown and the ones counted add up to the bad messages sent (each one answered with a
    status, so the server has handled them all before it is closed)."""
    bad, batch = 2000, 100
    per_interval, interval_s = 5 + 1, 10.0  # docs/live.md: 5 lines of a kind, 1 summary, 10 s
    journal = tmp_path / "stderr"  # a file, as the journal: a flood never blocks on a pipe
    proc = subprocess.Popen(
        [sys.executable, "-c", SERVER], cwd=REPO, text=True,
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=journal.open("w"),
    )  # fmt: skip
    t0 = time.monotonic()
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("ws://"), journal.read_text()
        with Client(url) as client:
            client.wait_channels([TOPIC_CYCLE])
            ask = json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 99999}]})
            for _ in range(bad // batch):  # a client that keeps asking for a missing channel
                for _ in range(batch):
                    client.ws.send(ask)
                answered = 0
                while answered < batch:
                    msg = json.loads(client.ws.recv(timeout=LIMIT_S))
                    answered += msg["op"] == "status" and "99999" in msg["message"]
        proc.communicate("close\n", timeout=LIMIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    intervals = 1 + int((time.monotonic() - t0) // interval_s)
    err = journal.read_text()
    lines = err.strip().splitlines()
    assert "Traceback" not in err, err
    shown = [ln for ln in lines if "unknown channel: 99999" in ln and "suppressed" not in ln]
    counted = [int(m.group(1)) for ln in lines if (m := re.search(r"(\d+) similar messages", ln))]
    assert len(shown) + sum(counted) == bad, err
    assert len(lines) <= intervals * per_interval and counted, err
