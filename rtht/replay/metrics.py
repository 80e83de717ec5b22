"""Tracking and fidelity metrics, shared by ``rtht sim`` and ``rtht replay``.

``nrms_pct`` is the RMS of the error over the RMS of the reference signal, in percent, and
``peak_pct`` the largest absolute error over the reference's largest absolute value: both are
dimensionless, so "within a few percent" means the same thing for any amplitude.
"""

from __future__ import annotations

import numpy as np


def _finite(a: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, ref = np.asarray(a, float), np.asarray(ref, float)
    ok = np.isfinite(a) & np.isfinite(ref)
    return a[ok], ref[ok]


def nrms_pct(signal: np.ndarray, reference: np.ndarray) -> float:
    s, r = _finite(signal, reference)
    if s.size == 0:
        return float("nan")
    scale = np.sqrt(np.mean(r * r))
    return float(100.0 * np.sqrt(np.mean((s - r) ** 2)) / scale) if scale > 0 else float("nan")


def peak_pct(signal: np.ndarray, reference: np.ndarray) -> float:
    s, r = _finite(signal, reference)
    if s.size == 0:
        return float("nan")
    scale = np.max(np.abs(r))
    return float(100.0 * np.max(np.abs(s - r)) / scale) if scale > 0 else float("nan")


def peak_abs(signal: np.ndarray, reference: np.ndarray) -> float:
    s, r = _finite(signal, reference)
    return float(np.max(np.abs(s - r))) if s.size else float("nan")


# --- actuator tracking: delay, tracking indicator, frequency evaluation index -----------------
# In what follows ``command`` is the signal the actuator should follow (x_num, the demand) and
# ``measured`` what it did (x_meas); both sampled every ``dt`` seconds on the same grid.


def _pair(command: np.ndarray, measured: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The longest leading stretch where both are finite (a time shift needs contiguity)."""
    c, m = np.asarray(command, float), np.asarray(measured, float)
    n = min(c.size, m.size)
    c, m = c[:n], m[:n]
    bad = ~(np.isfinite(c) & np.isfinite(m))
    if bad.any():
        n = int(np.argmax(bad))
        c, m = c[:n], m[:n]
    return c, m


def delay_xcorr(
    command: np.ndarray, measured: np.ndarray, dt: float, max_delay: float = 0.5
) -> float:
    """Time (s) by which ``measured`` lags ``command``: the lag of the cross-correlation peak.

    The peak is searched within +-``max_delay`` and refined between samples by a parabola
    through the peak and its two neighbours. Positive means the actuator is late (a lead is
    negative). Means are removed first, so an offset does not bias the peak.
    """
    from scipy.fft import irfft, next_fast_len, rfft

    c, m = _pair(command, measured)
    n = c.size
    if n < 3 or not np.any(c - c.mean()) or not np.any(m - m.mean()):
        return float("nan")
    c, m = c - c.mean(), m - m.mean()
    nfft = next_fast_len(2 * n, real=True)
    xc = irfft(rfft(m, nfft) * np.conj(rfft(c, nfft)), nfft)  # xc[l] = sum_i m[i+l] c[i]
    max_lag = max(1, min(n - 1, int(round(max_delay / dt))))
    lags = np.arange(-max_lag, max_lag + 1)
    vals = xc[lags % nfft]
    i = int(np.argmax(vals))
    shift = 0.0
    if 0 < i < len(vals) - 1:
        y0, y1, y2 = vals[i - 1], vals[i], vals[i + 1]
        den = y0 - 2.0 * y1 + y2
        if den < 0.0:
            shift = 0.5 * (y0 - y2) / den
    return float((lags[i] + shift) * dt)


def tracking_indicator(command: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """Mercan & Ricles (2007) tracking indicator, accumulated over time (m^2 for m inputs).

    With c the command and m the measured displacement, by the trapezoidal rule
    ``A_i = A_{i-1} + (c_i + c_{i-1})(m_i - m_{i-1})/2`` (area under c over m),
    ``TA_i = TA_{i-1} + (m_i + m_{i-1})(c_i - c_{i-1})/2`` (area under m over c), and
    ``TI_i = (A_i - TA_i)/2``: the signed area enclosed by the synchronization subspace plot
    (m against c), accumulated. It grows while the actuator lags and falls while it leads; for
    c = a sin(wt), m = b sin(wt - phi) it grows by ``pi a b sin(phi)`` each period.
    """
    c, m = _pair(command, measured)
    if c.size < 2:
        return np.zeros(c.size)
    dc, dm = np.diff(c), np.diff(m)
    sc, sm = c[1:] + c[:-1], m[1:] + m[:-1]
    ti = np.empty(c.size)
    ti[0] = 0.0
    np.cumsum(0.25 * (sc * dm - sm * dc), out=ti[1:])
    return ti


def frequency_evaluation_index(
    command: np.ndarray, measured: np.ndarray, dt: float
) -> dict[str, float]:
    """Amplitude and phase of measured over command at the dominant frequency (Guo et al.).

    ``FEI = sum_j (X_m(f_j)/X_c(f_j)) w_j / sum_j w_j`` with weights ``w_j = |X_c(f_j)|^2``
    (the command's power spectrum, DC excluded), i.e. ``sum X_m conj(X_c) / sum |X_c|^2``;
    the equivalent frequency ``f_eq = sum f_j w_j / sum w_j``. ``amplitude`` is ``|FEI|``
    (1 is perfect), ``phase_rad`` its angle (negative: the actuator lags), and
    ``delay_s = -phase / (2 pi f_eq)``. ``peak_hz`` is the frequency of the command's largest
    spectral line, for reference.
    """
    nan = float("nan")
    out = {"peak_hz": nan, "f_eq_hz": nan, "amplitude": nan, "phase_rad": nan, "delay_s": nan}
    c, m = _pair(command, measured)
    if c.size < 4:
        return out
    xc, xm = np.fft.rfft(c - c.mean())[1:], np.fft.rfft(m - m.mean())[1:]
    f = np.fft.rfftfreq(c.size, dt)[1:]
    w = (xc * np.conj(xc)).real
    total = w.sum()
    if not total > 0.0:
        return out
    fei = complex((xm * np.conj(xc)).sum() / total)
    f_eq = float((w * f).sum() / total)
    phase = float(np.angle(fei))
    out.update(
        peak_hz=float(f[int(np.argmax(w))]),
        f_eq_hz=f_eq,
        amplitude=float(abs(fei)),
        phase_rad=phase,
        delay_s=-phase / (2.0 * np.pi * f_eq),
    )
    return out


def settling_time(t: np.ndarray, g: np.ndarray, band: float = 0.05) -> float:
    """Time (s, from ``t[0]``) after which ``g`` stays within ``band`` times its full range of
    its final value. 0 for a constant signal; NaN when it has non-finite values."""
    t, g = np.asarray(t, float), np.asarray(g, float)
    if g.size == 0 or not np.all(np.isfinite(g)):
        return float("nan")
    span = float(g.max() - g.min())
    if span == 0.0:
        return 0.0
    outside = np.flatnonzero(np.abs(g - g[-1]) > band * span)
    if outside.size == 0:
        return 0.0
    last = int(outside[-1]) + 1
    return float(t[min(last, t.size - 1)] - t[0])


def longest_run(mask: np.ndarray) -> int:
    """Length of the longest run of True, e.g. consecutive deadline misses."""
    m = np.asarray(mask, bool)
    if not m.any():
        return 0
    edges = np.diff(np.concatenate(([0], m.view(np.int8), [0])))
    return int((np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)).max())


# --- the content of one frequency ---------------------------------------------------------------


def tone_amplitude(
    x: np.ndarray, dt: float, frequency_hz: float, also: tuple[float, ...] = ()
) -> float:
    """Amplitude of the ``frequency_hz`` sinusoid in ``x`` (sampled every ``dt``): a
    Hann-weighted least-squares fit over the whole of ``x``.

    The model is ``x(t) = c0 + c1 t + sum_f (a_f cos 2 pi f t + b_f sin 2 pi f t)`` for ``f`` in
    ``frequency_hz`` and ``also`` (other known lines, e.g. the excitation's frequency), fitted
    with Hann-window weights; the answer is ``hypot(a, b)`` at ``frequency_hz``. It is exact for
    a signal made of the fitted lines alone, over any window length (whole periods or not).
    The weighting is that of a Hann-windowed single-bin DFT: a strong line that is not fitted,
    or one whose amplitude changes within the window (a growing mode), leaks into the answer
    far less than with uniform weights (sidelobes fall as 1/df^3 instead of 1/df). Over a window
    of T seconds it answers for a band about 2/T wide around ``frequency_hz``; a tone whose
    amplitude changes within the window gives about its mid-window amplitude. NaN for fewer
    than 8 finite samples.
    """
    x = np.asarray(x, float)
    t = np.arange(x.size) * dt
    ok = np.isfinite(x)
    if np.count_nonzero(ok) < 8:
        return float("nan")
    w = np.sqrt(np.hanning(x.size + 2)[1:-1][ok])  # square roots: lstsq minimises sum (w r)^2
    t, x = t[ok], x[ok]
    tc = t - t.mean()  # centred: keeps the normal equations well conditioned
    cols = [np.ones_like(tc), tc]
    for f in (frequency_hz, *also):
        arg = 2.0 * np.pi * f * tc
        cols += [np.cos(arg), np.sin(arg)]
    coef, *_ = np.linalg.lstsq(np.column_stack(cols) * w[:, None], x * w, rcond=None)
    return float(np.hypot(coef[2], coef[3]))


# --- the RTHS benchmark's evaluation criteria (Silva et al. 2020) -------------------------------
# As the benchmark's package computes them: x_m the measured interface displacement, y_n the
# numerical model's floor displacements (row 0 the interface floor, y_n1), x_r the reference
# (whole-structure) floor displacements, same shape; the whole record; std with ddof = 1.

#: The benchmark's J1 searches lags 0 .. 49 samples.
BENCHMARK_MAX_LAG = 49


def std_pct(signal: np.ndarray, reference: np.ndarray) -> float:
    """``100 std(signal - reference) / std(reference)`` (ddof 1) over the samples where both
    are finite: the benchmark's RMS criteria (an offset of the error does not count)."""
    s, r = _finite(signal, reference)
    if s.size < 2:
        return float("nan")
    scale = np.std(r, ddof=1)
    return float(100.0 * np.std(s - r, ddof=1) / scale) if scale > 0 else float("nan")


def lag_pearson(measured: np.ndarray, command: np.ndarray, max_lag: int) -> int | None:
    """The lag k in ``0 .. max_lag`` samples that maximizes the Pearson correlation of
    ``measured[k:]`` with ``command[:N-k]`` (the first of equal maxima), over the leading
    stretch where both are finite; None when no lag has a defined correlation."""
    c, m = _pair(command, measured)
    n = c.size
    best, best_r = None, -np.inf
    for k in range(min(max_lag, n - 2) + 1):
        a, b = m[k:], c[: n - k]
        a, b = a - a.mean(), b - b.mean()
        den = np.sqrt(np.dot(a, a) * np.dot(b, b))
        if den > 0.0:
            r = float(np.dot(a, b) / den)
            if r > best_r:
                best, best_r = k, r
    return best


def benchmark_criteria(
    x_m: np.ndarray, y_n: np.ndarray, x_r: np.ndarray, dt: float
) -> dict[str, float]:
    """The RTHS benchmark's J1..J9 (``../shared/benchmarks/rths-benchmark.md``).

    ``x_m`` is the measured interface displacement (samples), ``y_n`` the numerical floor
    displacements and ``x_r`` the reference ones, both floors x samples with the interface
    floor first (a 1-D array is one floor). J1 (ms): the lag of :func:`lag_pearson` over
    0..49 samples, times ``dt``, rounded to 0.1 ms; J2, J3 (%): x_m against y_n1 (std, peak);
    J4, J5 (%): x_m against x_r1. For three floors also J6, J7: 100 std(y_ni - x_ri)/std(x_ri)
    for floors 2 and 3, and J8, J9 the peak forms; for any other number of floors (>= 1) only
    J1..J5. NaN for a criterion that cannot be computed (a constant reference, no samples).
    """
    y_n, x_r = np.atleast_2d(np.asarray(y_n, float)), np.atleast_2d(np.asarray(x_r, float))
    if y_n.shape != x_r.shape or y_n.shape[0] < 1:
        raise ValueError(f"y_n {y_n.shape} and x_r {x_r.shape}: floors x samples, same shape")
    x_m = np.asarray(x_m, float)
    k = lag_pearson(x_m, y_n[0], BENCHMARK_MAX_LAG)
    # rounded half away from zero, to 0.1 ms (k * dt is never negative)
    j1 = float("nan") if k is None else float(np.floor(k * dt * 1e4 + 0.5) / 10.0)
    out = {
        "J1": j1,
        "J2": std_pct(x_m, y_n[0]),
        "J3": peak_pct(x_m, y_n[0]),
        "J4": std_pct(x_m, x_r[0]),
        "J5": peak_pct(x_m, x_r[0]),
    }
    if y_n.shape[0] == 3:
        out.update(
            J6=std_pct(y_n[1], x_r[1]),
            J7=std_pct(y_n[2], x_r[2]),
            J8=peak_pct(y_n[1], x_r[1]),
            J9=peak_pct(y_n[2], x_r[2]),
        )
    return out
