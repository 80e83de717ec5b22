"""Per-call cost of the compensator building blocks (rtht.control.blocks) in the loop:
DiscreteTF.step against scipy.signal.lfilter called per sample with zi (the naive way),
PolynomialExtrapolator.step, ATSIdentifier.update + command (mean, median, and the slowest
position in the window, where a once-per-window O(window) recompute would show; ours has
none), with the cost of such a recompute beside it. Means are the best of 5 runs.

    .venv/bin/python bench/compensator_blocks.py [--calls 20000]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from scipy.signal import lfilter

from rtht.control.blocks import ATSIdentifier, DiscreteTF, PolynomialExtrapolator, zoh

DT = 1e-3
REPEATS = 5


def best_us(fn, calls: int) -> float:
    """Best of REPEATS of the mean time of one call, in microseconds."""
    best = math.inf
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        fn(calls)
        best = min(best, (time.perf_counter() - t0) / calls)
    return best * 1e6


def filter_of_order(order: int) -> tuple[np.ndarray, np.ndarray]:
    """A realistic filter: a chain of ZOH second-order 15 Hz lags (and one first order)."""
    w = 2 * math.pi * 15
    num, den = np.array([1.0]), np.array([1.0])
    for _ in range(order // 2):
        num, den = np.polymul(num, [w * w]), np.polymul(den, [1.0, 1.4 * w, w * w])
    if order % 2:
        num, den = np.polymul(num, [1.0]), np.polymul(den, [0.01, 1.0])
    return zoh(num, den, DT)


def bench_tf(order: int, calls: int) -> tuple[float, float]:
    b, a = filter_of_order(order)
    step = DiscreteTF(b, a).step
    xs = np.sin(np.arange(calls) * 0.01).tolist()

    def ours(n: int) -> None:
        for x in xs[:n]:
            step(x)

    zi = np.zeros(len(a) - 1)
    buf = np.empty(1)

    def naive(n: int) -> None:
        z = zi
        for x in xs[:n]:
            buf[0] = x
            y, z = lfilter(b, a, buf, zi=z)
            float(y[0])

    return best_us(ours, calls), best_us(naive, max(calls // 10, 1000))


def bench_extrapolator(order: int, calls: int) -> float:
    step = PolynomialExtrapolator(order, 2.7 * DT, DT).step
    xs = np.sin(np.arange(calls) * 0.01).tolist()

    def run(n: int) -> None:
        for x in xs[:n]:
            step(x)

    return best_us(run, calls)


def bench_ats(window: int, calls: int) -> tuple[float, float, float, float]:
    """(mean update+command, median call, slowest position in the window, one O(window)
    recompute) in us."""
    k = np.arange(calls + window)
    u = sum(0.01 * np.sin(2 * np.pi * f * k * DT) for f in (1.0, 3.0, 7.0, 13.0))
    phi, x, xk = math.exp(-DT / 0.02), [], 0.0
    for uk in u.tolist():  # Python floats: numpy scalars would make every call ~3x slower
        x.append(xk)
        xk = phi * xk + (1 - phi) * uk
    ident = ATSIdentifier(DT, window, 2)
    pairs = list(zip(u.tolist(), x, strict=True))
    up = 0.0
    for uk, xk in pairs[:window]:  # window full: every call below solves
        ident.update(up, xk)
        up = uk
    update, command = ident.update, ident.command
    rest = pairs[window:]

    def run(n: int) -> None:
        for uk, xk in rest[:n]:
            update(uk, xk)
            command(xk, 0.1, 1.0)

    mean = best_us(run, calls)
    clock = time.perf_counter_ns
    ts = np.empty(len(rest))
    for j, (uk, xk) in enumerate(rest):
        t0 = clock()
        update(uk, xk)
        command(xk, 0.1, 1.0)
        ts[j] = clock() - t0
    # the median, per position in the window, over the windows: a once-per-window cost
    # (a recompute, the fresh-sums swap) shows as one slow position; OS noise does not
    per_slot = np.median(ts[: len(ts) // window * window].reshape(-1, window), axis=0) / 1e3
    median = float(np.median(ts)) / 1e3
    recompute = best_us(lambda n: [ident._recompute() for _ in range(n)], 50)
    return mean, median, float(per_slot.max()), recompute


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000)
    args = ap.parse_args()
    n = args.calls
    print(f"us per call, best of {REPEATS}, {n} calls (the naive lfilter: {max(n // 10, 1000)})")
    print("\nDiscreteTF.step vs lfilter(b, a, [x], zi=zi) per sample")
    print(f"  {'order':>5} {'DiscreteTF':>11} {'lfilter':>9} {'ratio':>7}  kernel")
    for order in (1, 2, 4, 6):
        ours, naive = bench_tf(order, n)
        kind = "straight-line" if order <= 4 else "loop"
        print(f"  {order:>5} {ours:>11.3f} {naive:>9.3f} {naive / ours:>6.1f}x  {kind}")
    print("\nPolynomialExtrapolator.step (delay 2.7 samples)")
    base = None
    for order in (1, 2, 3):
        us = bench_extrapolator(order, n)
        base = base or us
        print(f"  order {order}: {us:.3f} us  ({us / base:.2f}x order 1)")
    print("\nATSIdentifier.update + command (order 2, solving every call)")
    print(f"  {'window':>6} {'mean':>7} {'median':>7} {'slowest slot':>13} {'recompute':>10}")
    for window in (200, 1000):
        mean, median, slot, rec = bench_ats(window, n)
        print(
            f"  {window:>6} {mean:>7.3f} {median:>7.3f} {slot:>13.3f} {rec:>10.1f}"
            f"  ({rec / mean:.0f}x a call)"
        )
    print("\n  slowest slot: per position in the window, the median call over the windows, the")
    print("  worst position (the fresh-sums swap at the wrap is one of them); recompute: the")
    print("  sums from the buffer, O(window), what a once-per-window resync would add to one")
    print("  cycle instead (this identifier never does it).")


if __name__ == "__main__":
    main()
