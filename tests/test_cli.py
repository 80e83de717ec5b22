"""The ``rtht`` command line: exit codes 0 (ran to the end), 1 (trip or fault), 2 (bad input).

Run as a real process through the installed console script wherever the exit code or the
stderr line is the thing under test.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import hal
from rtht.cli import main
from rtht.log.reader import open_log

SCENARIOS = Path(__file__).resolve().parents[1] / "sims" / "scenarios"
FIG03 = SCENARIOS / "fig03-ideal-transfer-sweep.yaml"
FIG12 = SCENARIOS / "fig12-mcsmd-case1-initial-gains-noise.yaml"
FIG03_TEXT = FIG03.read_text()
LIMITS = "limits: {stroke: 0.1, velocity: 5.0, force: 200.0, gain_bound: 50.0}"


def variant(tmp_path: Path, old: str, new: str, name: str = "variant") -> Path:
    assert old in FIG03_TEXT
    path = tmp_path / f"{name}.yaml"
    path.write_text(FIG03_TEXT.replace(old, new, 1))
    return path


def test_exit_0_when_the_test_runs_to_the_end(tmp_path, rtht_cli):
    out = tmp_path / "run.mcap"
    proc = rtht_cli("sim", FIG03, "--out", out, "--duration", "0.5")
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""  # no progress line when stderr is not a terminal
    assert "ran 500/500 cycles" in proc.stdout
    for label in ("x_num - emulated x1: NRMS", "x_num - x_meas: peak", "final gain K"):
        assert label in proc.stdout
    tripped = [line for line in proc.stdout.splitlines() if "limit tripped" in line]
    assert tripped and tripped[0].split()[-1] == "none"
    log = open_log(out)
    assert log.complete and log.cycles.size == 500
    np.testing.assert_array_equal(log.cycles["seq"], np.arange(500))
    assert log.events[-1]["name"] == "state" and "complete" in log.events[-1]["text"]
    assert set(log.metadata) >= {"test", "rig"}


def test_default_log_path_is_under_the_rig_log_dir(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the shipped rig's log_dir is the relative "logs"
    assert main(["sim", str(FIG03), "--duration", "0.1"]) == 0
    (log,) = (tmp_path / "logs").glob("*.mcap")
    assert log.name.endswith("-fig03-ideal-transfer-sweep.mcap")
    assert open_log(log).cycles.size == 100


def test_exit_1_on_a_trip_with_one_clear_line(tmp_path, rtht_cli):
    path = variant(tmp_path, LIMITS, LIMITS.replace("stroke: 0.1", "stroke: 0.005"))
    out = tmp_path / "run.mcap"
    proc = rtht_cli("sim", path, "--out", out)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    (line,) = proc.stderr.splitlines()
    assert line.startswith("STOPPED: fault.stroke_command: command beyond stroke 0.005 m")
    c = open_log(out).cycles
    assert 0 < c.size < 20_000
    np.testing.assert_array_equal(c["seq"], np.arange(c.size))
    assert np.max(np.abs(c["u"])) <= 0.005


@pytest.mark.parametrize(
    ("limit", "code"),
    [
        ("force: 200.0", "force: 0.2"),
        ("velocity: 5.0", "velocity: 0.001"),
    ],
    ids=["force", "velocity"],
)
def test_exit_1_for_other_limits(tmp_path, capsys, limit, code):
    path = variant(tmp_path, LIMITS, LIMITS.replace(limit, code))
    assert main(["sim", str(path), "--out", str(tmp_path / "run.mcap")]) == 1
    err = capsys.readouterr().err
    (line,) = err.splitlines()
    assert line.startswith(f"STOPPED: fault.{limit.split(':')[0]}")


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory) -> tuple[subprocess.CompletedProcess, Path]:
    """``rtht sim`` of a long test, sent SIGINT (Ctrl-C) once it is writing its log.

    Fig. 12, which runs stably for as long as it is asked to; not Fig. 3, whose sweep ends at
    1.5 Hz, next to the lightly damped reference rig's 1.59 Hz first mode: run past its 20 s,
    the resonance (the emulated system's too) reaches the 0.1 m stroke at about 22.5 s.
    """
    out = tmp_path_factory.mktemp("interrupt") / "run.mcap"
    exe = Path(sys.executable).with_name("rtht")
    argv = [str(exe), "sim", str(FIG12), "--out", str(out), "--duration", "3000"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(600):  # wait (up to 60 s) until the run has started writing
            if out.exists() and out.stat().st_size > 0:
                break
            time.sleep(0.1)
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return subprocess.CompletedProcess(argv, proc.returncode, stdout, stderr), out


def test_exit_1_when_interrupted(interrupted):
    proc, out = interrupted
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    (line,) = proc.stderr.splitlines()
    assert "interrupted" in line
    assert out.exists()


def test_interrupted_log_is_complete_and_consistent(interrupted):
    _, out = interrupted
    log = open_log(out)
    assert log.complete, log.error
    c = log.cycles
    assert 0 < c.size < 3_000_000
    np.testing.assert_array_equal(c["seq"], np.arange(c.size))


@pytest.mark.parametrize("duration", ["-1", "0", "inf", "nan", "1e9"])
def test_exit_2_for_a_bad_duration(tmp_path, capsys, duration):
    out = tmp_path / "run.mcap"
    assert main(["sim", str(FIG03), "--out", str(out), "--duration", duration]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("rtht: error:") and "--duration must be a number of seconds" in line
    assert not out.exists()


def test_exit_2_and_no_overwrite_when_the_log_exists(tmp_path, capsys):
    out = tmp_path / "run.mcap"
    out.write_bytes(b"precious")
    assert main(["sim", str(FIG03), "--out", str(out), "--duration", "0.1"]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert str(out) in line and "exists" in line
    assert out.read_bytes() == b"precious"


@pytest.mark.parametrize("command", ["sim", "check"])
def test_exit_2_for_an_unknown_backend(tmp_path, capsys, command):
    path = variant(tmp_path, "backend: sim", "backend: warp-drive")
    out = tmp_path / "run.mcap"
    argv = ["sim", str(path), "--out", str(out)] if command == "sim" else ["check", str(path)]
    assert main(argv) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert "unknown HAL backend 'warp-drive'" in line
    assert not out.exists()


def test_exit_2_for_a_backend_that_cannot_be_imported(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(hal.BACKENDS, "ghost", ("hal.ghost_backend_missing", "Ghost"))
    path = variant(tmp_path, "backend: sim", "backend: ghost")
    assert main(["sim", str(path), "--out", str(tmp_path / "run.mcap")]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert "ghost" in line


@pytest.mark.parametrize("argv", [[], ["launch"], ["check"], ["sim"]], ids=str)
def test_exit_2_for_usage_errors(rtht_cli, argv):
    proc = rtht_cli(*argv)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "usage: rtht" in proc.stderr


def test_check_says_ok_per_file_and_stops_at_the_first_bad_one(tmp_path, rtht_cli):
    bad = variant(tmp_path, "duration: 20.0", "duration: -20.0", name="bad")
    proc = rtht_cli("check", FIG03, bad)
    assert proc.returncode == 2
    verdicts = [line for line in proc.stdout.splitlines() if not line.startswith(" ")]
    assert verdicts == [f"{FIG03}: ok (scenario)"]
    (line,) = proc.stderr.splitlines()
    assert f"{bad}: test.duration" in line
