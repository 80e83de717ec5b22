"""Naming of test logs: one MCAP per test, named by time and test, never overwritten."""

from __future__ import annotations

import time
from pathlib import Path


def new_log_path(log_dir: str | Path, test_name: str, now: float | None = None) -> Path:
    """``LOG_DIR/YYYYmmdd-HHMMSS-NAME.mcap``, with ``-2``, ``-3``... if that name is taken."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(now))
    base = Path(log_dir) / f"{stamp}-{test_name}"
    path = base.with_suffix(".mcap")
    n = 2
    while path.exists():
        path = Path(f"{base}-{n}.mcap")
        n += 1
    return path
