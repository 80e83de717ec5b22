"""Cycles per second of ``rtht sim`` (logging on) against a straightforward numpy loop.

Both run the paper's Case 1 MCSMD scenario with the same physics, model, controller and MCAP
logging, in this one invocation, so the ratio holds on a noisy machine. The baseline integrates
the rig substep by substep with numpy matrix products, as one would write it first; rtht folds
the held-input substeps into one map at configure time and runs plain-Python float updates.

    python bench/sim_throughput.py [--seconds 20] [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.signal import cont2discrete

from rtht.config import load_scenario
from rtht.cycle import rig_layout
from rtht.excitation import sample
from rtht.log.schema import CDR_HEADER
from rtht.log.writer import LogWriter
from rtht.model import continuous_state_space
from rtht.runner import run_fast
from sims.linear import zoh

SCENARIO = (
    Path(__file__).resolve().parent.parent / "sims/scenarios/fig11-mcsmd-case1-zero-gains.yaml"
)


def baseline(scenario, out: Path, seconds: float) -> tuple[float, np.ndarray]:
    """The same test as a plain numpy per-step loop; returns (cycles/s, x_num trajectory)."""
    from hal.sim import build_rig

    test, rig_cfg = scenario.test, scenario.rig
    dt = 1.0 / rig_cfg.loop.rate_hz
    n = int(round(seconds / dt))
    rig = build_rig(rig_cfg.sim.model_dump(), dt)  # only for its continuous matrices
    a_rig, b_rig = rig._continuous()
    phi_h, gam_h = zoh(a_rig, b_rig, dt / rig.substeps)
    sp = rig.specimen
    a_m, b_mat, idx = continuous_state_space(test.substructure)
    ad, bd, *_ = cont2discrete((a_m, b_mat, np.eye(2), np.zeros((2, 4))), dt, method="zoh")
    c = test.controller
    t = np.arange(n + 1) * dt  # the baseline holds whole-test tables
    (r1, r1d), (r2, _) = sample(test.excitation.r1, t), sample(test.excitation.r2, t)
    s = np.zeros(8)
    w = np.zeros(4)
    z = np.zeros(2)
    k_gain, kr_gain, int_k, int_kr, r_prev = c.k0, c.kr0, 0.0, 0.0, 0.0
    x_hist = np.zeros(n)
    layout = rig_layout(test, rig_cfg)  # the same three topics as rtht's log
    assert layout.cycle.fields[11:] == (
        "r1", "r2", "x2_meas", "x_r2_meas", "u_r2", "k", "kr", "y_e", "r_prime"
    )
    pack_cycle, pack_model = layout.cycle.struct.pack, layout.model.struct.pack
    pack_sim = layout.sim.struct.pack
    writer = LogWriter(out, {"bench": "baseline"}, layout)
    t0 = time.perf_counter()
    for k in range(n):
        x_meas = s[0]
        dxb = a_rig[0, 0] * s[0] + b_rig[0, 0] * w[0]
        f = sp.k_c * (s[2] - s[0]) + sp.c_c * (s[3] - dxb)
        writer.write_sim(k, pack_sim(CDR_HEADER, k, s[0], s[2], f, s[1], s[4], s[6], f))
        x_num = z[0]
        writer.write_model(k, pack_model(CDR_HEADER, k, x_num))
        z = ad @ z + bd @ np.array([r1[k], r1d[k], 0.0, f])
        y_e = c.c_e * (x_num - x_meas)
        int_k += y_e * x_meas * dt
        int_kr += y_e * r_prev * dt
        k_gain = c.k0 + c.alpha * int_k + c.beta_value * y_e * x_meas
        kr_gain = c.kr0 + c.alpha * int_kr + c.beta_value * y_e * r_prev
        r_next = (z[1] + c.a_m * z[0]) / c.b_m
        u = k_gain * x_meas + kr_gain * r_next
        w = np.array([u, r2[k + 1], r1[k], r1d[k]])
        for _ in range(rig.substeps):
            s = phi_h @ s + gam_h @ w
        writer.write_cycle(
            k,
            pack_cycle(
                CDR_HEADER, k, k * dt, 0.0, 0.0, 3, 0, x_num, 0.0, x_meas, f, u,
                r1[k], r2[k], s[2], s[1], r2[k + 1], k_gain, kr_gain, y_e, r_prev,
            ),
        )  # fmt: skip
        r_prev = r_next
        x_hist[k] = x_num
    rate = n / (time.perf_counter() - t0)
    writer.close()
    return rate, x_hist


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated test time per run")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    scenario = load_scenario(SCENARIO)
    ours, base = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            res = run_fast(scenario, Path(tmp) / f"rtht-{i}.mcap", args.seconds)
            ours.append(res.cycles / res.wall_s)
            rate, x_base = baseline(scenario, Path(tmp) / f"base-{i}.mcap", args.seconds)
            base.append(rate)
        from rtht.log.reader import open_log

        x_ours = open_log(Path(tmp) / "rtht-0.mcap").cycles["x_num"]
        agree = float(np.max(np.abs(x_ours - x_base[: x_ours.size])))
    o, b = statistics.median(ours), statistics.median(base)
    print(
        f"scenario: {SCENARIO.name}, {args.seconds:g} s simulated per run, logging on, "
        f"median of {args.repeat}"
    )
    print(
        f"  rtht sim (run_fast)      {o:12,.0f} cycles/s   (runs: "
        + ", ".join(f"{v:,.0f}" for v in ours)
        + ")"
    )
    print(
        f"  numpy per-step baseline  {b:12,.0f} cycles/s   (runs: "
        + ", ".join(f"{v:,.0f}" for v in base)
        + ")"
    )
    print(f"  ratio rtht / baseline    {o / b:12.2f} x")
    print(f"  100 s test at 1 kHz      {100_000 / o:12.2f} s wall")
    print(f"  x_num agreement          {agree:12.3g} m (max |rtht - baseline|)")


if __name__ == "__main__":
    main()
