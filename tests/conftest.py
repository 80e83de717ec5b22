"""Shared fixtures: the ``rtht`` command line, as a real process (``rtht_cli``) or in this
process (``rtht_main``), with the same result for both."""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
import warnings
from collections.abc import Callable
from pathlib import Path

import pytest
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


def _process_warning_filters() -> None:
    """The warning filters a fresh ``python`` starts with (pytest's own are not a user's)."""
    warnings.resetwarnings()
    warnings.simplefilter("default")
    for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning,
                     ResourceWarning):  # fmt: skip
        warnings.filterwarnings("ignore", category=category)


@pytest.fixture(scope="session")
def rtht_main() -> Callable[..., subprocess.CompletedProcess]:
    """``rtht_main("check", path, cwd=...)`` is ``rtht_cli`` run as ``rtht.cli.main(argv)`` in
    this process, for tests of parsing, validation and messages (no interpreter start-up, no
    import of numpy and scipy per call). Its stdout and stderr are what the process would
    print, warnings included; an exception ``main`` does not turn into an exit code fails the
    test, as its traceback would."""
    from rtht.cli import main

    def run(*args: str | Path, cwd: Path | None = None) -> subprocess.CompletedProcess:
        argv = list(map(str, args))
        out, err = io.StringIO(), io.StringIO()
        with (
            contextlib.chdir(cwd or os.getcwd()),
            contextlib.redirect_stdout(out),
            contextlib.redirect_stderr(err),
            warnings.catch_warnings(record=True) as caught,
        ):
            _process_warning_filters()
            try:
                code = main(argv)
            except SystemExit as exc:  # argparse's usage errors and --help
                code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
                if isinstance(exc.code, str):
                    print(exc.code, file=sys.stderr)
            for w in caught:  # shown as the process shows them, on its stderr
                err.write(warnings.formatwarning(w.message, w.category, w.filename, w.lineno))
        return subprocess.CompletedProcess(["rtht", *argv], code, out.getvalue(), err.getvalue())

    return run


@pytest.fixture(autouse=True)
def _reap_daemons():
    """After every test, no daemon it started (nor their loop and logger) is left running."""
    from daemon_util import SPAWNED, reap_spawned

    since = len(SPAWNED)
    yield
    reap_spawned(since)
