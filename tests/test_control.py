"""Controllers (rtht.control) on a plain first-order plant simulated here exactly.

The plant is the paper's transfer system G = 20/(s+20), discretized exactly for a command held
over each cycle; the reference model 40/(s+40) is computed the same way from the demand. MCS
must adapt to the Erzberger gains K = -1 and K_r = 2 that make 20/(s+20) under
u = K x + K_r r behave as 40/(s+40).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtht.control import make_controller
from rtht.control.direct import DirectControl, DirectController
from rtht.control.mcs import MCSControl, MCSController, MCSMDControl, MCSMDController
from rtht.replay.metrics import nrms_pct

DT = 1e-3
A_P = 20.0  # plant 20/(s+20)
A_M = 40.0  # reference model 40/(s+40)
PHI_P, GAM_P = math.exp(-A_P * DT), 1.0 - math.exp(-A_P * DT)
PHI_M, GAM_M = math.exp(-A_M * DT), 1.0 - math.exp(-A_M * DT)

#: Continuous-time Erzberger gains: 20/(s+20) with u = K x + K_r r is 40/(s+40).
K_ERZ, KR_ERZ = -(A_M - A_P) / A_P, A_M / A_P
#: The same matching for the sampled plant and model (phi_p + gam_p K = phi_m, gam_p K_r = gam_m).
K_SAMPLED, KR_SAMPLED = (PHI_M - PHI_P) / GAM_P, GAM_M / GAM_P


def sum_of_sines(t: float, amp: float = 0.1) -> float:
    return amp * (
        math.sin(2 * math.pi * 0.3 * t)
        + 0.7 * math.sin(2 * math.pi * 1.1 * t + 1.0)
        + 0.5 * math.sin(2 * math.pi * 2.7 * t + 2.0)
    )


def square_wave(t: float, amp: float = 0.1) -> float:
    return amp if math.sin(2 * math.pi * 0.4 * t) >= 0.0 else -amp


def run_mcs(ctrl, demand, seconds: float):
    """MCS loop: the reference model's x_m(t_k) is the controller's x_num; r1 is the demand."""
    n = int(round(seconds / DT))
    x = x_m = 0.0
    ks, krs, err = np.empty(n), np.empty(n), np.empty(n)
    xs, xms = np.empty(n), np.empty(n)
    for k in range(n):
        r_k, r_next = demand(k * DT), demand((k + 1) * DT)
        u = ctrl.command(x_m, x, r_k, r_next, 0.0, 0.0)
        ks[k], krs[k], err[k] = ctrl.k, ctrl.kr, x_m - x
        xs[k], xms[k] = x, x_m
        x = PHI_P * x + GAM_P * u  # plant, command held over the cycle
        x_m = PHI_M * x_m + GAM_M * r_next  # reference model, same held demand
    return ks, krs, err, xs, xms


@pytest.mark.parametrize("demand", [sum_of_sines, square_wave], ids=["sines", "square"])
def test_mcs_converges_to_the_erzberger_gains(demand):
    ctrl = MCSController(MCSControl(kind="mcs"), DT)
    assert (ctrl.k, ctrl.kr) == (0.0, 0.0)
    ks, krs, err, xs, xms = run_mcs(ctrl, demand, 150.0)
    # Within 5 % of the continuous-time gains (the sampled plant's exact matching gains are
    # 2 % from them at 1 kHz), and within 0.05 % of those sampled-data gains.
    assert ks[-1] == pytest.approx(K_ERZ, rel=0.05)
    assert krs[-1] == pytest.approx(KR_ERZ, rel=0.05)
    assert ks[-1] == pytest.approx(K_SAMPLED, rel=5e-4)
    assert krs[-1] == pytest.approx(KR_SAMPLED, rel=5e-4)
    # It converged, rather than passing through: the last 20 s hardly move.
    last = slice(-20_000, None)
    assert np.ptp(ks[last]) < 0.01 and np.ptp(krs[last]) < 0.01
    # And the plant now tracks the reference model; at first it did not.
    late = nrms_pct(xs[-10_000:], xms[-10_000:])
    early = nrms_pct(xs[:2000], xms[:2000])
    assert late < 0.05
    assert early > 5.0


def test_mcs_with_erzberger_gains_and_no_adaptation_is_the_fixed_law():
    cfg = MCSControl(kind="mcs", alpha=0.0, beta=0.0, k0=-1.0, kr0=2.0)
    ctrl = make_controller(cfg, DT)
    for x_num, x_meas, r_next in ((0.1, 0.05, 0.2), (-0.3, 0.01, 0.07)):
        u = ctrl.command(x_num, x_meas, 0.0, r_next, 0.0, 0.0)
        assert u == pytest.approx(-1.0 * x_meas + 2.0 * r_next, abs=1e-15)
        assert ctrl.y_e == pytest.approx(cfg.c_e * (x_num - x_meas))
        assert (ctrl.k, ctrl.kr) == (-1.0, 2.0)


def test_mcs_adaptive_law_increments():
    """One step of eqs. (8)-(9): K = K0 + alpha sum(y_e x dt) + beta y_e x, likewise K_r."""
    cfg = MCSControl(kind="mcs", alpha=5.0, beta=0.5, c_e=400.0, k0=0.3, kr0=0.7)
    ctrl = MCSController(cfg, DT)
    ctrl.command(0.0, 0.0, 0.0, 0.02, 0.0, 0.0)  # r(t_1) = 0.02 is remembered for next cycle
    x_num, x_meas = 0.011, 0.01
    u = ctrl.command(x_num, x_meas, 0.02, 0.03, 0.0, 0.0)
    y_e = 400.0 * (x_num - x_meas)
    k = 0.3 + 5.0 * y_e * x_meas * DT + 0.5 * y_e * x_meas
    kr = 0.7 + 5.0 * y_e * 0.02 * DT + 0.5 * y_e * 0.02
    assert (ctrl.k, ctrl.kr) == (pytest.approx(k, rel=1e-12), pytest.approx(kr, rel=1e-12))
    assert u == pytest.approx(k * x_meas + kr * 0.03, rel=1e-12)
    ctrl.reset()
    assert (ctrl.k, ctrl.kr, ctrl.y_e) == (0.3, 0.7, 0.0)


def x_num_signal(t: float) -> tuple[float, float]:
    """A smooth 'numerical model' trajectory and its velocity."""
    w1, w2 = 2 * math.pi * 0.5, 2 * math.pi * 1.7
    x = 0.05 * math.sin(w1 * t) + 0.02 * math.sin(w2 * t + 0.5)
    v = 0.05 * w1 * math.cos(w1 * t) + 0.02 * w2 * math.cos(w2 * t + 0.5)
    return x, v


def run_tracking(ctrl, seconds: float):
    """The plant asked to follow x_num(t): what a hybrid test's transfer system must do."""
    n = int(round(seconds / DT))
    x = 0.0
    xs, xn = np.empty(n), np.empty(n)
    for k in range(n):
        x_k, _ = x_num_signal(k * DT)
        x_next, v_next = x_num_signal((k + 1) * DT)
        u = ctrl.command(x_k, x, x_k, x_next, x_next, v_next)
        xs[k], xn[k] = x, x_k
        x = PHI_P * x + GAM_P * u
    return xs, xn


def test_mcsmd_tracks_the_numerical_model_where_mcs_lags():
    """With the Erzberger gains fixed, MCS makes the plant behave like 40/(s+40) of the demand
    (a lag), while MCSMD's modified demand r' = (x' + a_m x)/b_m cancels that lag."""
    fixed = dict(alpha=0.0, beta=0.0, k0=K_ERZ, kr0=KR_ERZ)
    xs_mcs, xn = run_tracking(MCSController(MCSControl(kind="mcs", **fixed), DT), 10.0)
    xs_md, _ = run_tracking(MCSMDController(MCSMDControl(kind="mcsmd", **fixed), DT), 10.0)
    tail = slice(2000, None)
    lag_mcs = nrms_pct(xs_mcs[tail], xn[tail])
    lag_md = nrms_pct(xs_md[tail], xn[tail])
    assert lag_mcs > 5.0
    assert lag_md < 1.0
    assert lag_mcs > 10 * lag_md


def test_mcsmd_adapts_from_zero_gains_and_then_tracks():
    ctrl = MCSMDController(MCSMDControl(kind="mcsmd"), DT)
    xs, xn = run_tracking(ctrl, 120.0)
    early = nrms_pct(xs[:2000], xn[:2000])
    late = nrms_pct(xs[-10_000:], xn[-10_000:])
    assert early > 10.0
    assert late < 2.0
    assert late < early / 10
    assert ctrl.k < 0.0 < ctrl.kr


def test_mcsmd_records_the_modified_demand_at_t_k():
    ctrl = MCSMDController(MCSMDControl(kind="mcsmd", a_m=40.0, b_m=20.0), DT)
    ctrl.command(0.0, 0.0, 0.0, 0.0, 0.01, 0.3)
    expected = (0.3 + 40.0 * 0.01) / 20.0  # r' for t_1, computed from x_num(t_1), v_num(t_1)
    ctrl.command(0.01, 0.0, 0.0, 0.0, 0.02, 0.1)
    assert ctrl.r_prime == pytest.approx(expected, rel=1e-12)


def test_direct_controller_sends_the_model_displacement():
    ctrl = DirectController(DirectControl(kind="direct"), DT)
    assert ctrl.command(0.01, 0.008, 0.0, 0.0, 0.0123, 0.4) == 0.0123
    # it declares no fields, and the base gives it none of MCS's (issue 23: no k, kr in the
    # base): nothing of it is logged, nothing of it is bounded
    assert ctrl.fields == ctrl.adaptive == ()
    assert not any(hasattr(ctrl, f) for f in ("k", "kr", "y_e", "r_prime"))


def test_beta_defaults_to_a_tenth_of_alpha():
    assert MCSControl(kind="mcs", alpha=7.0).beta_value == pytest.approx(0.7)
    assert MCSControl(kind="mcs", alpha=7.0, beta=0.0).beta_value == 0.0


# --- the compensator seam ---------------------------------------------------------------


def test_controllers_declare_what_they_log_and_adapt():
    from rtht.control import make_controller

    direct = make_controller(DirectControl(kind="direct"), DT)
    mcs = make_controller(MCSControl(kind="mcs"), DT)
    mcsmd = make_controller(MCSMDControl(kind="mcsmd"), DT)
    assert direct.fields == direct.adaptive == ()
    assert mcs.fields == ("k", "kr", "y_e") and mcsmd.fields == ("k", "kr", "y_e", "r_prime")
    assert mcs.adaptive == mcsmd.adaptive == ("k", "kr")


def test_each_kind_has_only_its_own_fields():
    from pydantic import TypeAdapter, ValidationError

    from rtht.config import ControllerConfig

    adapter = TypeAdapter(ControllerConfig)
    assert isinstance(adapter.validate_python({"kind": "mcs", "alpha": 2.0}), MCSControl)
    for bad in ({"kind": "direct", "alpha": 5.0}, {"kind": "mcs", "a_m": 40.0}):
        with pytest.raises(ValidationError, match="Extra inputs"):
            adapter.validate_python(bad)


def test_the_interlocks_bound_what_the_controller_declares_adaptive(tmp_path):
    """Gains are bounded because MCS declares them adaptive, not because its kind is not
    direct: a direct test never trips on a gain, an MCS one does past the bound."""
    import hal
    from rtht.config import RigConfig, TestConfig, backend_settings
    from rtht.cycle import Cycle, rig_layout
    from rtht.log.writer import LogWriter
    from rtht.runner import LogRecorder
    from rtht.safety import Flag

    rig = RigConfig()
    backend = hal.create("sim", backend_settings(rig), 1e-3)
    backend.configure()
    try:
        for ctrl, trips in (({"kind": "direct"}, False), ({"kind": "mcs"}, True)):
            test = TestConfig.model_validate({
                "name": "t", "duration": 1.0, "controller": ctrl,
                "substructure": {"kind": "chain", "masses": [1.0], "springs": [100.0],
                                 "dampers": [1.0]},
            })  # fmt: skip
            with LogWriter(tmp_path / f"{ctrl['kind']}.mcap", {}, rig_layout(test, rig)) as w:
                cycle = Cycle(test, rig, backend, LogRecorder(w, 0, 1e-3))
            law, locks = cycle.controller, cycle.interlocks
            law.k, law.kr = 1e3, 1.0  # on direct, attributes it does not declare: never read
            flags = locks.check(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0)
            assert bool(flags & Flag.GAIN) == trips, ctrl
    finally:
        backend.close()


def test_a_gain_stage_follows_the_law():
    """The seam's trivial stage: u' = g u + o after the law, composed once at configure."""
    from rtht.control import make_compensator

    law_only = make_compensator(MCSControl(kind="mcs", k0=0.5, kr0=1.5), DT)
    staged = make_compensator(
        MCSControl(kind="mcs", k0=0.5, kr0=1.5, stages=[
            {"kind": "gain", "gain": 2.0, "offset": 0.001}, {"kind": "gain", "gain": 0.5},
        ]), DT,
    )  # fmt: skip
    assert law_only.command == law_only.law.command  # no stage: nothing added per cycle
    for x_num, x_meas, r_next in ((0.0, 0.0, 0.01), (0.01, 0.008, 0.02), (0.02, 0.019, 0.0)):
        u = law_only.command(x_num, x_meas, 0.0, r_next, 0.0, 0.0)
        assert staged.command(x_num, x_meas, 0.0, r_next, 0.0, 0.0) == pytest.approx(
            0.5 * (2.0 * u + 0.001)
        )
