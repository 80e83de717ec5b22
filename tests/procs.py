"""Processes the tests start die with the test process: a killed or timed-out suite leaves no
daemon, real-time loop or logger behind (the daemon's loop and logger already follow their
supervisor: they watch ``getppid()``)."""

from __future__ import annotations

import ctypes
import signal
import time

_PR_SET_PDEATHSIG = 1
_libc = ctypes.CDLL(None, use_errno=True)


def die_with_parent() -> None:
    """``preexec_fn`` for ``subprocess``: SIGTERM to the child when its parent dies, so a
    daemon shuts down as it does under ``systemctl stop`` (ramp out, log closed). The kernel
    ties this to the spawning *thread*: spawn from the test's own thread."""
    if _libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG)")


#: keyword arguments for every ``subprocess`` call that starts a daemon or a loop
DIE_WITH_PARENT = {"preexec_fn": die_with_parent}


def alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie does not)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def wait_gone(pid: int, limit: float = 120.0) -> None:
    """Wait until ``pid`` has ended; fail after ``limit`` seconds (no timing claim)."""
    end = time.monotonic() + limit
    while alive(pid):
        assert time.monotonic() < end, f"process {pid} never ended"
        time.sleep(0.05)
