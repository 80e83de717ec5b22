"""One shared-memory file holding every block the supervisor, loop and logger share.

A plain file in /dev/shm mapped with ``mmap`` (not :mod:`multiprocessing.shared_memory`, whose
resource tracker unlinks blocks behind the owner's back when a child exits). The file begins
with its own layout, so a process attaches knowing only the path. Regions, all 64-byte aligned:

- mailbox: supervisor -> loop commands (:mod:`rtht.rt.mailbox`);
- status: loop -> anyone, seqlock-protected (:mod:`rtht.rt.mailbox`);
- cycle ring: loop -> logger, one fixed-size slot per cycle (:mod:`rtht.rt.ring`);
- event ring: loop -> logger, rare variable-length events in fixed slots.
"""

from __future__ import annotations

import mmap
import os
import secrets
import tempfile
from dataclasses import dataclass
from pathlib import Path

MAGIC = 0x31_5448_5452  # "RTHT1"
HEADER_WORDS = 8  # magic, ring_capacity, ring_slot, event_capacity, event_slot, ...

MAILBOX_WORDS = 8
MAILBOX_DATA = 64 * 1024
STATUS_WORDS = 32
STATUS_REPLY = 1024
RING_HEADER_WORDS = 8

SHM_DIR = Path("/dev/shm") if os.path.isdir("/dev/shm") else Path(tempfile.gettempdir())


def _align(n: int) -> int:
    return (n + 63) & ~63


@dataclass(frozen=True)
class Layout:
    ring_capacity: int
    ring_slot: int
    event_capacity: int
    event_slot: int

    @property
    def mailbox(self) -> int:
        return 64

    @property
    def status(self) -> int:
        return _align(self.mailbox + MAILBOX_WORDS * 8 + MAILBOX_DATA)

    @property
    def ring(self) -> int:
        return _align(self.status + STATUS_WORDS * 8 + STATUS_REPLY)

    @property
    def events(self) -> int:
        return _align(self.ring + RING_HEADER_WORDS * 8 + self.ring_capacity * self.ring_slot)

    @property
    def size(self) -> int:
        return _align(self.events + RING_HEADER_WORDS * 8 + self.event_capacity * self.event_slot)


class SharedBlock:
    """The mapped file. ``create`` in the supervisor; ``attach`` in the loop and the logger."""

    def __init__(self, path: Path, fd: int, layout: Layout, owner: bool) -> None:
        self.path, self.layout, self.owner = path, layout, owner
        self._mm = mmap.mmap(fd, layout.size)
        os.close(fd)
        self.buf = memoryview(self._mm)

    @classmethod
    def create(cls, layout: Layout, prefix: str = "rtht") -> SharedBlock:
        for cap in (layout.ring_capacity, layout.event_capacity):
            if cap < 2 or cap & (cap - 1):
                raise ValueError(f"ring capacity must be a power of two, got {cap}")
        path = SHM_DIR / f"{prefix}-{os.getpid()}-{secrets.token_hex(4)}"
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            # allocated now: a full tmpfs is ENOSPC here, not SIGBUS at the first touch later
            os.posix_fallocate(fd, 0, layout.size)
        except BaseException:
            os.close(fd)
            path.unlink()
            raise
        block = cls(path, fd, layout, owner=True)
        head = block.words(0, HEADER_WORDS)
        head[1], head[2] = layout.ring_capacity, layout.ring_slot
        head[3], head[4] = layout.event_capacity, layout.event_slot
        head[0] = MAGIC  # last: an attacher that sees the magic sees the layout
        return block

    @classmethod
    def attach(cls, path: str | Path) -> SharedBlock:
        path = Path(path)
        fd = os.open(path, os.O_RDWR)
        with open(path, "rb") as f:
            raw = f.read(HEADER_WORDS * 8)
        words = memoryview(raw).cast("Q")
        if len(raw) < HEADER_WORDS * 8 or words[0] != MAGIC:
            os.close(fd)
            raise ValueError(f"{path}: not an rtht shared block")
        return cls(path, fd, Layout(*words[1:5]), owner=False)

    def words(self, offset: int, count: int) -> memoryview:
        """``count`` unsigned 64-bit words at ``offset`` (aligned single stores on x86-64)."""
        return self.buf[offset : offset + 8 * count].cast("Q")

    def close(self) -> None:
        """Unmap; the owner also removes the file. Views handed out must be released first."""
        try:
            self.buf.release()
            self._mm.close()
        except BufferError:
            pass  # a view is still alive; the mapping goes with the process
        if self.owner:
            self.path.unlink(missing_ok=True)


def remove_stale(prefix: str = "rtht") -> list[Path]:
    """Remove blocks left by supervisors that were killed (their pid no longer exists)."""
    removed = []
    for p in SHM_DIR.glob(f"{prefix}-*-*"):
        try:
            pid = int(p.name.split("-")[1])
        except (IndexError, ValueError):
            continue
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            p.unlink(missing_ok=True)
            removed.append(p)
        except PermissionError:
            pass
    return removed
