"""Excitation in blocks (rtht.excitation.ExcitationTable) against the whole-test tables it
replaced, side by side: build time and memory for a test of the given duration, and the cost
of one block refill (paid after a cycle's write, once every BLOCK cycles).

    .venv/bin/python bench/excitation_blocks.py [--seconds 3600] [--rate 1000]
"""

from __future__ import annotations

import argparse
import time
import tracemalloc
from array import array

import numpy as np

from rtht.excitation import BLOCK, ExcitationTable, sample
from rtht.excitation.models import Sweep


def whole_table(sig, dt: float, n: int) -> tuple[array, array, array]:
    """The baseline: every sample of the test at configure time, as before."""
    t = np.arange(n + 1) * dt
    (r1, r1d), (r2, _) = sample(sig, t), sample(sig, t)
    return tuple(array("d", v.tolist()) for v in (r1, r1d, r2))


def measure(build) -> tuple[float, int, object]:
    """Wall time of one build (untraced), then its peak traced memory (a second build)."""
    t0 = time.perf_counter()
    out = build()
    wall = time.perf_counter() - t0
    tracemalloc.start()
    build()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return wall, peak, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3600.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    args = ap.parse_args()
    dt, n = 1.0 / args.rate, int(args.seconds * args.rate)
    sig = Sweep(kind="sweep", amplitude=0.01, f0_hz=0.1, f1_hz=5.0, sweep_time=args.seconds)
    w_old, m_old, _ = measure(lambda: whole_table(sig, dt, n))
    w_new, m_new, table = measure(lambda: ExcitationTable(sig, sig, dt, n))
    reps = 2000
    t0 = time.perf_counter()
    for j in range(reps):
        table.fill((j * BLOCK) % max(n, 1))
    fill = (time.perf_counter() - t0) / reps
    print(f"{args.seconds:g} s at {args.rate:g} Hz ({n} cycles), sweep excitation")
    print(f"  build   whole-test tables {w_old * 1e3:10.1f} ms   blocks {w_new * 1e3:8.2f} ms"
          f"   ratio {w_old / w_new:8.0f} x")
    print(f"  memory  whole-test tables {m_old / 2**20:10.1f} MiB  blocks {m_new / 2**20:8.2f} MiB"
          f"  ratio {m_old / m_new:8.0f} x")
    print(f"  one refill of {BLOCK} samples: {fill * 1e6:.1f} us, once every {BLOCK * dt:.3g} s"
          f" ({fill / (BLOCK * dt) * 100:.4f} % of the loop's time)")


if __name__ == "__main__":
    main()
