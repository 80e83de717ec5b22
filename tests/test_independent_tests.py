"""Consecutive daemon tests are independent (issue 22, item 3): a START needs the rig at rest
(``daemon.at_rest``, measured on the HAL's readings while the loop holds), and the simulated
rig's truth, its emulated reference and the compensator start from the test's initial state
every time, so a test run after another gives the same records as that test run alone.

Real daemons over their socket (tests/daemon_util.py), real logs read back."""

from __future__ import annotations

import re
import threading
import time

import numpy as np
import pytest
from daemon_util import REPO, SINE_TEST, Served, log_of

import hal
from rtht import config
from rtht.config import ConfigError, RigConfig, backend_settings, validate
from rtht.model import numerical_part

FIG12 = str(REPO / "sims/scenarios/fig12-mcsmd-case1-initial-gains-noise.yaml")
NOISE = {"noise": {"displacement": 0.00046, "force": 0.041, "seed": 12}}  # fig12's 5 %
# wall-clock fields of a record, and its LATE bit, differ between any two runs
TIMING = ("_cdr", "lateness", "compute", "flags")


def _run_to_end(d: Served, test, duration: float | None = None) -> dict:
    kw = {} if duration is None else {"duration": duration}
    d.start(test, **kw)
    return d.wait_ended()


def _ring(d: Served) -> np.ndarray:
    """Run the sine test to its end mid-swing (1.25 s of 1 Hz): the specimen rings while the
    loop holds after it. Returns the force readings of its ramp-out and hold."""
    d.start(SINE_TEST, duration=1.25)
    st = d.wait_ended()
    assert st["reason"] == "complete"
    c = log_of(st).cycles
    return c["f_meas"][c["t"] > 1.25 - 1e-9]


def _same_records(a, b) -> None:
    """Every recorded value but the wall-clock ones equal to 1e-12: cycles, model, truth."""
    ca, cb = a.cycles, b.cycles
    assert ca.size == cb.size > 0
    for name in ca.dtype.names:
        if name not in TIMING:
            np.testing.assert_allclose(ca[name], cb[name], rtol=0, atol=1e-12, err_msg=name)
    for topic in ("model", "sim"):
        ta, tb = getattr(a, topic), getattr(b, topic)
        for name in ta.dtype.names:
            if name != "_cdr":
                np.testing.assert_allclose(
                    ta[name], tb[name], rtol=0, atol=1e-12, err_msg=f"{topic}.{name}"
                )


@pytest.mark.slow
@pytest.mark.parametrize("noise", [False, True], ids=["noise-off", "noise-on"])
def test_a_test_run_after_another_equals_the_same_test_run_alone(tmp_path, noise):
    """fig12's test (MCSMD, adaptive) for 3 s, started while the specimen still rings from a
    stopped test, against the same test in a fresh daemon. At af4ecec/2b148b0 the second test
    began with mass A moving and the paper rig's emulated part where the first left it."""
    rig = {
        "ideal": False,  # the paper's 20 rad/s lags: the rods have state too
        "sim": NOISE if noise else {},
        # default at-rest thresholds (1e-3 of the limits): 100 N lets the ringing rig start,
        # which is the case this test is about
        "limits": {"force": 1e5},
        "at_rest": None,  # the rig file says nothing: the defaults apply
    }
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    first = Served(tmp_path / "a", **rig)
    try:
        ringing = _ring(first)
        assert np.ptp(ringing) > 0.5  # the first test left the specimen moving
        after = log_of(_run_to_end(first, FIG12, 3.0))
    finally:
        first.close()
    alone = Served(tmp_path / "b", **rig)
    try:
        single = log_of(_run_to_end(alone, FIG12, 3.0))
    finally:
        alone.close()
    assert after.complete and single.complete
    _same_records(after, single)
    if not noise:
        assert after.cycles["f_meas"][0] == 0.0  # from rest: no force at t = 0


@pytest.mark.slow
def test_start_on_a_ringing_rig_is_refused_with_the_values(tmp_path):
    """Stopped mid-swing, the specimen rings: START at once is refused in one line naming the
    interface velocity and the force variation, each against its threshold; no log is
    opened for it. (At 2b148b0 it started on the moving rig.)"""
    d = Served(tmp_path, at_rest=None)  # the defaults
    try:
        _ring(d)
        logs_before = sorted((tmp_path / "logs").iterdir())
        reply = d.req({"cmd": "start", "test": SINE_TEST})
        assert not reply["ok"], reply
        err = reply["error"]
        assert "\n" not in err
        m = re.search(
            r"not at rest: interface velocity (\S+) m/s \(at most (\S+)\), "
            r"force variation (\S+) N \(at most (\S+)\) over the last 0.5 s",
            err,
        )
        assert m, err
        velocity, v_max, force, f_max = map(float, m.groups())
        assert v_max == pytest.approx(5.0e-3) and f_max == pytest.approx(0.2)  # 1e-3 of limits
        assert force > f_max  # refused for the force: the ringing specimen
        assert velocity <= v_max  # the ideal rod holds still
        assert sorted((tmp_path / "logs").iterdir()) == logs_before
        st = d.status()
        assert st["state"] == "hold" and not st["testing"]
    finally:
        d.close()


@pytest.mark.slow
def test_a_start_with_wait_starts_once_the_rig_has_settled(tmp_path):
    """``at_rest.wait``: the START waits for the ringing to die down below the threshold, then
    runs; its first event holds the values it was judged on, and it starts from rest."""
    # N: the reference rig rings at 2.9 Hz with a 6.7 s time constant, about 0.8 N (block
    # means' range) when the START comes: it waits some 6 s to pass below this
    threshold = 0.3
    d = Served(tmp_path, daemon={"at_rest": {"force_range": threshold, "wait": 25.0}})
    try:
        ringing = _ring(d)
        assert np.ptp(ringing) > threshold  # the rig was moving when the test ended
        reply = d.req({"cmd": "start", "test": SINE_TEST, "duration": 0.5})
        assert reply["ok"], reply
        st = d.wait_ended()
        log = log_of(st)
        first = next(e for e in log.events if e["name"] == "state")
        judged = first["details"]["at_rest"]
        assert judged["force_range"] <= judged["force_range_max"] == threshold
        assert judged["velocity"] <= judged["velocity_max"]
        assert judged["waited"] > judged["window"]  # it did wait for the rig, not the window
        assert log.cycles["f_meas"][0] == 0.0  # the sim rig restarted from rest
        assert st["reason"] == "complete"
    finally:
        d.close()


@pytest.mark.slow
def test_a_stop_while_the_start_waits_withdraws_it(tmp_path):
    """A START waiting for rest is an operator's to cancel: stop withdraws it, it never runs."""
    d = Served(tmp_path, daemon={"at_rest": {"force_range": 0.01, "wait": 60.0}})
    try:
        _ring(d)
        replies: list[dict] = []
        t = threading.Thread(
            target=lambda: replies.append(d.req({"cmd": "start", "test": SINE_TEST}))
        )
        t.start()
        d.wait(lambda s: s["starting"] == "loop", "START waiting in the loop")
        assert d.req({"cmd": "stop"})["ok"]
        t.join(60)
        assert replies and not replies[0]["ok"], replies
        assert "withdrawn" in replies[0]["error"]
        st = d.status()
        assert not st["testing"] and st["counters"]["tests"] == 1
    finally:
        d.close()


def _sim_backend(reset: bool) -> hal.HardwareInterface:
    rig = RigConfig.model_validate(
        {"backend": "sim", "sim": {"reset_at_start": reset, **NOISE}}
    )
    b = hal.create("sim", backend_settings(rig), 1e-3)
    b.configure()
    return b


def test_the_sim_backend_restarts_its_truth_at_each_test_unless_told_not_to(tmp_path):
    """prepare (each test's) puts the sim rig back as built, noise included; with
    ``reset_at_start: false`` it carries on as a real specimen would."""
    part = numerical_part(config.TestConfig.model_validate({**SINE_TEST, "excitation": {}}))
    for reset in (True, False):
        b = _sim_backend(reset)
        b.prepare(part)
        fresh = (b.truth(), tuple(b.read().values))
        frame = b.new_commands()
        frame.values[0] = 0.01
        b.activate()
        for _ in range(200):
            b.write(frame)
        b.deactivate()
        b.prepare(part)
        again = (b.truth(), tuple(b.read().values))
        assert (again == fresh) is reset
        b.close()


def test_holding_the_sim_rig_lets_it_ring_and_settle():
    """Between tests the sim rig lives on at the held command (read_holding), so the at-rest
    check sees a real settling; the window's statistics see it as the loop does."""
    b = _sim_backend(True)
    frame = b.new_commands()
    frame.values[0] = 0.01  # a step: mass A rings
    b.activate()
    b.write(frame)
    b.deactivate()
    from rtht.rt.loop import HoldWindow

    rig = RigConfig.model_validate({"backend": "sim"})
    win = HoldWindow(rig)
    end = time.perf_counter_ns() + int(0.8e9)
    while (now := time.perf_counter_ns()) < end:
        v = b.read_holding().values
        win.add(now, v[0], v[1])
        time.sleep(0.001)
    got = win.measure(now)
    assert got is not None
    assert got[1] > win.force_range  # ringing: tenths of a newton against 1 N of limits/1000
    assert not win.at_rest(got)
    b.close()


def test_the_window_is_judged_only_once_full_and_nan_is_not_at_rest():
    from rtht.rt.loop import HoldWindow

    rig = RigConfig.model_validate({"backend": "sim"})
    win = HoldWindow(rig)
    t0 = 10**12
    for i in range(300):  # 0.3 s of a 0.5 s window
        win.add(t0 + i * 1_000_000, 0.0, 0.0)
    assert win.measure(t0 + 299 * 1_000_000) is None
    for i in range(300, 600):
        win.add(t0 + i * 1_000_000, 0.0, 0.0)
    now = t0 + 599 * 1_000_000
    assert win.measure(now) == (0.0, 0.0) and win.at_rest((0.0, 0.0))
    win.add(now + 1_000_000, 0.0, float("nan"))
    got = win.measure(now + 1_000_000)
    assert got is not None and not win.at_rest(got)
    assert "not at rest" in win.refusal(got) and "nan" in win.refusal(got)


def test_the_at_rest_section_is_validated_in_one_line():
    with pytest.raises(ConfigError) as exc:
        validate(RigConfig, {"daemon": {"at_rest": {"window": 0.0}}}, "rig.yaml")
    assert "at_rest" in str(exc.value) and "\n" not in str(exc.value).strip()


def test_a_can_rig_is_read_while_holding_without_ageing_its_frames():
    """The CAN backend's readings stay live between tests (frames drained), while its read
    count, which staleness is measured in, does not move: thousands of looks while holding
    and no frame leave the next test's first read healthy."""
    from test_can import FIG12, on_can, rig_data

    sc = on_can(FIG12, rig_data())
    b = hal.create(sc.rig.backend, backend_settings(sc.rig), 1.0 / sc.rig.loop.rate_hz)
    try:
        b.configure()
        cmd = b.new_commands()
        cmd["u"] = 0.005
        b.activate()
        for _ in range(50):
            b.read()
            b.write(cmd)
        b.deactivate()
        cycles, before = b._cycle, b.read_holding()["x1"]
        for _ in range(100):  # the devices go on sending (the emulated rig steps)
            b.emulator.step(0.0, 0.0, 0.0, 0.0)
        moved = b.read_holding()["x1"]
        assert moved != before  # the drained frames are the readings
        for _ in range(5000):  # no frames: many idle looks
            b.read_holding()
        assert b._cycle == cycles
        b.activate()
        assert b.read().health == 0
    finally:
        b.close()
