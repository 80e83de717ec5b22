"""The daemon's journal (issue 22, item 2): an append-only, fsynced file beside the logs of
daemon starts and ends, tests, faults and operator commands with their uid; a restarted
daemon reports the previous run's unclean end in status and in the next test's log until
``rtht ack``; ``rtht history`` lists it. Real ``rtht serve`` processes, a real socket."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from daemon_util import LIMIT_S, REPO, SINE_TEST, Served
from disk_util import fill, small_disk
from procs import wait_gone
from test_loop_defence import failing_site, serve_unconfigurable  # noqa: F401 - a fixture

from rtht.daemon.journal import JOURNAL_NAME, Journal, read_tail, unacknowledged
from rtht.log.reader import open_log
from rtht.log.schema import LEVEL_WARNING

# Every test here drives a real daemon or its journal across restarts: the slow tier
# (docs/testing.md)
pytestmark = pytest.mark.slow

SHORT = {**SINE_TEST, "duration": 0.3}
LONG = {**SINE_TEST, "duration": 30.0}  # stopped or killed long before its end


def journal(tmp_path: Path) -> list[dict]:
    path = tmp_path / "logs" / JOURNAL_NAME
    return [json.loads(line) for line in path.read_text().splitlines()]


def cli(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rtht.cli", *argv], capture_output=True,
                          text=True, cwd=REPO, timeout=LIMIT_S)  # fmt: skip


def unclean_events(log_path: str) -> list[dict]:
    return [e for e in open_log(log_path).events if e["name"] == "warning.unclean_end"]


def test_a_test_and_an_operator_stop_are_journaled_with_the_uid_and_listed(tmp_path):
    d = Served(tmp_path)
    try:
        d.start(LONG)
        d.wait_cycles(300)
        assert d.req({"cmd": "stop"})["ok"]
        st = d.wait_ended()
        listed = cli("history", "-n", "50", "--socket", d.sock, "--json")
        text = cli("history", "--socket", d.sock)
    finally:
        assert d.close() == 0
    recs = journal(tmp_path)
    kinds = [r["event"] for r in recs]
    assert kinds == ["daemon.start", "command", "test.start", "command", "test.end", "signal",
                     "daemon.end"], kinds  # fmt: skip
    start = recs[0]
    assert start["pid"] == d.proc.pid and start["unacknowledged"] == []
    assert len(start["config_digest"]) == 16 and start["version"]
    uid = os.getuid()
    assert [(r["cmd"], r["uid"]) for r in recs if r["event"] == "command"] == [
        ("start", uid), ("stop", uid)]  # fmt: skip
    assert recs[2]["test"] == "daemon-sine" and recs[2]["log"] == st["log"]
    assert recs[4]["log"] == st["log"] and recs[4]["state"] == "hold"
    assert recs[4]["reason"] == st["reason"] and recs[4]["reason"]
    assert recs[-1]["clean"] is True and recs[-1]["exit_code"] == 0
    assert recs[-1]["reason"] == "SIGTERM"
    # rtht history: the journal as it stood, most recent last
    assert listed.returncode == 0, listed.stderr
    reply = json.loads(listed.stdout)
    assert reply["ok"] and reply["records"] == recs[:5]
    assert text.returncode == 0, text.stderr
    lines = text.stdout.splitlines()
    assert len(lines) == 5 and "daemon.start" in lines[0] and "test.end" in lines[-1]
    assert f"uid={uid} cmd=stop" in lines[3]


def test_after_a_sigkill_the_unclean_end_is_reported_until_ack(tmp_path):
    d = Served(tmp_path)
    d.start(LONG)
    killed = d.wait_cycles(300)
    d.proc.kill()
    d.proc.wait()
    wait_gone(killed["loop_pid"])  # the orphaned loop ramps to hold and ends its log
    # with no daemon up, the file itself: the killed run's last record is its test's start
    path = tmp_path / "logs" / JOURNAL_NAME
    offline = cli("history", "--journal", str(path), "-n", "2", "--json")
    assert offline.returncode == 0, offline.stderr
    assert [r["event"] for r in json.loads(offline.stdout)["records"]] == ["command", "test.start"]
    d2 = Served(tmp_path)  # the same rig: log dir, journal and socket
    try:
        st = d2.status()
        u = st["unclean_end"]
        assert u["pid"] == d.proc.pid and u["unacknowledged"] == 1
        assert "no end record" in u["cause"]
        assert u["test"] == {"test": "daemon-sine", "log": killed["log"]}
        assert any(e["name"] == "daemon.unclean_end" for e in st["events"])
        shown = cli("status", "--socket", d2.sock)
        assert f"unclean  daemon pid {d.proc.pid} started" in shown.stdout, shown.stdout
        first = d2.start(SHORT)
        d2.wait_ended()
        ev = unclean_events(first["log"])
        assert len(ev) == 1 and ev[0]["level"] == LEVEL_WARNING, ev
        assert ev[0]["details"]["unclean_end"]["pid"] == d.proc.pid
        acked = cli("ack", "--socket", d2.sock)
        assert acked.returncode == 0 and "acknowledged 1 unclean end" in acked.stdout, acked
        assert d2.status()["unclean_end"] is None
        lines = cli("status", "--socket", d2.sock).stdout.splitlines()
        assert not [x for x in lines if x.startswith("unclean ")], lines
        second = d2.start(SHORT)
        d2.wait_ended()
        assert unclean_events(second["log"]) == []
    finally:
        assert d2.close() == 0
    recs = journal(tmp_path)
    ack = next(r for r in recs if r["event"] == "ack")
    assert ack["uid"] == os.getuid() and ack["acknowledged"][0]["pid"] == d.proc.pid
    # the next daemon finds nothing to report: the ack and a clean end
    assert unacknowledged(read_tail(path)) == ([], None)


def test_an_unacknowledged_unclean_end_is_carried_across_a_clean_restart(tmp_path):
    """A restart that nobody acknowledged does not forget the first run's unclean end."""
    logs = tmp_path / "logs"
    logs.mkdir()
    old = {"t": 1.0, "event": "daemon.start", "pid": 4242, "version": "x", "unacknowledged": []}
    (logs / JOURNAL_NAME).write_text(json.dumps(old) + "\n")  # killed right after its start
    d = Served(tmp_path)
    assert d.status()["unclean_end"]["pid"] == 4242
    assert d.close() == 0  # clean, but nobody ran rtht ack
    d = Served(tmp_path)
    try:
        u = d.status()["unclean_end"]
        assert u["pid"] == 4242 and u["unacknowledged"] == 1
    finally:
        assert d.close() == 0


def test_a_torn_last_line_is_skipped_and_said(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    old = [
        {"t": 1.0, "event": "daemon.start", "pid": 4242, "version": "x", "unacknowledged": []},
        {"t": 2.0, "event": "test.start", "pid": 4242, "test": "fig12", "log": "/x.mcap"},
    ]
    torn = b'{"t": 3.0, "event": "test.e'  # a write cut by the kill: no end, no newline
    (logs / JOURNAL_NAME).write_bytes(b"".join(json.dumps(r).encode() + b"\n" for r in old)
                                      + torn)  # fmt: skip
    d = Served(tmp_path)
    try:
        u = d.status()["unclean_end"]
        assert u["pid"] == 4242 and u["torn_last_line"] is True
        assert u["test"] == {"test": "fig12", "log": "/x.mcap"}
        assert u["last_record"]["event"] == "test.start"
        assert "its damaged last line (a torn write) was skipped" in d.stderr()
        listed = cli("history", "--socket", d.sock, "--json")
        shown = cli("history", "--socket", d.sock)
    finally:
        assert d.close() == 0
    reply = json.loads(listed.stdout)
    # the torn fragment stays a line of its own (the new daemon ended it), never merged
    assert reply["notes"] == ["journal: 1 damaged line(s) skipped"], reply["notes"]
    assert [r["event"] for r in reply["records"]] == [
        "daemon.start", "test.start", "daemon.start", "unclean_end"]  # fmt: skip
    assert reply["records"][2]["pid"] == d.proc.pid
    assert "rtht history: journal: 1 damaged line(s) skipped" in shown.stderr
    assert len(shown.stdout.splitlines()) == 4


def test_a_journal_that_cannot_be_written_is_one_warning_and_the_test_goes_on(tmp_path):
    (tmp_path / "logs" / JOURNAL_NAME).mkdir(parents=True)  # EISDIR at every open
    d = Served(tmp_path)
    try:
        first = d.start(SHORT)
        d.wait_ended()
        d.start(SHORT)
        st = d.wait_ended()
        assert st["state"] == "hold" and st["counters"]["tests"] == 2
        said = [e["text"] for e in st["events"] if e["name"] == "daemon.journal"]
        assert said[0].startswith("journal not read: "), said  # at start-up: its tail
        warned = [t for t in said if "records are lost" in t]  # the writes: once for them all
        assert len(warned) == 1 and "Is a directory" in warned[0] and len(said) == 2, said
        assert open_log(first["log"]).complete
    finally:
        assert d.close() == 0
    assert d.stderr().count("records are lost until it writes again") == 1


def test_a_full_disk_loses_records_said_once_and_the_journal_resumes(tmp_path):
    """A real ENOSPC (tmpfs): one warning for the streak, then 'writing again' and a
    journal.lost record counting what was lost."""
    with small_disk(tmp_path / "disk", "1m") as disk:
        filler = disk / "filler"
        fill(filler)  # before the journal's first byte: tmpfs fills whole pages
        j = Journal(disk / JOURNAL_NAME, lambda _: None)
        j.open()
        for i in range(5):
            j.record("lost", i=i)
            _settle(j)
        warned = j.warnings()
        assert len(warned) == 1 and "No space left on device" in warned[0], warned
        filler.unlink()
        j.record("after")
        j.close(LIMIT_S)
        assert j.warnings() == [f"journal {j.path}: writing again (5 record(s) lost)"]
        tail = read_tail(j.path)
    assert [r["event"] for r in tail.records] == ["journal.lost", "after"]
    assert tail.records[0]["records"] == 5 and tail.damaged == 0 and not tail.torn


def _settle(j: Journal) -> None:
    """Until the writer has taken everything queued (a history read queues behind them)."""
    assert j.tail(1).done.wait(LIMIT_S)


def test_history_refuses_bad_input_in_one_line(tmp_path):
    out = cli("history", "-n", "0", "--socket", str(tmp_path / "none.sock"))
    assert out.returncode == 2 and out.stderr == "rtht: error: -n 0: must be from 1 to 1000\n"
    out = cli("history", "--journal", str(tmp_path / "none.jsonl"))
    assert out.returncode == 2 and out.stderr.endswith("none.jsonl: no journal there\n")
    d = Served(tmp_path)
    try:
        for n in ("5", 0, 1001, True, None):
            reply = d.req({"cmd": "history", "n": n})
            assert reply == {"ok": False, "error": "history needs 'n': an integer from 1 to "
                             "1000"}, reply  # fmt: skip
        assert d.req({"cmd": "ack"}) == {"ok": True, "message": "nothing to acknowledge"}
    finally:
        assert d.close() == 0


def test_a_daemon_that_does_not_start_journals_only_that(tmp_path, failing_site):  # noqa: F811
    """Its loop never held the rig, so it judges no run: ``daemon.start_failed`` with the
    error, no start; the next daemon still reports the run before it, once."""
    logs = tmp_path / "logs"
    logs.mkdir()
    old = {"t": 1.0, "event": "daemon.start", "pid": 4242, "version": "x", "unacknowledged": []}
    (logs / JOURNAL_NAME).write_text(json.dumps(old) + "\n")
    r = serve_unconfigurable(tmp_path, failing_site)
    assert r.returncode == 2, r.stderr
    recs = journal(tmp_path)
    assert [x["event"] for x in recs] == ["daemon.start", "daemon.start_failed"], recs
    assert "loop process did not start" in recs[1]["error"]
    d = Served(tmp_path)
    try:
        u = d.status()["unclean_end"]
        assert u["pid"] == 4242 and u["unacknowledged"] == 1, u
    finally:
        assert d.close() == 0
