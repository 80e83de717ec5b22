"""A real small filesystem for the full-disk tests: ENOSPC is the kernel's own."""

from __future__ import annotations

import contextlib
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest


@contextlib.contextmanager
def small_disk(where: Path, size: str = "64m") -> Iterator[Path]:
    """A tmpfs of ``size`` mounted at ``where`` (made here; root only, else the test is
    skipped), unmounted after, whatever happened."""
    where.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                          capture_output=True, text=True)  # fmt: skip
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs for a real full disk: {done.stderr.strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def fill(path: Path) -> None:
    """Another writer takes every free byte of the disk: ``path`` grows until ENOSPC, in
    blocks, then byte by byte to the last one."""
    with open(path, "ab", buffering=0) as fh:
        for block in (b"\0" * (1 << 16), b"\0"):
            with contextlib.suppress(OSError):
                while True:
                    fh.write(block)
