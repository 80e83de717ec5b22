"""The loop's wait policy: ``loop.spin`` in seconds or ``auto``, within RT throttling's budget.

What a spin buys is measured by ``bench/loop_latency.py --spins`` (never asserted here: this
VM's timing is not the code's); these tests pin the policy's decisions."""

from __future__ import annotations

import pytest

from rtht.config import ConfigError, LoopConfig, RigConfig, validate
from rtht.rt.sched import cpu_list, isolated_cpus, resolve_spin, rt_budget


def test_cpu_lists_parse_as_the_kernel_writes_them():
    assert cpu_list("2-3,6\n") == {2, 3, 6}
    assert cpu_list("0") == {0}
    assert cpu_list("") == set() and cpu_list("\n") == set()
    assert cpu_list("2-x") == set()  # malformed: nothing isolated, never a traceback


def test_isolated_cpus_are_isolcpus_and_nohz_full(tmp_path):
    (tmp_path / "isolated").write_text("3\n")
    (tmp_path / "nohz_full").write_text("2-3\n")
    assert isolated_cpus(str(tmp_path)) == {2, 3}
    assert isolated_cpus(str(tmp_path / "missing")) == set()


def test_rt_budget_reads_the_throttling_share(tmp_path):
    (tmp_path / "sched_rt_runtime_us").write_text("950000\n")
    (tmp_path / "sched_rt_period_us").write_text("1000000\n")
    assert rt_budget(str(tmp_path)) == pytest.approx(0.95)
    (tmp_path / "sched_rt_runtime_us").write_text("-1\n")
    assert rt_budget(str(tmp_path)) is None  # throttling off
    assert rt_budget(str(tmp_path / "missing")) is None


def test_auto_spins_only_on_an_isolated_cpu():
    spin, note = resolve_spin("auto", 1000.0, 3, True, isolated={3}, budget=0.95)
    assert spin == 800_000 and note == ""  # 0.9 of the period less a tenth for the cycle
    assert resolve_spin("auto", 1000.0, 2, True, isolated={3}, budget=0.95) == (0, "")
    assert resolve_spin("auto", 1000.0, None, True, isolated={3}, budget=0.95) == (0, "")
    # with throttling off the budget does not bind; 4096 Hz: 0.8 of 244 µs
    assert resolve_spin("auto", 4096.0, 3, True, isolated={3}, budget=None)[0] == 195_312


def test_a_spin_past_the_throttling_budget_is_cut_with_a_warning():
    spin, note = resolve_spin(0.0009, 1000.0, 1, True, isolated=set(), budget=0.5)
    assert spin == 350_000  # 0.5 - 0.15 of the period
    assert "cut to 350 us" in note and "RT throttling" in note
    # within the budget, or not SCHED_FIFO (nothing to throttle): as given
    assert resolve_spin(0.0004, 1000.0, 1, True, isolated=set(), budget=0.95) == (400_000, "")
    assert resolve_spin(0.0009, 1000.0, 1, False, isolated=set(), budget=0.5) == (900_000, "")


def test_the_config_takes_auto_by_default_and_refuses_a_spin_with_no_room_left():
    assert LoopConfig().spin == "auto"
    assert LoopConfig(spin=0.0008).spin == 0.0008
    with pytest.raises(ConfigError, match="at most 0.0009 s"):
        validate(RigConfig, {"loop": {"rate_hz": 1000.0, "spin": 0.00095}}, "rig.yaml")
    with pytest.raises(ConfigError, match="loop.spin"):
        validate(RigConfig, {"loop": {"spin": "sometimes"}}, "rig.yaml")
