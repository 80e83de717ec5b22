"""How the paper rig's damping decides which of the paper's observations a run reproduces.

The paper publishes no damping for its rig (docs/method.md). This script runs two of the
shipped scenarios with every damper of the reference rig (specimen c_a and c_c, the emulated
system's c_b and the numerical substructure's damper b) set to each value of ``--damping``:

- MCSMD Case 1 from zero gains (Fig. 11): the final gains (K, K_r) and the fidelity NRMS over the
  last 20 s; the paper's gains stabilise at the Erzberger pair (-1, 2);
- substructuring MCS Case 2 (Fig. 13): the 3.8 Hz content of mass A's displacement (the
  simulated truth ``x2``) over 20-30 s and over the last 10 s, where the paper's second mode
  grows, and the same for the strongest 2-6 Hz line of the last 10 s (in rtht the growing line
  is at 2.93 Hz, docs/method.md).

The stroke and command-velocity limits are raised to ``--stroke`` (default 1 m) and
``--velocity`` (default 50 m/s) so that an adaptation burst runs to the end instead of tripping
the rig's interlocks: what is compared is the dynamics, not the interlocks.
Amplitudes are :func:`rtht.replay.metrics.tone_amplitude` (a Hann-weighted least-squares sine
fit over each window, the 0.5 Hz drive fitted beside it); "3.8 Hz" is the emulated system's
second natural frequency from the config. At c >= 0.3 the strongest line is at 2.50 Hz, five
times the drive's frequency (the adaptive gains make the loop slightly nonlinear), and it
decays.

    .venv/bin/python bench/damping_sweep.py [--damping 1.0 0.5 0.3 0.2 0.15 0.1]
        [--stroke 1.0] [--velocity 50.0]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from rtht.config import Scenario, load_scenario
from rtht.log.reader import open_log
from rtht.replay.metrics import nrms_pct, tone_amplitude
from rtht.runner import run_fast

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "sims" / "scenarios"
FIG11 = SCENARIOS / "fig11-mcsmd-case1-zero-gains.yaml"
FIG13 = SCENARIOS / "fig13-mcs-case2.yaml"


def with_damping(scenario: Scenario, c: float, stroke: float, velocity: float) -> Scenario:
    """The scenario with every damper of the paper rig at ``c`` and the limits raised."""
    test, rig = scenario.test, scenario.rig
    sub = test.substructure.model_copy(update={"dampers": [c] * len(test.substructure.dampers)})
    sim = rig.sim.model_copy(
        update={
            "specimen": rig.sim.specimen.model_copy(update={"c_a": c, "c_c": c}),
            "emulated": rig.sim.emulated.model_copy(update={"c_b": c}),
        }
    )
    limits = rig.limits.model_copy(update={"stroke": stroke, "velocity": velocity})
    return scenario.model_copy(
        update={
            "test": test.model_copy(update={"substructure": sub}),
            "rig": rig.model_copy(update={"sim": sim, "limits": limits}),
        }
    )


def second_mode_hz(scenario: Scenario) -> float:
    """Undamped second natural frequency of the emulated two-mass system."""
    sp, em = scenario.rig.sim.specimen, scenario.rig.sim.emulated
    m = np.diag([em.m_b, sp.m_a])
    k = np.array([[em.k_b + sp.k_c, -sp.k_c], [-sp.k_c, sp.k_c + sp.k_a]])
    w2 = np.sort(np.linalg.eigvals(np.linalg.solve(m, k)).real)
    return float(np.sqrt(w2[-1]) / (2 * np.pi))


def window(t: np.ndarray, x: np.ndarray, t0: float, t1: float) -> np.ndarray:
    return x[(t >= t0) & (t < t1) & np.isfinite(x)]


def mass_a_held_hz(scenario: Scenario) -> float:
    """Natural frequency of mass A alone with both actuator rods held: sqrt((k_a + k_c)/m_A)."""
    sp = scenario.rig.sim.specimen
    return float(np.sqrt((sp.k_a + sp.k_c) / sp.m_a) / (2 * np.pi))


def strongest_line(x: np.ndarray, dt: float, drive: tuple[float, ...]) -> tuple[float, float]:
    """Frequency (2-6 Hz, 0.01 Hz steps) and amplitude of the largest tone fit in ``x``."""
    freqs = np.arange(2.0, 6.0 + 1e-9, 0.01)
    amps = [tone_amplitude(x, dt, f, also=drive) for f in freqs]
    i = int(np.nanargmax(amps))
    return float(freqs[i]), float(amps[i])


def run(scenario: Scenario, out: Path):
    result = run_fast(scenario, out)
    return result, open_log(out)


def sweep(dampings: list[float], stroke: float, velocity: float, tmp: Path) -> list[dict]:
    rows = []
    for c in dampings:
        row: dict = {"c": c}
        sc11 = with_damping(load_scenario(FIG11), c, stroke, velocity)
        res, log = run(sc11, tmp / f"fig11-{c}.mcap")
        cyc, sim = log.cycles, log.sim
        tail = cyc["t"] >= cyc["t"][-1] - 20.0
        row["fig11"] = {
            "completed": res.completed,
            "fault": res.fault,
            "end_s": float(cyc["t"][-1]),
            "k": float(cyc["k"][-1]),
            "kr": float(cyc["kr"][-1]),
            "u_max": float(np.max(np.abs(cyc["u"]))),
            "tail20_nrms": nrms_pct(cyc["x_num"][tail], sim["emu_x1"][tail]),
        }
        sc13 = with_damping(load_scenario(FIG13), c, stroke, velocity)
        f2 = second_mode_hz(sc13)
        res, log = run(sc13, tmp / f"fig13-{c}.mcap")
        t, x2 = log.cycles["t"], log.sim["x2"]
        dt = float(t[1] - t[0])
        end = float(t[-1]) + dt
        drive = (sc13.test.excitation.r1.frequency_hz,)

        early, late = window(t, x2, 20.0, 30.0), window(t, x2, end - 10.0, end)
        line_hz, line_amp = strongest_line(late, dt, drive)
        f_held = mass_a_held_hz(sc13)
        row["fig13"] = {
            "completed": res.completed,
            "fault": res.fault,
            "end_s": float(t[-1]),
            "f2_hz": f2,
            "a_20_30": tone_amplitude(early, dt, f2, also=drive),
            "a_last10": tone_amplitude(late, dt, f2, also=drive),
            "line_hz": line_hz,
            "line_20_30": tone_amplitude(early, dt, line_hz, also=drive),
            "line_last10": line_amp,
            "f_held_hz": f_held,
            "peak_x2": float(np.max(np.abs(x2))),
        }
        rows.append(row)
    return rows


def mm(value: float) -> str:
    return f"{1e3 * value:.3g} mm"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--damping", type=float, nargs="+", default=[1.0, 0.5, 0.3, 0.2, 0.15, 0.1])
    p.add_argument("--stroke", type=float, default=1.0)
    p.add_argument("--velocity", type=float, default=50.0)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rows = sweep(args.damping, args.stroke, args.velocity, Path(tmp))
    print(
        f"stroke limit {args.stroke:g} m, velocity limit {args.velocity:g} m/s;"
        " fig11: final gains from zero; fig13: amplitudes of mass A's displacement (x2),"
        " tone_amplitude over each window"
    )
    print(
        "| c (N s/m) | fig11 final (K, K_r) | fig11 NRMS last 20 s | fig11 max abs u |"
        " fig13 3.8 Hz amp. 20-30 s -> last 10 s | fig13 strongest 2-6 Hz line of the last 10 s:"
        " amp. 20-30 s -> last 10 s | fig13 max abs x2 |"
    )
    print("|---|---|---|---|---|---|---|")
    for row in rows:
        a, b = row["fig11"], row["fig13"]
        note11 = "" if a["completed"] else f" (stopped at {a['end_s']:.1f} s: {a['fault']})"
        note13 = "" if b["completed"] else f" (stopped at {b['end_s']:.1f} s: {b['fault']})"
        print(
            f"| {row['c']:g} | ({a['k']:.3f}, {a['kr']:.3f}){note11} | {a['tail20_nrms']:.3g} % |"
            f" {1e3 * a['u_max']:.1f} mm | {mm(b['a_20_30'])} -> {mm(b['a_last10'])}"
            f" ({b['a_last10'] / b['a_20_30']:.3g}x){note13} |"
            f" {b['line_hz']:.2f} Hz: {mm(b['line_20_30'])} -> {mm(b['line_last10'])}"
            f" ({b['line_last10'] / b['line_20_30']:.3g}x) | {mm(b['peak_x2'])} |"
        )
    b = rows[0]["fig13"]
    print(
        f"f2 (emulated second mode) = {b['f2_hz']:.3f} Hz; mass A with both rods held:"
        f" sqrt((k_a + k_c)/m_A)/2pi = {b['f_held_hz']:.3f} Hz"
    )


if __name__ == "__main__":
    main()
