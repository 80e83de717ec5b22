"""Excitation signals, sampled onto the loop's time grid in blocks ahead of the cycle.

The cycle only indexes precomputed arrays, so no sample can be lost or computed late, and a
recorded ground motion costs the same per cycle as a sine. Blocks keep memory and build time
independent of the test's duration.
"""

from __future__ import annotations

import csv
import io
from array import array
from pathlib import Path

import numpy as np

from rtht.config import (
    MAX_HISTORY_BYTES,
    ConfigError,
    NoExcitation,
    RampedSine,
    Signal,
    Sine,
    Sweep,
    TimeHistory,
    read_regular,
)


def sample(
    sig: Signal, t: np.ndarray, history: tuple[np.ndarray, np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Return the signal and its time derivative at times t (s). ``history``: the (time,
    value) rows of a CSV signal already read (the table reads a file once, not per block)."""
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
        th, xh = history if history is not None else read_time_history(sig)
        x = np.interp(t, th, xh, left=xh[0], right=xh[-1])
        return x, np.gradient(x, t) if len(t) > 1 else np.zeros_like(t)
    raise TypeError(f"unknown excitation {sig!r}")  # pragma: no cover


def read_time_history(sig: TimeHistory) -> tuple[np.ndarray, np.ndarray]:
    """Read and check a (time, value) CSV; a header row is allowed, names select columns."""
    path = Path(sig.path)
    raw = read_regular(path, MAX_HISTORY_BYTES, "a time history")
    try:
        lines = io.StringIO(raw.decode("utf-8"), newline="")
        rows = [r for r in csv.reader(lines) if r and not r[0].lstrip().startswith("#")]
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ConfigError(f"{path}: cannot read time history: {exc}") from None
    if not rows:
        raise ConfigError(f"{path}: time history is empty")
    header = None
    try:
        float(rows[0][0])
    except ValueError:
        header, rows = rows[0], rows[1:]
    cols = []
    for col in (sig.time_column, sig.value_column):
        if isinstance(col, str):
            if header is None or col not in header:
                raise ConfigError(f"{path}: no column named {col!r} (header: {header})")
            cols.append(header.index(col))
        else:
            cols.append(col)
    try:
        data = np.array([[float(r[cols[0]]), float(r[cols[1]])] for r in rows])
    except (ValueError, IndexError) as exc:
        raise ConfigError(f"{path}: bad time history row: {exc}") from None
    if len(data) < 2 or not np.all(np.isfinite(data)) or np.any(np.diff(data[:, 0]) <= 0):
        raise ConfigError(f"{path}: time history needs >= 2 finite rows with increasing time")
    return data[:, 0], data[:, 1] * sig.scale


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
        self._history = tuple(
            read_time_history(s) if isinstance(s, TimeHistory) else None for s in self._signals
        )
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
