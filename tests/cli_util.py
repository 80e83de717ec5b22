"""The ``rtht`` command line run in this process: ``rtht.cli.main(argv)`` with what the console
script's process would show, for tests of parsing, validation and messages (no interpreter
start-up and no numpy/scipy import per call). What only a process shows (signals, imports, the
real-time loop, the entry point itself) runs the console script: conftest's ``rtht_cli``."""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
import warnings
from pathlib import Path


def _process_warning_filters() -> None:
    """The warning filters a fresh ``python`` starts with (pytest's own are not a user's)."""
    warnings.resetwarnings()
    warnings.simplefilter("default")
    for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning,
                     ResourceWarning):  # fmt: skip
        warnings.filterwarnings("ignore", category=category)


def run_main(*args: str | Path, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """``rtht ARGS`` in-process: its stdout, its stderr (warnings included, as the process
    prints them) and its exit code. An exception ``main`` does not turn into an exit code
    propagates and fails the test, as its traceback would fail a check for one line."""
    from rtht.cli import main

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
