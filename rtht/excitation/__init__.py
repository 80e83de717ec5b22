"""Excitation signals, sampled onto the loop's time grid in blocks ahead of the cycle.

The cycle only indexes precomputed arrays, so no sample can be lost or computed late, and a
recorded ground motion costs the same per cycle as a sine. Blocks keep memory and build time
independent of the test's duration. The signals' settings are :mod:`rtht.excitation.models`
(imported by the config, which this package does not import).
"""

from __future__ import annotations

import csv
import io
import math
import re
from array import array
from pathlib import Path

import numpy as np
from numpy.polynomial import Polynomial

from rtht.excitation.models import (
    MAX_HISTORY_BYTES,
    NoExcitation,
    RampedSine,
    RecordedMotion,
    Signal,
    Sine,
    Sweep,
    TimeHistory,
)
from rtht.yamlsafe import ConfigError, read_regular


def sample(sig: Signal, t: np.ndarray, history: History = None) -> tuple[np.ndarray, np.ndarray]:
    """Return the signal and its time derivative at times t (s). ``history``: what
    :func:`read_history` made of the signal's file (the table reads a file once, not per
    block): the (time, value) rows of a CSV signal, the :class:`Record` of a recorded motion."""
    if isinstance(sig, NoExcitation):
        z = np.zeros_like(t)
        return z, z.copy()
    if isinstance(sig, Sine | RampedSine):
        w = 2.0 * np.pi * sig.frequency_hz
        ph = w * t + sig.phase
        if isinstance(sig, Sine):
            env, denv = np.full_like(t, sig.amplitude), np.zeros_like(t)
        else:
            ramping = t < sig.ramp
            env = sig.amplitude * np.where(ramping, t / sig.ramp, 1.0)
            denv = np.where(ramping, sig.amplitude / sig.ramp, 0.0)
        return env * np.sin(ph), denv * np.sin(ph) + env * w * np.cos(ph)
    if isinstance(sig, Sweep):
        tt = np.minimum(t, sig.sweep_time)
        rate = (sig.f1_hz - sig.f0_hz) / sig.sweep_time
        theta = 2.0 * np.pi * (sig.f0_hz * tt + 0.5 * rate * tt * tt)
        theta += 2.0 * np.pi * sig.f1_hz * (t - tt)
        freq = np.where(t < sig.sweep_time, sig.f0_hz + rate * t, sig.f1_hz)
        return sig.amplitude * np.sin(theta), sig.amplitude * 2.0 * np.pi * freq * np.cos(theta)
    if isinstance(sig, TimeHistory):
        th, xh = history if isinstance(history, tuple) else read_time_history(sig)
        x = np.interp(t, th, xh, left=xh[0], right=xh[-1])
        return x, np.gradient(x, t) if len(t) > 1 else np.zeros_like(t)
    if isinstance(sig, RecordedMotion):
        return (history if isinstance(history, Record) else load_record(sig)).at(t)
    raise TypeError(f"unknown excitation {sig!r}")  # pragma: no cover


def read_history(sig: Signal) -> History:
    """Read a signal's file once (a CSV time history, a recorded motion); None: it has none."""
    if isinstance(sig, TimeHistory):
        return read_time_history(sig)
    if isinstance(sig, RecordedMotion):
        return load_record(sig)
    return None


def _csv_rows(path: Path, what: str) -> tuple[list[str] | None, list[tuple[int, list[str]]]]:
    """A CSV file's header (None: its first row is numeric) and its other rows with their
    line numbers; ``#`` comment lines and blank lines are skipped."""
    raw = read_regular(path, MAX_HISTORY_BYTES, f"a {what}")
    try:
        reader = csv.reader(io.StringIO(raw.decode("utf-8"), newline=""))
        rows = [(reader.line_num, r) for r in reader if r and not r[0].lstrip().startswith("#")]
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ConfigError(f"{path}: cannot read {what}: {exc}") from None
    if not rows:
        raise ConfigError(f"{path}: {what} is empty")
    try:
        float(rows[0][1][0])
    except ValueError:
        return rows[0][1], rows[1:]
    return None, rows


def _column(path: Path, header: list[str] | None, col: str | int) -> int:
    if isinstance(col, str):
        if header is None or col not in header:
            raise ConfigError(f"{path}: no column named {col!r} (header: {header})")
        return header.index(col)
    return col


def read_time_history(sig: TimeHistory) -> tuple[np.ndarray, np.ndarray]:
    """Read and check a (time, value) CSV; a header row is allowed, names select columns."""
    path = Path(sig.path)
    header, numbered = _csv_rows(path, "time history")
    rows = [r for _, r in numbered]
    cols = [_column(path, header, col) for col in (sig.time_column, sig.value_column)]
    try:
        data = np.array([[float(r[cols[0]]), float(r[cols[1]])] for r in rows])
    except (ValueError, IndexError) as exc:
        raise ConfigError(f"{path}: bad time history row: {exc}") from None
    if len(data) < 2 or not np.all(np.isfinite(data)) or np.any(np.diff(data[:, 0]) <= 0):
        raise ConfigError(f"{path}: time history needs >= 2 finite rows with increasing time")
    return data[:, 0], data[:, 1] * sig.scale


# --- recorded motions (kind: record) ----------------------------------------------------------

STANDARD_GRAVITY = 9.80665  # m/s² per g: the standard acceleration of gravity (CGPM 1901)
MAX_RECORD_SAMPLES = 1 << 23  # the padded record at its own rate: 8.4 M samples, 64 MiB a table
_SNAP = 1e-9  # of a record step: a loop time this close to a sample takes the sample's value
_UNIFORM = 1e-3  # of the median step: how far a CSV record's step may be from it (printing)


class Record:
    """A recorded motion read and processed once (:func:`load_record`), so that each block
    only interpolates: the padded record on its own grid, sample j at t = j * step (s), as
    the value delivered and its time derivative there.

    Between samples an acceleration is linear (its derivative the segment's slope) and a
    displacement is the cubic Hermite interpolant of (value, derivative): C¹, through every
    sample, and the velocity delivered is its exact derivative, so r1' is consistent with r1.
    Outside [0, (n - 1) step] both are zero (a corrected displacement ends at rest).

    Each segment's polynomial in its local f in [0, 1) is tabulated once, a column per sample
    (one zero column past the end for times outside), so a block is one gather and Horner."""

    def __init__(self, step: float, value: np.ndarray, derivative: np.ndarray, cubic: bool):
        self.step, self.value, self.derivative, self.cubic = step, value, derivative, cubic
        n, h = len(value), step
        y0, v0 = value, derivative
        y1, v1 = np.append(value[1:], 0.0), np.append(derivative[1:], 0.0)
        if cubic:  # value: y0 + h v0 f + c2 f² + c3 f³; derivative: v0 + (2 c2 f + 3 c3 f²)/h
            c2 = 3.0 * (y1 - y0) - h * (2.0 * v0 + v1)
            c3 = 2.0 * (y0 - y1) + h * (v0 + v1)
            cols = [y0, h * v0, c2, c3, v0, 2.0 * c2 / h, 3.0 * c3 / h]
        else:  # value: y0 + (y1 - y0) f; derivative: the slope
            cols = [y0, y1 - y0, v0]
        table = np.zeros((len(cols), n + 1))  # column n: zeros, for times outside
        table[:, :n] = cols  # the last sample's column is read at f = 0 only
        self._table = table
        # A time within this many steps of a sample is that sample: 1e-9 of a step, or the
        # rounding of t / step itself far into a long record.
        self._snap = _SNAP + 8.0 * np.finfo(float).eps * (n + 1)

    @property
    def duration(self) -> float:
        """The padded record's length (s): its last sample's time."""
        return (len(self.value) - 1) * self.step

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The value and its derivative at times t (s). Elementwise in t, so a block's samples
        are the whole grid's; a time within 1e-9 step of a sample is that sample (a loop grid
        k/f_s meets a record's j*dt only up to rounding), so samples are delivered exactly."""
        u = np.asarray(t, dtype=float) / self.step
        n, snap = len(self.value), self._snap
        j = np.floor(u + snap)
        f = u - j
        f = np.where(np.abs(f) < snap, 0.0, f)  # and at the last sample, f is 0 here
        outside = (u < -snap) | (u > n - 1 + snap)
        c = np.take(self._table, np.where(outside, n, j).astype(np.intp), axis=1)
        if self.cubic:
            x = c[0] + f * (c[1] + f * (c[2] + f * c[3]))
            dx = c[4] + f * (c[5] + f * c[6])
        else:
            x, dx = c[0] + f * c[1], c[2]
        return x, dx


History = tuple[np.ndarray, np.ndarray] | Record | None


#: The steps a record may have: a microsecond to a minute (a record sampled outside that is
#: a unit error, and a tiny step makes the pads' sample counts overflow).
MIN_RECORD_STEP, MAX_RECORD_STEP = 1e-6, 60.0


def load_record(sig: RecordedMotion) -> Record:
    """Read a recorded motion, pad it and (``quantity: displacement``) integrate it twice with
    the baseline correction of :func:`baseline`: what a test needs of it, done once."""
    path = Path(sig.path)
    step, acc = read_record(sig)
    if not (MIN_RECORD_STEP <= step <= MAX_RECORD_STEP):
        raise ConfigError(
            f"{path}: the record's step {step:g} s is outside "
            f"[{MIN_RECORD_STEP:g}, {MAX_RECORD_STEP:g}] s"
        )
    if not np.all(np.isfinite(acc)):  # finite in the file, beyond a float once scaled
        raise ConfigError(f"{path}: the record overflows once converted and scaled (scale?)")
    pads = []
    for name, pad in (("pad_before", sig.pad_before), ("pad_after", sig.pad_after)):
        k = round(pad / step)
        if abs(pad / step - k) > 1e-6:
            raise ConfigError(
                f"{path}: {name} {pad:g} s is not a whole number of the record's steps ({step:g} s)"
            )
        pads.append(k)
    n = pads[0] + len(acc) + pads[1]
    if n > MAX_RECORD_SAMPLES:
        raise ConfigError(
            f"{path}: the padded record has {n} samples, over {MAX_RECORD_SAMPLES} (shorter pads)"
        )
    a = np.zeros(n)
    a[pads[0] : pads[0] + len(acc)] = acc
    if sig.quantity == "acceleration":
        slope = np.diff(a) / step
        return Record(step, a, np.append(slope, slope[-1]), cubic=False)
    v, d = integrate_twice(a, step)
    p = baseline(d, v, step)
    t = np.arange(n) * step
    d, v = d - p(t), v - p.deriv()(t)
    d[-1] = v[-1] = 0.0  # zero in exact arithmetic (the constraints), rounding here
    return Record(step, d, v, cubic=True)


def integrate_twice(a: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and displacement from rest of the acceleration that is linear between the
    samples a (step s apart): exact for that acceleration (velocity: the trapezoid rule;
    displacement: d += h v + h² (2 a_j + a_{j+1}) / 6, the linear-acceleration method)."""
    h = step
    v = np.concatenate(([0.0], np.cumsum(0.5 * h * (a[:-1] + a[1:]))))
    d = np.concatenate(([0.0], np.cumsum(h * v[:-1] + h * h * (2.0 * a[:-1] + a[1:]) / 6.0)))
    return v, d


def baseline(d: np.ndarray, v: np.ndarray, step: float) -> Polynomial:
    """The baseline correction p(t) (m, t in s) to subtract from a displacement d integrated
    from rest (velocity v, samples step s apart): the quintic with p(0) = p'(0) = 0 and
    p(T) = d(T), p'(T) = v(T) (T the last sample) that is closest to d in least squares.

    Subtracting it is subtracting the cubic p'' from the acceleration: the corrected motion
    still starts at rest, comes back to rest (displacement and velocity zero) at T, and is,
    of all such cubic corrections, the one with the smallest displacement (sum of squares over
    the samples): the drift a record's baseline error causes is removed, the motion is not."""
    n = len(d)
    T = (n - 1) * step
    D, VT = float(d[-1]), float(v[-1]) * T  # x = t / T: dp/dx = T dp/dt
    hermite = Polynomial([0.0, 0.0, 3.0 * D - VT, VT - 2.0 * D])  # the two end conditions
    bump = Polynomial([0.0, 0.0, 1.0, -2.0, 1.0])  # x² (1 - x)²: keeps all four conditions
    x = np.arange(n) / (n - 1)
    w = bump(x)
    cols = np.stack([w, w * x], axis=1)
    e = np.linalg.lstsq(cols, d - hermite(x), rcond=None)[0]
    p = hermite + bump * Polynomial(e)
    return Polynomial(p.coef, domain=[0.0, T], window=[0.0, 1.0])


def read_record(sig: RecordedMotion) -> tuple[float, np.ndarray]:
    """A record's step (s) and its unpadded samples in m/s², times ``scale``."""
    path = Path(sig.path)
    if sig.format == "at2":
        step, values = read_at2(path)
    else:
        step, values = _read_csv_record(sig)
    return step, values * (STANDARD_GRAVITY if sig.unit in (None, "g") else 1.0) * sig.scale


_AT2_NEW = re.compile(r"NPTS\s*=\s*([^\s,]+)\s*,?\s*DT\s*=\s*([^\s,]+)", re.IGNORECASE)
_AT2_OLD = re.compile(r"\s*(\S+)\s+(\S+)\s+NPTS\s*,\s*DT\b", re.IGNORECASE)
_AT2_UNITS = re.compile(r"\bUNITS\s+OF\s+(\S+)", re.IGNORECASE)
_ASCII_DIGITS = re.compile(r"[0-9]+")


def read_at2(path: Path) -> tuple[float, np.ndarray]:
    """A PEER NGA AT2 file's DT (s) and its NPTS values (g): four header lines (the fourth
    "NPTS=  4000, DT= .0050 SEC" or the older "4000    0.0050    NPTS, DT"), then the values,
    several to a line. Strict: a file that is not exactly that is a one-line ConfigError."""
    raw = read_regular(path, MAX_HISTORY_BYTES, "a record")
    lines = raw.decode("utf-8", errors="replace").splitlines()
    if len(lines) < 4:
        raise ConfigError(f"{path}: an AT2 file has 4 header lines, this one {len(lines)} lines")
    for i, line in enumerate(lines[:4], 1):
        unit = _AT2_UNITS.search(line)
        if unit and unit.group(1).rstrip(".,").upper() != "G":
            raise ConfigError(
                f"{path}: line {i}: the header says units of {unit.group(1)!r}; an AT2 record "
                f"must be an acceleration in g"
            )
    m = _AT2_NEW.search(lines[3]) or _AT2_OLD.match(lines[3])
    if m is None:
        raise ConfigError(
            f"{path}: line 4: no NPTS and DT (expected 'NPTS=  4000, DT= .0050 SEC' or "
            f"'4000  0.0050  NPTS, DT'), got {_clip(lines[3])}"
        )
    npts_txt, dt_txt = m.groups()
    # ASCII digits only: str.isdigit() is also true of '²' and other digits int() refuses
    if not _ASCII_DIGITS.fullmatch(npts_txt):
        raise ConfigError(f"{path}: line 4: NPTS {_clip(npts_txt)} is not a whole number")
    digits = npts_txt.lstrip("0") or "0"  # and short: int() refuses over 4300 digits
    npts = int(digits) if len(digits) <= 12 else -1
    if not 2 <= npts <= MAX_RECORD_SAMPLES:
        raise ConfigError(
            f"{path}: line 4: NPTS {_clip(npts_txt)} is not in 2..{MAX_RECORD_SAMPLES}"
        )
    try:
        dt = float(dt_txt)
    except ValueError:
        dt = math.nan
    if not (math.isfinite(dt) and dt > 0.0):
        raise ConfigError(f"{path}: line 4: DT must be a positive number of s, got {_clip(dt_txt)}")
    values = array("d")
    for lineno, line in enumerate(lines[4:], 5):
        for tok in line.split():
            values.append(_number(path, lineno, tok))
            if len(values) > npts:
                raise ConfigError(
                    f"{path}: line {lineno}: more values than NPTS ({npts}) in the header"
                )
    if len(values) < npts:
        raise ConfigError(f"{path}: {len(values)} values, fewer than NPTS ({npts}) in the header")
    return dt, np.frombuffer(values, np.float64).copy()


def _number(path: Path, lineno: int, text: str) -> float:
    """One finite value of a record file, or a one-line ConfigError naming its line."""
    try:
        x = float(text)
    except ValueError:
        raise ConfigError(f"{path}: line {lineno}: {_clip(text)} is not a number") from None
    if not math.isfinite(x):
        raise ConfigError(f"{path}: line {lineno}: non-finite value {_clip(text)}")
    return x


def _read_csv_record(sig: RecordedMotion) -> tuple[float, np.ndarray]:
    """A CSV record's step (s) and values (its unit): (time, value) columns, uniformly spaced,
    the first row at the record's t = 0; or one value a row, ``dt`` apart."""
    path = Path(sig.path)
    header, rows = _csv_rows(path, "record")
    if sig.dt is not None:
        cols = [_column(path, header, 0 if sig.value_column is None else sig.value_column)]
    else:
        cols = [
            _column(path, header, 0 if sig.time_column is None else sig.time_column),
            _column(path, header, 1 if sig.value_column is None else sig.value_column),
        ]
    data = np.empty((len(rows), len(cols)))
    for i, (lineno, row) in enumerate(rows):
        for c, col in enumerate(cols):
            try:
                text = row[col]
            except IndexError:
                raise ConfigError(
                    f"{path}: line {lineno}: no column {col} (the row has {len(row)})"
                ) from None
            data[i, c] = _number(path, lineno, text)
    n = len(data)
    if not 2 <= n <= MAX_RECORD_SAMPLES:
        raise ConfigError(f"{path}: a record needs 2..{MAX_RECORD_SAMPLES} samples, got {n}")
    if sig.dt is not None:
        return sig.dt, data[:, 0]
    t = data[:, 0]
    steps = np.diff(t)
    back = np.flatnonzero(steps <= 0.0)
    if back.size:
        i = back[0] + 1
        raise ConfigError(f"{path}: line {rows[i][0]}: time {t[i]:g} s does not increase")
    typical = float(np.median(steps))
    off = np.flatnonzero(np.abs(steps - typical) > _UNIFORM * typical)
    if off.size:
        i = off[0] + 1
        raise ConfigError(
            f"{path}: line {rows[i][0]}: time {t[i]:g} s is {steps[i - 1]:g} s after the row "
            f"before, the record's step is {typical:g} s (a record is uniformly sampled; "
            f"kind: csv takes any time history)"
        )
    step = (t[-1] - t[0]) / (n - 1)
    return step, data[:, 1]


def _clip(text: str, width: int = 40) -> str:
    """A piece of the file for a message: quoted, printable, on one line."""
    r = repr(text)
    return r if len(r) <= width else r[: width - 3] + "..."


BLOCK = 1024  # samples per block: a refill costs tens of microseconds, once a second at 1 kHz


class ExcitationTable:
    """r1, r1', r2 and the ground acceleration ẍg (``xg``) on the grid t_k = k dt, k = 0..n
    (one sample past the end for demands),
    held one block at a time: memory and build time do not grow with the test's duration (a
    day at 20 kHz would be 41 GB as whole-test tables).

    ``r1[i]`` etc. hold sample ``k0 + i`` for ``i`` in ``0..last``. The cycle indexes them with
    ``i = k - k0`` and calls :meth:`fill` after its write when the next cycle would run past
    ``last``, so the refill never delays a command. Each block is sampled with one sample of
    margin on either side (cut off), so a numerical derivative (CSV) is the same as over the
    whole grid.
    """

    def __init__(
        self,
        r1: Signal,
        r2: Signal,
        dt: float,
        n_cycles: int,
        block: int = BLOCK,
        xg: Signal | None = None,
    ):
        self.n_cycles, self.dt, self.block = n_cycles, dt, block
        self._signals = (r1, r2, xg if xg is not None else NoExcitation())
        self._history = tuple(read_history(s) for s in self._signals)
        self.r1, self.r1_dot, self.r2, self.xg = (
            array("d", bytes(8 * (block + 1))) for _ in range(4)
        )
        self._views = tuple(
            np.frombuffer(a, np.float64) for a in (self.r1, self.r1_dot, self.r2, self.xg)
        )
        self.k0 = self.last = 0
        self.fill(0)

    def fill(self, k: int) -> None:
        """Hold samples k .. k + block (those within 0..n) from now on."""
        n = self.n_cycles
        k = min(max(k, 0), n)
        hi = min(k + self.block, n)
        lo_pad, hi_pad = max(k - 1, 0), min(hi + 1, n)
        t = np.arange(lo_pad, hi_pad + 1) * self.dt
        cut = slice(k - lo_pad, k - lo_pad + hi - k + 1)
        (r1, r2, xg), (h1, h2, hg) = self._signals, self._history
        v1, d1 = sample(r1, t, h1)
        v2, _ = sample(r2, t, h2)
        vg, _ = sample(xg, t, hg)
        m = hi - k + 1
        for view, values in zip(self._views, (v1, d1, v2, vg), strict=True):
            view[:m] = values[cut]
        self.k0, self.last = k, m - 1

    def index(self, k: int) -> int:
        """The position of sample k (clamped to 0..n) in the arrays, refilling if needed
        (ramps and hold cycles, outside the running phase's straight-line path)."""
        k = min(max(k, 0), self.n_cycles)
        if not 0 <= k - self.k0 <= self.last:
            self.fill(k)
        return k - self.k0
