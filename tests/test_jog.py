"""Jog (issue 22, item 5): ``rtht jog --to X --rate V`` moves one actuator between tests,
under the interlocks, bounded by the stroke and ``daemon.jog_rate``; refused during a test;
ended by ``rtht stop`` or ``rtht estop``; journaled. Real ``rtht serve`` processes on the
simulated rig, a real socket, the real client."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest
from daemon_util import LIMIT_S, LIMITS, REPO, SINE_TEST, Served, hold_of, log_of
from procs import DIE_WITH_PARENT

from rtht.cli import main
from rtht.daemon.journal import JOURNAL_NAME

# Every test here jogs a real daemon's rig: the slow tier (docs/testing.md)
pytestmark = pytest.mark.slow

RATE = 0.05  # the default jog_rate on these rigs: 1 % of limits.velocity (5 m/s)


def _journal(tmp_path) -> list[dict]:
    return [json.loads(x) for x in (tmp_path / "logs" / JOURNAL_NAME).read_text().splitlines()]


def _jog(d: Served, **kw) -> dict:
    return d.req({"cmd": "jog", "actuator": "interface", **kw})


def test_a_jog_moves_the_actuator_and_the_next_test_holds_there(tmp_path, capsys):
    # ideal actuators (the position read is the command), and the sim not restarted at a
    # START (sim.reset_at_start), as a real rig is not: the test starts where the jog left it
    d = Served(tmp_path, sim={"reset_at_start": False})
    try:
        assert main(["jog", "--to", "0.012", "--rate", "0.04", "--socket", d.sock]) == 0
        out = capsys.readouterr().out.splitlines()
        assert out[0].startswith("rtht jog: the interface actuator from 0 m to 0.012 m at "
                                 "0.04 m/s"), out  # fmt: skip
        assert out[-1] == "rtht jog: reached at 0.012 m", out
        st = d.status()
        assert st["state"] == "hold" and st["jog"]["result"] == "reached"
        assert st["jog"]["position"] == 0.012 and st["jog"]["max_rate"] == RATE
        d.start({**SINE_TEST, "duration": 0.2})
        end = d.wait_ended()
        assert main(["jog", "--to", "-0.004", "--rate", "0.05", "--actuator", "excitation",
                     "--socket", d.sock]) == 0  # fmt: skip
        capsys.readouterr()
        d.start({**SINE_TEST, "duration": 0.2})
        end2 = d.wait_ended()
    finally:
        assert d.close() == 0, d.stderr()
    assert hold_of(log_of(end))[0] == 0.012  # the test ran from where the jog left the rod
    hold = hold_of(log_of(end2))
    assert hold[1] == -0.004  # the excitation actuator moved, the interface one held
    assert abs(hold[0] - log_of(end).cycles["u"][-1]) < 1e-12
    recs = _journal(tmp_path)
    jogs = [r for r in recs if r["event"] == "command" and r["cmd"] == "jog"]
    assert [(r["to"], r["rate"], r["actuator"]) for r in jogs] == [
        (0.012, 0.04, "interface"), (-0.004, 0.05, "excitation")]
    assert all(r["uid"] is not None for r in jogs)
    ends = [r for r in recs if r["event"] == "jog.end"]
    assert [(r["result"], r["position"]) for r in ends] == [("reached", 0.012), ("reached", -0.004)]


def test_a_jog_is_bounded_by_the_stroke_and_the_rigs_jog_rate(tmp_path):
    d = Served(tmp_path, daemon={"jog_rate": 0.02})
    try:
        beyond = _jog(d, to=LIMITS["stroke"] + 0.001, rate=0.01)
        fast = _jog(d, to=0.01, rate=0.021)
        still = _jog(d, to=0.01, rate=0.0)
        bad = _jog(d, to="far", rate=0.01)
        st = d.status()
    finally:
        assert d.close() == 0, d.stderr()
    assert beyond == {"ok": False, "error": "jog refused: --to 0.101 m lies beyond the stroke "
                      "(+/-0.1 m, limits.stroke)"}  # fmt: skip
    assert fast == {"ok": False, "error": "jog refused: --rate 0.021 m/s: must be above 0 and "
                    "at most 0.02 m/s (daemon.jog_rate)"}  # fmt: skip
    assert still["ok"] is False and "must be above 0" in still["error"]
    assert bad == {"ok": False, "error": "jog needs 'to' (m) and 'rate' (m/s): numbers"}
    assert st["state"] == "hold" and st["jog"] is None  # nothing moved


def test_a_jog_is_refused_during_a_test_and_a_test_during_a_jog(tmp_path):
    d = Served(tmp_path)
    try:
        d.start({**SINE_TEST, "duration": 20.0})
        d.wait_cycles(100)
        during = _jog(d, to=0.01, rate=0.01)
        assert d.req({"cmd": "stop"})["ok"]
        d.wait_ended()
        assert _jog(d, to=0.05, rate=0.005)["ok"]  # 10 s: long enough to be met moving
        d.wait(lambda s: s["state"] == "jog", "jogging")
        start = d.req({"cmd": "start", "test": SINE_TEST})
        tare = d.req({"cmd": "tare"})
        stopped = d.req({"cmd": "stop"})
        st = d.wait(lambda s: s["state"] == "hold", "holding again")
    finally:
        assert d.close() == 0, d.stderr()
    assert during == {"ok": False, "error": "jog refused: a test is running"}
    assert start == {"ok": False, "error": "cannot start in state jog"}
    assert tare == {"ok": False, "error": "a jog is running: rtht stop ends it"}
    assert stopped["ok"] and stopped["message"].startswith("jog stopped at "), stopped
    assert st["jog"]["result"] == "stopped" and 0.0 < st["jog"]["position"] < 0.05
    assert st["fault"] is None  # a stop is no fault: the next test may start


def test_an_interrupted_client_stops_its_jog_and_an_estop_ends_one(tmp_path):
    d = Served(tmp_path)
    try:
        client = subprocess.Popen(
            [sys.executable, "-m", "rtht.cli", "jog", "--to", "0.05", "--rate", "0.005",
             "--socket", d.sock], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            cwd=REPO, **DIE_WITH_PARENT)  # fmt: skip
        assert client.stdout.readline().startswith("rtht jog: the interface actuator")
        client.send_signal(signal.SIGINT)  # Ctrl-C: as letting go of a jog pendant
        out, err = client.communicate(timeout=LIMIT_S)
        st = d.wait(lambda s: s["state"] == "hold", "holding")
        assert _jog(d, to=0.03, rate=0.005)["ok"]  # 6 s
        d.wait(lambda s: s["state"] == "jog", "jogging again")
        e = d.req({"cmd": "estop"})
        after = d.wait(lambda s: s["state"] == "estop" and not s["jog"]["active"], "e-stopped")
        refused = _jog(d, to=0.0, rate=0.005)
    finally:
        assert d.close() == 0, d.stderr()
    assert client.returncode == 1 and err.startswith("rtht jog: interrupted: jog stopped at "), err
    assert st["jog"]["result"] == "stopped" and 0.0 < st["jog"]["position"] < 0.05
    assert e["ok"] and after["jog"]["result"] == "estop"
    assert refused["ok"] is False and refused["error"].startswith("jog refused: in state estop")


def test_a_jog_that_trips_an_interlock_stops_there_and_latches_the_fault(tmp_path):
    """The specimen's spring pushes back as the rod moves: past limits.force the jog stops
    with the cycle's values, and the rig needs a reset before the next test."""
    d = Served(tmp_path, limits={"force": 0.5})
    try:
        reply = _jog(d, to=0.09, rate=0.05)
        st = d.wait(lambda s: s["state"] != "jog" and s["jog"]["result"], "the jog's end")
        start = d.req({"cmd": "start", "test": SINE_TEST})
        reset = d.req({"cmd": "reset"})
        st2 = d.status()
    finally:
        assert d.close() == 0, d.stderr()
    assert reply["ok"], reply
    assert st["state"] == "fault-stop" and st["jog"]["result"] == "trip"
    assert st["fault"].startswith("fault.force: jog: force beyond 0.5 N (f_meas="), st["fault"]
    assert 0.0 < st["jog"]["position"] < 0.09
    assert start["ok"] is False and "reset first" in start["error"]
    assert reset["ok"] and st2["state"] == "hold"
    ends = [r for r in _journal(tmp_path) if r["event"] == "jog.end"]
    assert ends[-1]["result"] == "trip" and ends[-1]["fault"] == st["fault"]
