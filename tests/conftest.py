"""Shared fixtures: the ``rtht`` command line, as a real process (``rtht_cli``) or in this
process (``rtht_main``), with the same result for both."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from cli_util import run_main
from procs import DIE_WITH_PARENT

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "sims" / "scenarios"


@pytest.fixture(scope="session")
def rtht_cli() -> Callable[..., subprocess.CompletedProcess]:
    """``rtht_cli("check", path, cwd=...)`` runs the console script beside this interpreter:
    for what only a process shows (signals, imports, the real-time loop, the entry point)."""
    exe = Path(sys.executable).with_name("rtht")
    assert exe.exists(), f"{exe}: install the package (pip install -e '.[test]')"

    def run(*args: str | Path, cwd: Path | None = None) -> subprocess.CompletedProcess:
        return subprocess.run(
            [str(exe), *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=600,
            **DIE_WITH_PARENT,
        )

    return run


@pytest.fixture(scope="session")
def rtht_main() -> Callable[..., subprocess.CompletedProcess]:
    """``rtht_main("check", path, cwd=...)``: ``rtht_cli``'s result from ``rtht.cli.main`` run
    in this process (tests/cli_util.py), for tests of parsing, validation and messages."""
    return run_main


@pytest.fixture(autouse=True)
def _reap_daemons():
    """After every test, no daemon it started (nor their loop and logger) is left running."""
    from daemon_util import SPAWNED, reap_spawned

    since = len(SPAWNED)
    yield
    reap_spawned(since)
