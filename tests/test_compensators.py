"""The compensators beside MCS/MCSMD, wired into the controller config: each against an
analytic expectation, and the stage chain against the stages applied by hand."""

from __future__ import annotations

import cmath
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import cont2discrete

from rtht import config
from rtht.config import ConfigError, load_scenario, validate
from rtht.control import make_compensator
from rtht.control.base import LawSettings
from rtht.control.blocks.discrete import frequency_response, tustin
from rtht.control.pi_lead import BENCHMARK_LEAD
from rtht.log.reader import open_log
from rtht.runner import run_fast

REPO = Path(__file__).resolve().parents[1]
FIG11 = REPO / "sims" / "scenarios" / "fig11-mcsmd-case1-zero-gains.yaml"


def controller(data: dict) -> LawSettings:
    test = validate(
        config.TestConfig,
        {
            "name": "t",
            "duration": 1.0,
            "controller": data,
            "substructure": {
                "kind": "chain",
                "masses": [1.0],
                "springs": [100.0],
                "dampers": [0.15],
            },
        },  # fmt: skip
        "t.yaml",
    )
    return test.controller


@pytest.mark.parametrize(
    "data, message",
    [
        ({"kind": "feedforward", "plant": {"num": [1.0, 2.0], "den": [1.0, 20.0]}}, "plant must"),
        ({"kind": "feedforward", "plant": {"num": [20.0], "den": [1.0, 2.0, 3.0, 4.0]}}, "plant"),
        ({"kind": "ats", "order": 1, "initial": [1.0, 0.0, 0.0]}, "initial needs 2 entries"),
        (
            {"kind": "pi_lead", "stages": [{"kind": "tf", "num": [1.0, 0.0], "den": [1.0]}]},
            "improper",
        ),
        (
            {"kind": "direct", "stages": [{"kind": "extrapolation", "order": 4, "delay": 0.01}]},
            "controller.stages.0.order: Input should be less than or equal to 3",
        ),
    ],
)
def test_a_compensator_it_cannot_build_is_one_clear_error(data, message):
    with pytest.raises(ConfigError, match=message):
        controller(data)


def test_ats_bounds_that_exclude_its_start_are_refused_at_configure_time():
    cfg = controller({"kind": "ats", "order": 1, "bounds": [[0.5, 0.9], [0.0, 1.0]]})
    with pytest.raises(ConfigError, match="initial a0 = 1.0 is outside its bounds"):
        make_compensator(cfg, 1e-3)


@pytest.mark.parametrize("dt", [1e-3, 1 / 4096])
def test_the_phase_lead_matches_its_continuous_response_at_the_design_points(dt):
    """The benchmark's lead G_T = (50.8316 s + 8570.40)/(s + 8570.40), by Tustin: its discrete
    response equals the continuous one within Tustin's frequency warping, under 0.1 % in
    magnitude and 0.1 degree in phase up to 20 Hz (the band a structural test excites)."""
    lead = BENCHMARK_LEAD
    num_z, den_z = tustin(lead.num, lead.den, dt)
    for f in (0.5, 1.0, 5.0, 10.0, 20.0):
        s = 2j * math.pi * f
        h_c = np.polyval(lead.num, s) / np.polyval(lead.den, s)
        h_d = frequency_response(num_z, den_z, f, dt)
        assert abs(abs(h_d) / abs(h_c) - 1.0) < 1e-3, f
        assert abs(math.degrees(cmath.phase(h_d / h_c))) < 0.1, f
    assert abs(frequency_response(num_z, den_z, 0.0, dt) - 1.0) < 1e-12  # DC gain 1


@pytest.mark.parametrize(
    "plant",
    [
        {"num": [20.0], "den": [1.0, 20.0]},  # the paper's actuator, 20/(s + 20)
        {"num": [40.0**2], "den": [1.0, 2 * 0.7 * 40.0, 40.0**2]},  # second order, 6.4 Hz
    ],
)
def test_the_feedforward_times_its_plant_is_unity_in_the_band(plant):
    """u = inverse(plant) applied to the target's own x, x', x'' at t_k+1, held over the
    cycle, through the plant discretized exactly (ZOH): the plant's output tracks a sine
    target to within 1 % in amplitude and 1 degree in phase up to 5 Hz at 1 kHz. What is left
    is the zero-order hold's half-sample lag (0.9 degree at 5 Hz) and its amplitude droop."""
    dt = 1e-3
    cfg = controller({"kind": "feedforward", "plant": plant})
    law = make_compensator(cfg, dt).command
    den = np.array(plant["den"], float)
    n = len(den) - 1
    a = np.zeros((n, n))
    a[:-1, 1:] = np.eye(n - 1)
    a[-1] = -den[::-1][:-1] / den[0]
    b = np.zeros((n, 1))
    b[-1, 0] = plant["num"][0] / den[0]
    ad, bd, *_ = cont2discrete((a, b, np.eye(n), np.zeros((n, 1))), dt, "zoh")
    for f in (0.5, 1.0, 2.0, 5.0):
        w = 2 * math.pi * f
        k = np.arange(int(round(8 / f / dt)) + 1)
        t = k * dt
        z = np.zeros(n)
        y = np.empty(len(k))
        for i in range(len(k)):
            y[i] = z[0]
            tn = t[i] + dt
            u = law(0.0, 0.0, 0.0, 0.0, math.sin(w * tn), w * math.cos(w * tn),
                    -w * w * math.sin(w * tn))  # fmt: skip
            z = ad @ z + bd[:, 0] * u
        tail = slice(len(k) // 2, None)  # past the start-up transient
        ref = np.exp(1j * w * t[tail])
        gain = (y[tail] @ ref.conj()) / (np.sin(w * t[tail]) @ ref.conj())
        assert abs(abs(gain) - 1.0) < 0.01, (f, abs(gain))
        assert abs(math.degrees(cmath.phase(gain))) < 1.0, (f, math.degrees(cmath.phase(gain)))


def test_a_stage_chain_equals_its_stages_applied_by_hand():
    """mcsmd, then a gain, a discrete lead and an extrapolator: the generated chain gives
    exactly what the law followed by each block gives."""
    from rtht.control import make_controller
    from rtht.control.blocks.discrete import DiscreteTF
    from rtht.control.blocks.extrapolation import PolynomialExtrapolator

    dt = 1e-3
    stages = [
        {"kind": "gain", "gain": 0.9, "offset": 0.001},
        {"kind": "gain", "gain": 1.1},
        {"kind": "tf", "num": [0.05, 1.0], "den": [0.01, 1.0]},
        {"kind": "extrapolation", "order": 2, "delay": 0.0123},
    ]
    cfg = controller({"kind": "mcsmd", "k0": 1.0, "stages": stages})
    chain = make_compensator(cfg, dt).command
    law = make_controller(cfg, dt).command
    lead = DiscreteTF(*tustin([0.05, 1.0], [0.01, 1.0], dt)).step
    ex = PolynomialExtrapolator(2, 0.0123, dt).step
    rng = np.random.default_rng(7)
    for args in rng.normal(0.0, 0.01, (500, 7)).tolist():
        by_hand = ex(lead(1.1 * (0.9 * law(*args) + 0.001)))
        assert chain(*args) == pytest.approx(by_hand, rel=1e-12, abs=1e-15)


def test_ats_identifies_the_paper_actuator_in_a_whole_test(tmp_path):
    """ATS order 1 on the paper's rig (the actuator 20/(s + 20), no noise) from direct control:
    the logged coefficients settle on the first-order inverse under a zero-order hold,
    a0 = 1 and a1 = dt / (exp(dt/tau) - 1) = tau - dt/2 + dt^2/(12 tau) (tau = 50 ms)."""
    sc = load_scenario(FIG11)
    data = sc.test.model_dump()
    data["controller"] = {"kind": "ats", "order": 1, "window": 200}
    data["duration"] = 20.0
    sc = sc.model_copy(update={"test": config.TestConfig.model_validate(data)})
    out = tmp_path / "ats.mcap"
    result = run_fast(sc, out)
    log = open_log(out)
    c = log.cycles
    assert {"a0", "a1", "a2"} <= set(c.dtype.names)
    dt, tau = 1e-3, 1 / 20
    assert result.completed, result.fault_text
    assert c["a0"][-1] == pytest.approx(1.0, abs=1e-6)
    assert c["a1"][-1] == pytest.approx(dt / math.expm1(dt / tau), rel=1e-6)
    assert np.all(c["a2"] == 0.0)


@pytest.mark.slow
def test_ats_on_noisy_measurements_needs_its_filter(tmp_path):
    """Case 1 with 5 % sensor noise: differenced noise drags ATS's a1 toward zero (errors in
    variables) until the test is the unstable direct one; the same low-pass on both sides of
    the regression keeps the fit near the actuator's inverse and the test stable."""
    sc = load_scenario(REPO / "sims/scenarios/fig12-mcsmd-case1-initial-gains-noise.yaml")
    ran = {}
    for name, extra in (("raw", {}), ("filtered", {"filter_hz": 5.0})):
        data = sc.test.model_dump()
        data["controller"] = {"kind": "ats", "order": 1, "window": 1000, **extra}
        data["duration"] = 30.0
        s = sc.model_copy(update={"test": config.TestConfig.model_validate(data)})
        out = tmp_path / f"{name}.mcap"
        ran[name] = (run_fast(s, out), open_log(out).cycles)
    assert not ran["raw"][0].completed and ran["raw"][0].fault  # a limit trips
    result, c = ran["filtered"]
    assert result.completed, result.fault_text
    tau_zoh = 1e-3 / math.expm1(1e-3 / (1 / 20))
    assert c["a0"][-1] == pytest.approx(1.0, abs=0.01)
    assert c["a1"][-1] == pytest.approx(tau_zoh, rel=0.15)  # the noise still biases it low
