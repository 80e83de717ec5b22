"""The logger process: drains the cycle and event rings into one MCAP file per test.

It runs at normal priority on the CPUs the loop does not use, writes with
:class:`rtht.log.writer.LogWriter` (zstd chunks) and flushes at least every ``flush_s`` wall
seconds, so a crash of any process loses at most that much. It ends when the loop marks the
test done (and everything before the mark is drained), or when the loop's heartbeat stops.

It tells the supervisor over a one-way pipe why it could not start (``("error", text)``: no
room on the disk for the test's expected log, a directory it cannot create), why it stopped
writing mid-test (``("fault", code, text)``: ``fault.log_disk`` when the disk is full, so
the supervisor can name the cause and ramp the test to hold), and how many cycle records the
closed file holds (``("closed", n)``: a recovery log with none is never advertised).

The log keeps :data:`~rtht.log.writer.RESERVE_S` of records allocated ahead of its end
(``LogWriter(reserve=...)``, renewed at every flush). When the disk fills, the flush that
cannot renew it reports ``fault.log_disk`` at once, with the logger still writing: the
supervisor aborts the test, and the fault ramp, the hold and the closing summary go into the
reserve, so the log ends complete, on the ramp to hold.

With a ``live`` section in the rig (read from the log metadata's resolved rig) it also serves
the records it drains to Foxglove clients (:mod:`rtht.live`): every k-th record and every
event, off the hard loop and never waiting on a client. A server that cannot start (the port
in use) is a ``warning.live`` event in the log; the test and its log go on without it.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import shutil
import signal
import struct
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import TYPE_CHECKING

from rtht.log.schema import LEVEL_ERROR, LEVEL_INFO, LEVEL_WARNING, LogLayout
from rtht.log.writer import RESERVE_S, LogWriter, reserve_bytes

from .mailbox import StatusBlock
from .ring import (
    CANCEL,
    EPOCH,
    READY,
    TEST_DONE,
    TEST_OPEN,
    Ring,
    cycle_ring,
    decode_event_slot,
    event_ring,
)
from .shm import SharedBlock

if TYPE_CHECKING:  # imported when the rig has a live section: not at start
    from rtht.live import LiveStream

FLUSH_S = 0.5
IDLE_SLEEP_S = 0.002
BATCH = 4096
LIVENESS_CHECK_NS = 50_000_000  # a heartbeat this old: is the loop process still there?
STALLED_LOOP_TIMEOUT_NS = 60_000_000_000  # alive but silent this long: give up, close the log
_SEQ = struct.Struct("<Q")
# Signals the loop and the logger ignore: their supervisor sequences them. `systemctl kill`
# (every process of the unit) or KillMode=control-group would otherwise kill them before the
# ramp to hold and the log's end; the supervisor turns Ctrl-C and SIGTERM into a STOP, and a
# dead supervisor is seen by the loop through getppid() (docs/daemon.md, "Supervisor death").
# abort() inside the process still aborts (glibc restores the default action first).
IGNORED_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGABRT)
LIVE_WARNING = "warning.live"  # = rtht.live.EVENT_WARNING (imported only with a live section)


@dataclass(frozen=True)
class LoggerSpec:
    shm_path: str
    out: str
    metadata: dict[str, str]
    layout: LogLayout  # the test's record: what each ring slot holds
    rate_hz: float
    test_id: int
    cpus: tuple[int, ...] | None = None
    flush_s: float = FLUSH_S
    resume: bool = False  # a recovery logger: the records pending are this test's, keep them
    need_bytes: int = 0  # refuse to start with less free space than this on the log's disk
    reserve_s: float = RESERVE_S  # records kept allocated ahead of the log's end (0: none)
    # a shared flock held while the log is open (the daemon): the unit's ExecStopPost waits
    # for it, so systemd's final SIGKILL never cuts a log a dead daemon's loop is ending
    log_lock: str = ""


def _alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


EXIT_NO_ROOM, EXIT_WRITE = 3, 4


def _gib(n: int) -> str:
    return f"{n / 2**30:.3g} GiB"


def logger_main(spec: LoggerSpec, reports: Connection | None = None) -> None:
    """Entry point of the logger process. It publishes ``ready`` = its test id in the cycle
    ring header once attached with the file open; ``cancel`` = its test id (the loop refused
    the START) makes it remove the empty file and exit."""
    for sig in IGNORED_SIGNALS:  # as the loop: a dead supervisor's test is logged to its end
        signal.signal(sig, signal.SIG_IGN)
    if spec.cpus:
        with contextlib.suppress(OSError):  # unpinned is fine for the logger
            os.sched_setaffinity(0, spec.cpus)

    def report(*msg: object) -> None:
        if reports is not None:
            with contextlib.suppress(OSError):
                reports.send(msg)

    out = Path(spec.out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        free = shutil.disk_usage(out.parent).free
    except OSError as exc:
        report("error", f"log_dir {out.parent}: {exc.strerror or exc}")
        raise SystemExit(EXIT_NO_ROOM) from None
    if spec.log_lock:
        with contextlib.suppress(OSError):  # best effort: the log matters more than the lock
            fd = os.open(spec.log_lock, os.O_RDONLY | os.O_CREAT | os.O_CLOEXEC, 0o660)
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)  # kept until the process ends
    if free < spec.need_bytes:
        report(
            "error",
            f"log_dir {out.parent}: {_gib(free)} free, the test's log needs up to "
            f"{_gib(spec.need_bytes)}: not started",
        )
        raise SystemExit(EXIT_NO_ROOM)
    block = SharedBlock.attach(spec.shm_path)
    try:
        drain = Drain(spec, block, report)
    except OSError as exc:
        report("error", f"{out}: cannot create the log: {exc.strerror or exc}")
        raise SystemExit(EXIT_NO_ROOM) from None
    try:
        drain.run()
    except OSError as exc:  # the disk filled (or failed) under the log: name it, then go
        full = exc.errno in (errno.ENOSPC, errno.EDQUOT)
        code = "fault.log_disk" if full else "fault.log_write"
        what = "log disk full" if full else f"log write failed ({exc.strerror or exc})"
        report("fault", code, f"{code}: {what} after {drain.writer.cycles} cycles in {out}")
        raise SystemExit(EXIT_WRITE) from None
    report("closed", drain.writer.cycles)


def _no_report(*msg: object) -> None:
    return None


class Drain:
    def __init__(
        self, spec: LoggerSpec, block: SharedBlock, report: Callable[..., None] = _no_report
    ) -> None:
        self.spec = spec
        self.report = report
        self.cycles, self.events = cycle_ring(block), event_ring(block)
        self.status = StatusBlock(block)
        self.dt_ns = 1e9 / spec.rate_hz
        reserve = reserve_bytes(spec.layout, spec.rate_hz, spec.reserve_s) if spec.reserve_s else 0
        self.writer = LogWriter(spec.out, spec.metadata, spec.layout, reserve=reserve)
        self._full_said = False
        self._loop_pid = 0  # from the status block, once read
        self.live: LiveStream | None = None  # when the rig has a live section and it started

    def _start_live(self) -> None:
        """Serve the live stream if the rig asks for it; say in the log (and on stderr) where,
        or why not. Never fails the logger."""
        from rtht.live import EVENT_STARTED, LiveError, LiveStream, live_config

        error: str | None = None
        try:
            cfg = live_config(self.spec.metadata)
        except ValueError as exc:  # a rig file validated by the supervisor: defensive
            cfg, error = None, f"bad live section: {exc}"
        if cfg is not None:
            try:
                self.live = LiveStream.start(cfg, self.spec.layout, self.spec.rate_hz)
            except LiveError as exc:
                error = str(exc)
        if self.live is not None:
            live = self.live
            text = f"Foxglove live stream on {live.url} ({live.rate_hz:g} Hz)"
            self.writer.event(time.time_ns(), LEVEL_INFO, EVENT_STARTED, text, live.details())
        elif error is not None:
            text = f"live stream not started: {error}"
            where = {"host": cfg.host, "port": cfg.port} if cfg is not None else {}
            self.writer.event(
                time.time_ns(), LEVEL_WARNING, LIVE_WARNING, text, {**where, "error": error}
            )
        else:
            return
        self.writer.flush()  # the port is in the file before the test begins
        with contextlib.suppress(OSError):
            print(f"rtht logger: {text}", file=sys.stderr, flush=True)

    def _daemon_events(self) -> None:
        """The supervisor's own events for this log, first (metadata ``daemon.events``: an
        unclean end of its previous run not yet acknowledged, from its journal)."""
        try:
            events = json.loads(self.spec.metadata.get("daemon.events") or "[]")
            for level, name, text, details in events:
                self.writer.event(time.time_ns(), int(level), str(name), str(text), details)
        except (ValueError, TypeError):  # the daemon wrote it: defensive, never fatal
            return

    def run(self) -> None:
        # Anything unread is left from a test whose logger died: not ours (unless resuming it).
        if not self.spec.resume:
            for ring in (self.cycles, self.events):
                ring.release(ring.pending()[1])
        hdr, test_id = self.cycles.header, self.spec.test_id
        self._start_live()
        self._daemon_events()
        hdr[READY] = test_id
        next_flush = time.monotonic() + self.spec.flush_s
        try:
            while True:
                done = hdr[TEST_DONE] == test_id  # read first: what precedes it is published
                n = self._drain_events()
                if hdr[TEST_OPEN] == test_id:
                    n += self._drain_cycles()
                now = time.monotonic()
                if now >= next_flush:
                    self.writer.flush()
                    next_flush = now + self.spec.flush_s
                    if self.writer.disk_full and not self._full_said:
                        self._disk_full()
                if done:
                    while self._drain_cycles():
                        pass
                    self._drain_events()
                    break
                if n:
                    continue
                if hdr[CANCEL] == test_id and hdr[TEST_OPEN] != test_id:
                    self.writer.close()
                    os.unlink(self.spec.out)
                    return
                if self._loop_lost():
                    self._drain_events()
                    self._drain_cycles()
                    self._event(
                        time.time_ns(),
                        LEVEL_ERROR,
                        "fault.loop_lost",
                        "loop process stopped answering; log ends here",
                    )
                    break
                time.sleep(IDLE_SLEEP_S)
        except OSError:
            self.writer.abandon()  # a full disk: keep what was flushed, and nothing after it
            raise
        finally:
            if self.live is not None:
                self.live.close()
        self.writer.close()

    def _disk_full(self) -> None:
        """The reserve could not be renewed: the disk is full. Say so (the supervisor aborts
        the test) and go on writing the rest of the test into the reserve."""
        self._full_said = True
        text = f"fault.log_disk: log disk full after {self.writer.cycles} cycles in {self.spec.out}"
        self.report("fault", "fault.log_disk", text)
        self._event(time.time_ns(), LEVEL_ERROR, "fault.log_disk", text.split(": ", 1)[1])
        with contextlib.suppress(OSError):
            print(f"rtht logger: {text}; the rest of the test goes into the log's reserve",
                  file=sys.stderr, flush=True)  # fmt: skip

    def _event(self, t_ns: int, level: int, name: str, message: str) -> None:
        self.writer.event(t_ns, level, name, message)
        if self.live is not None:
            self.live.event(t_ns, level, name, message)
            if self.live.error is not None:
                self._live_failed(self.live)

    def _loop_lost(self) -> bool:
        """The loop process is gone, or has not beaten for a long time. A loop that is only
        stalled (a hung read, the host holding it off) comes back and may still ramp to hold:
        those records must be logged, so a stale heartbeat alone is not enough for long."""
        try:
            st = self.status.read(timeout=0.1)
        except TimeoutError:  # the loop died or stopped inside a status write
            return not _alive(self._loop_pid)
        if st.pid:
            self._loop_pid = st.pid
        stale = time.perf_counter_ns() - st.heartbeat_ns
        if stale <= LIVENESS_CHECK_NS:
            return False
        if not _alive(self._loop_pid):  # gone: end the log now, the daemon is waiting on it
            return True
        return stale > STALLED_LOOP_TIMEOUT_NS

    def _drain_cycles(self) -> int:
        ring: Ring = self.cycles
        tail, head = ring.pending()
        if head == tail:
            return 0
        head = min(head, tail + BATCH)
        epoch = ring.header[EPOCH]  # written before the first record was published
        buf, dt_ns = ring.buf, self.dt_ns
        write = self.writer.write_record
        lay = self.spec.layout
        m0, s0, end = lay.model_offset, lay.sim_offset, lay.size
        seq_of = _SEQ.unpack_from
        base, mask, slot = ring.base, ring.mask, ring.slot
        live = self.live
        if live is None:
            for i in range(tail, head):
                off = base + (i & mask) * slot
                t = epoch + int(seq_of(buf, off + 4)[0] * dt_ns)
                # views of the slot, copied into the chunk before the slot is released
                write(t, buf[off : off + m0], buf[off + m0 : off + s0], buf[off + s0 : off + end])
        else:  # the same, and every k-th record to the live stream (which copies it at once)
            every, publish = live.every, live.record
            for i in range(tail, head):
                off = base + (i & mask) * slot
                seq = seq_of(buf, off + 4)[0]
                t = epoch + int(seq * dt_ns)
                cycle, model = buf[off : off + m0], buf[off + m0 : off + s0]
                sim = buf[off + s0 : off + end]
                write(t, cycle, model, sim)
                if not seq % every:
                    publish(t, cycle, model, sim)
            if live.error is not None:
                self._live_failed(live)
        ring.release(head)
        return head - tail

    def _live_failed(self, live: LiveStream) -> None:
        """Publishing failed: the stream stops, the log says why, the test goes on."""
        self.live = None
        live.close()
        self.writer.event(
            time.time_ns(),
            LEVEL_WARNING,
            LIVE_WARNING,
            f"live stream stopped: {live.error}",
            {"error": live.error},
        )

    def _drain_events(self) -> int:
        ring = self.events
        tail, head = ring.pending()
        for i in range(tail, head):
            t_ns, level, name, message = decode_event_slot(ring.buf, ring.offset(i))
            self._event(t_ns, level, name, message)
        ring.release(head)
        return head - tail
