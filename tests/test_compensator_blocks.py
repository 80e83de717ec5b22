"""Compensator building blocks (rtht.control.blocks) against analytic expectations: Tustin's
frequency warping and scipy's bilinear transform, ZOH step invariance, the DF2T filter
against lfilter, Lagrange extrapolation's exactness and remainder bound, and the ATS
identifier against the exact inverse of ZOH-discretized plants."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest
from scipy.signal import cont2discrete, lfilter

from rtht.control.blocks import (
    ATSIdentifier,
    DiscreteTF,
    PolynomialExtrapolator,
    frequency_response,
    lagrange_weights,
    tustin,
    zoh,
)
from rtht.control.blocks.discrete import _loop_kernel

DT = 1e-3

# proper continuous systems: (num, den) in descending powers of s
SYSTEMS = [
    ([1.0], [0.02, 1.0]),  # first-order lag
    ([3.0, 1.0], [1.0, 4.0]),  # lead-lag, biproper
    ([8883.0], [1.0, 132.0, 8883.0]),  # second-order actuator, 15 Hz, zeta 0.7
    ([2.0, 0.0, 1.0], [1.0, 0.5, 3.0]),  # biproper with a zero coefficient
    ([1.0, 2.0], [1.0, 6.0, 11.0, 6.0]),  # third order, numerator two shorter
    # fourth-order Butterworth at 20 Hz (w = 40 pi; at 1 rad/s and 1 kHz the coefficient form
    # loses ~1e-6 relative to the clustering of its poles near z = 1, see DiscreteTF)
    (
        [(40 * math.pi) ** 4],
        np.array([1.0, 2.6131, 3.4142, 2.6131, 1.0]) * (40 * math.pi) ** np.arange(5),
    ),
]


def _padded(c: np.ndarray, n: int) -> np.ndarray:
    c = np.asarray(c, dtype=float).ravel()
    return np.concatenate([np.zeros(n - len(c)), c])


def _growth(fn, calls: int = 10_000) -> tuple[int, int]:
    """Traced memory growth and transient peak above the start over ``calls`` calls."""
    for _ in range(100):
        fn()
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        for _ in range(calls):
            fn()
        now, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return now - before, peak - before


# --- discretization ------------------------------------------------------------------------


@pytest.mark.parametrize(("num", "den"), SYSTEMS)
def test_tustin_matches_scipy_bilinear(num, den):
    nz, dz = tustin(num, den, DT)
    n_ref, d_ref, _ = cont2discrete((num, den), DT, method="bilinear")
    d_ref = np.ravel(d_ref)
    assert dz[0] == 1.0 and len(nz) == len(dz) == len(den)
    np.testing.assert_allclose(dz, d_ref / d_ref[0], rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(nz, _padded(n_ref, len(dz)) / d_ref[0], rtol=1e-8, atol=1e-13)


@pytest.mark.parametrize(("num", "den"), SYSTEMS)
@pytest.mark.parametrize("f_hz", [0.5, 10.0, 120.0, 400.0])
def test_tustin_frequency_warping(num, den, f_hz):
    """H_d(e^{jw dt}) = H(j w_a), w_a = (2/dt) tan(w dt/2): the bilinear map, exactly."""
    nz, dz = tustin(num, den, DT)
    wa = 2.0 / DT * math.tan(math.pi * f_hz * DT)
    expected = np.polyval(num, 1j * wa) / np.polyval(den, 1j * wa)
    got = frequency_response(nz, dz, f_hz, DT)
    assert abs(got - expected) <= 1e-9 * max(1.0, abs(expected))


def test_zoh_first_order_is_the_exact_discretization():
    tau = 0.02
    phi = math.exp(-DT / tau)
    nz, dz = zoh([1.0], [tau, 1.0], DT)
    np.testing.assert_allclose(nz, [0.0, 1.0 - phi], rtol=1e-12)
    np.testing.assert_allclose(dz, [1.0, -phi], rtol=1e-12)
    assert nz[0] == 0.0  # strictly proper: no feedthrough, exactly


def test_zoh_is_step_invariant():
    """The discrete step response equals the continuous one at the samples (underdamped
    second order: y = 1 - exp(-zeta w t) (cos wd t + zeta/sqrt(1-zeta^2) sin wd t))."""
    w, zeta = 2 * math.pi * 15, 0.7
    tf = DiscreteTF(*zoh([w * w], [1.0, 2 * zeta * w, w * w], DT))
    wd, c = w * math.sqrt(1 - zeta**2), zeta / math.sqrt(1 - zeta**2)
    for k in range(300):
        t = k * DT
        exact = 1.0 - math.exp(-zeta * w * t) * (math.cos(wd * t) + c * math.sin(wd * t))
        assert tf.step(1.0) == pytest.approx(exact, abs=1e-12)


def test_zoh_matches_scipy_and_keeps_feedthrough():
    for num, den in SYSTEMS:
        nz, dz = zoh(num, den, DT)
        n_ref, d_ref, _ = cont2discrete((num, den), DT, method="zoh")
        np.testing.assert_allclose(dz, np.ravel(d_ref), rtol=1e-12)
        np.testing.assert_allclose(nz, _padded(n_ref, len(dz)), rtol=1e-7, atol=1e-12)
        feed = num[0] / den[0] if len(num) == len(den) else 0.0
        assert nz[0] == feed


@pytest.mark.parametrize("fn", [tustin, zoh])
def test_improper_or_degenerate_is_refused(fn):
    with pytest.raises(ValueError, match="improper"):
        fn([1.0, 0.0, 0.0], [1.0, 1.0], DT)  # s^2/(s+1)
    with pytest.raises(ValueError, match="denominator is zero"):
        fn([1.0], [0.0, 0.0], DT)
    with pytest.raises(ValueError, match="finite"):
        fn([math.nan], [1.0, 1.0], DT)
    with pytest.raises(ValueError, match="dt"):
        fn([1.0], [1.0, 1.0], 0.0)
    # a leading zero is not a degree: 1/(0 s^2 + s + 1) is first order
    nz, dz = fn([0.0, 1.0], [0.0, 1.0, 1.0], DT)
    assert len(dz) == 2


def test_static_gain():
    for fn in (tustin, zoh):
        nz, dz = fn([6.0], [2.0], DT)
        assert list(nz) == [3.0] and list(dz) == [1.0]
    tf = DiscreteTF([3.0], [1.0])
    assert tf.order == 0 and tf.step(2.0) == 6.0 and tf.state == ()


def test_tustin_pole_at_2_over_dt_is_refused():
    with pytest.raises(ValueError, match="infinity"):
        tustin([1.0], [1.0, -2.0 / DT], DT)


# --- DiscreteTF -------------------------------------------------------------------------


def _stable_tf(order: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random real filter of the given order, poles inside |z| < 0.95."""
    roots = []
    while len(roots) < order:
        if order - len(roots) >= 2 and rng.random() < 0.5:
            r, th = rng.uniform(0.3, 0.95), rng.uniform(0.1, 3.0)
            roots += [r * np.exp(1j * th), r * np.exp(-1j * th)]
        else:
            roots.append(rng.uniform(-0.95, 0.95))
    den = np.real(np.poly(roots)) if order else np.array([1.0])
    num = rng.normal(size=order + 1)
    return num, den


@pytest.mark.parametrize("order", [0, 1, 2, 3, 4, 5, 6])
def test_step_matches_lfilter(order):
    rng = np.random.default_rng(order)
    num, den = _stable_tf(order, rng)
    num[rng.random(order + 1) < 0.3] = 0.0  # exact zeros are dropped from the code
    if not num.any():
        num[0] = 1.0
    den = den * 2.5  # not normalized on input
    x = rng.normal(size=2000)
    tf = DiscreteTF(num, den)
    assert tf.order == order and tf.den[0] == 1.0
    assert (tf.source is not None) == (order <= 4)
    y = np.array([tf.step(float(v)) for v in x])
    ref = lfilter(num, den, x)
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))


def test_short_numerator_is_left_padded():
    """num_z = [1] over z^2 + ... is z^-2 / (1 + ...): descending powers, not lfilter's b."""
    tf = DiscreteTF([1.0], [1.0, -0.5, 0.0])
    out = [tf.step(v) for v in (1.0, 0.0, 0.0, 0.0)]
    assert out == [0.0, 0.0, 1.0, 0.5]


def test_unrolled_and_loop_agree_bit_for_bit():
    rng = np.random.default_rng(7)
    num, den = _stable_tf(3, rng)
    tf = DiscreteTF(num, den)
    loop, _, _ = _loop_kernel(list(tf.num), list(tf.den))
    for v in rng.normal(size=500):
        assert tf.step(float(v)) == loop(float(v))


def test_generated_source_drops_zeros_and_unit_multiplies():
    tf = DiscreteTF([1.0, 0.0, 0.0], [1.0, 0.0, 0.25])
    body = tf.source.split("def step(x):")[1].split("return y")[0]
    assert "0.0*" not in body and "1.0*" not in body and "np." not in tf.source
    assert "y = x + z0" in body
    assert "z0 = z1" in body  # b1 = a1 = 0: a pure shift
    assert "z1 = -0.25*y" in body


def test_reset_to_a_steady_output_is_bumpless():
    tf = DiscreteTF(*tustin([30.0, 8883.0], [1.0, 132.0, 8883.0], DT))
    dc = math.fsum(tf.num) / math.fsum(tf.den)
    tf.reset(0.3)
    assert tf.u_steady == pytest.approx(0.3 / dc, rel=1e-14)
    for _ in range(200):
        assert tf.step(tf.u_steady) == pytest.approx(0.3, abs=1e-12)
    tf.reset()
    assert tf.state == (0.0, 0.0) and tf.u_steady == 0.0


def test_reset_integrator_and_high_pass():
    integ = DiscreteTF(*tustin([1.0], [1.0, 0.0], DT))  # pole at z = 1
    integ.reset(2.0)
    assert integ.u_steady == 0.0
    assert [integ.step(0.0) for _ in range(5)] == [2.0] * 5
    assert integ.step(1.0) == pytest.approx(2.0 + DT / 2, abs=1e-15)
    hp = DiscreteTF(*tustin([1.0, 0.0], [1.0, 10.0], DT))  # zero at z = 1
    with pytest.raises(ValueError, match="DC gain is 0"):
        hp.reset(1.0)
    hp.reset(0.0)
    assert hp.state == (0.0,)
    with pytest.raises(ValueError, match="finite"):
        integ.reset(math.nan)


@pytest.mark.parametrize("f_hz", [2.0, 25.0, 180.0])
def test_frequency_response_is_the_steady_state_sine_response(f_hz):
    num, den = tustin([8883.0], [1.0, 132.0, 8883.0], DT)
    h = frequency_response(num, den, f_hz, DT)
    tf = DiscreteTF(num, den)
    w = 2 * math.pi * f_hz
    for k in range(3000):  # transient decays as exp(-66 t): 3 s is far beyond
        y = tf.step(math.sin(w * k * DT))
    assert y == pytest.approx(abs(h) * math.sin(w * 2999 * DT + np.angle(h)), abs=1e-9)


def test_discrete_tf_refuses_bad_input():
    with pytest.raises(ValueError, match="improper"):
        DiscreteTF([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="finite"):
        DiscreteTF([1.0], [1.0, math.inf])
    with pytest.raises(ValueError, match="zero"):
        DiscreteTF([1.0], [0.0])


@pytest.mark.parametrize("order", [2, 4, 6])
def test_step_does_not_allocate(order):
    rng = np.random.default_rng(3)
    tf = DiscreteTF(*_stable_tf(order, rng))
    step = tf.step
    growth, peak = _growth(lambda: step(0.25))
    assert growth < 300 and peak < 1000, (growth, peak)


# --- polynomial extrapolation ----------------------------------------------------------


def test_lagrange_weights_closed_forms():
    for s in (0.0, 0.4, 1.0, 2.5):
        assert lagrange_weights(1, s) == pytest.approx((1 + s, -s), rel=1e-15)
        w2 = ((s + 1) * (s + 2) / 2, -s * (s + 2), s * (s + 1) / 2)
        assert lagrange_weights(2, s) == pytest.approx(w2, rel=1e-15, abs=1e-15)
        for p in (1, 2, 3):
            assert math.fsum(lagrange_weights(p, s)) == pytest.approx(1.0, abs=1e-13)
    assert lagrange_weights(3, 0.0) == (1.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("order", [1, 2, 3])
@pytest.mark.parametrize("s", [0.0, 0.37, 1.0, 2.5, 4.2])
def test_polynomial_signals_are_extrapolated_exactly(order, s):
    """Degree <= order: the output is the signal at t_k + delay, i.e. a pure delay of
    ``delay`` is cancelled exactly, from the first sample count that fixes the degree."""
    rng = np.random.default_rng(int(order * 10 + s * 100))
    big_t = 0.05  # time scale: the polynomial's terms are O(1) over the run
    for degree in range(order + 1):
        c = rng.uniform(-1.0, 1.0, size=degree + 1)

        def x(t: float, c=c) -> float:
            return float(np.polyval(c, t / big_t))

        ext = PolynomialExtrapolator(order, s * DT, DT)
        t0 = 0.013
        for k in range(150):
            t = t0 + k * DT
            y = ext.step(x(t))
            if k >= degree:
                exact = x(t + s * DT)
                assert abs(y - exact) <= 1e-12 * max(1.0, abs(exact)), (degree, k, y, exact)


@pytest.mark.parametrize("s", [1.0, 2.5])
def test_sine_error_is_the_lagrange_remainder(s):
    """|error| <= A w^(p+1) dt^(p+1) prod_{j=0..p}(s + j) / (p+1)!  (the Lagrange remainder),
    and reaches >= 95 % of it (the (p+1)-th derivative peaks once per half period and the
    nodes span (p+s) dt, 0.07 rad at 2 Hz): an order of magnitude less per order at 2 Hz."""
    a, f = 0.01, 2.0
    w = 2 * math.pi * f
    errs = []
    for p in (1, 2, 3):
        ext = PolynomialExtrapolator(p, s * DT, DT)
        worst = 0.0
        for k in range(1000):  # two periods
            y = ext.step(a * math.sin(w * k * DT))
            if k >= p:
                worst = max(worst, abs(y - a * math.sin(w * (k + s) * DT)))
        bound = a * (w * DT) ** (p + 1) * math.prod(s + j for j in range(p + 1))
        bound /= math.factorial(p + 1)
        assert 0.95 * bound <= worst <= bound * (1 + 1e-6), (p, worst, bound)
        errs.append(worst)
    assert errs[2] < errs[1] / 10 < errs[0] / 100


def test_extrapolator_startup_and_reset():
    """Fewer samples than order+1: hold first, then the line through two samples."""
    s = 1.5
    ext = PolynomialExtrapolator(3, s * DT, DT)
    for _ in range(2):
        assert ext.step(2.0) == 2.0  # hold
        assert ext.step(3.0) == pytest.approx((1 + s) * 3.0 - s * 2.0, rel=1e-15)
        ext.step(5.0)
        ext.step(7.0)
        ext.reset()
    assert ext.weights == lagrange_weights(3, s)
    assert ext.noise_gain == pytest.approx(math.sqrt(sum(w * w for w in ext.weights)))


def test_extrapolator_refuses_bad_parameters():
    for order in (0, 4, 1.0, True):
        with pytest.raises(ValueError, match="order"):
            PolynomialExtrapolator(order, 0.001, DT)
    with pytest.raises(ValueError, match="delay"):
        PolynomialExtrapolator(2, -1e-4, DT)
    with pytest.raises(ValueError, match="dt"):
        PolynomialExtrapolator(2, 1e-3, 0.0)


def test_extrapolator_does_not_allocate():
    step = PolynomialExtrapolator(3, 2.3 * DT, DT).step
    growth, peak = _growth(lambda: step(0.25))
    assert growth < 300 and peak < 1000, (growth, peak)


# --- ATS ---------------------------------------------------------------------------------

FREQS = (1.0, 3.0, 7.0, 13.0)  # Hz: whole periods in a 1 s window, so they are orthogonal


def _rich(n: int, amp: float = 0.01) -> np.ndarray:
    k = np.arange(n)
    return sum(amp * np.sin(2 * np.pi * f * k * DT + 0.7 * j) for j, f in enumerate(FREQS))


def _first_order(u: np.ndarray, tau: float) -> np.ndarray:
    """x_k of G = 1/(tau s + 1) under a ZOH (x_{k+1} = phi x_k + (1 - phi) u_k), x_0 = 0."""
    phi = math.exp(-DT / tau)
    x = np.empty(len(u))
    xk = 0.0
    for k, uk in enumerate(u):
        x[k] = xk
        xk = phi * xk + (1.0 - phi) * uk
    return x


def _second_order(u: np.ndarray, w: float, zeta: float) -> np.ndarray:
    """x_k of G = w^2/(s^2 + 2 zeta w s + w^2) under a ZOH (scipy's discretization)."""
    b, a, _ = cont2discrete(([w * w], [1.0, 2 * zeta * w, w * w]), DT, method="zoh")
    return lfilter(np.ravel(b), a, u)


def _feed(ident: ATSIdentifier, u: np.ndarray, x: np.ndarray, u_before: float = 0.0) -> None:
    """The cycle's calls: at cycle k, the command of cycle k-1 and the displacement at t_k."""
    up = u_before
    for uk, xk in zip(u.tolist(), x.tolist(), strict=True):
        ident.update(up, xk)
        up = uk


@pytest.mark.parametrize("order", [1, 2])
def test_ats_identifies_first_order_inverse_exactly(order):
    """Under a ZOH, u_{k-1} = x_k + phi/(1-phi) (x_k - x_{k-1}) exactly: a0 = 1,
    a1 = dt/(exp(dt/tau) - 1) = tau - dt/2 + dt^2/(12 tau) - ... (the half sample between a
    held command and the backward difference), a2 = 0."""
    tau = 0.02
    u = _rich(4000)
    ident = ATSIdentifier(DT, 1000, order)
    _feed(ident, u, _first_order(u, tau))
    a1 = DT / math.expm1(DT / tau)
    assert ident.a0 == pytest.approx(1.0, abs=1e-9)
    assert ident.a1 == pytest.approx(a1, rel=1e-9)
    assert ident.a1 - (tau - DT / 2) == pytest.approx(DT**2 / (12 * tau), rel=1e-3)
    assert abs(ident.a2) < 1e-12  # s^2; 1/w^2 of a 15 Hz actuator is 1.1e-4
    assert ident.excitation > 0.3


def test_ats_command_tracks_the_first_order_plant_exactly():
    """The identified coefficients with the target at t_{k+1} and its backward differences
    (the identification's own pairing) invert the discrete plant: x_{k+1} = x_t(t_{k+1})."""
    tau = 0.02
    u = _rich(3000)
    ident = ATSIdentifier(DT, 1000, 2)
    _feed(ident, u, _first_order(u, tau))
    target = _rich(1003, amp=0.004)
    phi, xk = math.exp(-DT / tau), float(target[2])  # the plant starts on the target
    for k in range(2, 1002):
        xt, xt1, xt2 = target[k + 1], target[k], target[k - 1]
        v = (xt - xt1) / DT
        acc = ((xt - xt1) - (xt1 - xt2)) / DT**2
        xk = phi * xk + (1.0 - phi) * ident.command(xt, v, acc)
        assert xk == pytest.approx(xt, abs=1e-12)


@pytest.mark.parametrize("order", [1, 2])
def test_ats_does_not_identify_from_sensor_noise_below_min_rms(order):
    """A quiet lead-in: the command is ~0 and the measurement is noise. Noise is rich, so the
    excitation test passes, and the fit gives a0 ~ 0 (it is uncorrelated with the command):
    the command would collapse. Below ``min_rms`` the identifier keeps its coefficients; above
    it (the motion starts) it identifies as before."""
    rng = np.random.default_rng(7)
    sigma, n = 1.6e-5, 3000
    noise = rng.normal(0.0, sigma, n)
    u = 1e-9 * rng.normal(size=n)
    free = ATSIdentifier(DT, 1000, order)
    _feed(free, u, noise)
    assert abs(free.a0) < 0.1  # the collapse
    guarded = ATSIdentifier(DT, 1000, order, min_rms=10 * sigma)
    _feed(guarded, u, noise)
    assert (guarded.a0, guarded.a1) == (1.0, 0.0)  # kept at the initial (direct)
    tau, rich = 0.02, _rich(4000)
    _feed(guarded, rich, _first_order(rich, tau))  # then a real motion, far above the noise
    assert guarded.a0 == pytest.approx(1.0, abs=1e-6)
    assert guarded.a1 == pytest.approx(DT / math.expm1(DT / tau), rel=1e-6)


def test_ats_second_order_inverse():
    """G = w^2/(s^2 + 2 zeta w s + w^2), 15 Hz, zeta 0.7, driven at 1, 3, 7, 13 Hz.

    Sharp check: the identifier equals the least-squares fit the sampled system implies,
    min sum_i |z_i^-1 - (a0 + a1 D_i + a2 D_i^2) G_d(z_i)|^2, z_i = exp(j w_i dt),
    D = (1 - z^-1)/dt (sines of whole periods in the window are orthogonal: the time-domain
    fit is this one exactly).

    Against the continuous inverse (1, 2 zeta/w, 1/w^2): the ZOH is e^{-s dt/2}, D ~ s
    e^{-s dt/2}, so a0 + a1 s e^{-s dt/2} + a2 s^2 e^{-s dt} = e^{-s dt/2} (1 + c1 s + c2 s^2)
    gives a0 = 1, a1 = c1 - dt/2, a2 = c2 - dt^2/8, leaving c2 dt/2 s^3, which the fit puts
    into a1 as -(dt/2) c2 W^2, W^2 a mean of the driving w^2 weighted toward the top: at
    most (dt/2) (13/15)^2. Tolerances: a0 1e-4, a2 1 %, a1 that bound.
    """
    w, zeta = 2 * math.pi * 15, 0.7
    u = _rich(5000)
    ident = ATSIdentifier(DT, 1000, 2)
    _feed(ident, u, _second_order(u, w, zeta))

    b, a, _ = cont2discrete(([w * w], [1.0, 2 * zeta * w, w * w]), DT, method="zoh")
    rows, rhs = [], []
    for f in FREQS:
        z = np.exp(2j * np.pi * f * DT)
        g = np.polyval(np.ravel(b), z) / np.polyval(a, z)
        d = (1 - 1 / z) / DT
        rows.append([g, d * g, d * d * g])
        rhs.append(1 / z)
    m, r = np.array(rows), np.array(rhs)
    pred = np.linalg.lstsq(np.vstack([m.real, m.imag]), np.concatenate([r.real, r.imag]))[0]
    np.testing.assert_allclose([ident.a0, ident.a1, ident.a2], pred, rtol=1e-6)

    c1, c2 = 2 * zeta / w, 1 / w**2
    assert ident.a0 == pytest.approx(1.0, abs=1e-4)
    assert ident.a2 == pytest.approx(c2, rel=1e-2)
    assert c1 - DT / 2 - ident.a1 == pytest.approx(0.0, abs=DT / 2 * (13 / 15) ** 2)
    assert ident.a1 < c1 - DT / 2  # the s^3 residue biases it down, as derived


def test_ats_window_fit_is_the_least_squares_of_the_documented_rows():
    """Random data, window 50, 173 samples: coefficients = lstsq of u_{k-1} on
    [x_k, D1 x_k, D2 x_k] over the last 50 rows (the sliding sums subtract correctly)."""
    rng = np.random.default_rng(5)
    n, window = 173, 50
    x, u = rng.normal(size=n), rng.normal(size=n)
    ident = ATSIdentifier(DT, window, 2, min_excitation=0.0)
    _feed(ident, u, x, u_before=0.0)
    up = np.concatenate([[0.0], u[:-1]])  # the u passed at cycle k
    d1 = np.diff(x) / DT
    d2 = np.diff(d1) / DT
    phi = np.column_stack([x[2:], d1[1:], d2])[-window:]
    ref = np.linalg.lstsq(phi, up[2:][-window:])[0]
    np.testing.assert_allclose([ident.a0, ident.a1, ident.a2], ref, rtol=1e-9)


def test_ats_bounds_clamp_each_coefficient():
    tau = 0.02
    u = _rich(3000)
    x = _first_order(u, tau)
    ident = ATSIdentifier(DT, 1000, 2, bounds=[(0.5, 2.0), (0.0, tau / 2), (-1.0, 1.0)])
    _feed(ident, u, x)
    assert ident.a1 == tau / 2
    assert ident.a0 == pytest.approx(1.0, abs=1e-9)  # clamped one by one, not re-solved
    ident = ATSIdentifier(DT, 1000, 1, bounds=[(0.5, 0.9), (0.0, 1.0)], initial=[0.7, 0.0])
    _feed(ident, u, x)
    assert ident.a0 == 0.9
    assert ident.a1 == pytest.approx(DT / math.expm1(DT / tau), rel=1e-9)


def test_ats_without_excitation_keeps_the_coefficients():
    init = (1.1, 0.004, 1e-5)
    # constant: no velocity or acceleration at all
    ident = ATSIdentifier(DT, 200, 2, initial=init)
    _feed(ident, np.full(1000, 0.2), np.full(1000, 0.2))
    assert (ident.a0, ident.a1, ident.a2) == init and ident.excitation == 0.0
    # a ramp: the acceleration is rounding noise, below ROUNDING_FLOOR
    ramp = 0.01 + 0.05 * np.arange(1000) * DT
    ident = ATSIdentifier(DT, 200, 2, initial=init)
    _feed(ident, ramp + 0.001, ramp)
    assert (ident.a0, ident.a1, ident.a2) == init and ident.excitation == 0.0
    # one sine in steady state (the plant's start-up transient cut off): its samples span two
    # dimensions (sin, cos), so three regressors are dependent, det(C) = 0 but for rounding;
    # a gain and a phase cannot fix three coefficients; order 1 (two unknowns) can
    tau = 0.02
    u = 0.01 * np.sin(2 * np.pi * 3.0 * np.arange(4000) * DT)
    x = _first_order(u, tau)
    u, x = u[1000:], x[1000:]  # exp(-1 s / tau) = 2e-22
    ident = ATSIdentifier(DT, 1000, 2, initial=init, min_excitation=1e-3)
    _feed(ident, u[1:], x[1:], u_before=float(u[0]))
    assert (ident.a0, ident.a1, ident.a2) == init
    assert abs(ident.excitation) < 1e-9
    ident = ATSIdentifier(DT, 1000, 1, initial=init[:2], min_excitation=1e-3)
    _feed(ident, u[1:], x[1:], u_before=float(u[0]))
    assert ident.excitation > 0.99  # cos^2(w dt / 2)
    assert ident.a1 == pytest.approx(DT / math.expm1(DT / tau), rel=1e-8)


def test_ats_keeps_the_last_estimate_when_excitation_stops():
    """Rich data, then a constant pair that contradicts it (u = 3 x): once the window holds
    only the constant, nothing is solved and the last excited estimate stays."""
    tau = 0.02
    u = _rich(2000)
    x = _first_order(u, tau)
    ident = ATSIdentifier(DT, 500, 2)
    _feed(ident, u, x)
    last = None
    up = float(u[-1])
    for _ in range(1200):
        ident.update(up, 0.1)
        up = 0.3
        if ident.excitation >= ident.min_excitation:
            last = (ident.a0, ident.a1, ident.a2)
    assert last is not None and ident.excitation == 0.0
    assert (ident.a0, ident.a1, ident.a2) == last
    assert all(math.isfinite(c) for c in last)


def test_ats_running_sums_do_not_carry_a_large_transient():
    """A window of 1e4-scale data, then small plant data: subtracting the large rows leaves
    a residue of ~eps * 1e8 * window in the sums (a 2 % error in sum x^2 here); the fresh
    sums that replace the running ones at each wrap remove it."""
    rng = np.random.default_rng(11)
    tau, window = 0.02, 200
    ident = ATSIdentifier(DT, window, 2)
    big_u, big_x = 1e4 * rng.normal(size=window), 1e4 * rng.normal(size=window)
    _feed(ident, big_u, big_x)
    u = _rich(3 * window + 37, amp=1e-3)
    _feed(ident, u, _first_order(u, tau), u_before=float(big_u[-1]))
    exact = ident._recompute()
    for got, ref in zip(ident._sums(), exact, strict=True):
        assert got == pytest.approx(ref, rel=1e-9, abs=1e-12 * abs(exact[0]))
    assert ident.a0 == pytest.approx(1.0, abs=1e-8)
    assert ident.a1 == pytest.approx(DT / math.expm1(DT / tau), rel=1e-7)


def test_ats_survives_a_nan_sample():
    """A NaN measurement poisons the running sums, not the coefficients (kept while the sums
    are NaN), and the fresh sums swapped in at the second wrap after it are clean again."""
    tau, window = 0.02, 200
    u = _rich(2000)
    x = _first_order(u, tau)
    x[1234] = math.nan
    ident = ATSIdentifier(DT, window, 2)
    up = 0.0
    for k, (uk, xk) in enumerate(zip(u.tolist(), x.tolist(), strict=True)):
        ident.update(up, xk)
        up = uk
        assert all(math.isfinite(c) for c in (ident.a0, ident.a1, ident.a2)), k
    assert all(math.isfinite(v) for v in ident._sums())
    assert ident.a1 == pytest.approx(DT / math.expm1(DT / tau), rel=1e-9)


def test_ats_reset_and_command():
    tau = 0.02
    u = _rich(2500)
    x = _first_order(u, tau)
    ident = ATSIdentifier(DT, 1000, 2, initial=(1.0, 0.001, 0.0))
    _feed(ident, u, x)
    first = (ident.a0, ident.a1, ident.a2)
    assert ident.command(0.5, 2.0, 30.0) == first[0] * 0.5 + first[1] * 2.0 + first[2] * 30.0
    ident.reset()
    assert (ident.a0, ident.a1, ident.a2) == (1.0, 0.001, 0.0) and ident.excitation == 0.0
    assert ident.command(0.5, 2.0, 30.0) == 0.5 + 0.002
    _feed(ident, u, x)
    assert (ident.a0, ident.a1, ident.a2) == first  # bit for bit: nothing survived the reset
    one = ATSIdentifier(DT, 1000, 1)
    assert one.a2 == 0.0 and one.command(1.0, 1.0, 99.0) == 1.0


def test_ats_refuses_bad_parameters():
    with pytest.raises(ValueError, match="order"):
        ATSIdentifier(DT, 100, 3)
    with pytest.raises(ValueError, match="window"):
        ATSIdentifier(DT, 2, 2)
    with pytest.raises(ValueError, match="outside its bounds"):
        ATSIdentifier(DT, 100, 2, bounds=[(0.5, 2), (0, 1), (0, 1)], initial=(3.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="bounds"):
        ATSIdentifier(DT, 100, 2, bounds=[(0.5, 2), (0, 1)])
    with pytest.raises(ValueError, match="initial"):
        ATSIdentifier(DT, 100, 1, initial=(1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="min_excitation"):
        ATSIdentifier(DT, 100, 2, min_excitation=1.0)


@pytest.mark.parametrize("order", [1, 2])
def test_ats_update_does_not_allocate(order):
    tau = 0.02
    u = _rich(1500)
    x = _first_order(u, tau)
    ident = ATSIdentifier(DT, 200, order)
    _feed(ident, u[:500], x[:500])  # window full: every call below solves
    update, command = ident.update, ident.command
    it = iter(zip(u[500:].tolist() * 10, x[500:].tolist() * 10, strict=True))

    def cycle() -> None:
        uk, xk = next(it)
        update(uk, xk)
        command(xk, 0.1, 1.0)

    growth, peak = _growth(cycle, calls=9000)
    assert growth < 300 and peak < 1000, (growth, peak)
