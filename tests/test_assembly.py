"""The physical side's parts against analytic results: the servo-hydraulic actuator with CSI
against the benchmark notes' fifth-order plant, the first-order and general actuators, the
linear specimen against the paper rig, the assembled reference against the modal closed form,
the Bouc-Wen loop's dissipation and the MR damper's small-amplitude stiffness."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import eigh
from scipy.signal import cont2discrete, freqz

from sims.actuators import FirstOrder, ServoHydraulic, TransferFunction
from sims.assembly import AssembledRig, reference_system, rig_system
from sims.sensors import SensorSpec
from sims.specimens import BoucWen, Linear, MRDamper
from sims.system import compile_stepper
from sims.two_mass import EmulatedPart, TwoMassRig, TwoMassSpecimen

# The RTHS benchmark (../shared/benchmarks/rths-benchmark.md), case 1.
K_FRAME = np.array(
    [
        [26054883.8796, -23133938.8771, 5937035.4633],
        [-23133938.8771, 32560774.1864, -14419970.7772],
        [5937035.4633, -14419970.7772, 9267275.5062],
    ]
)
M_E, K_E = 29.13, 1.19e6
C_E = 2 * 0.0097 * math.sqrt(K_E * M_E)
DT = 1.0 / 4096


def frame(m: float = 1000.0, zeta: float = 0.05):
    """M, C (classical modal damping) and K of the benchmark frame."""
    mm = m * np.eye(3)
    lam, phi = eigh(K_FRAME, mm)
    w = np.sqrt(lam)
    mi = np.diag(phi.T @ mm @ phi)
    c = np.linalg.inv(phi.T) @ np.diag(2 * zeta * w * mi) @ np.linalg.inv(phi)
    return mm, c, K_FRAME.copy()


def partitioned():
    """The benchmark's numerical substructure: the frame less the first-story specimen (the
    reference loads every mass with the ground, whatever the test's ground influence)."""
    m, c, k = frame()
    e = np.diag([1.0, 0.0, 0.0])
    return m - M_E * e, c - C_E * e, k - K_E * e


def run(system, inputs, substeps: int = 10, dt: float = DT) -> np.ndarray:
    """Step a system over rows of inputs; the outputs after each step."""
    y = [0.0] * len(system.outputs)
    step = compile_stepper(system, dt, substeps, y)
    s = [0.0] * len(system.states)
    out = np.empty((len(inputs), len(y)))
    for i, w in enumerate(inputs):
        step(s, *w)
        out[i] = y
    return out


# --- the servo-hydraulic actuator with control-structure interaction -------------------------


def test_csi_actuator_matches_the_benchmarks_fifth_order_plant():
    act = ServoHydraulic()
    system = rig_system(act, Linear(M_E, C_E, K_E), DT)
    assert system.linear and len(system.states) == 5
    # The fifth-order polynomial form, written out here from the notes' chain (not from code):
    g, a1b0, a2, a3, b1, b2 = 1.0261, 2.1283e13, 4.2297e6, 3.3, 425.0, 9.9976e4
    for f in (1.0, 10.0, 40.0):
        s = 2j * math.pi * f
        plant = (
            g
            * a1b0
            / (((s + a3) * (M_E * s * s + C_E * s + K_E) + a2 * s) * (s * s + b1 * s + b2) + a1b0)
        )
        got = system.frequency_response("x1", "u", f)[0]
        assert abs(got / plant - 1.0) < 1e-6, f
    dc = g * a1b0 / (a3 * K_E * b2 + a1b0)
    assert dc == pytest.approx(1.0075, abs=5e-5)  # the notes' DC gain
    one_hz = system.frequency_response("x1", "u", 1.0)[0]
    delay_ms = -np.angle(one_hz) / (2 * math.pi) * 1e3
    assert 24.0 < delay_ms < 26.0  # "about 25 ms of phase delay at 1 Hz"


def test_csi_rig_steps_exactly_the_zero_order_hold_discretization():
    """The stepped rig's steady state to a sampled sine, against scipy's ZOH of the plant."""
    act = ServoHydraulic()
    num, den = act.transfer_function(M_E, C_E, K_E)
    bd, ad, _ = cont2discrete((num, den), DT, method="zoh")
    f = 10.0
    n = int(4.0 / DT)
    t = np.arange(n) * DT
    u = 1e-3 * np.sin(2 * math.pi * f * t)
    x = run(rig_system(act, Linear(M_E, C_E, K_E), DT), u[:, None])[:, 0]
    _, h = freqz(bd.ravel(), ad, worN=[2 * math.pi * f * DT])
    # x after step k is sample k + 1 of x_k = Im(H e^{jwkT}) for u_k = Im(e^{jwkT}):
    # Re(H) sin + Im(H) cos at t_k+1, fitted over the last second (steady state)
    tail = slice(n - 4096, n)
    th = 2 * math.pi * f * (t[tail] + DT)
    a, b = np.linalg.lstsq(np.column_stack([np.sin(th), np.cos(th)]), x[tail], rcond=None)[0]
    assert abs(complex(a, b) - 1e-3 * h[0]) < 1e-6 * abs(1e-3 * h[0])


def test_csi_force_is_the_actuators_and_saturates_at_its_limit():
    rig = rig_system(ServoHydraulic(force_limit=500.0), Linear(M_E, C_E, K_E), DT)
    assert not rig.linear
    out = run(rig, [(2e-3,)] * 2000, substeps=4)
    assert np.max(np.abs(out[:, 1])) <= 500.0
    assert out[-1, 1] == pytest.approx(-500.0)  # 1.19e6 N/m * 2 mm would need 2.4 kN
    free = run(rig_system(ServoHydraulic(), Linear(M_E, C_E, K_E), DT), [(2e-3,)] * 8000)
    # statically F = k_e x: the load cell reads the specimen's spring
    assert free[-1, 1] == pytest.approx(-K_E * free[-1, 0], rel=1e-6)


# --- displacement-driven actuators -------------------------------------------------------------


def test_first_order_actuator_is_the_exact_lag():
    rig = rig_system(FirstOrder(bandwidth=20.0), Linear(0.0, 0.0, 100.0), 1e-3)
    out = run(rig, [(1.0,)] * 500, dt=1e-3)
    t = np.arange(1, 501) * 1e-3
    assert np.allclose(out[:, 0], 1.0 - np.exp(-20.0 * t), rtol=0, atol=1e-12)
    assert np.allclose(out[:, 1], -100.0 * out[:, 0], atol=1e-9)


def test_first_order_actuator_saturates_velocity_and_stroke():
    rig = rig_system(
        FirstOrder(bandwidth=200.0, velocity=0.05, stroke=0.02), Linear(0, 0, 1.0), 1e-3
    )
    out = run(rig, [(1.0,)] * 1000, substeps=10, dt=1e-3)
    x = out[:, 0]
    v = np.diff(x) / 1e-3
    assert np.max(v) <= 0.05 + 1e-9
    assert v[5] == pytest.approx(0.05, rel=1e-9)  # far from the command: at the limit
    assert np.max(x) == pytest.approx(0.02, abs=0.05 * 1e-4)  # the end stop, within one substep
    assert x[-1] == x[-200]  # held there


def test_transfer_function_actuator_frequency_response():
    wn, zeta = 2 * math.pi * 30.0, 0.6
    act = TransferFunction((wn * wn,), (1.0, 2 * zeta * wn, wn * wn))
    rig = rig_system(act, Linear(0.0, 5.0, 1e3), 1e-3)
    for f in (1.0, 20.0, 60.0):
        s = 2j * math.pi * f
        want = wn * wn / (s * s + 2 * zeta * wn * s + wn * wn)
        assert rig.frequency_response("x1", "u", f)[0] == pytest.approx(want, rel=1e-12)
        # the load cell: -(k x + c x')
        got_f = rig.frequency_response("f", "u", f)[0]
        assert got_f == pytest.approx(-(1e3 + 5.0 * s) * want, rel=1e-12)


def test_a_displacement_driven_actuator_refuses_a_mass_on_its_rod():
    with pytest.raises(ValueError, match="mass there must be 0"):
        rig_system(FirstOrder(), Linear(1.0, 0.0, 1.0), 1e-3)
    with pytest.raises(ValueError, match="every specimen DOF needs mass"):
        rig_system(ServoHydraulic(), Linear([[0, 0], [0, 1.0]], 0.0 * np.eye(2), np.eye(2)), 1e-3)


# --- the paper's c-A-a chain as a linear specimen -----------------------------------------------


def test_the_paper_specimen_is_one_linear_specimen():
    """Spring/damper c, mass A, spring/damper a to the floor, as M, C, K with a massless
    attachment: the same rod, force and emulated system as the paper rig's own code."""
    sp, em, dt = TwoMassSpecimen(), EmulatedPart(), 1e-3
    paper = TwoMassRig(sp, FirstOrder(bandwidth=20.0), None, em, dt)
    lin = Linear(
        m=[[0.0, 0.0], [0.0, sp.m_a]],
        c=[[sp.c_c, -sp.c_c], [-sp.c_c, sp.c_c + sp.c_a]],
        k=[[sp.k_c, -sp.k_c], [-sp.k_c, sp.k_c + sp.k_a]],
    )
    rig = AssembledRig(lin, FirstOrder(bandwidth=20.0), dt)
    chain = reference_system(
        lin, np.array([[em.m_b]]), np.array([[em.c_b]]), np.array([[em.k_b]]),
        np.array([em.k_b]), np.array([em.c_b]), 0, ("b",),
    )  # fmt: skip
    rig.set_reference(chain)
    rng = np.random.default_rng(3)
    u = np.cumsum(rng.normal(0, 1e-4, 3000))
    r1 = 0.01 * np.sin(2 * math.pi * 1.3 * np.arange(3000) * dt)
    r1d = np.gradient(r1, dt)
    for k in range(3000):
        paper.step(u[k], 0.0, r1[k], r1d[k])
        rig.step(u[k], 0.0, r1[k], r1d[k])
        got = rig.truth_values
        for a, b in (
            (got[0], paper.x1),
            (got[1], paper.f),
            (got[2], paper.emu_x1),
            (got[3], paper.emu_f),
        ):
            assert a == pytest.approx(b, rel=1e-9, abs=1e-12)


# --- the assembled reference --------------------------------------------------------------------


def test_assembled_reference_is_the_whole_frame_by_modal_closed_form():
    """The benchmark frame split into numerical part and first-story specimen, reassembled, under
    a constant ground acceleration: exactly the modal step response of the whole frame."""
    mn, cn, kn = partitioned()
    ref = reference_system(
        Linear(M_E, C_E, K_E), mn, cn, kn, np.zeros(3), np.zeros(3), 0, ("f1", "f2", "f3")
    )
    assert ref.outputs == ("emu_x1", "emu_f", "emu_f2", "emu_f3")
    a0, n = 0.5, 4096
    out = run(ref, [(0.0, 0.0, a0, 0.0)] * n)
    m, c, k = frame()
    lam, phi = eigh(k, m)  # mass-normalized modes
    w = np.sqrt(lam)
    zeta = np.diag(phi.T @ c @ phi) / (2 * w)
    assert np.allclose(zeta, 0.05)
    t = np.arange(1, n + 1) * DT
    gamma = phi.T @ (-m @ np.ones(3) * a0)  # modal loads
    wd = w * np.sqrt(1 - zeta**2)
    q = (gamma / w**2)[None, :] * (
        1
        - np.exp(-zeta * w * t[:, None])
        * (np.cos(wd * t[:, None]) + zeta / np.sqrt(1 - zeta**2) * np.sin(wd * t[:, None]))
    )
    x = q @ phi.T
    assert np.allclose(out[:, 0], x[:, 0], rtol=0, atol=1e-9 * np.max(np.abs(x)))
    assert np.allclose(out[:, 2:], x[:, 1:], rtol=0, atol=1e-9 * np.max(np.abs(x)))
    # the specimen's force on floor 1 is -(m_e x'' + c_e x' + k_e x), inertia included: against
    # central differences of the closed form (error ~ (w dt)^2, far below the inertia's share)
    x1 = x[:, 0]
    v = (x1[2:] - x1[:-2]) / (2 * DT)
    a = (x1[2:] - 2 * x1[1:-1] + x1[:-2]) / DT**2
    want = -(M_E * a + C_E * v + K_E * x1[1:-1])
    scale = np.max(np.abs(want))
    assert np.max(np.abs(out[1:-1, 1] - want)) < 2e-3 * scale
    inertia = np.max(np.abs(M_E * a))
    assert inertia > 1e-2 * scale  # the check would see a wrong or missing inertia term


def test_reference_of_a_nonlinear_specimen_converges_at_fourth_order():
    """RK4's order on a smooth right-hand side (beta = 0, n = 2: ż = ẋ (A - gamma z²), no
    |ẋ| kink, whose reversals cost RK4 its order, as any fixed-step method's)."""
    mn, cn, kn = partitioned()
    sp = BoucWen(k=K_E, alpha=0.2, beta=0.0, gamma=4e3, A=1.0, n=2.0, c=C_E, m=M_E)
    ref = reference_system(sp, mn, cn, kn, np.zeros(3), np.zeros(3), 0, ("a", "b", "c"))
    t = np.arange(1025) * DT
    acc = 30.0 * np.sin(2 * math.pi * 3.0 * t)
    xg = [(0.0, 0.0, acc[i], (acc[i + 1] - acc[i]) / DT) for i in range(1024)]
    fine = run(ref, xg, substeps=32)[:, 0]
    errs = [np.max(np.abs(run(ref, xg, substeps=s)[:, 0] - fine)) for s in (1, 2)]
    assert 12.0 < errs[0] / errs[1] < 20.0  # 2^4 = 16 for fourth order
    linear = BoucWen(k=K_E, alpha=0.2, beta=0.0, gamma=1e-9, A=1.0, n=2.0, c=C_E, m=M_E)
    ref_lin = reference_system(linear, mn, cn, kn, np.zeros(3), np.zeros(3), 0, "abc")
    # the hysteresis matters here: the peak moves by more than 10 %
    assert np.max(np.abs(fine)) > 1.1 * np.max(np.abs(run(ref_lin, xg, substeps=1)[:, 0]))


# --- nonlinear specimens against closed forms ----------------------------------------------------


@pytest.mark.parametrize("n", [1.0, 2.0])
def test_bouc_wen_dissipation_per_cycle_at_small_amplitude(n):
    """z ≈ A x plus a first-order correction gives the loop's area: the energy per cycle is
    4 (1 - alpha) k beta A^n X^(n+2) / (n + 2), independent of gamma, plus pi c w X^2."""
    k, alpha, big_a = 2.0e4, 0.1, 1.0
    beta, gamma, c, x_amp = (40.0, 15.0, 3.0, 2e-4) if n == 1.0 else (4e3, 1.5e3, 0.01, 5e-4)
    assert beta * big_a**n * x_amp**n < 2e-2  # small: |z| far below its bound
    sp = BoucWen(k=k, alpha=alpha, beta=beta, gamma=gamma, A=big_a, n=n, c=c)
    dt, f = 1e-4, 1.0
    rig = AssembledRig(sp, FirstOrder(ideal=True), dt, substeps=4)
    cycles, per = 3, int(1.0 / (f * dt))
    xs, fs = [], []
    for i in range(cycles * per + 1):
        rig.step(x_amp * math.sin(2 * math.pi * f * (i + 1) * dt), 0.0, 0.0, 0.0)
        xs.append(rig.x1)
        fs.append(-rig.f)  # the restoring force R
    x, r = np.array(xs[-per - 1 :]), np.array(fs[-per - 1 :])
    energy = np.sum(0.5 * (r[1:] + r[:-1]) * np.diff(x))
    hysteretic = 4 * (1 - alpha) * k * beta * big_a**n * x_amp ** (n + 2) / (n + 2)
    viscous = math.pi * c * 2 * math.pi * f * x_amp**2
    assert energy == pytest.approx(hysteretic + viscous, rel=2e-2)
    assert hysteretic > 3 * viscous  # the test is about the hysteresis


def test_mr_damper_small_amplitude_stiffness_is_its_linearization():
    """At amplitudes where |z| stays far below its bound, z ≈ A (x - y) and the model is linear:
    F/X = k1 + c1 jw (c0 jw + K') / ((c0 + c1) jw + K'), K' = alpha A + k0."""
    sp = MRDamper(voltage=1.0)
    alpha, c0, c1 = sp.coefficients
    kp = alpha * sp.A + sp.k0
    dt, f, amp = 1e-4, 5.0, 1e-8
    rig = AssembledRig(sp, FirstOrder(ideal=True), dt, substeps=2)
    n = int(4.0 / (f * dt))
    t = (np.arange(n) + 1) * dt
    xs, rs = np.empty(n), np.empty(n)
    for i in range(n):
        rig.step(amp * math.sin(2 * math.pi * f * t[i]), 0.0, 0.0, 0.0)
        xs[i], rs[i] = rig.x1, -rig.f
    tail = slice(n // 2, n)
    basis = np.column_stack([np.sin(2 * math.pi * f * t[tail]), np.cos(2 * math.pi * f * t[tail])])
    a, b = np.linalg.lstsq(basis, rs[tail], rcond=None)[0]
    got = complex(a, b) / amp  # R = Re(H X e^{jwt}) = |H| X sin(wt + phase) for x = X sin(wt)
    jw = 2j * math.pi * f
    want = sp.k1 + c1 * jw * (c0 * jw + kp) / ((c0 + c1) * jw + kp)
    assert abs(got - want) / abs(want) < 2e-3


# --- what a rig does when it must not move ---------------------------------------------------


@pytest.mark.parametrize(
    "actuator, specimen",
    [
        (ServoHydraulic(), Linear(M_E, C_E, K_E)),
        (TransferFunction((200.0,), (1.0, 100.0)), Linear(0.0, 0.0, 1e3)),  # DC gain 2
        (FirstOrder(bandwidth=20.0), Linear(0.0, 0.0, 1e3)),
    ],
)
def test_an_estop_locks_the_rig_where_it_is_on_every_actuator(actuator, specimen):
    """Hydraulics off: nothing moves afterwards, whatever is commanded (a rig whose command
    only approximately holds its rod, a servo loop or a DC gain of 2, would drift or run away)."""
    rig = AssembledRig(specimen, actuator, DT)
    for i in range(2000):
        rig.step(0.005 if i < 1000 else -0.005, 0.0, 0.0, 0.0)
    rig.hydraulics_off()
    x0, f0 = rig.x1, rig.f
    assert abs(x0) > 1e-4
    for _ in range(4096):
        rig.step(0.01, 0.0, 0.0, 0.0)
    assert (rig.x1, rig.f) == (x0, f0)


def test_the_dac_runs_through_an_estop_so_no_stale_command_comes_out_after():
    rig = AssembledRig(
        Linear(0.0, 0.0, 1.0), FirstOrder(ideal=True), 1e-3, sensors={"u": SensorSpec(delay=5)}
    )
    for k in range(50):
        rig.step(0.001 * k, 0.0, 0.0, 0.0)
    rig.stick_interface(True)
    for _ in range(100):
        rig.step(0.02, 0.0, 0.0, 0.0)
    rig.stick_interface(False)
    rig.step(0.02, 0.0, 0.0, 0.0)
    assert rig.x1 == pytest.approx(0.02)  # the held command, not one from before the stop


def test_the_stroke_end_stop_holds_even_at_one_substep():
    rig = rig_system(FirstOrder(bandwidth=200.0, stroke=0.01), Linear(0.0, 0.0, 1.0), 1e-3)
    x = run(rig, [(1.0,)] * 300, substeps=1, dt=1e-3)[:, 0]
    assert np.max(x) == pytest.approx(0.01, rel=1e-12)
    assert x[-1] == pytest.approx(0.01, rel=1e-12)


def test_a_model_too_stiff_for_the_loop_rate_is_an_error_not_a_traceback():
    with pytest.raises(ValueError, match="not finite"):
        AssembledRig(Linear(0.0, 0.0, 1e308), FirstOrder(bandwidth=1e308), 1e-3)
