"""``rtht doctor``: what the hard loop needs from the host, each item with its finding and fix.

One function per check. Each reads the host under ``root`` (``/`` by default; the tests point
it at a canned /proc and /sys tree) and returns a :class:`Finding`; none raises: a file that is
missing or does not parse gives status ``unknown`` and says which file. What only the live
process can tell (``getrlimit``, ``prctl``) is read from the process when ``root`` is ``/``
and from the tree's ``proc/self/limits`` / ``proc/self/timerslack_ns`` otherwise.

The cheap checks (:func:`cheap_checks`: everything but the probe) read a few files and run at
``rtht serve`` start (:func:`log_checks`); the probe (:func:`check_probe`) wakes a SCHED_FIFO
child process at the rig's rate for a few seconds, as the loop process would. docs/doctor.md.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import os
import re
import resource
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path("/")
STATUSES = ("ok", "warn", "fail", "unknown")
PROBE_S = 5.0
MAX_PROBE_S = 600.0
CAP_IPC_LOCK, CAP_SYS_NICE = 14, 23
PR_GET_TIMERSLACK = 30
SLACK_OK_NS = 1000
CPU = "sys/devices/system/cpu"


@dataclass
class Finding:
    name: str
    status: str  # ok | warn | fail | unknown
    finding: str
    fix: str = ""
    data: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class LoopSettings:
    """What the checks need of ``rig.loop`` (rtht.config.LoopConfig has these fields)."""

    rate_hz: float = 1000.0
    priority: int = 80
    cpu: int | None = None
    spin: float | str = "auto"
    lateness_bound: float = 0.005

    @classmethod
    def of(cls, loop: Any) -> LoopSettings:
        if loop is None:
            return cls()
        return cls(
            float(loop.rate_hz), int(loop.priority), loop.cpu,
            loop.spin if isinstance(loop.spin, str) else float(loop.spin),
            float(loop.lateness_bound),
        )  # fmt: skip


class Unreadable(Exception):
    """A host file missing or not in the expected form: the check reports ``unknown``."""


# --- reading the tree -----------------------------------------------------------------------


def _path(root: Path, rel: str) -> Path:
    return Path(root) / rel


def read(root: Path, rel: str) -> str | None:
    """The file's text, stripped; None if it does not exist or cannot be read."""
    try:
        return _path(root, rel).read_text(errors="replace").strip()
    except OSError:
        return None


def need(root: Path, rel: str) -> str:
    text = read(root, rel)
    if text is None:
        raise Unreadable(f"/{rel} not readable")
    return text


def parse_cpulist(text: str) -> set[int]:
    """``0-3,5,8-9`` (the kernel's cpulist format) to a set; ``""`` and ``(null)`` are empty.
    Raises ValueError on anything else."""
    text = text.strip()
    if text in ("", "(null)"):
        return set()
    cpus: set[int] = set()
    for part in text.split(","):
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part.strip())
        if not m:
            raise ValueError(f"not a CPU list: {text!r}")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if hi < lo:
            raise ValueError(f"not a CPU list: {text!r}")
        cpus.update(range(lo, hi + 1))
    return cpus


def fmt_cpus(cpus: set[int] | list[int]) -> str:
    """The inverse of :func:`parse_cpulist` (``none`` for the empty set)."""
    s = sorted(cpus)
    if not s:
        return "none"
    out: list[str] = []
    start: int | None = s[0]  # None past the last run (the sentinel below)
    for a, b in zip(s, s[1:] + [None], strict=True):
        if b != a + 1:
            out.append(f"{start}" if start == a else f"{start}-{a}")
            start = b
    return ",".join(out)


def cpulist_file(root: Path, rel: str) -> set[int] | None:
    """The CPU list in a file; None when the file does not exist; Unreadable if malformed."""
    text = read(root, rel)
    if text is None:
        return None
    try:
        return parse_cpulist(text)
    except ValueError:
        raise Unreadable(f"/{rel}: {text[:60]!r} is not a CPU list") from None


def cmdline_params(text: str) -> dict[str, str]:
    """Kernel command-line parameters (``key=value``, or ``key`` alone as ``""``); the part
    after ``--`` belongs to init and is left out."""
    out: dict[str, str] = {}
    for tok in text.split():
        if tok == "--":
            break
        key, _, value = tok.partition("=")
        out[key] = value
    return out


def isolcpus_list(value: str) -> set[int]:
    """``isolcpus=[flag,...,]cpu-list`` (flags: domain, nohz, managed_irq)."""
    parts = [p for p in value.split(",") if p and not re.fullmatch(r"[a-z_]+", p)]
    return parse_cpulist(",".join(parts))


def status_fields(root: Path) -> dict[str, str]:
    text = need(root, "proc/self/status")
    out = {}
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep:
            out[key.strip()] = value.strip()
    return out


def is_virtual(root: Path) -> bool:
    """The CPU says it runs under a hypervisor (the ``hypervisor`` flag in /proc/cpuinfo)."""
    text = read(root, "proc/cpuinfo") or ""
    return any(
        line.startswith("flags") and "hypervisor" in line.split() for line in text.splitlines()
    )


def allowed_cpus(root: Path) -> set[int] | None:
    """This process's CPU affinity (``Cpus_allowed_list``; the live process asks the OS)."""
    if Path(root) == ROOT:
        return set(os.sched_getaffinity(0))
    try:
        return parse_cpulist(status_fields(root).get("Cpus_allowed_list", ""))
    except (Unreadable, ValueError):
        return None


def loop_cpu(root: Path, loop: LoopSettings) -> tuple[int | None, str]:
    """(the CPU the loop will run on, how it was chosen). ``rig.loop.cpu`` unset: the loop
    takes the last allowed CPU when there are two or more (rtht.rt.sched.choose_cpus)."""
    if loop.cpu is not None:
        return loop.cpu, f"CPU {loop.cpu} (rig.loop.cpu)"
    if Path(root) == ROOT:
        from rtht.rt.sched import choose_cpus

        cpu = choose_cpus(None)[0]
    else:
        allowed = allowed_cpus(root) or set()
        cpu = max(allowed) if len(allowed) >= 2 else None
    if cpu is None:
        return None, "not pinned (rig.loop.cpu unset and one CPU allowed)"
    return cpu, f"CPU {cpu} (rig.loop.cpu unset: the last allowed CPU)"


def cpuset_cpus(root: Path) -> tuple[str, set[int]] | None:
    """(cgroup path, effective CPUs) of this process's cpuset, cgroup v2 or v1; None if none
    can be read. These are the CPUs the loop may pin itself to."""
    text = read(root, "proc/self/cgroup")
    if text is None:
        return None
    for line in text.splitlines():
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        hid, ctrls, path = parts
        path = path.strip().lstrip("/")
        if "cpuset" in ctrls.split(","):
            base = _path(root, "sys/fs/cgroup/cpuset")
            names: tuple[str, ...] = ("cpuset.effective_cpus", "cpuset.cpus")
        elif hid == "0" and ctrls == "":
            base = _path(root, "sys/fs/cgroup")
            names = ("cpuset.cpus.effective",)
        else:
            continue
        d = base / path
        while True:  # v2: the controller may be enabled only higher up
            for name in names:
                try:
                    return "/" + path, parse_cpulist((d / name).read_text())
                except (OSError, ValueError):
                    pass
            if d == base or base not in d.parents:
                break
            d = d.parent
    return None


def _guard(name: str, fn: Callable[[], Finding]) -> Finding:
    """A check that cannot read its files says so; nothing else escapes either."""
    try:
        return fn()
    except Unreadable as exc:
        return Finding(name, "unknown", f"cannot tell: {exc}", "look at the file named above; "
                       "a container may hide or fake /proc and /sys")  # fmt: skip
    except Exception as exc:  # a report must never end in a traceback
        return Finding(name, "unknown", f"check failed: {type(exc).__name__}: {exc}")


# --- the checks -----------------------------------------------------------------------------

RT_FIX = (
    "boot a PREEMPT_RT kernel: Debian linux-image-rt-amd64, Ubuntu's realtime kernel (ubuntu "
    "pro enable realtime-kernel), or a mainline kernel >= 6.12 built with CONFIG_PREEMPT_RT=y"
)


def check_preemption(root: Path = ROOT) -> Finding:
    """PREEMPT_RT or not: /sys/kernel/realtime, the version string, and for a PREEMPT_DYNAMIC
    kernel its current mode (/sys/kernel/debug/sched/preempt, or preempt= on the cmdline)."""
    name = "preemption"
    version = read(root, "proc/version")
    if version is None and Path(root) == ROOT:
        version = f"{os.uname().release} {os.uname().version}"
    realtime = read(root, "sys/kernel/realtime")
    if version is None and realtime is None:
        raise Unreadable("/proc/version and /sys/kernel/realtime not readable")
    version = version or ""
    release = version.split()[2] if version.startswith("Linux version ") else ""
    data: dict[str, Any] = {"version": version, "realtime": realtime}
    rt = (
        realtime == "1"
        or re.search(r"\bPREEMPT_RT\b|\bPREEMPT RT\b", version) is not None
        or re.search(r"-rt\d*(-|$)", release) is not None
    )
    if rt:
        data["model"] = "PREEMPT_RT"
        return Finding(name, "ok", f"PREEMPT_RT kernel ({release or 'realtime'})", data=data)
    mode = None
    text = read(root, "sys/kernel/debug/sched/preempt")
    if text:
        m = re.search(r"\((\w+)\)", text)
        mode = m.group(1) if m else None
    if mode is None:
        mode = cmdline_params(read(root, "proc/cmdline") or "").get("preempt") or None
    if re.search(r"\bPREEMPT_DYNAMIC\b", version):
        data["model"] = "PREEMPT_DYNAMIC"
        data["mode"] = mode
        text = (
            f"PREEMPT_DYNAMIC kernel in mode {mode}, not PREEMPT_RT"
            if mode
            else "PREEMPT_DYNAMIC kernel, not PREEMPT_RT (its current mode, in "
            "/sys/kernel/debug/sched/preempt, is not readable here)"
        )
    elif re.search(r"\bPREEMPT\b", version):
        data["model"], mode = "PREEMPT", "full"
        text = "PREEMPT (full preemption) kernel, not PREEMPT_RT"
    else:
        data["model"] = "voluntary or none"
        text = "no PREEMPT in the kernel version: voluntary or no preemption, not PREEMPT_RT"
    text += (
        ": interrupt handlers and spinlocked sections are not preemptible, so a wake-up can be "
        "late by hundreds of microseconds under load"
    )
    fix = RT_FIX
    if data["model"] == "PREEMPT_DYNAMIC" and mode != "full":
        fix += "; until then boot with preempt=full on the kernel command line"
    return Finding(name, "warn", text, fix, data)


def _isolation_fix(n: int | str) -> str:
    return (
        f"isolate the loop CPU: add 'isolcpus={n} nohz_full={n} rcu_nocbs={n}' to the kernel "
        "command line (GRUB_CMDLINE_LINUX in /etc/default/grub, update-grub, reboot), or make "
        f"it a cgroup v2 cpuset partition (cpuset.cpus.partition=isolated); then set "
        f"rig.loop.cpu: {n}"
    )


def check_isolation(root: Path = ROOT, loop: LoopSettings | None = None) -> Finding:
    """Isolated CPUs (isolcpus=, nohz_full=, rcu_nocbs=, cpuset partitions) and whether the
    loop's CPU is one of them and within this process's cpuset."""
    name = "isolation"
    loop = loop or LoopSettings()
    cmd_text = read(root, "proc/cmdline")
    params = cmdline_params(cmd_text or "")
    isolated = cpulist_file(root, f"{CPU}/isolated")
    nohz = cpulist_file(root, f"{CPU}/nohz_full")
    try:
        asked = isolcpus_list(params["isolcpus"]) if "isolcpus" in params else set()
        asked_nohz = parse_cpulist(params["nohz_full"]) if "nohz_full" in params else set()
        rcu = parse_cpulist(params["rcu_nocbs"]) if params.get("rcu_nocbs") else set()
    except ValueError as exc:
        raise Unreadable(f"/proc/cmdline: {exc}") from None
    if isolated is None and cmd_text is None:
        raise Unreadable(f"/{CPU}/isolated and /proc/cmdline not readable")
    if isolated is None:
        isolated = asked
    if nohz is None:
        nohz = asked_nohz
    partition = cpulist_file(root, "sys/fs/cgroup/cpuset.cpus.isolated") or set()
    isolated = isolated | partition
    cpuset = cpuset_cpus(root)
    cpu, how = loop_cpu(root, loop)
    data: dict[str, Any] = {
        "isolated": sorted(isolated),
        "nohz_full": sorted(nohz),
        "rcu_nocbs": sorted(rcu),
        "cmdline": {k: params[k] for k in ("isolcpus", "nohz_full", "rcu_nocbs") if k in params},
        "cpuset": {"path": cpuset[0], "cpus": sorted(cpuset[1])} if cpuset else None,
        "loop_cpu": cpu,
    }
    parts = [f"isolated CPUs {fmt_cpus(isolated)}"] if isolated else []
    if nohz:
        parts.append(f"nohz_full {fmt_cpus(nohz)}")
    if rcu:
        parts.append(f"rcu_nocbs {fmt_cpus(rcu)}")
    if cpuset:
        parts.append(f"cpuset {cpuset[0]} CPUs {fmt_cpus(cpuset[1])}")
    where = "; ".join(parts) or "no cpuset found"
    if cpu is not None and cpuset and cpu not in cpuset[1]:
        return Finding(
            name, "fail",
            f"the loop's {how} is outside this process's cpuset ({fmt_cpus(cpuset[1])}): "
            f"pinning will be refused; {where}",
            f"set rig.loop.cpu to a CPU in {fmt_cpus(cpuset[1])}, or widen the cpuset "
            "(systemd: AllowedCPUs=)", data,
        )  # fmt: skip
    if cpu is None:
        target = max(isolated) if isolated else "N"
        if isolated:
            return Finding(name, "warn", f"the loop is {how}; {where}",
                           f"set rig.loop.cpu: {target} (an isolated CPU)", data)  # fmt: skip
        return Finding(name, "warn", f"the loop is {how}; {where}", _isolation_fix(target), data)
    if cpu in isolated:
        text = f"the loop's {how} is isolated; {where}"
        if cpu not in nohz:
            text += " (no nohz_full on it: the scheduler tick still runs there while busy)"
        return Finding(name, "ok", text, data=data)
    if isolated:
        pick = max(isolated)
        return Finding(
            name, "warn", f"the loop's {how} is not isolated; {where}",
            f"set rig.loop.cpu: {pick} (isolated CPUs: {fmt_cpus(isolated)}); with rig.loop.cpu "
            "unset the loop never lands on an isolated CPU", data,
        )  # fmt: skip
    if cpu in nohz:
        return Finding(
            name, "warn",
            f"the loop's {how} is nohz_full but not isolated from the scheduler: other tasks "
            f"may still run there; {where}",
            _isolation_fix(cpu), data,
        )  # fmt: skip
    return Finding(
        name, "warn",
        f"no isolated CPUs: other tasks, kernel threads and interrupts share the loop's {how}; "
        f"{where}",
        _isolation_fix(cpu), data,
    )  # fmt: skip


def check_governor(root: Path = ROOT, loop: LoopSettings | None = None) -> Finding:
    """The cpufreq scaling governor of the loop's CPU (every CPU when it is not pinned)."""
    name = "governor"
    loop = loop or LoopSettings()
    cpu, how = loop_cpu(root, loop)
    base = _path(root, CPU)
    found: dict[int, str | None] = {}
    for d in sorted(base.glob("cpu[0-9]*")):
        n = int(d.name[3:]) if d.name[3:].isdigit() else None
        if n is None:
            continue
        gov = _path(root, f"{CPU}/cpu{n}/cpufreq/scaling_governor")
        if gov.exists():
            found[n] = read(root, f"{CPU}/cpu{n}/cpufreq/scaling_governor")
    data: dict[str, Any] = {"governors": {str(k): v for k, v in found.items()}, "loop_cpu": cpu}
    virtual = is_virtual(root)
    data["virtual"] = virtual
    if not found:
        if not base.is_dir():
            raise Unreadable(f"/{CPU} not readable")
        why = "a VM: the hypervisor sets the clock" if virtual else "firmware-managed or absent"
        return Finding(
            name, "unknown",
            f"no cpufreq governor in /{CPU}/cpu*/cpufreq: no frequency scaling driver ({why})",
            "nothing to set from this OS; on the host or in the BIOS choose a performance "
            "profile (no frequency scaling, no deep C-states) for the loop's core", data,
        )  # fmt: skip
    watched = [cpu] if cpu is not None and cpu in found else sorted(found)
    unread = [n for n in watched if found[n] is None]
    if unread:
        raise Unreadable(f"/{CPU}/cpu{unread[0]}/cpufreq/scaling_governor not readable")
    bad = {n: found[n] for n in watched if found[n] != "performance"}
    who = f"the loop's {how}" if watched == [cpu] else f"CPUs {fmt_cpus(watched)}"
    if not bad:
        return Finding(name, "ok", f"{who}: governor performance", data=data)
    govs = ", ".join(sorted({str(v) for v in bad.values()}))
    target = f"cpu{watched[0]}" if len(watched) == 1 else "cpu*"
    return Finding(
        name, "warn",
        f"{who}: governor {govs}: the clock drops while the loop sleeps and takes time to come "
        "back at each wake-up",
        f"cpupower frequency-set -g performance (or echo performance > /{CPU}/{target}/cpufreq/"
        "scaling_governor; make it persist, e.g. tuned's realtime profile or a systemd unit)",
        data,
    )  # fmt: skip


def check_smt(root: Path = ROOT, loop: LoopSettings | None = None) -> Finding:
    """SMT siblings of the loop's CPU: a busy hyperthread slows the loop's core."""
    name = "smt"
    loop = loop or LoopSettings()
    cpu, how = loop_cpu(root, loop)
    data: dict[str, Any] = {"loop_cpu": cpu, "smt_active": read(root, f"{CPU}/smt/active")}
    if cpu is None:
        return Finding(
            name, "warn", f"the loop is {how}: no CPU of its own, so no SMT check",
            "give the process at least two CPUs and set rig.loop.cpu", data,
        )  # fmt: skip
    rel = f"{CPU}/cpu{cpu}/topology/thread_siblings_list"
    text = read(root, rel)
    if text is None:
        if _path(root, CPU).is_dir() and not _path(root, f"{CPU}/cpu{cpu}").is_dir():
            return Finding(name, "fail", f"the loop's {how} does not exist on this host",
                           f"set rig.loop.cpu to an online CPU ({read(root, f'{CPU}/online')})",
                           data)  # fmt: skip
        raise Unreadable(f"/{rel} not readable")
    try:
        siblings = parse_cpulist(text) - {cpu}
    except ValueError:
        raise Unreadable(f"/{rel}: {text[:60]!r} is not a CPU list") from None
    data["siblings"] = sorted(siblings)
    note = "; a VM's vCPUs may still share host cores unseen" if is_virtual(root) else ""
    if not siblings:
        return Finding(name, "ok", f"the loop's {how} has no SMT sibling{note}", data=data)
    try:
        isolated = cpulist_file(root, f"{CPU}/isolated") or set()
    except Unreadable:
        isolated = set()
    sib = fmt_cpus(siblings)
    if siblings <= isolated:
        return Finding(name, "ok", f"the loop's {how} shares its core with CPU {sib}, which is "
                       "isolated too (keep it idle)", data=data)  # fmt: skip
    return Finding(
        name, "warn",
        f"the loop's {how} shares its core with CPU {sib}: work there slows the loop's core",
        f"keep CPU {sib} idle: isolate it with the loop CPU (isolcpus={fmt_cpus(siblings | {cpu})}"
        f"), take it offline (echo 0 > /{CPU}/cpu{min(siblings)}/online), or turn SMT off "
        f"(nosmt on the kernel command line, or echo off > /{CPU}/smt/control)", data,
    )  # fmt: skip


def check_rt_throttling(root: Path = ROOT) -> Finding:
    """sched_rt_runtime_us / sched_rt_period_us: -1 means no RT throttling."""
    name = "rt_throttling"
    rt_text = need(root, "proc/sys/kernel/sched_rt_runtime_us")
    period_text = read(root, "proc/sys/kernel/sched_rt_period_us")
    try:
        runtime = int(rt_text)
        period = int(period_text) if period_text is not None else None
    except ValueError:
        raise Unreadable(
            f"/proc/sys/kernel/sched_rt_runtime_us or sched_rt_period_us: not a number "
            f"({rt_text[:30]!r}, {(period_text or '')[:30]!r})"
        ) from None
    data = {"sched_rt_runtime_us": runtime, "sched_rt_period_us": period}
    if runtime < 0:
        return Finding(name, "ok", "RT throttling off (sched_rt_runtime_us = -1)", data=data)
    share = f" ({100.0 * runtime / period:.0f} %)" if period else ""
    per = f" of every {period} us{share}" if period else ""
    off = f" for the rest of the period ({(period - runtime) / 1000:g} ms)" if period else ""
    return Finding(
        name, "warn",
        f"RT throttling on: SCHED_FIFO tasks get {runtime} us{per}; a loop that spins or runs "
        f"long past that is stopped{off}",
        "sysctl -w kernel.sched_rt_runtime_us=-1 and keep it in /etc/sysctl.d/90-rtht.conf "
        "(kernel.sched_rt_runtime_us = -1); only with the loop CPU isolated, since a runaway "
        "SCHED_FIFO task then owns its CPU", data,
    )  # fmt: skip


def _limit(root: Path, label: str, which: int) -> int | None:
    """A soft resource limit: -1 for unlimited, None if unknown. The live process asks
    getrlimit; a canned tree has proc/self/limits."""
    if Path(root) == ROOT:
        soft = resource.getrlimit(which)[0]
        return -1 if soft == resource.RLIM_INFINITY else int(soft)
    text = read(root, "proc/self/limits")
    if text is None:
        return None
    for line in text.splitlines():
        if line.startswith(label):
            tok = line[len(label) :].split()
            if not tok:
                return None
            if tok[0] == "unlimited":
                return -1
            return int(tok[0]) if tok[0].isdigit() else None
    return None


def capabilities(root: Path) -> int:
    """The effective capability set (CapEff of /proc/self/status)."""
    value = status_fields(root).get("CapEff")
    if value is None:
        raise Unreadable("/proc/self/status has no CapEff")
    try:
        return int(value, 16)
    except ValueError:
        raise Unreadable(f"/proc/self/status: CapEff {value[:30]!r} is not hex") from None


def _mib(n: int) -> str:
    return f"{n / 2**20:g} MiB" if n >= 2**20 else f"{n} B"


def check_memlock(root: Path = ROOT) -> Finding:
    """RLIMIT_MEMLOCK, and CAP_IPC_LOCK which lifts it: mlockall must succeed."""
    name = "memlock"
    limit = _limit(root, "Max locked memory", resource.RLIMIT_MEMLOCK)
    try:
        cap = bool(capabilities(root) >> CAP_IPC_LOCK & 1)
    except Unreadable:
        cap = None
    data = {"rlimit_memlock": limit, "cap_ipc_lock": cap}
    if limit is None and cap is not True:
        raise Unreadable("RLIMIT_MEMLOCK not readable (/proc/self/limits)")
    shown = "unlimited" if limit == -1 else "unknown" if limit is None else _mib(limit)
    if cap:
        return Finding(name, "ok", f"RLIMIT_MEMLOCK {shown}, and CAP_IPC_LOCK lifts it: "
                       "mlockall will lock the loop's memory", data=data)  # fmt: skip
    if limit == -1:
        return Finding(name, "ok", "RLIMIT_MEMLOCK unlimited: mlockall will lock the loop's "
                       "memory", data=data)  # fmt: skip
    return Finding(
        name, "warn",
        f"RLIMIT_MEMLOCK {shown} and no CAP_IPC_LOCK: mlockall is refused (the loop process and "
        "its shared rings need far more), so page faults can delay cycles",
        "LimitMEMLOCK=infinity in the service (deploy/rtht.service), or '@rtht - memlock "
        "unlimited' in /etc/security/limits.d/ for a login session", data,
    )  # fmt: skip


def check_capabilities(root: Path = ROOT, loop: LoopSettings | None = None) -> Finding:
    """CAP_SYS_NICE (or RLIMIT_RTPRIO) for SCHED_FIFO and CAP_IPC_LOCK for mlockall."""
    name = "capabilities"
    loop = loop or LoopSettings()
    eff = capabilities(root)
    nice, ipc = bool(eff >> CAP_SYS_NICE & 1), bool(eff >> CAP_IPC_LOCK & 1)
    rtprio = _limit(root, "Max realtime priority", resource.RLIMIT_RTPRIO)
    fifo = nice or rtprio == -1 or (rtprio is not None and rtprio >= loop.priority)
    data: dict[str, Any] = {
        "cap_eff": f"{eff:016x}", "cap_sys_nice": nice, "cap_ipc_lock": ipc,
        "rlimit_rtprio": rtprio, "priority": loop.priority,
    }  # fmt: skip
    yes = {True: "yes", False: "no"}
    text = f"CAP_SYS_NICE {yes[nice]}, CAP_IPC_LOCK {yes[ipc]}, RLIMIT_RTPRIO {rtprio}"
    refuse = Path(root) == ROOT and os.environ.get("RTHT_RT_REFUSE", "") == "1"
    if refuse:
        data["rtht_rt_refuse"] = True
        return Finding(name, "warn", f"{text}; but RTHT_RT_REFUSE=1 is set: the loop will "
                       "refuse its own privileges", "unset RTHT_RT_REFUSE", data)  # fmt: skip
    if fifo:
        how = "CAP_SYS_NICE" if nice else f"RLIMIT_RTPRIO {rtprio}"
        return Finding(name, "ok", f"{text}: SCHED_FIFO {loop.priority} allowed ({how})",
                       data=data)  # fmt: skip
    return Finding(
        name, "warn",
        f"{text}: SCHED_FIFO {loop.priority} will be refused, the loop runs at normal priority "
        "(millisecond jitter under load)",
        "run under deploy/rtht.service (AmbientCapabilities=CAP_SYS_NICE CAP_IPC_LOCK, "
        "LimitRTPRIO=99, LimitMEMLOCK=infinity), or '@rtht - rtprio 99' in "
        "/etc/security/limits.d/ for a login session", data,
    )  # fmt: skip


def timer_slack_ns(root: Path = ROOT) -> int | None:
    """This thread's timer slack: prctl(PR_GET_TIMERSLACK) when live, else the tree's
    proc/self/timerslack_ns; None if unknown."""
    if Path(root) == ROOT:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        libc.prctl.restype = ctypes.c_long
        v = libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
        if v >= 0:
            return int(v)
    text = read(root, "proc/self/timerslack_ns")
    return int(text) if text is not None and text.isdigit() else None


def check_timer_slack(root: Path = ROOT, loop: LoopSettings | None = None) -> Finding:
    """Timer slack (inherited by the loop process). The kernel ignores it for SCHED_FIFO
    tasks, so it matters only where SCHED_FIFO is refused."""
    name = "timer_slack"
    slack = timer_slack_ns(root)
    if slack is None:
        src = "prctl PR_GET_TIMERSLACK" if Path(root) == ROOT else "/proc/self/timerslack_ns"
        raise Unreadable(f"timer slack not readable ({src})")
    data: dict[str, Any] = {"timerslack_ns": slack}
    if slack <= SLACK_OK_NS:
        return Finding(name, "ok", f"timer slack {slack} ns", data=data)
    caps = _guard("capabilities", lambda: check_capabilities(root, loop))
    text = f"timer slack {slack} ns ({slack / 1000:g} us)"
    if caps.status == "ok":
        return Finding(name, "ok", f"{text}: ignored for SCHED_FIFO tasks, which the loop "
                       "will be", data=data)  # fmt: skip
    return Finding(
        name, "warn",
        f"{text}, and the loop may not get SCHED_FIFO (see capabilities): each sleep may then "
        f"end up to {slack / 1000:g} us late",
        "grant SCHED_FIFO (capabilities above), or TimerSlackNSec=1 in the service", data,
    )  # fmt: skip


def cheap_checks(loop: Any = None, root: Path = ROOT) -> list[Finding]:
    """Every check but the probe: a few files read, no waiting (``rtht serve`` runs these)."""
    spec = loop if isinstance(loop, LoopSettings) else LoopSettings.of(loop)
    root = Path(root)
    checks: list[tuple[str, Callable[[], Finding]]] = [
        ("preemption", lambda: check_preemption(root)),
        ("isolation", lambda: check_isolation(root, spec)),
        ("governor", lambda: check_governor(root, spec)),
        ("smt", lambda: check_smt(root, spec)),
        ("rt_throttling", lambda: check_rt_throttling(root)),
        ("memlock", lambda: check_memlock(root)),
        ("capabilities", lambda: check_capabilities(root, spec)),
        ("timer_slack", lambda: check_timer_slack(root, spec)),
    ]
    return [_guard(n, fn) for n, fn in checks]


def log_checks(loop: Any, emit: Callable[[str], None]) -> list[Finding]:
    """The cheap checks, one ``doctor.<name>`` line each through ``emit`` (the daemon's log);
    never raises."""
    try:
        findings = cheap_checks(loop)
    except Exception as exc:  # the daemon starts whatever the report says
        emit(f"doctor: checks failed: {type(exc).__name__}: {exc}")
        return []
    for f in findings:
        fix = f" (fix: {f.fix})" if f.status != "ok" and f.fix else ""
        emit(f"doctor.{f.name} {f.status}: {f.finding}{fix}")
    return findings


# --- the wake-up probe ----------------------------------------------------------------------


def live_supervisors() -> list[int]:
    """Pids of running rtht supervisors (their shared blocks in /dev/shm): a loop may be on
    the CPU the probe would take, at the same priority."""
    from rtht.rt.shm import SHM_DIR

    pids = set()
    for p in SHM_DIR.glob("rtht-*-*"):
        try:
            pid = int(p.name.split("-")[1])
        except (IndexError, ValueError):
            continue
        if pid == os.getpid():
            continue
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            continue
        except PermissionError:
            pass
        pids.add(pid)
    return sorted(pids)


def probe_main(conn: Any, spec: LoopSettings, seconds: float) -> None:
    """The probe's process: the loop process's privileges (rtht.rt.sched.apply_rt), then
    absolute-deadline wake-ups at the rig's rate for ``seconds``; sends a dict of results."""
    try:
        conn.send(_probe(spec, seconds))
    except KeyboardInterrupt:  # Ctrl-C reaches the whole group: the parent reports it
        pass
    except Exception as exc:
        conn.send({"error": f"{type(exc).__name__}: {exc}"})
    finally:
        conn.close()


def _spin_ns(spec: LoopSettings, rep: Any) -> int:
    """The loop's spin for this rig and these privileges (rtht.rt.sched.resolve_spin)."""
    try:
        from rtht.rt.sched import resolve_spin, rt_budget
    except ImportError:  # a loop without spin resolution: a number spins, auto does not
        return 0 if spec.spin == "auto" else int(float(spec.spin) * 1e9)
    return resolve_spin(spec.spin, spec.rate_hz, rep.cpu, rep.fifo, budget=rt_budget())[0]


def _probe(spec: LoopSettings, seconds: float) -> dict[str, Any]:
    import gc

    import numpy as np

    from rtht.rt.sched import DeadlineSleeper, apply_rt

    # One priority below the loop's: a loop that starts during the probe preempts it on the
    # same CPU, so the probe can never delay a test (at the loop's own priority it would share
    # the CPU round-robin and could fault-stop one)
    rep = apply_rt(max(1, spec.priority - 1), spec.cpu)
    period = int(round(1e9 / spec.rate_hz))
    n = max(1, int(seconds * spec.rate_hz))
    late = np.zeros(n, dtype=np.int64)
    sleeper = DeadlineSleeper(_spin_ns(spec, rep))
    clock = time.perf_counter_ns
    gc.collect()
    gc.disable()
    try:
        t0 = clock() + 10 * period
        for k in range(n):  # like the loop: a late cycle runs at once, never skipped
            deadline = t0 + k * period
            sleeper.sleep_until(deadline)
            late[k] = clock() - deadline
    finally:
        gc.enable()
    us = late / 1e3
    return {
        "cycles": n,
        "misses": int(np.count_nonzero(late > period)),
        "p50_us": float(np.percentile(us, 50)),
        "p99_us": float(np.percentile(us, 99)),
        "p999_us": float(np.percentile(us, 99.9)),
        "max_us": float(us.max()),
        "fifo": rep.fifo,
        "priority": rep.priority,
        "locked": rep.locked,
        "cpu": rep.cpu,
        "refused": rep.warnings,
        "spin_us": sleeper.spin_ns / 1e3,
    }


def check_probe(loop: Any = None, seconds: float = PROBE_S) -> Finding:
    """A cyclictest-style probe: a child process with the loop's privileges, priority, CPU and
    spin wakes at absolute deadlines at the rig's rate; lateness p50/p99/p99.9/max and misses
    (a wake-up more than one period late, the loop's definition)."""
    name = "probe"
    spec = loop if isinstance(loop, LoopSettings) else LoopSettings.of(loop)
    if not (math.isfinite(seconds) and 0 < seconds <= MAX_PROBE_S):
        return Finding(
            name, "unknown", f"probe length {seconds!r} s is not in (0, {MAX_PROBE_S:g}]"
        )
    data: dict[str, Any] = {"rate_hz": spec.rate_hz, "seconds": seconds, "priority": spec.priority}
    others = live_supervisors()
    if others:
        data["skipped"] = f"rtht supervisor(s) running: pid {', '.join(map(str, others))}"
        return Finding(
            name, "unknown",
            f"probe not run: an rtht loop is running (supervisor pid "
            f"{', '.join(map(str, others))}); the probe would compete with it on its CPU at its "
            "priority", "run rtht doctor when no rtht serve or rtht sim --realtime is running",
            data,
        )  # fmt: skip
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    rx, tx = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=probe_main, args=(tx, spec, seconds), name="rtht-doctor-probe")
    proc.start()
    tx.close()
    got: dict[str, Any]  # the probe's answer: numbers and flags by name, or an error
    try:
        got = rx.recv() if rx.poll(seconds + 60.0) else {"error": "no answer from the probe"}
    except EOFError:
        got = {"error": "the probe process ended without an answer"}
    finally:
        proc.join(5.0)
        if proc.is_alive():
            proc.kill()
            proc.join()
        rx.close()
    if "error" in got:
        data["error"] = got["error"]
        return Finding(name, "unknown", f"probe failed: {got['error']} (exit code "
                       f"{proc.exitcode})", data=data)  # fmt: skip
    data.update(got)
    period_us = 1e6 / spec.rate_hz
    bound_us = spec.lateness_bound * 1e6
    sched = (
        f"SCHED_FIFO {got['priority']}" if got["fifo"] else "normal priority (SCHED_FIFO refused)"
    )
    where = f"CPU {got['cpu']}" if got["cpu"] is not None else "not pinned"
    if got["spin_us"]:
        where += f", spinning the last {got['spin_us']:g} us"
    text = (
        f"{got['cycles']} wake-ups at {spec.rate_hz:g} Hz in {seconds:g} s ({sched}, {where}, "
        f"memory {'locked' if got['locked'] else 'not locked'}): lateness p50 "
        f"{got['p50_us']:.1f} us, p99 {got['p99_us']:.1f} us, p99.9 {got['p999_us']:.1f} us, "
        f"max {got['max_us']:.1f} us; {got['misses']} missed (> {period_us:g} us late)"
    )
    fix = (
        "the items above (PREEMPT_RT, an isolated loop CPU, no RT throttling, SCHED_FIFO); "
        "bench/loop_latency.py compares with cyclictest"
    )
    if got["max_us"] > bound_us:
        return Finding(
            name, "fail",
            f"{text}: the worst wake-up passes rig.loop.lateness_bound ({bound_us:g} us), "
            "which stops a test (fault.deadline)", fix, data,
        )  # fmt: skip
    if got["misses"] or got["p99_us"] > 0.1 * period_us or not got["fifo"]:
        return Finding(name, "warn", text, fix, data)
    return Finding(name, "ok", text, data=data)


def run(
    loop: Any = None, root: Path = ROOT, probe_seconds: float | None = PROBE_S
) -> list[Finding]:
    """Every check; the probe unless ``probe_seconds`` is None."""
    findings = cheap_checks(loop, root)
    if probe_seconds is not None:
        findings.append(_guard("probe", lambda: check_probe(loop, probe_seconds)))
    return findings


def format_text(findings: list[Finding]) -> str:
    """One line per item (status, name, finding), the fix on the next line when not ok."""
    width = max((len(f.name) for f in findings), default=0)
    lines = []
    for f in findings:
        lines.append(f"{f.status:<7} {f.name:<{width}}  {f.finding}")
        if f.status != "ok" and f.fix:
            lines.append(f"{'':<7} {'':<{width}}  fix: {f.fix}")
    return "\n".join(lines)
