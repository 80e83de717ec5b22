"""``rtht watch`` and the status it shows: the dashboard's frames (rich, rendered to text), the
last second's metrics read from the cycle ring without consuming it, and the real console
script under a real pseudo-terminal against a real daemon running a test. No assertion is
about wall-clock time; the waits only bound a broken run."""

from __future__ import annotations

import contextlib
import io
import os
import re
import select
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from daemon_util import LIMIT_S, Served, log_of

from rtht import watch as w
from rtht.config import load_scenario
from rtht.control import law_class
from rtht.cycle import rig_layout
from rtht.rt.host import LoopHost, window_metrics
from rtht.rt.mailbox import RT_FIFO, RT_MLOCK, RT_PINNED, spell_rt
from rtht.rt.ring import HEAD, TEST_OPEN
from rtht.safety import Flag, State

REPO = Path(__file__).resolve().parents[1]
FIG12 = REPO / "sims" / "scenarios" / "fig12-mcsmd-case1-initial-gains-noise.yaml"
RTHT = Path(sys.executable).with_name("rtht")

REPLY = {
    "ok": True,
    "state": "running",
    "test": "fig12",
    "log": "/tmp/x.mcap",
    "fault": None,
    "counters": {"cycles": 10250, "planned": 20000, "misses": 3},
    "test_time": 10.0,
    "duration": 20.0,
    "live": {
        "cycles": 1000,
        "window": 1.0,
        "t": 10.0,
        "tracking_rms": 1.5e-4,
        "tracking_peak": 3e-4,
        "force_peak": 12.5,
        "lateness_p99": 4.2e-5,
        "lateness_max": 1.1e-4,
        "misses": 1,
        "controller": {"k": -1.2, "kr": 2.2},
    },  # fmt: skip
    "events": [
        {"t": 1.7e9, "source": "loop", "level": "info", "name": "state", "text": "running X"},
        {
            "t": 1.7e9 + 1,
            "source": "loop",
            "level": "warning",
            "name": "warning.rt",
            "text": "mlock refused",
        },
    ],  # fmt: skip
    "rt": spell_rt(RT_FIFO | RT_MLOCK | RT_PINNED, 1, 80),
    "loop_pid": 123,
    "heartbeat_age": 0.001,
}


def frame_text(reply, error=None, width=120) -> str:
    from rich.console import Console

    con = Console(record=True, width=width, file=io.StringIO(), color_system=None)
    con.print(w.render(reply, "/run/rtht/rtht.sock", error))
    return con.export_text()


# --- the text -------------------------------------------------------------------------------


def test_rt_is_spelled_out_from_its_bits():
    assert spell_rt(RT_FIFO | RT_MLOCK | RT_PINNED, 1, 80) == {
        "fifo": True, "priority": 80, "mlock": True, "pinned": 1, "bits": 7,
    }  # fmt: skip
    none = spell_rt(0, None, 0)
    assert none["fifo"] is False and none["mlock"] is False and none["pinned"] is None
    assert spell_rt(RT_PINNED, 0)["pinned"] == 0  # CPU 0 is a CPU, not "no"
    assert w.rt_text(REPLY["rt"]) == "SCHED_FIFO 80, mlock, pinned to CPU 1"
    assert w.rt_text(none) == "no SCHED_FIFO, no mlock, not pinned"


def test_status_lines_carry_progress_metrics_controller_and_rt():
    lines = w.status_lines(REPLY)
    assert lines[0] == "state    running"
    text = "\n".join(lines)
    assert "progress 10.0 / 20.0 s (50.0 %)" in text
    assert "tracking rms 0.150 mm, peak 0.300 mm" in text and "force peak 12.50 N" in text
    assert "p99 42 us, max 110 us, 1 missed; 3 missed in the test" in text
    assert "control  k -1.2, kr 2.2" in text
    assert "rt       SCHED_FIFO 80, mlock, pinned to CPU 1" in text
    assert "warning.rt: mlock refused" in text


def test_status_lines_without_a_test_or_metrics():
    idle = {"ok": True, "state": "hold", "counters": {}, "test_time": None, "live": None}
    text = "\n".join(w.status_lines(idle))
    assert text.startswith("state    hold") and "progress -" in text and "live     -" in text
    no_run = {**REPLY["live"], "tracking_rms": None, "tracking_peak": None, "controller": {}}
    text = "\n".join(w.status_lines({**REPLY, "live": no_run}))
    assert "no running cycle" in text and "(no declared fields)" in text


def test_a_frame_shows_state_progress_metrics_and_events():
    text = frame_text(REPLY)
    assert "running" in text and "fig12" in text
    assert "10.0 / 20.0 s (50.0 %)" in text
    assert "━" in text  # the bar itself
    assert "tracking rms 0.150 mm" in text and "k -1.2, kr 2.2" in text
    assert "SCHED_FIFO 80" in text and "warning.rt" in text and "mlock refused" in text
    assert "Ctrl-C" in text


def test_a_frame_says_when_the_daemon_stops_answering_and_survives_empty_replies():
    text = frame_text(REPLY, error="no daemon at /x: Connection refused")
    assert "daemon not answering: no daemon at /x" in text and "running" in text
    text = frame_text({})  # nothing known yet: still a frame
    assert "unknown" in text and "no events yet" in text
    bad = {**REPLY, "test_time": float("nan"), "live": {"tracking_rms": float("inf")}}
    assert "fig12" in frame_text(bad, width=60)


def test_watch_only_asks_for_status_and_ctrl_c_ends_it_with_0():
    from rich.console import Console

    asked = []

    def ask():
        asked.append(1)
        if len(asked) == 3:
            raise KeyboardInterrupt  # Ctrl-C while waiting for a reply
        return REPLY

    out = io.StringIO()
    con = Console(file=out, force_terminal=True, width=100)
    assert w.watch("/s", 0.05, ask=ask, console=con) == 0
    assert len(asked) == 3 and "10.0 / 20.0 s" in out.getvalue()
    # a refused first request is the client's refusal, exit 1; frames bounds a test run
    assert w.watch("/s", 0.05, ask=lambda: {"ok": False, "error": "permission denied"}) == 1
    out = io.StringIO()
    con = Console(file=out, force_terminal=True, width=100)
    assert w.watch("/s", 0.05, ask=lambda: REPLY, console=con, frames=2) == 0
    with pytest.raises(ValueError, match="interval"):
        w.watch("/s", 0.0, ask=lambda: REPLY)


def test_a_later_reply_of_the_wrong_shape_is_said_above_the_last_good_one():
    """Mid-watch, a reply it cannot show (a daemon of another version restarted by systemd)
    is an error line on the screen; the last good reply stays shown, and the next good one
    is drawn again (was: the screen emptied, naming only an exception class)."""
    from rich.console import Console

    later = {**REPLY, "test_time": 15.0}
    replies = iter([REPLY, {**REPLY, "counters": [1, 2]}, later])
    out = io.StringIO()
    con = Console(file=out, force_terminal=True, width=120, color_system=None)
    assert w.watch("/s", 0.05, ask=lambda: next(replies), console=con, frames=3) == 0
    frames = ANSI.sub("", out.getvalue())
    bad = frames.index("cannot show the daemon's status: counters is a list")
    assert "10.0 / 20.0 s" in frames[bad:]  # the last good reply, under the error
    assert "15.0 / 20.0 s" in frames[bad:] and "15.0 / 20.0 s" not in frames[:bad]


def test_the_shapes_the_daemon_sends_pass_the_check_and_wrong_ones_do_not():
    assert w.status_problem(REPLY) == ""
    idle = {"ok": True, "state": "hold", "counters": {}, "test_time": None, "live": None}
    assert w.status_problem(idle) == "" and w.status_problem({"state": "hold"}) == ""
    assert w.status_problem({}) == "it has no state"
    assert w.status_problem({**REPLY, "heartbeat_age": True}) == (
        "heartbeat_age is a boolean, not a number or null"
    )
    rt = {**REPLY["rt"], "fifo": 1}
    assert w.status_problem({**REPLY, "rt": rt}) == "rt.fifo is a number, not a boolean"
    bad_event = [*REPLY["events"], {"t": 1.0, "level": 3, "name": "x", "text": ""}]
    assert w.status_problem({**REPLY, "events": bad_event}) == (
        "events[2].level is a number, not a string"
    )


def test_an_event_time_beyond_the_clock_is_drawn_as_dashes():
    far = {**REPLY["events"][0], "t": 1e300}
    text = frame_text({**REPLY, "events": [far, {**far, "t": float("nan")}]})
    assert text.count("--") >= 2 and "running X" in text


def test_watch_without_a_daemon_is_one_line_and_exit_2(tmp_path):
    r = subprocess.run(
        [str(RTHT), "watch", "--socket", str(tmp_path / "none.sock")],
        capture_output=True, text=True, timeout=LIMIT_S,
    )  # fmt: skip
    assert r.returncode == 2, r
    assert "no daemon" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    r = subprocess.run(
        [str(RTHT), "watch", "--socket", str(tmp_path / "none.sock"), "--interval", "-1"],
        capture_output=True, text=True, timeout=LIMIT_S,
    )  # fmt: skip
    assert r.returncode == 2 and "interval" in r.stderr


# --- the metrics, from the ring -------------------------------------------------------------


def test_window_metrics_use_running_cycles_for_tracking_and_all_for_the_rest():
    lay = rig_layout(load_scenario(FIG12).test, load_scenario(FIG12).rig)
    rows = np.zeros(10, lay.cycle.dtype)
    rows["seq"] = np.arange(10)
    rows["t"] = np.arange(10) * 1e-3
    rows["state"] = int(State.RUNNING)
    rows["state"][-2:] = int(State.RAMP_OUT)
    rows["x_num"][:8] = [0.0, 1, 1, 1, 1, 1, 1, 1]
    rows["x_num"][8:] = 50.0  # a ramp's frozen model: not tracking
    rows["f_meas"] = np.linspace(-3.0, 2.0, 10)
    rows["lateness"] = np.arange(10) * 1e-5
    rows["flags"][3] = int(Flag.LATE)
    rows["k"], rows["kr"] = -1.0, 2.0
    rows["k"][-1] = -1.5
    m = window_metrics(rows, 1e-3, law_class("mcsmd").fields)
    assert m["cycles"] == 10 and m["window"] == pytest.approx(0.01)
    assert m["tracking_rms"] == pytest.approx(np.sqrt(7 / 8)) and m["tracking_peak"] == 1.0
    assert m["force_peak"] == 3.0 and m["lateness_max"] == pytest.approx(9e-5)
    assert m["lateness_p99"] == pytest.approx(np.percentile(rows["lateness"], 99))
    assert m["misses"] == 1
    assert m["controller"]["k"] == -1.5 and m["controller"]["kr"] == 2.0
    rows["state"] = int(State.RAMP_OUT)
    rows["f_meas"][0] = np.nan  # a sensor fault: null, the reply stays JSON
    m = window_metrics(rows, 1e-3)
    assert m["tracking_rms"] is None and m["force_peak"] is None and m["controller"] == {}


def fill(host: LoopHost, layout, first: int, seqs, test_id: int) -> int:
    """Publish records with these seqs at ring indices first.. as the loop would."""
    ring = host.ring
    for i, seq in enumerate(seqs):
        rec = np.zeros(1, layout.cycle.dtype)
        rec["seq"], rec["t"], rec["state"], rec["x_num"] = seq, seq * 1e-3, 3, 1e-3
        off = ring.offset(first + i)
        ring.buf[off : off + layout.size] = rec.tobytes().ljust(layout.size, b"\0")
    ring.header[TEST_OPEN] = test_id
    ring.header[HEAD] = first + len(seqs)
    return first + len(seqs)


def test_recent_records_are_the_current_tests_last_ones_across_the_wrap():
    sc = load_scenario(FIG12)
    lay = rig_layout(sc.test, sc.rig)
    host = LoopHost(sc.rig, ring_capacity=64, event_capacity=8)
    try:
        assert host.recent_records(lay, 10, 1) is None  # nothing published
        head = fill(host, lay, 0, range(50), 1)  # test 1: 50 records
        head = fill(host, lay, head, range(40), 2)  # test 2 wraps the 64-slot ring
        rows = host.recent_records(lay, 30, 2)
        np.testing.assert_array_equal(rows["seq"], np.arange(10, 40))
        rows = host.recent_records(lay, 100, 2)  # at most half the ring, this test's only
        np.testing.assert_array_equal(rows["seq"], np.arange(8, 40))
        fill(host, lay, head, range(40, 42), 2)
        assert host.recent_records(lay, 2, 2)["seq"].tolist() == [40, 41]
        assert host.recent_records(lay, 10, 1) is None  # test 1 is no longer open
        m = host.last_second(lay, 2, ("k",))
        assert m["cycles"] == 32 and m["tracking_rms"] == pytest.approx(1e-3)
    finally:
        host.shutdown()


def test_events_are_peeked_in_order_and_lapped_ones_skipped():
    from rtht.rt.ring import EventWriter

    sc = load_scenario(FIG12)
    host = LoopHost(sc.rig, ring_capacity=64, event_capacity=8)
    try:
        writer = EventWriter(host.event_ring)
        for i in range(5):
            assert writer.emit(i, 2, f"e{i}", f"text {i}", {"i": i})
        got, cursor = host.events_since(0)
        assert [g[2] for g in got] == [f"e{i}" for i in range(5)] and cursor == 5
        assert got[0][3].startswith("text 0")
        assert host.events_since(cursor) == ([], 5)
        host.event_ring.header[1] = 5  # the logger consumed them: the ring may be reused
        for i in range(5, 20):
            writer.emit(i, 3, f"e{i}", "x")
            host.event_ring.header[1] = host.event_ring.header[0]
        got, cursor = host.events_since(cursor)
        assert cursor == 20 and [g[2] for g in got] == [f"e{i}" for i in range(13, 20)]
    finally:
        host.shutdown()


# --- the console script in a real pseudo-terminal -------------------------------------------

ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]|\x1b\][^\x07]*\x07|\r")


def read_pty(fd: int, until, limit: float = LIMIT_S) -> str:
    """Read the pty until ``until(screen text)`` holds (ANSI codes stripped) or it closes."""
    buf, end = b"", time.monotonic() + limit
    while time.monotonic() < end:
        ready, _, _ = select.select([fd], [], [], 0.2)
        if ready:
            try:
                chunk = os.read(fd, 65536)
            except OSError:  # EIO: the other side closed
                break
            if not chunk:
                break
            buf += chunk
            if until(ANSI.sub("", buf.decode("utf-8", "replace"))):
                break
    return ANSI.sub("", buf.decode("utf-8", "replace"))


@pytest.mark.slow
def test_rtht_watch_in_a_pty_shows_state_and_progress_and_leaves_the_test_alone(tmp_path):
    import fcntl
    import termios

    d = Served(tmp_path, ideal=False)
    master = proc = None
    try:
        d.start(str(FIG12), duration=20.0)
        d.wait(lambda s: s["state"] == "running" and s["counters"]["cycles"] > 0, "running")
        master, slave = os.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
        env = {**os.environ, "TERM": "xterm-256color", "COLUMNS": "120", "LINES": "40"}
        env.pop("NO_COLOR", None)
        proc = subprocess.Popen(
            [str(RTHT), "watch", "--socket", d.sock, "--interval", "0.2"],
            stdin=slave, stdout=slave, stderr=slave, env=env, start_new_session=True,
        )  # fmt: skip
        os.close(slave)
        progress = re.compile(r"\d+\.\d / 20\.0 s \(\d+\.\d %\)")
        screen = read_pty(master, lambda s: len(progress.findall(s)) >= 3 and "tracking rms" in s)
        assert "running" in screen, screen[-3000:]
        assert len(progress.findall(screen)) >= 3, screen[-3000:]  # refreshed, with progress
        assert "━" in screen and "fig12-mcsmd-case1-initial-gains-noise" in screen
        assert "tracking rms" in screen and "k -1.2" in screen and "Traceback" not in screen
        proc.send_signal(signal.SIGINT)  # Ctrl-C
        # read on until the pty closes, as a terminal does: a watch blocked writing to a
        # full pty would never get to its exit
        tail = read_pty(master, lambda s: False)
        assert proc.wait(LIMIT_S) == 0, tail
        assert "Traceback" not in tail
        st = d.status()
        assert st["state"] == "running" and st["testing"], st  # the test goes on
        assert w.status_problem(st) == ""  # the real daemon's reply has the checked shape
        st = d.wait_ended()
        assert st["state"] == "hold" and st["reason"] == "complete", st
        assert w.status_problem(st) == ""
        names = [e["name"] for e in log_of(st).events]
        assert not [n for n in names if n.startswith("command.")], names
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        if master is not None:
            with contextlib.suppress(OSError):
                os.close(master)
        assert d.close() == 0, d.stderr()
