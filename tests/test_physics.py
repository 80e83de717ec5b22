"""The simulated rig's physics (sims) against closed-form results.

The truth every hybrid test is judged against comes from sims, so it is checked here against
formulas written out in this file: damped single-DOF free, step and harmonic responses, the
emulated chain's natural frequencies (identified from its simulated free response, not from
its matrices), static equilibria, and the sensor noise model.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sims.actuators import FirstOrder
from sims.codegen import compile_update
from sims.linear import compose_substeps, zoh_state_space
from sims.two_mass import EmulatedPart, Noise, TwoMassRig, TwoMassSpecimen

DT = 1e-3
SPEC = TwoMassSpecimen()  # the reference rig (sims.reference): m_A = 1, k_a = 100, k_c = 235
EMU = EmulatedPart()  # m_B = 1, k_b = 100; every damper 0.15 N s/m
# For the checks against a steady state (harmonic, static), whose transient must die out within
# the run: the reference rig's light damping (0.15 N s/m) would need minutes of model time.
DAMPED_SPEC = TwoMassSpecimen(c_a=1.0, c_c=1.0)
DAMPED_EMU = EmulatedPart(c_b=1.0)
IDEAL = FirstOrder(ideal=True)
LAG = FirstOrder(bandwidth=20.0)


# --- closed-form single-DOF responses: m x'' + c x' + k x = forcing (underdamped) ---------


def _modal(m: float, c: float, k: float) -> tuple[float, float, float]:
    wn = math.sqrt(k / m)
    zeta = c / (2.0 * m * wn)
    assert zeta < 1.0, "closed forms below are for the underdamped case"
    return wn, zeta * wn, wn * math.sqrt(1.0 - zeta * zeta)


def free_response(m, c, k, x0, v0, t):
    """Displacement and velocity of the unforced SDOF from (x0, v0) at t = 0."""
    _, sigma, wd = _modal(m, c, k)
    c1, c2 = x0, (v0 + sigma * x0) / wd
    e, cs, sn = np.exp(-sigma * t), np.cos(wd * t), np.sin(wd * t)
    x = e * (c1 * cs + c2 * sn)
    v = e * ((wd * c2 - sigma * c1) * cs - (sigma * c2 + wd * c1) * sn)
    return x, v


def unit_ramp_response(m, c, k, k_in, c_in, t):
    """Response from rest to forcing k_in y + c_in y' with y = t for t >= 0 (zero before)."""
    _, sigma, wd = _modal(m, c, k)
    tp = np.maximum(t, 0.0)
    a = k_in / k  # particular solution A t + B
    b = (c_in - c * a) / k
    c1 = -b
    c2 = (sigma * c1 - a) / wd
    e, cs, sn = np.exp(-sigma * tp), np.cos(wd * tp), np.sin(wd * tp)
    x = a * tp + b + e * (c1 * cs + c2 * sn)
    v = a + e * ((wd * c2 - sigma * c1) * cs - (sigma * c2 + wd * c1) * sn)
    on = t >= 0.0
    return np.where(on, x, 0.0), np.where(on, v, 0.0)


def harmonic_gain(m, c, k, k_in, c_in, w) -> complex:
    """Steady-state complex gain from y = sin(w t) to x for forcing k_in y + c_in y'."""
    return (k_in + 1j * w * c_in) / (k - m * w * w + 1j * w * c)


def run(rig: TwoMassRig, n: int, u=0.0, u_r2=0.0, r1=0.0, r1_dot=0.0) -> dict[str, np.ndarray]:
    """Step the rig n cycles with commands (constants or callables of the cycle index)."""
    names = ("x1", "x2", "f", "x_r2", "emu_x1", "emu_x2", "emu_f", "x1_meas", "x2_meas", "f_meas")
    out = {name: np.empty(n + 1) for name in names}

    def value(v, k):
        return v(k) if callable(v) else v

    for name in names:
        out[name][0] = getattr(rig, name)
    for k in range(n):
        rig.step(value(u, k), value(u_r2, k), value(r1, k), value(r1_dot, k))
        for name in names:
            out[name][k + 1] = getattr(rig, name)
    out["t"] = np.arange(n + 1) * rig.dt
    return out


# --- sims.linear: exact zero-order hold ------------------------------------------------------


def test_zoh_matches_the_closed_form_sdof_transition():
    m, c, k, h = 2.0, 0.6, 50.0, 0.013
    a = np.array([[0.0, 1.0], [-k / m, -c / m]])
    b = np.array([[0.0], [1.0 / m]])
    phi, gamma = zoh_state_space(a, b, h)
    x_a, v_a = free_response(m, c, k, 1.0, 0.0, h)
    x_b, v_b = free_response(m, c, k, 0.0, 1.0, h)
    np.testing.assert_allclose(phi, [[x_a, x_b], [v_a, v_b]], rtol=1e-12, atol=1e-14)
    # A unit force held from rest: the static deflection 1/k minus the free decay from it.
    x_s, v_s = free_response(m, c, k, 1.0 / k, 0.0, h)
    np.testing.assert_allclose(gamma[:, 0], [1.0 / k - x_s, -v_s], rtol=1e-10, atol=1e-15)


def test_compiled_update_free_response_stays_on_the_analytic_curve():
    m, c, k, h = 1.0, 0.8, 400.0, 1e-3
    a, b = np.array([[0.0, 1.0], [-k / m, -c / m]]), np.array([[0.0], [1.0 / m]])
    phi, gamma = zoh_state_space(a, b, h)
    update = compile_update(phi, gamma)
    s, w = [0.01, -0.3], [0.0]
    n = 10_000  # 10 s, about 32 periods: rounding must not accumulate into drift
    xs = np.empty(n + 1)
    xs[0] = s[0]
    for i in range(n):
        update(s, w)
        xs[i + 1] = s[0]
    x_exact, _ = free_response(m, c, k, 0.01, -0.3, np.arange(n + 1) * h)
    np.testing.assert_allclose(xs, x_exact, atol=1e-12)


def test_compiled_update_forced_response_amplitude_and_phase():
    """A harmonic force from an exosystem in the state: exact ZOH, so exact steady state."""
    m, c, k, w, h = 1.0, 2.0, 335.0, 2 * math.pi * 2.3, 1e-3
    # State [x, v, sin(w t), cos(w t)]; force = sin(w t) (k_in = 1, c_in = 0).
    a = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-k / m, -c / m, 1.0 / m, 0.0],
            [0.0, 0.0, 0.0, w],
            [0.0, 0.0, -w, 0.0],
        ]
    )
    phi, gamma = zoh_state_space(a, np.zeros((4, 0)), h)
    update = compile_update(phi, gamma)
    s = [0.0, 0.0, 0.0, 1.0]
    n = 12_000  # transient decays as exp(-t): e^-12 after 12 s
    xs = np.empty(n + 1)
    xs[0] = 0.0
    for i in range(n):
        update(s, ())
        xs[i + 1] = s[0]
    t = np.arange(n + 1) * h
    last = t > 9.0
    basis = np.column_stack([np.sin(w * t[last]), np.cos(w * t[last])])
    (ps, pc), *_ = np.linalg.lstsq(basis, xs[last], rcond=None)
    gain = harmonic_gain(m, c, k, 1.0, 0.0, w)
    assert math.hypot(ps, pc) == pytest.approx(abs(gain), rel=1e-5)
    assert math.atan2(pc, ps) == pytest.approx(np.angle(gain), abs=1e-5)


def test_compiled_update_equals_the_matrix_product_and_skips_nothing():
    rng = np.random.default_rng(3)
    phi = rng.normal(size=(5, 5))
    gamma = rng.normal(size=(5, 2))
    phi[1, :] = 0.0
    gamma[1, :] = 0.0  # an all-zero row becomes "0.0"
    phi[2, 3] = gamma[4, 1] = 0.0
    update = compile_update(phi, gamma)
    s0, w = rng.normal(size=5), rng.normal(size=2)
    s = [float(v) for v in s0]
    update(s, [float(v) for v in w])
    np.testing.assert_allclose(s, phi @ s0 + gamma @ w, rtol=1e-13, atol=1e-14)


def test_composed_substeps_equal_one_exact_step_of_the_whole_cycle():
    """n held-input steps of h compose into the exact ZOH map over n h."""
    rng = np.random.default_rng(5)
    a = rng.normal(size=(4, 4)) - 2.0 * np.eye(4)
    b = rng.normal(size=(4, 2))
    h, n = 2.5e-4, 7
    phi_h, gamma_h = zoh_state_space(a, b, h)
    phi_n, gamma_n = compose_substeps(phi_h, gamma_h, n)
    phi_t, gamma_t = zoh_state_space(a, b, n * h)
    np.testing.assert_allclose(phi_n, phi_t, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(gamma_n, gamma_t, rtol=1e-12, atol=1e-16)
    s, w = rng.normal(size=4), rng.normal(size=2)
    stepped = s.copy()
    for _ in range(n):
        stepped = phi_h @ stepped + gamma_h @ w
    np.testing.assert_allclose(phi_n @ s + gamma_n @ w, stepped, rtol=1e-12)


# --- the rig: single-DOF specimen with both rods held ----------------------------------------


def test_specimen_mass_free_and_step_response_with_rods_held():
    """Rods fixed (ideal actuators): mass A is an SDOF, k = k_a + k_c, c = c_a + c_c.

    The rig starts in static equilibrium with the r2 rod at d; the rod is then commanded to 0
    (an ideal actuator moves there at constant speed over one cycle). By superposition mass A
    sits at its equilibrium x0 plus the response to that ramp-and-hold of -d. As the cycle
    shrinks this is a free vibration from x0 with the velocity kick -c_a d / m_A that damper a
    gives it.
    """
    d = 0.02
    rig = TwoMassRig(SPEC, IDEAL, IDEAL, EMU, DT, substeps=4)
    rig.reset(x1=0.0, x_r2=d)
    m, c, k = SPEC.m_a, SPEC.c_a + SPEC.c_c, SPEC.k_a + SPEC.k_c
    x0 = SPEC.k_a * d / k
    assert rig.x2 == pytest.approx(x0, rel=1e-14)
    out = run(rig, 5000)
    t = out["t"]
    r0x, r0v = unit_ramp_response(m, c, k, SPEC.k_a, SPEC.c_a, t)
    r1x, r1v = unit_ramp_response(m, c, k, SPEC.k_a, SPEC.c_a, t - DT)
    x_exact = x0 - d / DT * (r0x - r1x)
    v_exact = -d / DT * (r0v - r1v)
    np.testing.assert_allclose(out["x_r2"][1:], 0.0, atol=1e-15)
    np.testing.assert_allclose(out["x2"], x_exact, atol=1e-10 * d)
    # Interface force on mass B, rod fixed at 0 after the first cycle: k_c x2 + c_c v2.
    np.testing.assert_allclose(
        out["f"][1:], SPEC.k_c * x_exact[1:] + SPEC.c_c * v_exact[1:], atol=1e-9
    )
    x_free, _ = free_response(m, c, k, x0, -SPEC.c_a * d / m, t)
    np.testing.assert_allclose(out["x2"][1:], x_free[1:], atol=0.02 * x0)
    # It really is a decaying oscillation, not a trivial signal: its envelope falls as
    # exp(-c t / 2m) (peaks one second long apart, 3 s apart; a period is 0.34 s).
    assert np.ptp(out["x2"][t > 1.0]) > 0.1 * x0
    peak_1 = np.max(np.abs(out["x2"][(t > 1.0) & (t < 2.0)]))
    peak_4 = np.max(np.abs(out["x2"][(t > 4.0) & (t < 5.0)]))
    assert peak_4 < peak_1
    assert peak_4 / peak_1 == pytest.approx(math.exp(-c / (2 * m) * 3.0), rel=0.1)


def test_specimen_mass_steady_state_harmonic_response():
    """r2 rod driven sinusoidally, interface rod held at 0: amplitude and phase vs H(iw)."""
    y, f_hz = 0.01, 2.0
    w = 2 * math.pi * f_hz
    rig = TwoMassRig(DAMPED_SPEC, IDEAL, IDEAL, DAMPED_EMU, DT, substeps=4)
    n = 12_000
    out = run(rig, n, u_r2=lambda k: y * math.sin(w * (k + 1) * DT))
    t = out["t"]
    last = t > 9.0  # transient decays as exp(-t)
    basis = np.column_stack([np.sin(w * t[last]), np.cos(w * t[last])])
    (ps, pc), *_ = np.linalg.lstsq(basis, out["x2"][last], rcond=None)
    sp = DAMPED_SPEC
    gain = harmonic_gain(sp.m_a, sp.c_a + sp.c_c, sp.k_a + sp.k_c, sp.k_a, sp.c_a, w)
    assert math.hypot(ps, pc) == pytest.approx(y * abs(gain), rel=1e-4)
    assert math.atan2(pc, ps) == pytest.approx(np.angle(gain), abs=1e-4)


def test_first_order_actuator_step_is_exactly_exponential():
    bw, d = 20.0, 0.03
    rig = TwoMassRig(SPEC, FirstOrder(bandwidth=bw), FirstOrder(bandwidth=bw), EMU, DT, substeps=3)
    out = run(rig, 500, u=d, u_r2=-d)
    expected = d * (1.0 - np.exp(-bw * out["t"]))
    np.testing.assert_allclose(out["x1"], expected, atol=1e-14)
    np.testing.assert_allclose(out["x_r2"], -expected, atol=1e-14)


def test_ideal_actuator_reaches_each_command_at_the_next_sample():
    rig = TwoMassRig(SPEC, IDEAL, IDEAL, EMU, DT, substeps=5)
    cmds = np.random.default_rng(1).uniform(-0.05, 0.05, size=(50, 2))
    out = run(rig, 50, u=lambda k: cmds[k, 0], u_r2=lambda k: cmds[k, 1])
    np.testing.assert_allclose(out["x1"][1:], cmds[:, 0], atol=1e-15)
    np.testing.assert_allclose(out["x_r2"][1:], cmds[:, 1], atol=1e-15)


# --- the emulated (whole) system ------------------------------------------------------------


def _emulated_free_response(n: int) -> dict[str, np.ndarray]:
    """Emulated chain released from its static equilibrium with the r2 rod at 0.02 m."""
    rig = TwoMassRig(SPEC, IDEAL, IDEAL, EMU, DT, substeps=4)
    rig.reset(x1=0.0, x_r2=0.02)
    return run(rig, n)


def _chain_eigenvalues() -> np.ndarray:
    """Continuous eigenvalues of r1 -b- m_B -c- m_A -a- r2 with both ends fixed."""
    m = np.diag([EMU.m_b, SPEC.m_a])
    k = np.array([[EMU.k_b + SPEC.k_c, -SPEC.k_c], [-SPEC.k_c, SPEC.k_c + SPEC.k_a]])
    c = np.array([[EMU.c_b + SPEC.c_c, -SPEC.c_c], [-SPEC.c_c, SPEC.c_c + SPEC.c_a]])
    minv = np.linalg.inv(m)
    a = np.block([[np.zeros((2, 2)), np.eye(2)], [-minv @ k, -minv @ c]])
    return np.linalg.eigvals(a)


def test_emulated_chain_modes_identified_from_its_free_response():
    """Fit the 4th-order recurrence that the sampled free response obeys (Prony) and turn its
    roots into continuous eigenvalues: log(z)/h. The natural frequencies are |s|/2 pi."""
    out = _emulated_free_response(20_000)
    h_steps = 10
    h = h_steps * DT
    # From the second sample on, both rods are still: a free linear 4-state system.
    y1 = out["emu_x1"][1::h_steps]
    y2 = out["emu_x2"][1::h_steps]
    rows, rhs = [], []
    for y in (y1, y2):
        for i in range(4, len(y)):
            rows.append(y[i - 4 : i][::-1])
            rhs.append(y[i])
    coef, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    z = np.roots(np.concatenate([[1.0], -coef]))
    s = np.log(z.astype(complex)) / h
    s = s[np.argsort(np.abs(s))]
    freqs = np.abs(s) / (2 * math.pi)
    f1, f2 = freqs[0], freqs[2]
    assert freqs[1] == pytest.approx(f1, rel=1e-9) and freqs[3] == pytest.approx(f2, rel=1e-9)
    assert f1 == pytest.approx(1.59, abs=0.005)
    assert f2 == pytest.approx(3.80, abs=0.005)
    expected = _chain_eigenvalues()
    expected = expected[np.argsort(np.abs(expected))]
    np.testing.assert_allclose(np.sort_complex(s[:2]), np.sort_complex(expected[:2]), rtol=1e-6)
    np.testing.assert_allclose(np.sort_complex(s[2:]), np.sort_complex(expected[2:]), rtol=1e-6)


def test_emulated_chain_spectrum_peaks_at_the_two_modes():
    out = _emulated_free_response(40_000)
    # Both masses take part in both modes, so each one's spectrum shows both peaks.
    for name in ("emu_x1", "emu_x2"):
        y = out[name][1:]
        y = (y - y.mean()) * np.hanning(len(y))
        spec = np.abs(np.fft.rfft(y, n=8 * len(y)))
        freq = np.fft.rfftfreq(8 * len(y), DT)
        band = (freq > 0.2) & (freq < 10.0)
        spec, freq = spec[band], freq[band]
        peaks = [i for i in range(1, len(spec) - 1) if spec[i - 1] < spec[i] > spec[i + 1]]
        top = sorted(peaks, key=lambda i: spec[i], reverse=True)[:2]
        found = sorted(freq[i] for i in top)
        assert found[0] == pytest.approx(1.59, abs=0.03)
        assert found[1] == pytest.approx(3.80, abs=0.03)


def test_emulated_system_follows_the_same_boundary_motion():
    """The emulated chain's r2 end is the excitation rod's actual position, not its command:
    with a lagging actuator the emulated masses see the lagged motion."""
    w = 2 * math.pi * 1.0
    lag = TwoMassRig(SPEC, LAG, LAG, EMU, DT, substeps=4)
    ideal_r2 = TwoMassRig(SPEC, LAG, IDEAL, EMU, DT, substeps=4)
    cmd = lambda k: 0.01 * math.sin(w * (k + 1) * DT)  # noqa: E731
    a = run(lag, 3000, u_r2=cmd)
    b = run(ideal_r2, 3000, u_r2=cmd)
    assert np.max(np.abs(a["x_r2"] - b["x_r2"])) > 1e-3  # the rods differ...
    assert np.max(np.abs(a["emu_x2"] - b["emu_x2"])) > 1e-4  # ...and so does the truth


# --- static equilibrium ---------------------------------------------------------------------


def test_static_equilibrium_after_a_step():
    u, u_r2, r1 = 0.01, -0.02, 0.015
    SPEC, EMU = DAMPED_SPEC, DAMPED_EMU  # noqa: N806 - the module's names, damped
    rig = TwoMassRig(SPEC, LAG, LAG, EMU, DT, substeps=4)
    out = run(rig, 40_000, u=u, u_r2=u_r2, r1=r1)
    x2 = (SPEC.k_c * u + SPEC.k_a * u_r2) / (SPEC.k_c + SPEC.k_a)
    kk = np.array([[EMU.k_b + SPEC.k_c, -SPEC.k_c], [-SPEC.k_c, SPEC.k_c + SPEC.k_a]])
    e1, e2 = np.linalg.solve(kk, [EMU.k_b * r1, SPEC.k_a * u_r2])
    end = {name: out[name][-1] for name in out}
    assert end["x1"] == pytest.approx(u, abs=1e-12)
    assert end["x_r2"] == pytest.approx(u_r2, abs=1e-12)
    assert end["x2"] == pytest.approx(x2, abs=1e-10)
    assert end["f"] == pytest.approx(SPEC.k_c * (x2 - u), abs=1e-8)
    assert end["emu_x1"] == pytest.approx(e1, abs=1e-10)
    assert end["emu_x2"] == pytest.approx(e2, abs=1e-10)
    # Force balance on the emulated mass B: spring b plus the force from spring c.
    assert EMU.k_b * (r1 - end["emu_x1"]) + end["emu_f"] == pytest.approx(0.0, abs=1e-8)
    # And it got there by moving: the step was a real transient.
    assert np.ptp(out["x2"]) > 0.5 * abs(x2)


@pytest.mark.parametrize("actuator", [LAG, IDEAL], ids=["first-order", "ideal"])
def test_reset_is_a_rest_state(actuator):
    rig = TwoMassRig(SPEC, actuator, actuator, EMU, DT, substeps=4)
    rig.reset(x1=0.012, x_r2=-0.007)
    before = (rig.x1, rig.x2, rig.f, rig.x_r2, rig.emu_x1, rig.emu_x2, rig.emu_f)
    out = run(rig, 2000, u=0.012, u_r2=-0.007)
    for value, name in zip(
        before, ("x1", "x2", "f", "x_r2", "emu_x1", "emu_x2", "emu_f"), strict=True
    ):
        np.testing.assert_allclose(out[name], value, atol=1e-13)


def test_without_emulated_part_the_truth_is_nan():
    rig = TwoMassRig(SPEC, LAG, LAG, None, DT)
    rig.step(0.01, 0.0, 0.0, 0.0)
    assert math.isnan(rig.emu_x1) and math.isnan(rig.emu_x2) and math.isnan(rig.emu_f)
    assert math.isfinite(rig.x2) and rig.x1 > 0.0


def test_rig_rejects_a_bad_step():
    with pytest.raises(ValueError):
        TwoMassRig(SPEC, LAG, LAG, EMU, 0.0)
    with pytest.raises(ValueError):
        TwoMassRig(SPEC, LAG, LAG, EMU, DT, substeps=0)


def test_finer_internal_step_does_not_change_the_sampled_physics():
    """Exact ZOH: the number of substeps changes nothing for a first-order actuator rig."""
    cmd = lambda k: 0.01 * math.sin(0.005 * k)  # noqa: E731
    a = run(TwoMassRig(SPEC, LAG, LAG, EMU, DT, substeps=1), 2000, u=cmd, u_r2=cmd, r1=cmd)
    b = run(TwoMassRig(SPEC, LAG, LAG, EMU, DT, substeps=16), 2000, u=cmd, u_r2=cmd, r1=cmd)
    for name in ("x1", "x2", "f", "emu_x1", "emu_f"):
        np.testing.assert_allclose(a[name], b[name], atol=1e-12)


# --- sensor noise ---------------------------------------------------------------------------


def _noisy(seed: int, disp: float = 0.001, force: float = 0.05) -> dict[str, np.ndarray]:
    rig = TwoMassRig(SPEC, LAG, LAG, EMU, DT, substeps=2, noise=Noise(disp, force, seed))
    return run(rig, 20_000, u=lambda k: 0.01 * math.sin(0.003 * k))


@pytest.mark.slow
def test_noise_is_reproducible_by_seed_and_sensor_only():
    a, b, c = _noisy(7), _noisy(7), _noisy(8)
    clean = _noisy(7, 0.0, 0.0)
    for name in ("x1_meas", "x2_meas", "f_meas"):
        np.testing.assert_array_equal(a[name], b[name])
        assert np.max(np.abs(a[name] - c[name])) > 0.0
    for name in ("x1", "x2", "f", "emu_x1"):
        np.testing.assert_array_equal(a[name], clean[name])  # noise never enters the physics
    np.testing.assert_array_equal(clean["x1_meas"], clean["x1"])
    np.testing.assert_array_equal(clean["f_meas"], clean["f"])


@pytest.mark.parametrize(
    ("meas", "true", "amp"),
    [("x1_meas", "x1", 0.001), ("x2_meas", "x2", 0.001), ("f_meas", "f", 0.05)],
)
def test_noise_is_uniform_within_its_amplitude(meas, true, amp):
    out = _noisy(11)
    e = out[meas] - out[true]
    n = e.size
    assert np.max(np.abs(e)) <= amp
    assert np.max(np.abs(e)) > 0.99 * amp  # it uses the whole band
    assert abs(e.mean()) < 4 * amp / math.sqrt(3 * n)
    assert e.std() == pytest.approx(amp / math.sqrt(3), rel=0.03)  # uniform on [-amp, amp]
    assert abs(np.corrcoef(e[:-1], e[1:])[0, 1]) < 0.05  # white


@pytest.mark.parametrize("ideal", [False, True], ids=["first-order", "ideal"])
def test_bulk_run_of_the_emulated_system_equals_stepping(ideal):
    from sims.two_mass import EmulatedPart, TwoMassRig, TwoMassSpecimen

    def rig():
        ideal_r2 = FirstOrder(ideal=ideal)
        return TwoMassRig(TwoMassSpecimen(), FirstOrder(), ideal_r2, EmulatedPart(), 1e-3)

    n = 5000
    t = np.arange(n) * 1e-3
    u_r2 = 0.02 * np.sin(2 * np.pi * 0.7 * t) * np.minimum(t, 1.0)
    r1 = 0.01 * np.sin(2 * np.pi * 3.8 * t)
    r1_dot = np.gradient(r1, 1e-3)
    stepped = rig()
    ref = np.empty((n, 4))
    for k in range(n):
        ref[k] = stepped.x_r2, stepped.emu_x1, stepped.emu_x2, stepped.emu_f
        stepped.step(0.01, u_r2[k], r1[k], r1_dot[k])  # the interface command plays no part
    bulk = rig().run_emulated(u_r2, r1, r1_dot)
    for i, name in enumerate(("x_r2", "emu_x1", "emu_x2", "emu_f")):
        scale = np.max(np.abs(ref[:, i]))
        assert scale > 0 and np.max(np.abs(bulk[name] - ref[:, i])) < 1e-10 * scale, name
