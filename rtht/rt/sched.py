"""Real-time privileges for the loop process, and the absolute-deadline sleep.

Each privilege is asked for once at process start. Where the OS refuses (a container, no
CAP_SYS_NICE / CAP_IPC_LOCK, RLIMIT_RTPRIO 0), the loop gets a one-line warning back, prints it
once, records it in every test log as a ``warning.rt`` event, and runs anyway.

``RTHT_RT_REFUSE=1`` in the environment makes the process treat every privilege request as
refused with EPERM without asking the OS: for tests on machines where the privileges would be
granted and cannot be dropped (no capsh). The warning path is the same.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import os
import time
from dataclasses import dataclass, field

from .mailbox import RT_FIFO, RT_MLOCK, RT_PINNED

REFUSE_ENV = "RTHT_RT_REFUSE"

MCL_CURRENT, MCL_FUTURE = 1, 2
CLOCK_MONOTONIC = time.CLOCK_MONOTONIC
TIMER_ABSTIME = 1

_libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)


class Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


_clock_nanosleep = _libc.clock_nanosleep
_clock_nanosleep.argtypes = [
    ctypes.c_int,
    ctypes.c_int,
    ctypes.POINTER(Timespec),
    ctypes.POINTER(Timespec),
]
_clock_nanosleep.restype = ctypes.c_int


@dataclass
class RtReport:
    """What the loop got; ``warnings`` holds one line per refused privilege."""

    fifo: bool = False
    priority: int = 0
    locked: bool = False
    cpu: int | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def bits(self) -> int:
        return (
            (RT_FIFO if self.fifo else 0)
            | (RT_MLOCK if self.locked else 0)
            | (RT_PINNED if self.cpu is not None else 0)
        )


def choose_cpus(cpu: int | None) -> tuple[int | None, set[int]]:
    """(loop cpu, cpus for everything else). ``None`` picks the last allowed CPU when there
    are at least two, so the logger and the supervisor keep the others; one CPU: no pinning."""
    allowed = os.sched_getaffinity(0)
    if cpu is None:
        if len(allowed) < 2:
            return None, allowed
        cpu = max(allowed)
    others = allowed - {cpu}
    return cpu, others or allowed


def _refused(what: str, err: int, advice: str) -> str:
    return f"{what} refused ({os.strerror(err)}): {advice}"


def apply_rt(priority: int, cpu: int | None, *, refuse: bool | None = None) -> RtReport:
    """Ask for SCHED_FIFO at ``priority``, mlockall and CPU pinning; never raise for a refusal."""
    if refuse is None:
        refuse = os.environ.get(REFUSE_ENV, "") == "1"
    rep = RtReport()

    # Memory first, so everything allocated later (the test, the rings) is locked too.
    err = errno.EPERM if refuse else 0
    if not refuse and _libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        err = ctypes.get_errno()
    if err:
        rep.warnings.append(
            _refused(
                "mlockall",
                err,
                "memory not locked; page faults may delay cycles (needs CAP_IPC_LOCK or a "
                "larger RLIMIT_MEMLOCK)",
            )
        )
    else:
        rep.locked = True

    try:
        if refuse:
            raise PermissionError(errno.EPERM, os.strerror(errno.EPERM))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        rep.fifo, rep.priority = True, priority
    except OSError as exc:
        rep.warnings.append(
            _refused(
                f"SCHED_FIFO priority {priority}",
                exc.errno or errno.EPERM,
                "running at normal priority; expect millisecond jitter under load (needs "
                "CAP_SYS_NICE or RLIMIT_RTPRIO)",
            )
        )

    target, _ = choose_cpus(cpu)
    if target is not None:
        try:
            if refuse:
                raise PermissionError(errno.EPERM, os.strerror(errno.EPERM))
            os.sched_setaffinity(0, {target})
            rep.cpu = target
        except OSError as exc:
            rep.warnings.append(
                _refused(f"pinning to CPU {target}", exc.errno or errno.EINVAL, "not pinned")
            )
    return rep


def cpu_list(text: str) -> set[int]:
    """The CPUs of a kernel cpu list (``2-3,6``); empty for an empty or malformed one."""
    cpus: set[int] = set()
    try:
        for part in text.strip().split(","):
            if not part:
                continue
            lo, _, hi = part.partition("-")
            cpus.update(range(int(lo), int(hi or lo) + 1))
    except ValueError:
        return set()
    return cpus


def isolated_cpus(sys_root: str = "/sys/devices/system/cpu") -> set[int]:
    """CPUs the kernel keeps free of other work: ``isolcpus`` and ``nohz_full``."""
    out: set[int] = set()
    for name in ("isolated", "nohz_full"):
        try:
            with open(os.path.join(sys_root, name)) as f:
                out |= cpu_list(f.read())
        except OSError:
            pass
    return out


def rt_budget(proc_root: str = "/proc/sys/kernel") -> float | None:
    """RT throttling's share of each period (sched_rt_runtime_us / sched_rt_period_us), None
    when it is off (-1) or unreadable."""
    try:
        with open(os.path.join(proc_root, "sched_rt_runtime_us")) as f:
            runtime = int(f.read())
        with open(os.path.join(proc_root, "sched_rt_period_us")) as f:
            period = int(f.read())
    except (OSError, ValueError):
        return None
    return None if runtime < 0 or period <= 0 else runtime / period


def resolve_spin(
    spin: float | str, rate_hz: float, cpu: int | None, fifo: bool,
    isolated: set[int] | None = None, budget: float | None = None,
) -> tuple[int, str]:  # fmt: skip
    """The spin in ns the loop uses, and a warning line ("" if none).

    ``auto``: the most the period allows (``MAX_SPIN_SHARE``, less a margin for the cycle
    itself, within RT throttling's budget) when the loop's CPU is isolated, else 0. A given
    spin that would take a SCHED_FIFO task past the throttling budget is cut to it, with a
    warning: throttled, the loop would stall for tens of milliseconds every second."""
    from rtht.config import MAX_SPIN_SHARE

    period = 1e9 / rate_hz
    share = MAX_SPIN_SHARE - 0.1  # the cycle's own compute and the kernel's work
    if fifo and budget is not None:
        share = min(share, budget - 0.15)
    ceiling = max(0, round(period * share))
    if spin == "auto":
        iso = isolated_cpus() if isolated is None else isolated
        return (ceiling, "") if cpu is not None and cpu in iso else (0, "")
    want = int(float(spin) * 1e9)
    if want > ceiling and fifo and budget is not None:
        return ceiling, (
            f"loop.spin {want / 1e3:g} us cut to {ceiling / 1e3:g} us: RT throttling gives "
            f"SCHED_FIFO {budget:.0%} of each second (sched_rt_runtime_us)"
        )
    return want, ""


class DeadlineSleeper:
    """Sleep to an absolute CLOCK_MONOTONIC deadline, optionally spinning the last ``spin_ns``.

    Absolute deadlines (TIMER_ABSTIME) do not accumulate drift and make a late cycle return at
    once: a deadline in the past does not sleep. ``time.perf_counter_ns`` is the same clock on
    Linux (checked at construction), so lateness and compute are measured on it.
    """

    def __init__(self, spin_ns: int = 0) -> None:
        info = time.get_clock_info("perf_counter")
        if "CLOCK_MONOTONIC" not in info.implementation:
            raise RuntimeError(f"perf_counter is {info.implementation}, not CLOCK_MONOTONIC")
        self.spin_ns = spin_ns
        self._ts = Timespec()
        self._ref = ctypes.byref(self._ts)

    def sleep_until(self, deadline_ns: int) -> None:
        spin = self.spin_ns
        target = deadline_ns - spin
        ts = self._ts
        ts.tv_sec = target // 1_000_000_000
        ts.tv_nsec = target % 1_000_000_000
        while _clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, self._ref, None) == errno.EINTR:
            pass
        if spin:
            clock = time.perf_counter_ns
            while clock() < deadline_ns:
                pass
