"""Pre-test checks declared in the rig file (issue 22, item 4): sensor bands and health, the
load cell's zero (``rtht tare``), monitor channels, the hardware e-stop chain. A daemon START
runs them on the readings while holding; a failed one refuses it in one line naming the check,
its value and its bound, and the test's log lists every check with its value.

Real daemons over their socket (tests/daemon_util.py), the real client, real logs read back."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from daemon_util import REPO, SINE_TEST, Served, log_of, rig_file

from rtht.config import ConfigError, check_rig, load_rig

pytestmark = pytest.mark.timeout(300)

ZERO = 3.0  # N: the sim load cell's zero offset (sim.load_cell_zero)


def _tare(d: Served) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "rtht.cli", "tare", "--socket", d.sock],
        capture_output=True, text=True, cwd=REPO, timeout=120,
    )  # fmt: skip


@pytest.mark.slow
def test_each_failed_check_refuses_the_start_with_its_value_and_bound(tmp_path) -> None:
    checks = {
        "bands": {"x1": {"min": 0.001, "max": 0.002}, "x2": {"min": -0.01, "max": 0.01}},
        "tare": 0.5,
        "estop_chain": True,
    }
    sim = {"load_cell_zero": ZERO, "estop_chain": "open"}  # the chain's fault: a pressed button
    d = Served(tmp_path, checks=checks, sim=sim)
    try:
        reply = d.req({"cmd": "start", "test": SINE_TEST})
        assert not reply["ok"]
        error = reply["error"]
        assert "\n" not in error and error.startswith("test refused: pre-test check failed: ")
        assert "band.x1 0 m (must be [0.001, 0.002])" in error
        assert "tare 3 N (must be |f| <= 0.5)" in error
        assert "estop_chain 0 (must be closed (1))" in error
        assert "band.x2" not in error  # the monitor within its band passed
        st = d.status()
        assert st["state"] == "hold" and st["log"] is None  # no log was opened
        assert not list((tmp_path / "logs").glob("*.mcap"))
    finally:
        d.close()


@pytest.mark.slow
def test_tare_then_start_passes_and_logs_every_check_across_a_restart(tmp_path) -> None:
    rig = {
        "checks": {"bands": {"x2": {"min": -0.01, "max": 0.01}}, "tare": 0.5,
                   "estop_chain": True},
        "sim": {"load_cell_zero": ZERO, "estop_chain": "closed"},
    }  # fmt: skip
    d = Served(tmp_path, **rig)
    try:
        refused = d.req({"cmd": "start", "test": SINE_TEST, "duration": 0.3})
        assert not refused["ok"] and "tare 3 N (must be |f| <= 0.5)" in refused["error"]
        out = _tare(d)
        assert out.returncode == 0, out.stderr
        assert "load cell zero 3 N (was 0 N)" in out.stdout
        saved = json.loads((tmp_path / "logs" / "rtht-tare.json").read_text())
        assert saved["force_offset"] == pytest.approx(ZERO)
        d.start(SINE_TEST, duration=0.3)
        busy = d.req({"cmd": "tare"})  # never while a test runs
        assert not busy["ok"] and "a test is running" in busy["error"]
        st = d.wait_ended()
        assert st["reason"] == "complete"
        log = log_of(st)
        event = next(e for e in log.events if e["name"] == "checks")
        got = {c["check"]: c for c in event["details"]["checks"]}
        assert set(got) == {"health", "band.x2", "tare", "estop_chain"}
        assert all(c["ok"] for c in got.values())
        assert got["tare"]["value"] == pytest.approx(0.0, abs=1e-9)
        assert got["estop_chain"]["value"] == 1.0
        assert abs(log.cycles["f_meas"][0]) < 0.5  # the tared force, as the cycle saw it
    finally:
        d.close()
    d = Served(tmp_path, **rig)  # the zero is kept beside the logs across a restart
    try:
        d.start(SINE_TEST, duration=0.1)
        assert d.wait_ended()["reason"] == "complete"
    finally:
        d.close()


@pytest.mark.slow
def test_a_check_on_an_undeclared_channel_stops_the_daemon_in_one_line(tmp_path) -> None:
    with pytest.raises(AssertionError, match="checks.bands: no sensor channel 'pressure'"):
        Served(tmp_path, checks={"bands": {"pressure": {"min": 1.0, "max": 2.0}}})


def test_rtht_check_refuses_a_check_no_channel_answers(tmp_path) -> None:
    path = rig_file(tmp_path, checks={"estop_chain": True})  # the sim declares no chain here
    with pytest.raises(ConfigError, match="checks.estop_chain: the sim backend declares no"):
        check_rig(load_rig(path), path)
    check_rig(load_rig(rig_file(tmp_path, checks={"estop_chain": True},
                                sim={"estop_chain": "closed"})), path)  # fmt: skip


def test_the_can_backend_applies_the_tare_at_its_force_calibration() -> None:
    from test_can import FIG12, Device, backend_for, no_emulator, on_can, rig_data

    data = no_emulator(rig_data(sensors={"f": {"signal": "LC_Force.Force", "offset": 0.5}}))
    device = Device(data["can"]["channel"])
    backend = backend_for(on_can(FIG12, data))
    try:
        backend.configure()
        device.quiet()
        untared = {}
        for force in (12.5, -2.0):
            device.send("LC_Force", Force=force, Counter=255)
            untared[force] = backend.read_holding()["f"]
        zero = untared[12.5]
        backend.set_force_tare(zero)  # as the loop does with the saved zero, after configure
        device.send("LC_Force", Force=12.5, Counter=255)
        assert backend.read_holding()["f"] == pytest.approx(0.0, abs=1e-9)
        device.send("LC_Force", Force=-2.0, Counter=255)
        assert backend.read()["f"] == pytest.approx(untared[-2.0] - zero, abs=1e-9)
        assert abs(zero) > 10.0  # the map's calibration made a reading that needed the tare
    finally:
        backend.close()
        device.close()
