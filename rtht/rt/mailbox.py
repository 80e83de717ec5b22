"""Supervisor <-> loop: a command mailbox and a status block, both in shared memory.

Neither side ever waits on a lock the other holds. The mailbox is one slot: the supervisor
writes the argument bytes, then the code, then bumps ``seq``; the loop polls ``seq`` once per
cycle (one load) and acknowledges by publishing ``cmd_ack = seq`` in the status block. One
supervisor per loop, which never posts over a command not yet acknowledged
(:class:`rtht.rt.host.LoopHost` queues behind it).

E-stop does not wait for the slot: it is its own counter word (``estop``), which the loop
compares once per cycle, at every idle poll and just before a test starts, and acknowledges in
the status word ``estop_ack``. A START the supervisor no longer wants (an operator's stop or
abort while the loop builds it) is named in the ``withdraw`` word; the loop checks it, the
e-stop counter and the START's own deadline after the build and refuses the START if any says
so, so a START either runs with its logger or never runs.

The status block is a seqlock: the loop makes ``lock`` odd, writes the words, makes it even
again. A reader copies the words and retries if ``lock`` was odd or changed meanwhile, so
reading status costs the loop nothing and never blocks it. Word layout: see ``STATUS_FIELDS``.
Words written once per test or per process (``ramp_in``, ``run_end``, ``rt_cpu``,
``rt_priority``) add nothing to a cycle; the last second's metrics are not here at all: the
supervisor computes them from the records in the cycle ring (:meth:`LoopHost.last_second`).
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass
from enum import IntEnum

from .shm import MAILBOX_DATA, MAILBOX_WORDS, STATUS_REPLY, STATUS_WORDS, SharedBlock


class Command(IntEnum):
    NONE = 0
    START = 1  # argument: JSON {"test": {...TestConfig...}, "duration": s|null, "test_id": n}
    STOP = 2  # end the running test now, normally (hold); argument: the cause, UTF-8
    ABORT = 3  # end the running test now as a fault-stop; argument: the cause, UTF-8
    # 4 was ESTOP: e-stop is the mailbox's own word now (Mailbox.estop), never queued
    SHUTDOWN = 5  # end any test, close the HAL, exit the loop process
    TARE = 6  # between tests: the held force reading becomes the load cell's zero (rtht tare)
    PAUSE = 7  # in a test: ramp to hold in place, the model and the adaptation frozen
    RESUME = 8  # in a paused test: ramp back to the frozen command, the model continues
    JOG = 9  # between tests: move one actuator; argument JSON {"to": m, "rate": m/s, "actuator"}


class Phase(IntEnum):
    """The loop process's own lifecycle (the test's safety state is ``state``)."""

    STARTING = 0
    READY = 1  # HAL configured, waiting for START
    TESTING = 2
    EXITED = 3
    FAILED = 4  # could not start (see reply)


class Result(IntEnum):
    OK = 0
    REJECTED = 1  # not allowed now (e.g. START while testing or after e-stop)
    BAD_ARGUMENT = 2  # START with a test that does not validate (reply says why)


# Status words, in order. Times in ns; heartbeat on CLOCK_MONOTONIC, t0 on the wall clock.
STATUS_FIELDS = (
    "lock",
    "phase",
    "state",
    "test_id",
    "cycle",
    "planned",
    "misses",
    "max_lateness_ns",
    "overflows",
    "event_overflows",
    "last_fault",
    "heartbeat_ns",
    "cmd_ack",
    "cmd_result",
    "rt",
    "pid",
    "t0_ns",
    "reply_len",
    "reason",
    "fault_len",
    "estop_ack",
    "ramp_in",
    "run_end",
    "rt_cpu",
    "rt_priority",
    "pause_from",
    "paused",
    "jog_end",
    "jog_result",
    "jog_pos",
    "jog_flags",
)
(
    _LOCK,
    PHASE,
    STATE,
    TEST_ID,
    CYCLE,
    PLANNED,
    MISSES,
    MAX_LATENESS,
    OVERFLOWS,
    EVENT_OVERFLOWS,
    LAST_FAULT,
    HEARTBEAT,
    CMD_ACK,
    CMD_RESULT,
    RT,
    PID,
    T0,
    REPLY_LEN,
    REASON,
    FAULT_LEN,
    ESTOP_ACK,
    RAMP_IN,
    RUN_END,
    RT_CPU,
    RT_PRIORITY,
    PAUSE_FROM,
    PAUSED,
    JOG_END,
    JOG_RESULT,
    JOG_POS,
    JOG_FLAGS,
) = range(len(STATUS_FIELDS))
assert len(STATUS_FIELDS) <= STATUS_WORDS

# rt bits: which privileges the loop got
RT_FIFO, RT_MLOCK, RT_PINNED = 1, 2, 4


def spell_rt(bits: int, cpu: int | None = None, priority: int = 0) -> dict[str, object]:
    """The ``rt`` bits spelled out: ``{"fifo": bool, "priority": n, "mlock": bool, "pinned":
    the CPU (None: not pinned), "bits": n}`` (the daemon's status, ``rtht watch``)."""
    fifo = bool(bits & RT_FIFO)
    return {
        "fifo": fifo,
        "priority": priority if fifo else 0,
        "mlock": bool(bits & RT_MLOCK),
        "pinned": cpu if bits & RT_PINNED else None,
        "bits": bits,
    }


_SEQ, _CODE, _LEN, ESTOP_WORD, WITHDRAW_WORD = 0, 1, 2, 3, 4
REPLY_MAX = STATUS_REPLY // 2  # the first half holds the command reply, the second the fault

# Why the last test ended (status word ``reason``); the daemon shows it with the fault text.
REASONS = (
    "",
    "complete",
    "stop",
    "abort",
    "estop",
    "trip",
    "lateness",
    "misses",
    "orphaned",
    "shutdown",
)


# Why the last jog ended (status word ``jog_result``).
JOG_RESULTS = ("", "reached", "stopped", "trip", "estop", "orphaned", "shutdown", "internal")


def float_bits(x: float) -> int:
    """A float as a status word (its IEEE bits)."""
    return int.from_bytes(struct.pack("<d", x), "little")


def bits_float(w: int) -> float:
    return struct.unpack("<d", int(w).to_bytes(8, "little"))[0]


@dataclass(frozen=True)
class Status:
    phase: Phase
    state: int
    test_id: int
    cycle: int
    planned: int
    misses: int
    max_lateness_ns: int
    overflows: int
    event_overflows: int
    last_fault: int
    heartbeat_ns: int
    cmd_ack: int
    cmd_result: int
    rt: int
    pid: int
    t0_ns: int
    reply: str
    reason: str = ""  # why the last test ended (REASONS)
    fault: str = ""  # the last fault's text, with the values that tripped it
    estop_ack: int = 0  # the e-stop counter the loop has acted on
    ramp_in: int = 0  # the test's ramp-in records: its running cycles begin there
    run_end: int = 0  # 1 + the records when the running phase ended (stop, fault, end); 0: not yet
    rt_cpu: int | None = None  # the CPU the loop is pinned to (None: not pinned)
    rt_priority: int = 0  # its SCHED_FIFO priority (0: not granted)
    pause_from: int = 0  # 1 + the record the current (or last unresumed) pause began at; 0: none
    paused: int = 0  # records of the test's resumed pauses (its ramps and holds)
    jog_end: int = 0  # jogs ended so far (the supervisor sees a jog end when it changes)
    jog_result: int = 0  # why the last jog ended (JOG_RESULTS)
    jog_pos: float = math.nan  # where its actuator's command ended (m)
    jog_flags: int = 0  # the interlock flags that tripped it (Flag), 0: none

    @property
    def running_cycles(self) -> int:
        """Running cycles done so far (the test's progress; ramps, holds and pauses
        excluded)."""
        end = self.run_end - 1 if self.run_end else self.cycle
        if self.pause_from:
            end = min(end, self.pause_from - 1)
        return max(0, min(end, self.cycle, self.planned) - self.ramp_in - self.paused)

    @property
    def test_cycles(self) -> int:
        """The test's planned running cycles (its duration at the rate)."""
        return max(0, self.planned - self.ramp_in - self.paused)


class Mailbox:
    def __init__(self, block: SharedBlock) -> None:
        off = block.layout.mailbox
        self.words = block.words(off, MAILBOX_WORDS)
        self.data = block.buf[off + MAILBOX_WORDS * 8 : off + MAILBOX_WORDS * 8 + MAILBOX_DATA]

    # supervisor side
    def post(self, code: Command, arg: bytes = b"") -> int:
        """Write a command and return its sequence number (the caller checks the ack)."""
        if len(arg) > MAILBOX_DATA:
            raise ValueError(f"command argument of {len(arg)} bytes exceeds {MAILBOX_DATA}")
        w = self.words
        self.data[: len(arg)] = arg
        w[_LEN] = len(arg)
        w[_CODE] = int(code)
        seq = w[_SEQ] + 1
        w[_SEQ] = seq  # last: the loop acts on a new seq only
        return seq

    def estop(self) -> int:
        """Request an e-stop now (never queued); returns the counter the loop acknowledges."""
        n = self.words[ESTOP_WORD] + 1
        self.words[ESTOP_WORD] = n
        return n

    def withdraw(self, seq: int) -> None:
        """The START posted as ``seq`` is no longer wanted: the loop refuses it if unstarted."""
        self.words[WITHDRAW_WORD] = seq

    # loop side
    def seq(self) -> int:
        return self.words[_SEQ]

    def estop_requested(self) -> int:
        return self.words[ESTOP_WORD]

    def withdrawn(self) -> int:
        return self.words[WITHDRAW_WORD]

    def read(self) -> tuple[int, Command, bytes]:
        w = self.words
        seq = w[_SEQ]
        try:
            code = Command(w[_CODE])
        except ValueError:
            code = Command.NONE
        return seq, code, bytes(self.data[: min(w[_LEN], MAILBOX_DATA)])


class StatusBlock:
    def __init__(self, block: SharedBlock) -> None:
        off = block.layout.status
        self.words = block.words(off, STATUS_WORDS)
        self.reply_buf = block.buf[off + STATUS_WORDS * 8 : off + STATUS_WORDS * 8 + STATUS_REPLY]

    # loop side (the only writer)
    def begin(self) -> memoryview:
        w = self.words
        w[_LOCK] = w[_LOCK] + 1  # odd: writing
        return w

    def end(self) -> None:
        w = self.words
        w[_LOCK] = w[_LOCK] + 1

    def acknowledge(self, seq: int, result: Result, reply: str = "") -> None:
        data = reply.encode()[:REPLY_MAX]
        w = self.begin()
        self.reply_buf[: len(data)] = data
        w[REPLY_LEN] = len(data)
        w[CMD_RESULT] = int(result)
        w[CMD_ACK] = seq
        self.end()

    def set_end(self, reason: str, fault: str) -> None:
        """Publish why the test ended and the fault text (empty: no fault)."""
        data = fault.encode()[:REPLY_MAX]
        w = self.begin()
        self.reply_buf[REPLY_MAX : REPLY_MAX + len(data)] = data
        w[FAULT_LEN] = len(data)
        w[REASON] = REASONS.index(reason) if reason in REASONS else 0
        self.end()

    # any reader
    def read(self, timeout: float = 1.0) -> Status:
        """A consistent snapshot; raises TimeoutError if the writer holds the lock that long
        (a loop killed mid-write leaves it odd forever)."""
        w = self.words
        deadline = time.monotonic() + timeout
        while True:
            before = w[_LOCK]
            if not before & 1:
                words = w.tolist()
                n = min(words[REPLY_LEN], REPLY_MAX)
                reply = bytes(self.reply_buf[:n])
                nf = min(words[FAULT_LEN], REPLY_MAX)
                fault = bytes(self.reply_buf[REPLY_MAX : REPLY_MAX + nf])
                if w[_LOCK] == before:
                    break
            if time.monotonic() > deadline:
                raise TimeoutError("status block stays locked: loop died while writing?")
        try:
            phase = Phase(words[PHASE])
        except ValueError:
            phase = Phase.FAILED
        code = words[REASON]
        # the words STATE..REPLY_LEN are Status's int fields after phase, in order: mypy cannot
        # count a slice, so it takes them for every positional field
        return Status(  # type: ignore[misc]
            phase,
            *words[STATE:REPLY_LEN],  # type: ignore[arg-type]
            reply=reply.decode("utf-8", "replace"),
            reason=REASONS[code] if code < len(REASONS) else "",
            fault=fault.decode("utf-8", "replace"),
            estop_ack=words[ESTOP_ACK],
            ramp_in=words[RAMP_IN],
            run_end=words[RUN_END],
            rt_cpu=words[RT_CPU] - 1 if words[RT_CPU] else None,
            rt_priority=words[RT_PRIORITY],
            pause_from=words[PAUSE_FROM],
            paused=words[PAUSED],
            jog_end=words[JOG_END],
            jog_result=words[JOG_RESULT],
            jog_pos=bits_float(words[JOG_POS]),
            jog_flags=words[JOG_FLAGS],
        )
