"""The suite itself: a killed pytest leaves no daemon, real-time loop or logger behind, and
every test has a time bound."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from daemon_util import LIMIT_S
from procs import alive

TESTS = Path(__file__).resolve().parent

INNER = '''
import json, os, time
from daemon_util import SINE_TEST, Served

def test_serves_until_killed(tmp_path):
    d = Served(tmp_path)
    d.start({**SINE_TEST, "duration": 600.0})
    d.wait_cycles(50)
    st = d.status()
    pids = [os.getpid(), d.proc.pid, st["loop_pid"]] + [p for p in [st.get("logger_pid")] if p]
    out = os.environ["PIDS_FILE"]  # a file, not a pipe: an xdist worker inherits no fds
    with open(out + ".part", "w") as f:
        f.write(json.dumps(pids))
    os.replace(out + ".part", out)
    time.sleep(600)
'''


@pytest.mark.slow
@pytest.mark.parametrize(
    "runner", [(), ("-p", "conftest", "-n", "1")], ids=["in-process", "xdist-worker"]
)
def test_a_killed_suite_leaves_no_daemon_loop_or_logger(tmp_path, runner):
    """SIGKILL to pytest mid-test (no fixture teardown runs): the daemon it started, with its
    running test's loop and logger, is gone soon after (the parent-death signal); under xdist
    the worker that ran the test too (tests/conftest.py, loaded here as a plugin)."""
    import json

    (tmp_path / "test_inner.py").write_text(textwrap.dedent(INNER))
    said = tmp_path / "pids.json"
    env = {**os.environ, "PIDS_FILE": str(said), "PYTHONPATH": str(TESTS)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *runner,
         "--timeout", "120", "--rootdir", str(tmp_path), "-c", os.devnull,
         str(tmp_path / "test_inner.py")],
        env=env, cwd=tmp_path,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    pids: list[int] = []
    try:
        end = time.monotonic() + LIMIT_S
        while not said.exists() and proc.poll() is None and time.monotonic() < end:
            time.sleep(0.1)  # until the inner test runs its daemon's test
        assert said.exists(), "the inner test never started its daemon"
        pids = json.loads(said.read_text())
        assert len(pids) >= 3 and all(map(alive, pids))
        proc.kill()  # pytest dies at once: no teardown, no reaper
        proc.wait(LIMIT_S)
        end = time.monotonic() + LIMIT_S
        while any(map(alive, pids)) and time.monotonic() < end:
            time.sleep(0.1)
        assert not [p for p in pids if alive(p)], "left behind"
    finally:
        with contextlib.suppress(ProcessLookupError):  # the inner pytest, had it hung
            os.killpg(proc.pid, signal.SIGKILL)
        for p in pids:  # never leave them to the next test, whatever happened
            with contextlib.suppress(ProcessLookupError):
                os.kill(p, signal.SIGKILL)


def test_every_test_has_a_time_bound(pytestconfig):
    """pytest-timeout is active with a finite default (pyproject's ``timeout``)."""
    assert pytestconfig.pluginmanager.hasplugin("timeout")
    bound = float(pytestconfig.getini("timeout"))
    assert 0 < bound <= 900
