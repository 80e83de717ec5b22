"""``rtht doctor``: each check's parsing against canned /proc and /sys trees
(tests/fixtures/doctor: a tuned PREEMPT_RT lab PC, this kind of VM, malformed files), the
command line on the real host, the probe's structure, and the ``rtht serve`` hookup."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from rtht import doctor
from rtht.cli import main
from rtht.doctor import LoopSettings, cheap_checks, parse_cpulist

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "doctor"
LAB, VM, BROKEN = FIXTURES / "labpc", FIXTURES / "vm", FIXTURES / "broken"
CPU = "sys/devices/system/cpu"
CHEAP = [
    "preemption",
    "isolation",
    "governor",
    "smt",
    "rt_throttling",
    "memlock",
    "capabilities",
    "timer_slack",
]


def by_name(findings) -> dict:
    return {f.name: f for f in findings}


@pytest.fixture
def lab(tmp_path: Path) -> Path:
    """A copy of the lab PC's tree to change one file of."""
    root = tmp_path / "labpc"
    shutil.copytree(LAB, root)
    return root


def put(root: Path, rel: str, text: str) -> None:
    p = root / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)


# --- parsing ---------------------------------------------------------------------------------


def test_cpu_lists_parse_the_kernel_format():
    assert parse_cpulist("0-3,5,8-9\n") == {0, 1, 2, 3, 5, 8, 9}
    assert parse_cpulist("") == set() and parse_cpulist("(null)\n") == set()
    for bad in ("2-x", "one,two", "3-1", "1,,2"):
        with pytest.raises(ValueError):
            parse_cpulist(bad)
    assert doctor.fmt_cpus({0, 1, 2, 5, 7, 8}) == "0-2,5,7-8"
    assert doctor.isolcpus_list("managed_irq,domain,2-3") == {2, 3}
    params = doctor.cmdline_params("ro isolcpus=2,3 quiet -- --init-arg=9")
    assert params == {"ro": "", "isolcpus": "2,3", "quiet": ""}


# --- (a) a tuned PREEMPT_RT lab PC -------------------------------------------------------------


def test_tuned_lab_pc_is_all_ok():
    f = by_name(cheap_checks(LoopSettings(cpu=3), LAB))
    assert list(f) == CHEAP
    assert {n: x.status for n, x in f.items()} == dict.fromkeys(CHEAP, "ok")
    assert "PREEMPT_RT kernel (6.1.0-18-rt-amd64)" in f["preemption"].finding
    assert "CPU 3 (rig.loop.cpu) is isolated" in f["isolation"].finding
    assert f["isolation"].data["isolated"] == [2, 3] and f["isolation"].data["nohz_full"] == [2, 3]
    assert f["isolation"].data["cpuset"] == {
        "path": "/system.slice/rtht.service",
        "cpus": [0, 1, 2, 3],
    }
    assert "governor performance" in f["governor"].finding
    assert "has no SMT sibling" in f["smt"].finding and "VM" not in f["smt"].finding
    assert "RT throttling off" in f["rt_throttling"].finding
    assert "RLIMIT_MEMLOCK unlimited" in f["memlock"].finding
    assert "SCHED_FIFO 80 allowed (CAP_SYS_NICE)" in f["capabilities"].finding
    assert "ignored for SCHED_FIFO" in f["timer_slack"].finding
    assert all(x.fix == "" for x in f.values())


# --- (b) this kind of VM, as an unprivileged user ----------------------------------------------


def test_vm_warns_with_the_fixes():
    f = by_name(cheap_checks(LoopSettings(), VM))
    status = {n: x.status for n, x in f.items()}
    assert status == {
        "preemption": "warn",
        "isolation": "warn",
        "governor": "unknown",
        "smt": "ok",
        "rt_throttling": "warn",
        "memlock": "warn",
        "capabilities": "warn",
        "timer_slack": "warn",
    }
    p = f["preemption"]
    assert "PREEMPT_DYNAMIC kernel, not PREEMPT_RT" in p.finding
    assert "PREEMPT_RT kernel" in p.fix and "preempt=full" in p.fix
    assert p.data["model"] == "PREEMPT_DYNAMIC" and p.data["mode"] is None
    # rig.loop.cpu unset, CPUs 0-1 allowed: the loop takes CPU 1 (rtht.rt.sched.choose_cpus)
    i = f["isolation"]
    assert "no isolated CPUs" in i.finding and "CPU 1 (rig.loop.cpu unset" in i.finding
    assert "isolcpus=1 nohz_full=1 rcu_nocbs=1" in i.fix and "rig.loop.cpu: 1" in i.fix
    assert i.data["cpuset"] == {"path": "/", "cpus": [0, 1]}  # cgroup v1
    g = f["governor"]
    assert "no frequency scaling driver (a VM" in g.finding and "BIOS" in g.fix
    assert "a VM's vCPUs may still share host cores" in f["smt"].finding
    r = f["rt_throttling"]
    assert "950000 us of every 1000000 us (95 %)" in r.finding and "50 ms" in r.finding
    assert "sysctl -w kernel.sched_rt_runtime_us=-1" in r.fix and "/etc/sysctl.d/" in r.fix
    m = f["memlock"]
    assert "RLIMIT_MEMLOCK 8 MiB and no CAP_IPC_LOCK" in m.finding
    assert "LimitMEMLOCK=infinity" in m.fix
    c = f["capabilities"]
    assert "CAP_SYS_NICE no, CAP_IPC_LOCK no, RLIMIT_RTPRIO 0" in c.finding
    assert "will be refused" in c.finding and "AmbientCapabilities=CAP_SYS_NICE" in c.fix
    t = f["timer_slack"]
    assert "50000 ns" in t.finding and "TimerSlackNSec=1" in t.fix


# --- (c) malformed and missing files ----------------------------------------------------------


def test_malformed_files_are_unknown_and_named():
    f = by_name(cheap_checks(LoopSettings(cpu=1), BROKEN))
    assert list(f) == CHEAP
    assert {n: x.status for n, x in f.items()} == dict.fromkeys(CHEAP, "unknown")
    assert "/proc/version" in f["preemption"].finding
    assert "'2-x' is not a CPU list" in f["isolation"].finding
    assert "cpu1/cpufreq/scaling_governor not readable" in f["governor"].finding
    assert "'one,two' is not a CPU list" in f["smt"].finding
    assert "'lots'" in f["rt_throttling"].finding
    assert "CapEff 'zz' is not hex" in f["capabilities"].finding
    assert "/proc/self/timerslack_ns" in f["timer_slack"].finding


def test_an_empty_tree_is_all_unknown(tmp_path):
    f = cheap_checks(LoopSettings(cpu=0), tmp_path)
    assert [x.name for x in f] == CHEAP
    assert {x.status for x in f} == {"unknown"}, doctor.format_text(f)


def test_an_unexpected_error_is_a_finding_not_a_traceback(monkeypatch):
    def boom(*a):
        raise RuntimeError("bad day")

    monkeypatch.setattr(doctor, "check_smt", boom)
    f = by_name(cheap_checks(LoopSettings(cpu=3), LAB))
    assert f["smt"].status == "unknown" and "RuntimeError: bad day" in f["smt"].finding
    assert f["preemption"].status == "ok"


# --- variants of the lab PC --------------------------------------------------------------------


def test_smt_sibling_warns_unless_isolated_too(lab):
    put(lab, f"{CPU}/cpu3/topology/thread_siblings_list", "1,3\n")
    s = doctor.check_smt(lab, LoopSettings(cpu=3))
    assert s.status == "warn" and "shares its core with CPU 1" in s.finding
    assert "isolcpus=1,3" in s.fix and "cpu1/online" in s.fix and "nosmt" in s.fix
    assert s.data["siblings"] == [1]
    put(lab, f"{CPU}/cpu3/topology/thread_siblings_list", "2-3\n")
    s = doctor.check_smt(lab, LoopSettings(cpu=3))
    assert s.status == "ok" and "CPU 2, which is isolated too" in s.finding


def test_a_powersave_governor_warns(lab):
    put(lab, f"{CPU}/cpu3/cpufreq/scaling_governor", "powersave\n")
    g = doctor.check_governor(lab, LoopSettings(cpu=3))
    assert g.status == "warn" and "governor powersave" in g.finding
    assert "cpupower frequency-set -g performance" in g.fix and "cpu3/cpufreq" in g.fix
    assert doctor.check_governor(lab, LoopSettings(cpu=2)).status == "ok"  # only the loop's CPU


def test_loop_cpu_not_isolated_or_outside_the_cpuset(lab):
    i = doctor.check_isolation(lab, LoopSettings(cpu=1))
    assert i.status == "warn" and "is not isolated" in i.finding and "rig.loop.cpu: 3" in i.fix
    # unset: the loop takes the last allowed CPU (1: isolcpus keeps 2-3 out of the affinity)
    i = doctor.check_isolation(lab, LoopSettings())
    assert i.status == "warn" and "never lands on an isolated CPU" in i.fix
    i = doctor.check_isolation(lab, LoopSettings(cpu=7))
    assert i.status == "fail" and "outside this process's cpuset (0-3)" in i.finding
    s = doctor.check_smt(lab, LoopSettings(cpu=7))
    assert s.status == "fail" and "does not exist" in s.finding and "0-3" in s.fix


def test_isolation_from_the_cmdline_flags_and_cpuset_partitions(lab):
    (lab / CPU / "isolated").unlink()
    put(lab, "proc/cmdline", "ro isolcpus=managed_irq,domain,2-3 nohz_full=3\n")
    put(lab, f"{CPU}/nohz_full", "(null)\n")
    i = doctor.check_isolation(lab, LoopSettings(cpu=2))
    assert i.status == "ok" and i.data["isolated"] == [2, 3] and i.data["nohz_full"] == []
    assert "no nohz_full on it" in i.finding
    (lab / CPU / "nohz_full").unlink()  # without the file, the command line says
    put(lab, "proc/cmdline", "ro nohz_full=3\n")
    i = doctor.check_isolation(lab, LoopSettings(cpu=3))
    assert i.status == "warn" and "nohz_full but not isolated" in i.finding
    put(lab, "sys/fs/cgroup/cpuset.cpus.isolated", "3\n")  # a cgroup v2 isolated partition
    assert doctor.check_isolation(lab, LoopSettings(cpu=3)).status == "ok"


def test_preempt_dynamic_mode_and_older_kernels(lab):
    (lab / "sys/kernel/realtime").unlink()
    put(lab, "proc/version", "Linux version 6.8.0-45-generic (buildd@lcy02) #45-Ubuntu SMP "
        "PREEMPT_DYNAMIC Fri Aug 30 12:02:04 UTC 2024\n")  # fmt: skip
    put(lab, "sys/kernel/debug/sched/preempt", "none voluntary (full) lazy\n")
    p = doctor.check_preemption(lab)
    assert p.status == "warn" and "PREEMPT_DYNAMIC kernel in mode full" in p.finding
    assert "PREEMPT_RT" in p.fix and "preempt=full" not in p.fix
    put(lab, "sys/kernel/debug/sched/preempt", "none (voluntary) full\n")
    assert "preempt=full" in doctor.check_preemption(lab).fix
    put(lab, "proc/version", "Linux version 5.10.0-rt #1 SMP PREEMPT RT Mon Jan 1 2024\n")
    assert doctor.check_preemption(lab).status == "ok"
    put(lab, "proc/version", "Linux version 5.15.0 #1 SMP Mon Jan 1 2024\n")
    p = doctor.check_preemption(lab)
    assert p.status == "warn" and "voluntary or no preemption" in p.finding


def test_rtprio_limit_instead_of_cap_sys_nice(tmp_path):
    root = tmp_path / "vm"
    shutil.copytree(VM, root)
    limits = (root / "proc/self/limits").read_text()
    (root / "proc/self/limits").write_text(
        limits.replace("Max realtime priority     0                    0",
                       "Max realtime priority     99                   99")
    )  # fmt: skip
    c = doctor.check_capabilities(root, LoopSettings(priority=80))
    assert c.status == "ok" and "(RLIMIT_RTPRIO 99)" in c.finding
    assert doctor.check_capabilities(root, LoopSettings(priority=99)).status == "ok"


def test_timer_slack_is_live_and_can_be_replaced(monkeypatch):
    live = doctor.check_timer_slack()  # prctl on this process
    assert live.status in ("ok", "warn") and live.data["timerslack_ns"] >= 0
    monkeypatch.setattr(doctor, "timer_slack_ns", lambda root=doctor.ROOT: 1)
    t = doctor.check_timer_slack(VM)
    assert t.status == "ok" and t.finding == "timer slack 1 ns"


# --- the daemon's hook -------------------------------------------------------------------------


def test_log_checks_emits_one_event_per_item(monkeypatch):
    lines: list[str] = []
    findings = doctor.log_checks(None, lines.append)
    assert [f.name for f in findings] == CHEAP
    assert [line.split(" ", 1)[0] for line in lines] == [f"doctor.{n}" for n in CHEAP]
    for f, line in zip(findings, lines, strict=True):
        assert line.startswith(f"doctor.{f.name} {f.status}: {f.finding}")
        assert ("(fix: " in line) == (f.status != "ok" and bool(f.fix))

    def boom(*a):
        raise RuntimeError("no /proc")

    monkeypatch.setattr(doctor, "cheap_checks", boom)
    lines.clear()
    assert doctor.log_checks(None, lines.append) == []
    assert lines == ["doctor: checks failed: RuntimeError: no /proc"]


@pytest.mark.slow
def test_serve_logs_the_cheap_checks_at_start(tmp_path):
    from daemon_util import Served

    srv = Served(tmp_path)
    try:
        err = srv.stderr()
    finally:
        srv.close()
    for name in CHEAP:
        assert f"rtht serve: doctor.{name} " in err, err
    assert err.index("doctor.timer_slack") < err.index("serving ")


# --- the command line on this host -------------------------------------------------------------


def test_cli_json_on_this_host_has_every_item(rtht_main):
    proc = rtht_main("doctor", "--no-probe", "--json")
    assert proc.returncode == 0, proc.stderr
    items = json.loads(proc.stdout)
    assert [x["name"] for x in items] == CHEAP
    for x in items:
        assert set(x) == {"name", "status", "finding", "fix", "data"}
        assert x["status"] in doctor.STATUSES and x["finding"]
        assert isinstance(x["data"], dict)
        if x["status"] not in ("ok",):
            assert x["fix"], x


def test_cli_text_one_line_per_item_fix_below(rtht_main):
    proc = rtht_main("doctor", "--no-probe")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("rtht doctor: host readiness for a 1000 Hz loop")
    items = [ln for ln in lines[1:] if not ln.startswith(" ")]
    assert [ln.split()[1] for ln in items] == CHEAP
    for ln in lines[1:]:
        if ln.startswith(" "):
            assert ln.strip().startswith("fix: ")
        else:
            assert ln.split()[0] in doctor.STATUSES


def test_cli_takes_the_rig_loop_from_the_config(tmp_path, capsys):
    rig = tmp_path / "rig.yaml"
    rig.write_text("name: r\nbackend: sim\nloop: {rate_hz: 4096, priority: 70, cpu: 0}\n")
    assert main(["doctor", "--config", str(rig), "--no-probe", "--json"]) == 0
    items = by_name(doctor.Finding(**x) for x in json.loads(capsys.readouterr().out))
    assert items["smt"].data["loop_cpu"] == 0
    assert items["capabilities"].data["priority"] == 70


@pytest.mark.parametrize(
    "args, message",
    [
        (["--config", "/nonexistent/rig.yaml"], "/nonexistent/rig.yaml"),
        (["--probe-seconds", "0"], "--probe-seconds 0: must be in"),
        (["--probe-seconds", "nan"], "--probe-seconds nan"),
    ],
)
def test_cli_bad_input_is_one_line_exit_2(rtht_main, args, message):
    proc = rtht_main("doctor", *args)
    assert proc.returncode == 2
    assert proc.stderr.startswith("rtht: error: ") and message in proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.splitlines()) == 1


def test_cli_refuses_a_test_file_as_config(tmp_path, rtht_main):
    test = tmp_path / "t.yaml"
    test.write_text("name: t\nduration: 1\nsubstructure: {kind: chain}\n")
    proc = rtht_main("doctor", "--config", test, "--no-probe")
    assert proc.returncode == 2 and "a test file has no rig" in proc.stderr


# --- the probe ---------------------------------------------------------------------------------


@pytest.mark.slow
def test_short_probe_has_its_structure(monkeypatch, capsys):
    """Structure only: this VM stalls, so no timing threshold is asserted."""
    monkeypatch.setattr(doctor, "live_supervisors", lambda: [])
    assert main(["doctor", "--json", "--probe-seconds", "0.5"]) == 0
    items = json.loads(capsys.readouterr().out)
    assert [x["name"] for x in items] == [*CHEAP, "probe"]
    probe = items[-1]
    assert probe["status"] in ("ok", "warn", "fail"), probe
    d = probe["data"]
    assert d["cycles"] == 500 and d["rate_hz"] == 1000.0 and d["seconds"] == 0.5
    assert isinstance(d["misses"], int) and 0 <= d["misses"] <= 500
    assert 0 <= d["p50_us"] <= d["p99_us"] <= d["p999_us"] <= d["max_us"]
    assert isinstance(d["fifo"], bool) and isinstance(d["refused"], list)
    assert "500 wake-ups at 1000 Hz in 0.5 s" in probe["finding"]


def test_probe_is_not_run_beside_a_live_loop(monkeypatch):
    monkeypatch.setattr(doctor, "live_supervisors", lambda: [4242])
    p = doctor.check_probe(None, 0.5)
    assert p.status == "unknown" and "pid 4242" in p.finding and "rtht serve" in p.fix
