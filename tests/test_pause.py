"""Pause, hold and resume (issue 22, item 5): ``rtht pause`` ramps to hold in place with the
model and the adaptation frozen, ``rtht resume`` ramps back and the model goes on exactly
where it froze; the log marks both, replay leaves the paused span out of the metrics. And
``rtht watch`` shows the previous run's unclean end until ``rtht ack``. Real ``rtht serve``
processes on the simulated rig, a real socket, logs read back by the real reader."""

from __future__ import annotations

import io
import json
import time
from pathlib import Path

import numpy as np
import pytest
from daemon_util import SINE_TEST, Served, hold_of, log_of
from rich.console import Console

from rtht import config
from rtht.cli import main
from rtht.daemon.journal import JOURNAL_NAME
from rtht.log.reader import open_log
from rtht.model import NumericalModel
from rtht.replay import analyse, format_summary, load
from rtht.replay.metrics import nrms_pct, peak_abs
from rtht.safety import State
from rtht.watch import render, status_lines, watch

DT = 1e-3
MCSMD_TEST = {  # an adaptive law: its gains must freeze with the model
    **SINE_TEST,
    "name": "daemon-mcsmd",
    "duration": 2.5,
    "controller": {"kind": "mcsmd", "a_m": 40.0, "b_m": 40.0, "alpha": 5.0, "beta": 0.5,
                   "c_e": 400.0, "k0": -1.2, "kr0": 2.2},
}


def _cycles_frozen(d: Served, after: float = 1.0) -> tuple[dict, dict]:
    """Two status replies ``after`` s apart while paused (the progress must stand still)."""
    a = d.wait(lambda s: s["state"] == "paused", "paused")
    time.sleep(after)
    return a, d.status()


@pytest.fixture(scope="module")
def paused_run(tmp_path_factory):
    """One daemon (real actuators: the ramps have a distance to cover), one test paused at
    about 0.8 s and resumed; the status while paused, the replies, and the log."""
    tmp = tmp_path_factory.mktemp("paused")
    d = Served(tmp, ideal=False)
    try:
        d.start({**MCSMD_TEST})
        d.wait_cycles(800)
        paused = d.req({"cmd": "pause"})
        again = d.req({"cmd": "pause"})
        a, b = _cycles_frozen(d)
        lines = status_lines(b)
        console = Console(record=True, width=120, file=io.StringIO())
        console.print(render(b, d.sock))
        resumed = d.req({"cmd": "resume"})
        st = d.wait_ended()
    finally:
        assert d.close() == 0, d.stderr()
    journal = [json.loads(x) for x in (tmp / "logs" / JOURNAL_NAME).read_text().splitlines()]
    return {
        "paused": paused, "again": again, "while": (a, b), "lines": lines,
        "screen": console.export_text(), "resumed": resumed, "end": st,
        "log": log_of(st), "path": st["log"], "journal": journal,
    }  # fmt: skip


def _spans(state: np.ndarray) -> list[tuple[int, int]]:
    p = np.concatenate(([0], (state == int(State.PAUSED)).astype(np.int8), [0]))
    e = np.flatnonzero(np.diff(p))
    return list(zip(e[::2].tolist(), e[1::2].tolist(), strict=True))


@pytest.mark.slow
def test_pause_and_resume_continue_the_model_exactly(paused_run):
    r = paused_run
    assert r["paused"]["ok"] and r["paused"]["state"] == "paused", r["paused"]
    assert r["again"] == {"ok": False, "error": "pause refused: already paused"}
    assert r["resumed"]["ok"], r["resumed"]
    log = r["log"]
    c = log.cycles
    np.testing.assert_array_equal(c["seq"], np.arange(c.size))  # contiguous through it all
    spans = _spans(c["state"])
    assert len(spans) == 1
    a, b = spans[0]  # records a .. b-1 are paused: the ramp to hold, the hold, the ramp back
    events = {e["name"]: e for e in log.events}
    pause, resume = events["command.pause"]["details"], events["command.resume"]["details"]
    # the model's whole state and the law's numbers (its adaptive gains) at the pause equal
    # those at the resume, exactly
    assert pause["model"] == resume["model"] and len(pause["model"]) == 2
    assert pause["controller"] == resume["controller"]
    assert {"k", "kr"} <= set(pause["controller"])
    assert pause["record"] == a and resume["record"] == b
    assert resume["paused_records"] == b - a and resume["paused_from"] == a
    hold_u = hold_of(log)[0]
    # while paused: model time, the model's displacement and the gains stand still
    t_p = pause["t"]
    assert np.all(c["t"][a:b] == t_p) and c["t"][a - 1] == pytest.approx(t_p - DT, abs=1e-12)
    assert np.all(c["x_num"][a:b] == pause["model"][0] + hold_u)
    for f in ("k", "kr", "v_num"):
        assert np.all(c[f][a:b] == c[f][a]), f
    # the first record after it is the running cycle the model froze at: same time, same state
    assert c["state"][b] == int(State.RUNNING) and c["t"][b] == t_p
    assert c["x_num"][b] == c["x_num"][a] and c["v_num"][b] == c["v_num"][a]
    assert log.model["b"][b] == log.model["b"][a]
    # and from there the model goes on exactly: replayed alone over the running records with
    # the logged forces, it gives every logged x_num bit for bit (no step lost or repeated)
    test = config.TestConfig.model_validate(MCSMD_TEST)
    model = NumericalModel(test.substructure, DT)
    run = np.flatnonzero(c["state"] == int(State.RUNNING))
    assert run.size == round(MCSMD_TEST["duration"] / DT)  # every running cycle ran
    got = []
    for i in run:
        got.append(model.x + hold_u)
        model.advance(0.0, 0.0, 0.0, float(c["f_meas"][i]))
    np.testing.assert_array_equal(np.array(got), c["x_num"][run])
    # the command has no jump: the pause ramps from the last command to the measured
    # position, the resume back to the frozen command, both within the ramp rate
    assert c["u"][b - 1] == c["u"][a - 1] == pause["command"][0]
    # hold in place: at the interface's position as last measured at the pause, between the
    # readings of the cycles either side of it
    lo, hi = sorted((c["x_meas"][a - 1], c["x_meas"][a]))
    assert lo <= pause["hold"][0] <= hi
    assert pause["ramp_cycles"] > 0 and resume["ramp_cycles"] > 0
    hold_part = c["u"][a + pause["ramp_cycles"] : b - resume["ramp_cycles"]]
    assert hold_part.size > 0 and np.all(hold_part == pause["hold"][0])  # (the ramp: 0.2 s)
    step = np.abs(np.diff(c["u"][a - 1 : b + 1]))
    assert np.max(step) <= 0.5 * 5.0 * DT * (1 + 1e-9)  # daemon.ramp_rate x limits.velocity
    summary = log.events[-1]["details"]
    assert summary["reason"] == "complete" and summary["running_cycles"] == run.size


@pytest.mark.slow
def test_the_status_and_the_journal_show_the_pause(paused_run):
    a, b = paused_run["while"]
    assert a["state"] == b["state"] == "paused"
    assert a["test_time"] == b["test_time"] < a["duration"]  # the progress stands still
    assert paused_run["lines"][0] == "state    paused"
    assert "state paused" in paused_run["screen"]
    end = paused_run["end"]
    assert end["state"] == "hold" and end["test_time"] == end["duration"] == 2.5
    cmds = [(r["cmd"], r["uid"]) for r in paused_run["journal"] if r["event"] == "command"]
    assert [c for c, _ in cmds] == ["start", "pause", "pause", "resume"]
    assert all(uid is not None for _, uid in cmds)


@pytest.mark.slow
def test_replay_leaves_the_paused_span_out_of_the_metrics(paused_run):
    rp = load(paused_run["path"])
    m = analyse(rp)
    c = paused_run["log"].cycles
    keep = c["state"] != int(State.PAUSED)
    (a, b), = _spans(c["state"])
    assert m["paused"]["records"] == b - a == int((~keep).sum())
    assert m["paused"]["excluded_s"] == pytest.approx((b - a) * DT)
    assert m["paused"]["spans"][0]["first_record"] == a
    assert m["cycles"] == c.size  # the timing and the state counts still see every record
    assert m["states"]["paused"] == b - a
    x_num, x_meas = c["x_num"][keep], c["x_meas"][keep]
    assert m["tracking"]["nrms_pct"] == pytest.approx(nrms_pct(x_meas, x_num), rel=1e-12)
    assert m["tracking"]["peak_m"] == pytest.approx(peak_abs(x_meas, x_num), rel=1e-12)
    # fidelity only before the pause: the simulated reference ran on through it
    emu, before = rp.channels["emu_x1"], c["x_num"][:a]
    assert m["fidelity"]["nrms_pct"] == pytest.approx(nrms_pct(before, emu[:a]), rel=1e-12)
    assert m["fidelity"]["nrms_pct"] != pytest.approx(
        nrms_pct(x_num, emu[keep]), rel=1e-6
    )  # the records after the resume would count the pause
    with_pause = nrms_pct(c["x_meas"], c["x_num"])
    assert m["tracking"]["nrms_pct"] != pytest.approx(with_pause, rel=1e-6)  # it matters
    assert m["gains"]["k_final"] == c["k"][-1]
    text = format_summary(m)
    line = next(x for x in text.splitlines() if x.strip().startswith("paused"))
    assert f"({b - a} records) excluded" in line and "1 span(s)" in line


@pytest.mark.slow
def test_a_stop_while_paused_ramps_out_to_hold(tmp_path):
    d = Served(tmp_path, ideal=False)
    try:
        d.start({**SINE_TEST, "duration": 20.0})
        d.wait_cycles(600)
        assert d.req({"cmd": "pause"})["ok"]
        d.wait(lambda s: s["state"] == "paused", "paused")
        stopped = d.req({"cmd": "stop"})
        st = d.wait_ended()
        d.start({**SINE_TEST, "duration": 0.3})  # the next test's progress owes nothing to it
        nxt = d.wait_ended()
    finally:
        assert d.close() == 0, d.stderr()
    assert stopped["ok"], stopped
    log = open_log(st["log"])
    c = log.cycles
    assert State(int(c["state"][-1])) == State.HOLD
    assert log.events[-1]["details"]["reason"] == "stop"
    assert c["u"][-1] == hold_of(log)[0]
    assert int(State.PAUSED) in c["state"] and int(State.RAMP_OUT) in c["state"]
    assert st["test_time"] < 1.0  # the progress stopped where the pause began
    assert nxt["test_time"] == nxt["duration"] == 0.3 and nxt["state"] == "hold"


@pytest.mark.slow
def test_pause_and_resume_are_refused_when_not_applicable(tmp_path, capsys):
    d = Served(tmp_path)
    try:
        for cmd in ("pause", "resume"):  # no test
            assert d.req({"cmd": cmd}) == {"ok": False, "error": f"{cmd} refused: no test running"}
        assert main([cmd, "--socket", d.sock]) == 1  # the real client: one line, exit 1
        assert capsys.readouterr().err == "rtht resume: refused: resume refused: no test running\n"
        d.start({**SINE_TEST, "duration": 20.0})
        d.wait_cycles(200)
        assert d.req({"cmd": "resume"}) == {"ok": False, "error": "resume refused: not paused"}
        assert main(["pause", "--socket", d.sock]) == 0
        assert capsys.readouterr().out.startswith("rtht pause: paused at t=")
        assert d.req({"cmd": "start", "test": SINE_TEST})["error"].startswith(
            "cannot start in state paused")
        assert d.req({"cmd": "abort"})["ok"]  # paused, then faulted: fault-stop
        st = d.wait_ended()
        assert st["state"] == "fault-stop"
        assert d.req({"cmd": "pause"}) == {"ok": False, "error": "pause refused: no test running"}
    finally:
        assert d.close() == 0, d.stderr()
    c = open_log(st["log"]).cycles
    assert State(int(c["state"][-1])) == State.FAULT_STOP  # an abort while paused fault-ramps


@pytest.mark.slow
def test_watch_shows_the_previous_runs_unclean_end_until_ack(tmp_path):
    """A journal whose last daemon start has no end (the daemon was killed): the next
    daemon reports it; ``rtht watch`` draws it, as ``rtht status`` prints it, until ack."""
    logs = tmp_path / "logs"
    logs.mkdir()
    killed = {"t": time.time() - 60, "event": "daemon.start", "pid": 424242, "version": "x",
              "unacknowledged": []}  # fmt: skip
    (logs / JOURNAL_NAME).write_text(json.dumps(killed) + "\n")
    d = Served(tmp_path)
    try:
        shown = _watched(d.sock)
        status = status_lines(d.status())
        assert d.req({"cmd": "ack"})["ok"]
        after = _watched(d.sock)
    finally:
        assert d.close() == 0, d.stderr()
    assert "unclean end: daemon pid 424242 started" in shown, shown
    assert "acknowledge it: rtht ack" in shown
    assert status[-1].startswith("unclean  daemon pid 424242 started")
    assert "unclean end:" not in after and "acknowledge it" not in after, after


def _watched(sock: str) -> str:
    console = Console(record=True, width=200, file=io.StringIO())
    assert watch(sock, 0.05, console=console, frames=1) == 0
    return console.export_text()


def test_an_old_log_has_no_paused_key():
    """Logs from before pauses replay to the same keys (the pinned v1 fixture is the full
    check, in tests/test_pinned.py)."""
    fixture = Path(__file__).parent / "fixtures"
    logs = sorted(fixture.glob("*.mcap"))
    assert logs
    assert all("paused" not in analyse(load(p)) for p in logs)
