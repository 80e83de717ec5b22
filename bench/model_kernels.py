"""Per-step cost of the numerical model's kernels against a plain numpy loop, by model size.

For chains of 1, 3, 10 and 40 DOFs (``--sizes``), in this one invocation so the ratios hold on a
noisy machine: the ``unrolled`` kernel (straight-line float code), the ``numpy`` kernel (one
product into preallocated ``out=`` buffers) and the baseline ``z = phi @ z + gamma @ u`` as one
would write it first. Each is the best of ``--repeat`` runs of ``--steps`` cycles on the same
inputs, timed in process CPU time (on a busy machine the run is preempted, not charged); the
crossover ``rtht.model.UNROLLED_MAX_DOF`` is chosen from this table.

    python bench/model_kernels.py [--sizes 1 3 10 40] [--steps 20000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rtht.config import ChainSubstructure
from rtht.model import (
    INPUTS,
    KERNELS,
    UNROLLED_MAX_DOF,
    NumericalModel,
    continuous_state_space,
    discrete_map,
)

DT = 1e-3


def chain(n: int) -> ChainSubstructure:
    """n masses, stiffer and heavier near the base, interface at the top."""
    rng = np.random.default_rng(n)
    return ChainSubstructure(
        masses=list(rng.uniform(0.5, 2.0, n)),
        springs=list(rng.uniform(100.0, 800.0, n)),
        dampers=list(rng.uniform(0.1, 2.0, n)),
        interface=-1,
    )


def inputs(steps: int) -> list[tuple[float, float, float, float]]:
    rng = np.random.default_rng(0)
    return [tuple(float(v) for v in row) for row in 0.01 * rng.standard_normal((steps, 4))]


def run_kernel(sub: ChainSubstructure, kernel: str, u: list) -> tuple[float, list[float]]:
    model = NumericalModel(sub, DT, kernel=kernel)
    advance = model.advance
    t0 = time.process_time()
    for r1, r1_dot, xg_ddot, force in u:
        advance(r1, r1_dot, xg_ddot, force)
    return time.process_time() - t0, model.state


def run_baseline(sub: ChainSubstructure, u: list) -> tuple[float, list[float]]:
    g = discrete_map(*continuous_state_space(sub), DT)
    n2 = g.shape[0] - 1
    phi, gamma = g[:n2, :n2].copy(), g[:n2, n2:].copy()
    z = np.zeros(n2)
    t0 = time.process_time()
    for row in u:
        z = phi @ z + gamma @ np.array(row)
    return time.process_time() - t0, z.tolist()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 3, 10, 40], help="DOFs")
    ap.add_argument("--steps", type=int, default=20000, help="cycles per run")
    ap.add_argument("--repeat", type=int, default=5, help="runs per kernel (the best counts)")
    args = ap.parse_args()
    u = inputs(args.steps)
    assert len(u[0]) == len(INPUTS)
    names = ["baseline", *KERNELS]
    print(f"per-step cost in µs, best of {args.repeat} x {args.steps} steps; "
          "speed-up = baseline cost / kernel cost")  # fmt: skip
    print(f"{'DOF':>4} {'states':>6}  " + "  ".join(f"{k:>18}" for k in names) + "  chosen")
    for n in args.sizes:
        sub = chain(n)
        best = dict.fromkeys(names, float("inf"))
        finals = {}
        for _ in range(args.repeat):  # interleaved, so a busy moment hits every kernel alike
            for k in names:
                dt_s, finals[k] = run_baseline(sub, u) if k == "baseline" else run_kernel(sub, k, u)
                best[k] = min(best[k], dt_s / args.steps * 1e6)
        ref = np.array(finals["baseline"])
        scale = max(float(np.max(np.abs(ref))), 1e-300)
        for k in KERNELS:
            err = float(np.max(np.abs(np.array(finals[k]) - ref))) / scale
            assert err < 1e-9, f"{k} at {n} DOF disagrees with the baseline: {err:.3g}"
        cells = [f"{best['baseline']:8.2f}          "]
        cells += [f"{best[k]:8.2f} ({best['baseline'] / best[k]:5.2f}x)" for k in KERNELS]
        chosen = "unrolled" if n <= UNROLLED_MAX_DOF else "numpy"
        print(f"{n:>4} {2 * n:>6}  " + "  ".join(cells) + f"  {chosen}")


if __name__ == "__main__":
    main()
