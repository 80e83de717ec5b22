"""Supervisor death is a ramp (issue 22, item 1): whatever ends ``rtht serve`` mid-test
(SIGKILL, the watchdog's SIGABRT, signals systemd sends to every process of the unit), the
orphaned loop fault-ramps to hold at the rig's rate, its logger ends the log naming
``fault.supervisor``, and a restarted daemon drives the rig only once the old loop has gone.

Real processes throughout: a real ``rtht serve`` (tests/daemon_util.py), real signals, the
real MCAP log read back. The systemd half of the story is deploy/systemd-nspawn-test.sh."""

from __future__ import annotations

import configparser
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from daemon_util import LIMIT_S, REPO, SINE_TEST, SPAWNED, Served, assert_safe, hold_of
from procs import DIE_WITH_PARENT, alive, wait_gone

from rtht.daemon.client import ClientError, request
from rtht.log.reader import open_log
from rtht.rt.host import LOG_LOCK, RIG_LOCK
from rtht.rt.loop import RigBusy, hold_rig
from rtht.safety import State

# Every test here kills a real daemon and watches its loop: the slow tier (docs/testing.md)
pytestmark = pytest.mark.slow

DT = 1e-3
FAULT_RAMP = 0.5  # s: long enough that the ramp is many cycles, whatever the command was
RAMP_RATE = 0.5  # the daemon's default: a ramp moves at most this fraction of the velocity
VELOCITY = 5.0  # daemon_util.LIMITS
# A stopped old loop (the restart test) must not trip its deadline rules first.
PATIENT_LOOP = {"lateness_bound": 600.0, "max_consecutive_misses": 10_000_000}


def _served(tmp_path: Path, **kw) -> Served:
    daemon = {"fault_ramp": FAULT_RAMP, "hold_after": 0.05}
    return Served(tmp_path, daemon=daemon, **kw)


def _running(d: Served) -> dict:
    d.start({**SINE_TEST, "duration": 60.0})
    st = d.wait_cycles(1500)  # well into the sine: the commands are away from hold
    assert st["state"] == "running", st
    return st


def assert_supervisor_ramp(log) -> None:
    """The log is complete and names fault.supervisor; from the fault on, the commands ramp
    linearly to hold at no more than ramp_rate x velocity, over at least fault_ramp, and the
    last records hold there."""
    assert log.complete
    assert_safe(log, "fault-stop", "fault.supervisor")
    c = log.cycles
    hold = hold_of(log)
    fault = np.flatnonzero(c["state"] == State.FAULT_STOP)
    assert fault.size, "no fault-stop records"
    i0 = int(fault[0])
    assert np.all(c["state"][i0:] == State.FAULT_STOP)  # nothing runs after the fault
    assert np.all(c["state"][:i0] != State.FAULT_STOP)
    max_step = RAMP_RATE * VELOCITY * DT * (1 + 1e-9)
    for name, h in zip(("u", "u_r2"), hold, strict=True):
        ramp = c[name][i0 - 1 :]  # from the last command sent while running
        steps = np.diff(ramp)
        assert np.all(np.abs(steps) <= max_step), (name, np.abs(steps).max())
        start = ramp[0]
        assert np.all(np.sign(steps) * np.sign(h - start) >= 0), name  # straight to hold
        assert ramp[-1] == h
    moving = np.flatnonzero((c["u"][i0:] != hold[0]) | (c["u_r2"][i0:] != hold[1]))
    assert moving.size >= round(FAULT_RAMP / DT) - 1  # a ramp, not a jump to hold
    assert abs(c["u_r2"][i0 - 1] - hold[1]) > 1e-4  # there was something to ramp from
    ev = next(e for e in log.events if e["name"] == "fault.supervisor")
    assert "supervisor lost" in ev["text"]
    end = [e for e in log.events if e["name"] == "state"][-1]
    assert end["details"]["reason"] == "orphaned", end
    assert end["details"]["u_end"] == hold[0] and end["details"]["u_r2_end"] == hold[1]


def test_sigkill_of_the_supervisor_ramps_to_hold_and_the_log_names_it(tmp_path):
    d = _served(tmp_path)
    st = _running(d)
    d.proc.kill()
    d.proc.wait()
    wait_gone(st["loop_pid"])
    wait_gone(st["logger_pid"])
    assert_supervisor_ramp(open_log(st["log"]))


def test_watchdog_abort_and_systemd_signals_to_every_process_still_ramp(tmp_path):
    """The watchdog's SIGABRT and a stop's SIGTERM sent to every process of the unit
    (``systemctl kill``, KillMode=control-group), the supervisor SIGKILLed: the loop and the
    logger outlive it, ramp and end the log (at af4ecec SIGABRT killed them: no ramp, a
    truncated log)."""
    d = _served(tmp_path)
    st = _running(d)
    group = os.getpgid(d.proc.pid)  # daemon, loop and logger (Served: a session of its own)
    os.killpg(group, signal.SIGABRT)
    os.killpg(group, signal.SIGTERM)
    os.killpg(group, signal.SIGHUP)
    d.proc.kill()  # an aborting daemon might still ramp out itself: make it a hard death
    d.proc.wait()
    wait_gone(st["loop_pid"])
    wait_gone(st["logger_pid"])
    assert_supervisor_ramp(open_log(st["log"]))


def _serve(tmp_path: Path, rig: Path, sock: str) -> tuple[subprocess.Popen, Path]:
    err = tmp_path / "serve2.err"
    with open(err, "w") as f:
        proc = subprocess.Popen(
            [sys.executable, "-m", "rtht.cli", "serve", "--config", str(rig), "--socket", sock],
            stdout=subprocess.DEVNULL, stderr=f, cwd=REPO, start_new_session=True,
            **DIE_WITH_PARENT,
        )  # fmt: skip
    SPAWNED.append(proc.pid)
    return proc, err


def test_a_restarted_daemon_waits_for_the_old_loop_before_driving_the_rig(tmp_path):
    d = _served(tmp_path, loop=PATIENT_LOOP)
    st = _running(d)
    old_loop = st["loop_pid"]
    os.kill(old_loop, signal.SIGSTOP)  # the old loop holds the rig as long as we like
    try:
        d.proc.kill()
        d.proc.wait()
        os.unlink(d.sock)  # what systemd's RuntimeDirectory cleanup does
        new, err = _serve(tmp_path, d.rig_path, d.sock)
        end = time.monotonic() + LIMIT_S
        while f"held by loop process {old_loop}" not in err.read_text():
            assert new.poll() is None, err.read_text()
            assert time.monotonic() < end, err.read_text()
            time.sleep(0.05)
        assert "waiting up to" in err.read_text()
        time.sleep(0.5)
        assert new.poll() is None  # waiting, neither serving nor gone
        try:
            answer = request(d.sock, {"cmd": "status"})
        except ClientError:
            answer = None
        assert answer is None, answer  # not serving beside the old loop
    finally:
        os.kill(old_loop, signal.SIGCONT)
    while True:  # the new daemon comes up only once the old loop has ended its test and gone
        try:
            s = request(d.sock, {"cmd": "status"})
            if s["state"] == "hold":
                break
        except ClientError:
            pass
        assert new.poll() is None, err.read_text()
        assert time.monotonic() < end, err.read_text()
        time.sleep(0.05)
    assert not alive(old_loop)
    assert s["loop_pid"] != old_loop
    wait_gone(st["logger_pid"])
    assert_supervisor_ramp(open_log(st["log"]))
    new.send_signal(signal.SIGTERM)
    assert new.wait(60) == 0


def _hold_in_child(path: Path) -> subprocess.Popen:
    code = (
        "import sys, time; from rtht.rt.loop import hold_rig; hold_rig(sys.argv[1], 5.0); "
        "print('held', flush=True); time.sleep(600)"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE, text=True, cwd=REPO,
        **DIE_WITH_PARENT,
    )  # fmt: skip
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_the_rig_lock_refuses_beside_its_holder_after_the_bound_and_frees_with_it(tmp_path):
    path = tmp_path / "logs" / RIG_LOCK
    holder = _hold_in_child(path)
    try:
        said: list[str] = []
        t0 = time.monotonic()
        try:
            hold_rig(str(path), 0.3, said.append)
        except RigBusy as exc:
            text = str(exc)
        else:
            raise AssertionError("took the rig lock beside its holder")
        assert time.monotonic() - t0 >= 0.3  # it waited the bound before refusing
        assert f"loop process {holder.pid}" in text and str(path) in text, text
        assert "\n" not in text
        assert len(said) == 1 and f"loop process {holder.pid}" in said[0], said
    finally:
        holder.kill()
        holder.wait()
    fd = hold_rig(str(path), 0.0)  # the kernel released it with the process
    try:
        assert path.read_text().split() == [str(os.getpid())]
    finally:
        os.close(fd)


def test_the_unit_waits_for_the_locks_and_the_live_drop_in_adds_ip():
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str
    text = (REPO / "deploy" / "rtht.service").read_text()
    lines = [ln for ln in text.splitlines() if ln.startswith("ExecStopPost=")]
    for lock in (RIG_LOCK, LOG_LOCK):  # in the installed rig's log_dir (docs/daemon.md)
        assert any(f"/var/lib/rtht/logs/{lock} " in ln and "--exclusive" in ln for ln in lines)
    unit.read_string(text)
    svc = unit["Service"]
    assert svc["KillMode"] == "mixed" and svc["SendSIGKILL"] == "yes"
    assert "ReadWritePaths" in svc and "/var/lib/rtht" in svc["ReadWritePaths"]
    base = set(svc["RestrictAddressFamilies"].split())
    assert "AF_INET" not in base
    drop = (REPO / "deploy" / "rtht.service.d" / "live.conf").read_text().splitlines()
    fams = [ln.split("=", 1)[1].split() for ln in drop if ln.startswith("RestrictAddress")]
    assert fams[0] == []  # reset first, so the list below is the whole allow list
    assert set(fams[1]) == base | {"AF_INET", "AF_INET6"}
