"""The ``rtht`` command line: exit codes 0 (ran to the end), 1 (trip or fault), 2 (bad input).

Run as a real process through the installed console script wherever the exit code or the
stderr line is the thing under test.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from daemon_util import LIMIT_S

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


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
def test_exit_1_when_interrupted(interrupted):
    proc, out = interrupted
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    (line,) = proc.stderr.splitlines()
    assert "interrupted" in line
    assert out.exists()


@pytest.mark.slow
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
def test_exit_2_for_usage_errors(rtht_main, argv):
    proc = rtht_main(*argv)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "usage: rtht" in proc.stderr


def test_check_says_ok_per_file_and_stops_at_the_first_bad_one(tmp_path, rtht_main):
    bad = variant(tmp_path, "duration: 20.0", "duration: -20.0", name="bad")
    proc = rtht_main("check", FIG03, bad)
    assert proc.returncode == 2
    verdicts = [line for line in proc.stdout.splitlines() if not line.startswith(" ")]
    assert verdicts == [f"{FIG03}: ok (scenario)"]
    (line,) = proc.stderr.splitlines()
    assert f"{bad}: test.duration" in line


# --- the client path: what it imports, and replies it cannot show ---------------------------

# What an e-stop must not wait for: the first name of a module, or a whole module's name.
HEAVY = ("numpy", "scipy", "pydantic", "hal", "sims", "yaml", "mcap", "rich.console")
HEAVY_RTHT = ("rtht.config", "rtht.yamlsafe", "rtht.log", "rtht.rt", "rtht.cycle", "rtht.replay")
# Runs ``rtht ARGS...`` in a fresh interpreter and writes its exit code and sys.modules to OUT.
PROBE = """
import json, sys
from rtht.cli import main
out = sys.argv.pop(1)
try:
    rc = main(sys.argv[1:])
except SystemExit as exc:  # --help
    rc = exc.code
with open(out, "w") as f:
    json.dump({"rc": rc, "modules": sorted(sys.modules)}, f)
"""


def heavy_modules(modules: list[str]) -> list[str]:
    return [
        m for m in modules
        if m.split(".")[0] in HEAVY or m in HEAVY or any(m.startswith(h) for h in HEAVY_RTHT)
    ]  # fmt: skip


def probe(tmp_path: Path, *argv: str) -> tuple[int, list[str], subprocess.CompletedProcess]:
    """(exit code, modules imported, the process) of ``rtht *argv`` in a fresh interpreter."""
    out = tmp_path / "probe.json"
    proc = subprocess.run(
        [sys.executable, "-c", PROBE, str(out), *argv],
        capture_output=True, text=True, timeout=LIMIT_S,
    )  # fmt: skip
    assert out.exists(), proc.stderr
    got = json.loads(out.read_text())
    return got["rc"], got["modules"], proc


class Listener:
    """A real UNIX stream socket that answers each connection's request line with the bytes
    ``answer(request)`` gives, then closes it: the far end when the client is what is under
    test (a real daemon cannot be made to send a reply of the wrong shape)."""

    def __init__(self, path: Path, answer: Callable[[dict], bytes]) -> None:
        self.path, self.answer, self.requests = str(path), answer, []
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.bind(self.path)
        self.sock.listen(8)
        self.sock.settimeout(0.1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                continue
            with conn, contextlib.suppress(OSError):
                conn.settimeout(LIMIT_S)
                buf = b""
                while b"\n" not in buf and (chunk := conn.recv(65536)):
                    buf += chunk
                req = json.loads(buf.split(b"\n", 1)[0])
                self.requests.append(req)
                conn.sendall(self.answer(req))

    def __enter__(self) -> Listener:
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(LIMIT_S)
        self.sock.close()


def line(obj: object) -> bytes:
    return json.dumps(obj).encode() + b"\n"


STATUS = {
    "ok": True, "state": "running", "test": "daemon-sine", "log": "/tmp/x.mcap", "fault": None,
    "counters": {"cycles": 1200, "planned": 2000, "misses": 0, "max_lateness": 1e-5},
    "test_time": 1.2, "duration": 2.0,
    "live": {"window": 1.0, "tracking_rms": 1e-4, "tracking_peak": 2e-4, "force_peak": 3.0,
             "lateness_p99": 2e-5, "lateness_max": 3e-5, "misses": 0,
             "controller": {"k": -1.0}},
    "events": [{"t": 1.7e9, "source": "loop", "level": "info", "name": "state", "text": "run"}],
    "rt": {"fifo": True, "priority": 80, "mlock": True, "pinned": 1, "bits": 7},
    "loop_pid": 4321, "heartbeat_age": 0.001,
}  # fmt: skip


def answers(req: dict) -> bytes:
    """As the daemon answers each client command (docs/daemon.md, "Protocol")."""
    if req["cmd"] == "status":
        return line(STATUS)
    return line({"ok": True, "message": {"estop": "e-stop", "stop": "ramp-out"}.get(req["cmd"])})


CLIENT_ARGV = [
    ["estop"], ["stop"], ["abort"], ["reset"], ["status"], ["estop", "--json"], ["--help"],
    ["estop", "--help"], ["--version"], ["ack"], ["history"], ["history", "-n", "5", "--json"],
]  # fmt: skip


@pytest.mark.parametrize("argv", CLIENT_ARGV, ids=[" ".join(a) for a in CLIENT_ARGV])
def test_the_client_path_imports_nothing_heavy(tmp_path, argv):
    """An e-stop leaves before numpy, scipy, pydantic or the HAL could load (issue 21: it
    waited 0.6-3.3 s for them). Asserted on the modules imported, not on time."""
    with Listener(tmp_path / "d.sock", answers) as d:
        rc, modules, proc = probe(tmp_path, *argv, "--socket", d.path)
    assert rc == 0, proc.stderr
    assert "rtht.cli" in modules and heavy_modules(modules) == [], heavy_modules(modules)
    if argv == ["--version"]:  # the installed package's version, on stdout
        assert proc.stdout == f"rtht {importlib.metadata.version('rtht')}\n", proc.stdout
        assert d.requests == [] and "rtht.daemon.client" not in modules
    elif "--help" not in argv:
        assert "rtht.daemon.client" in modules
        n = {"n": int(argv[2]) if argv[1:2] == ["-n"] else 20} if argv[0] == "history" else {}
        assert d.requests == [{"cmd": argv[0], **n}]  # the request did reach the socket
        assert "Traceback" not in proc.stderr
    if argv == ["status"]:
        assert proc.stdout.startswith("state    running\n")


@pytest.mark.slow
def test_start_of_a_scenario_on_a_daemon_that_reports_no_rig_names_its_rig_file(tmp_path):
    """An older daemon's status has no ``rig``: the note still says the scenario's rig section
    is ignored, and that the daemon's rig file's limits apply (no numbers to guess)."""
    scenario = FIG03  # a shipped scenario, with a rig section
    with Listener(tmp_path / "d.sock", answers) as d:
        rc, _, proc = probe(tmp_path, "start", str(scenario), "--socket", d.path)
    assert rc == 0, proc.stderr
    assert proc.stderr == (
        f"rtht start: note: {scenario}: the scenario's rig section is ignored; the limits of "
        "the daemon's rig file apply\n"
    )
    assert [r["cmd"] for r in d.requests] == ["status", "start"]
    assert d.requests[1]["test"] == str(scenario.resolve())


def test_watch_imports_rich_but_nothing_heavy(tmp_path):
    refused = line({"ok": False, "error": "permission denied"})
    with Listener(tmp_path / "d.sock", lambda req: refused) as d:
        rc, modules, proc = probe(tmp_path, "watch", "--socket", d.path)
    assert rc == 1 and "refused: permission denied" in proc.stderr
    assert d.requests == [{"cmd": "status"}] and "rich.live" in modules
    assert heavy_modules([m for m in modules if m != "rich.console"]) == []


@pytest.mark.slow
def test_other_commands_still_import_what_they_need_and_report_bad_input(tmp_path):
    """A ConfigError raised where the handler imported the config is one line, exit 2 (the
    CLI catches every RthtError in one place)."""
    bad = variant(tmp_path, "duration: 20.0", "duration: -20.0", name="bad")
    rc, modules, proc = probe(tmp_path, "check", str(bad))
    assert rc == 2 and "numpy" in modules and "rtht.config" in modules
    (err,) = proc.stderr.splitlines()
    assert err.startswith("rtht: error:") and "test.duration" in err
    rc, _, proc = probe(tmp_path, "start", str(bad), "--socket", str(tmp_path / "none.sock"))
    assert rc == 2 and "test.duration" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow
def test_rtht_estop_against_a_real_daemon_stops_the_test_importing_nothing_heavy(tmp_path):
    from daemon_util import SINE_TEST, Served

    d = Served(tmp_path)
    try:
        rc, modules, proc = probe(tmp_path, "status", "--socket", d.sock)
        assert rc == 0 and proc.stdout.startswith("state    hold\n"), proc.stderr
        d.start({**SINE_TEST, "duration": 60.0})
        d.wait_cycles(100)
        rc, modules, proc = probe(tmp_path, "estop", "--socket", d.sock)
        assert rc == 0, proc.stderr
        assert proc.stdout.startswith("rtht estop: ")
        assert heavy_modules(modules) == [], heavy_modules(modules)
        st = d.wait_ended()
        assert st["state"] == "estop" and "estop" in st["fault"], st
        rc, modules, proc = probe(tmp_path, "status", "--socket", d.sock)
        assert rc == 1 and proc.stdout.startswith("state    estop\n"), proc.stderr
        assert heavy_modules(modules) == []
    finally:
        assert d.close() == 0, d.stderr()


def _with(**fields: object) -> dict:
    return {**STATUS, **fields}


BAD_STATUS = {
    "a number as a string": (_with(heartbeat_age="0.001"), "heartbeat_age is a string"),
    "a list for an object": (_with(counters=[1200, 2000]), "counters is a list"),
    "null counters": (_with(counters=None), "counters is null"),
    "a counter as a string": (_with(counters={"cycles": "1200"}), "counters.cycles is a string"),
    "live as a list": (_with(live=[1e-4]), "live is a list"),
    "live.controller as a list": (
        _with(live={**STATUS["live"], "controller": [-1.0]}),
        "live.controller is a list",
    ),
    "a live metric as a string": (
        _with(live={**STATUS["live"], "tracking_rms": "0.1"}),
        "live.tracking_rms is a string",
    ),
    "events as an object": (_with(events={"t": 1.7e9}), "events is an object"),
    "an event that is a string": (_with(events=["boot"]), "events[0] is a string"),
    "an event's time as a string": (
        _with(events=[{**STATUS["events"][0], "t": "noon"}]),
        "events[0].t is a string",
    ),
    "rt as a string": (_with(rt="fifo"), "rt is a string"),
    "no state": ({k: v for k, v in STATUS.items() if k != "state"}, "it has no state"),
    "a null state": (_with(state=None), "state is null"),
    "a state as a list": (_with(state=["running"]), "state is a list"),
    "an integer no float can hold": (_with(duration=10**400), "duration is a number no float"),
    "ok as a string": (_with(ok="yes"), "not the rtht protocol"),
    "ok missing": ({k: v for k, v in STATUS.items() if k != "ok"}, "not the rtht protocol"),
}


@pytest.mark.slow
@pytest.mark.parametrize("command", ["status", "watch"])
@pytest.mark.parametrize("case", list(BAD_STATUS), ids=str)
def test_a_status_reply_of_the_wrong_shape_is_one_line_and_exit_2(tmp_path, command, case):
    """``rtht status``, and ``rtht watch``'s first frame, against a reply whose fields have
    other types than docs/daemon.md gives them: one line naming the field, exit 2 (issue 21:
    tracebacks, or a wrong screen and exit 0)."""
    reply, says = BAD_STATUS[case]
    with Listener(tmp_path / "d.sock", lambda req: line(reply)) as d:
        argv = [str(Path(sys.executable).with_name("rtht")), command, "--socket", d.path]
        try:
            proc = subprocess.run(argv, capture_output=True, text=True, timeout=30)
        except subprocess.TimeoutExpired:
            pytest.fail(f"rtht {command} did not end on a reply it cannot show")
    assert proc.returncode == 2, proc
    (err,) = proc.stderr.splitlines()
    assert err.startswith("rtht: error:") and says in err, err
    assert d.path in err and proc.stdout == ""


@pytest.mark.parametrize(
    ("case", "data", "says"),
    [
        ("nesting deeper than Python's stack", b"[" * 200_000 + b"\n", "not one JSON line"),
        ("half a line, then closed", b'{"ok": tr', "not one JSON line"),
        ("nothing", b"", "without a reply"),
        ("no end of line, ever more bytes", b"x" * (5 << 20), "not the daemon's"),
        ("a list", line([1, 2]), "not the rtht protocol"),
    ],
    ids=lambda v: v if isinstance(v, str) and len(v) < 40 else "",
)
def test_a_reply_that_is_not_the_protocol_is_one_line_and_exit_2(tmp_path, case, data, says):
    with Listener(tmp_path / "d.sock", lambda req: data) as d:
        proc = subprocess.run(
            [str(Path(sys.executable).with_name("rtht")), "estop", "--socket", d.path],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    assert proc.returncode == 2, proc
    (err,) = proc.stderr.splitlines()
    assert says in err and "Traceback" not in proc.stderr, err


def test_an_event_time_no_clock_can_show_is_shown_as_dashes(tmp_path):
    """A time of the right type but beyond the platform's time_t is shown, not a crash."""
    far = _with(events=[{**STATUS["events"][0], "t": 1e300}, {**STATUS["events"][0], "t": None}])
    with Listener(tmp_path / "d.sock", lambda req: line(far)) as d:
        rc, _, proc = probe(tmp_path, "status", "--socket", d.path)
    assert rc == 0, proc.stderr
    assert proc.stdout.count("event    -- info state: run") == 2
