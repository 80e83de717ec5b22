"""Adaptive time-series (ATS) compensation, the method of Chae, Kazemibidokhti and Ricles
(2013, Earthquake Engineering and Structural Dynamics): the actuator command is a linear
combination of the target displacement and its derivatives,

    u = a0 x_t + a1 xdot_t + a2 xddot_t,

whose coefficients are the actuator's inverse, identified online by least squares over a
moving window that regresses the past commands on the measured response:
u ~ a0 x_m + a1 xdot_m + a2 xddot_m. a0 corrects the amplitude, a1 is roughly the delay
(u(t) = x_m(t + d) ~ x_m + d xdot_m + d^2/2 xddot_m), a2 the rest of the dynamics.

Alignment (what this implementation regresses). At cycle k the caller passes the command of
the previous cycle, u_{k-1} (held over [t_{k-1}, t_k]), and the displacement measured at
t_k. The regressor row is the response at t_k from backward differences,

    phi_k = [x_k, (x_k - x_{k-1})/dt, ((x_k - x_{k-1}) - (x_{k-1} - x_{k-2}))/dt^2],

paired with u_{k-1}: each command with the first sample it can have affected. The backward
differences lag (the velocity is the mean over [t_{k-1}, t_k], exact at t_{k-1/2}; the
acceleration is centred on t_{k-1}), and the held command is the mean over the same
interval, so the identified a1 is the continuous inverse's minus about dt/2: for
G = 1/(tau s + 1) under a zero-order hold the regression is exact with a0 = 1,
a1 = dt/(exp(dt/tau) - 1) = tau - dt/2 + dt^2/(12 tau) - ..., a2 = 0. Use the coefficients
with the same pairing: the command for [t_k, t_{k+1}] from the target at t_{k+1}; with the
target's own backward differences there (not its exact derivatives) the first-order plant
is tracked exactly.

Why it runs in the loop: the normal equations are running sums over a circular buffer of
preallocated floats (add the newest row, subtract the one leaving), the small system is
solved by Cramer's rule on the unit-diagonal (correlation-scaled) matrix, straight-line.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

#: a derivative regressor, in displacement units (dt xdot, dt^2 xddot), whose energy over the
#: window is below this fraction of the displacement's is rounding noise, not excitation
#: (the rounding of a backward difference is ~1e-16 of x; the smallest real signal that
#: passes, at 4 kHz, is ~0.01 Hz)
ROUNDING_FLOOR = 1e-20

INF = math.inf


class ATSIdentifier:
    """Moving-window least-squares identification of the ATS coefficients, O(1) per cycle.

    ``update(u_prev, x_meas)`` adds one sample pair (see the module doc for the alignment;
    the first two samples only start the differences) and, once ``window`` rows are in,
    re-solves and updates ``a0, a1, a2`` (a2 = 0 for order 1), clamped each to its bounds.

    Excitation. With S the normal matrix (sum of phi phi^T over the window) and
    C = D^-1/2 S D^-1/2, D = diag(S), the measure is det(C) = det(S)/prod(S_jj) in [0, 1]:
    1 for orthogonal regressors, 0 for linearly dependent ones (a single sine spans only sin
    and cos, so three regressors are dependent: a gain and a phase cannot fix three
    coefficients; order 1 identifies from one sine). The coefficients are kept (not
    updated) when det(C) < ``min_excitation``, when the measured displacement's RMS over the
    window is below ``min_rms`` (sensor noise alone is rich, uncorrelated with the command: it
    would identify a0 = 0 and collapse the command in a quiet lead-in), when a derivative
    channel is below
    :data:`ROUNDING_FLOOR` of the displacement's (a constant or a ramp), or on NaN. The last
    det(C) computed is ``excitation`` (0 when the channel check failed).

    Drift. Subtracting the row that leaves does not cancel exactly in floating point, and
    after a large transient the residue can swamp small sums. A second set of sums is
    accumulated afresh from the buffer's slot 0 and replaces the running one each time the
    buffer wraps (every ``window`` samples), so the error never spans more than one window;
    the cost is nine additions per call, not an O(window) recompute once per window.

    Noise on x_meas enters the regressors and biases a1, a2 toward zero (errors in
    variables): feed a filtered displacement.
    """

    update: Callable[[float, float], None]

    def __init__(
        self,
        dt: float,
        window: int,
        order: int = 2,
        bounds: Sequence[tuple[float, float]] | None = None,
        initial: Sequence[float] | None = None,
        min_excitation: float = 1e-3,
        min_rms: float = 0.0,
    ) -> None:
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be finite and > 0 s, got {dt}")
        if order not in (1, 2) or isinstance(order, bool):
            raise ValueError(f"order must be 1 or 2, got {order!r}")
        n = order + 1
        if isinstance(window, bool) or not isinstance(window, int) or window < n:
            raise ValueError(f"window must be an int >= order + 1 = {n}, got {window!r}")
        if not (0.0 <= min_excitation < 1.0):
            raise ValueError(f"min_excitation is a det(C) in [0, 1), got {min_excitation}")
        if not (math.isfinite(min_rms) and min_rms >= 0.0):
            raise ValueError(f"min_rms must be finite and >= 0 m, got {min_rms}")
        bnd = [(-INF, INF)] * n if bounds is None else [(float(lo), float(hi)) for lo, hi in bounds]
        if len(bnd) != n or any(not lo <= hi for lo, hi in bnd):
            raise ValueError(f"bounds: {n} pairs (lo, hi) with lo <= hi, got {bounds!r}")
        ini = [1.0, 0.0, 0.0][:n] if initial is None else [float(c) for c in initial]
        if len(ini) != n:
            raise ValueError(f"initial: {n} coefficients for order {order}, got {initial!r}")
        for j, (c, (lo, hi)) in enumerate(zip(ini, bnd, strict=True)):
            if not lo <= c <= hi:
                raise ValueError(f"initial a{j} = {c} is outside its bounds [{lo}, {hi}]")
        self.dt, self.window, self.order = float(dt), window, order
        self.bounds, self.initial = tuple(bnd), tuple(ini)
        self.min_excitation = float(min_excitation)
        self.min_rms = float(min_rms)
        self.a0, self.a1 = ini[0], ini[1]
        self.a2 = ini[2] if order == 2 else 0.0
        self.excitation = 0.0
        build = _kernel2 if order == 2 else _kernel1
        self.update, self._reset, self._sums, self._recompute = build(self)

    def command(self, x_t: float, v_t: float, a_t: float = 0.0) -> float:
        """a0 x_t + a1 v_t + a2 a_t: the target at t_{k+1} for the command over [t_k, t_k+1]."""
        return self.a0 * x_t + self.a1 * v_t + self.a2 * a_t

    def reset(self) -> None:
        """Empty window, no history, coefficients back to ``initial``."""
        self._reset()
        self.a0, self.a1 = self.initial[0], self.initial[1]
        self.a2 = self.initial[2] if self.order == 2 else 0.0
        self.excitation = 0.0


def _kernel2(obj: ATSIdentifier) -> tuple:
    """update/reset/sums closures for regressors [x, xdot, xddot]."""
    n, inv_dt = obj.window, 1.0 / obj.dt
    inv_dt2 = inv_dt * inv_dt
    fl1, fl2 = ROUNDING_FLOOR * inv_dt2, ROUNDING_FLOOR * inv_dt2 * inv_dt2
    (lo0, hi0), (lo1, hi1), (lo2, hi2) = obj.bounds
    emin, sqrt = obj.min_excitation, math.sqrt
    s00_min = n * obj.min_rms * obj.min_rms  # the window's sum of x^2 at that RMS
    bx, bv, ba, bu = [0.0] * n, [0.0] * n, [0.0] * n, [0.0] * n
    i = seen = 0
    full = False
    x1 = x2 = 0.0
    s00 = s01 = s02 = s11 = s12 = s22 = r0 = r1 = r2 = 0.0
    f00 = f01 = f02 = f11 = f12 = f22 = g0 = g1 = g2 = 0.0

    def update(u: float, x: float) -> None:
        nonlocal i, seen, full, x1, x2, s00, s01, s02, s11, s12, s22, r0, r1, r2
        nonlocal f00, f01, f02, f11, f12, f22, g0, g1, g2
        if seen < 2:
            x2, x1 = x1, x
            seen += 1
            return
        d = x - x1
        v = d * inv_dt
        a = (d - (x1 - x2)) * inv_dt2
        x2, x1 = x1, x
        ox, ov, oa, ou = bx[i], bv[i], ba[i], bu[i]
        bx[i], bv[i], ba[i], bu[i] = x, v, a, u
        p00, p01, p02, p11, p12, p22 = x * x, x * v, x * a, v * v, v * a, a * a
        q0, q1, q2 = u * x, u * v, u * a
        s00 += p00 - ox * ox
        s01 += p01 - ox * ov
        s02 += p02 - ox * oa
        s11 += p11 - ov * ov
        s12 += p12 - ov * oa
        s22 += p22 - oa * oa
        r0 += q0 - ou * ox
        r1 += q1 - ou * ov
        r2 += q2 - ou * oa
        f00 += p00
        f01 += p01
        f02 += p02
        f11 += p11
        f12 += p12
        f22 += p22
        g0 += q0
        g1 += q1
        g2 += q2
        i += 1
        if i == n:  # the fresh sums now cover exactly the window: they replace the running ones
            i, full = 0, True
            s00, s01, s02, s11, s12, s22, r0, r1, r2 = f00, f01, f02, f11, f12, f22, g0, g1, g2
            f00 = f01 = f02 = f11 = f12 = f22 = g0 = g1 = g2 = 0.0
        if not full:
            return
        if not (s00 > s00_min and s00 > 0.0 and s11 > fl1 * s00 and s22 > fl2 * s00):
            obj.excitation = 0.0
            return
        d0, d1, d2 = 1.0 / sqrt(s00), 1.0 / sqrt(s11), 1.0 / sqrt(s22)
        c01, c02, c12 = s01 * d0 * d1, s02 * d0 * d2, s12 * d1 * d2
        m00, m01, m02 = 1.0 - c12 * c12, c02 * c12 - c01, c01 * c12 - c02
        det = m00 + c01 * m01 + c02 * m02
        obj.excitation = det
        if not det >= emin:
            return
        m11, m12, m22 = 1.0 - c02 * c02, c01 * c02 - c12, 1.0 - c01 * c01
        t0, t1, t2 = r0 * d0, r1 * d1, r2 * d2
        k = 1.0 / det
        a0 = (m00 * t0 + m01 * t1 + m02 * t2) * k * d0
        a1 = (m01 * t0 + m11 * t1 + m12 * t2) * k * d1
        a2 = (m02 * t0 + m12 * t1 + m22 * t2) * k * d2
        obj.a0 = lo0 if a0 < lo0 else hi0 if a0 > hi0 else a0
        obj.a1 = lo1 if a1 < lo1 else hi1 if a1 > hi1 else a1
        obj.a2 = lo2 if a2 < lo2 else hi2 if a2 > hi2 else a2

    def reset() -> None:
        nonlocal i, seen, full, x1, x2, s00, s01, s02, s11, s12, s22, r0, r1, r2
        nonlocal f00, f01, f02, f11, f12, f22, g0, g1, g2
        i = seen = 0
        full = False
        x1 = x2 = 0.0
        s00 = s01 = s02 = s11 = s12 = s22 = r0 = r1 = r2 = 0.0
        f00 = f01 = f02 = f11 = f12 = f22 = g0 = g1 = g2 = 0.0
        for b in (bx, bv, ba, bu):
            b[:] = [0.0] * n

    def sums() -> tuple[float, ...]:
        return s00, s01, s02, s11, s12, s22, r0, r1, r2

    def recompute() -> tuple[float, ...]:
        """The same sums straight from the buffer, O(window)."""
        t = [0.0] * 9
        for x, v, a, u in zip(bx, bv, ba, bu, strict=True):
            t[0] += x * x
            t[1] += x * v
            t[2] += x * a
            t[3] += v * v
            t[4] += v * a
            t[5] += a * a
            t[6] += u * x
            t[7] += u * v
            t[8] += u * a
        return tuple(t)

    return update, reset, sums, recompute


def _kernel1(obj: ATSIdentifier) -> tuple:
    """update/reset/sums closures for regressors [x, xdot] (a2 stays 0)."""
    n, inv_dt = obj.window, 1.0 / obj.dt
    fl1 = ROUNDING_FLOOR * inv_dt * inv_dt
    (lo0, hi0), (lo1, hi1) = obj.bounds
    emin, sqrt = obj.min_excitation, math.sqrt
    s00_min = n * obj.min_rms * obj.min_rms  # the window's sum of x^2 at that RMS
    bx, bv, bu = [0.0] * n, [0.0] * n, [0.0] * n
    i = seen = 0
    full = False
    x1 = 0.0
    s00 = s01 = s11 = r0 = r1 = 0.0
    f00 = f01 = f11 = g0 = g1 = 0.0

    def update(u: float, x: float) -> None:
        nonlocal i, seen, full, x1, s00, s01, s11, r0, r1, f00, f01, f11, g0, g1
        if seen < 1:
            x1 = x
            seen += 1
            return
        v = (x - x1) * inv_dt
        x1 = x
        ox, ov, ou = bx[i], bv[i], bu[i]
        bx[i], bv[i], bu[i] = x, v, u
        p00, p01, p11, q0, q1 = x * x, x * v, v * v, u * x, u * v
        s00 += p00 - ox * ox
        s01 += p01 - ox * ov
        s11 += p11 - ov * ov
        r0 += q0 - ou * ox
        r1 += q1 - ou * ov
        f00 += p00
        f01 += p01
        f11 += p11
        g0 += q0
        g1 += q1
        i += 1
        if i == n:
            i, full = 0, True
            s00, s01, s11, r0, r1 = f00, f01, f11, g0, g1
            f00 = f01 = f11 = g0 = g1 = 0.0
        if not full:
            return
        if not (s00 > s00_min and s00 > 0.0 and s11 > fl1 * s00):
            obj.excitation = 0.0
            return
        d0, d1 = 1.0 / sqrt(s00), 1.0 / sqrt(s11)
        c01 = s01 * d0 * d1
        det = 1.0 - c01 * c01
        obj.excitation = det
        if not det >= emin:
            return
        t0, t1 = r0 * d0, r1 * d1
        k = 1.0 / det
        a0 = (t0 - c01 * t1) * k * d0
        a1 = (t1 - c01 * t0) * k * d1
        obj.a0 = lo0 if a0 < lo0 else hi0 if a0 > hi0 else a0
        obj.a1 = lo1 if a1 < lo1 else hi1 if a1 > hi1 else a1

    def reset() -> None:
        nonlocal i, seen, full, x1, s00, s01, s11, r0, r1, f00, f01, f11, g0, g1
        i = seen = 0
        full = False
        x1 = 0.0
        s00 = s01 = s11 = r0 = r1 = 0.0
        f00 = f01 = f11 = g0 = g1 = 0.0
        for b in (bx, bv, bu):
            b[:] = [0.0] * n

    def sums() -> tuple[float, ...]:
        return s00, s01, s11, r0, r1

    def recompute() -> tuple[float, ...]:
        """The same sums straight from the buffer, O(window)."""
        t = [0.0] * 5
        for x, v, u in zip(bx, bv, bu, strict=True):
            t[0] += x * x
            t[1] += x * v
            t[2] += v * v
            t[3] += u * x
            t[4] += u * v
        return tuple(t)

    return update, reset, sums, recompute
