"""Every compensator on the paper's cases, beside direct, in one invocation.

For each case (Case 1 with initial gains and noise, fig12; Case 2 with initial gains and
noise, fig17) and each compensator below, ``rtht sim`` runs the case with only the controller
changed, and the log is read back: tracking NRMS (x_num - x_meas) and fidelity NRMS (x_num -
emulated x1) over the last half of the run, the delay by cross-correlation over the same
window, and compute per cycle (the log's ``compute``: wake-up to command written, the sim
rig's physics included, so the difference to direct is the compensator's own cost).

The compensators are configured for the paper's transfer system, the first-order lag 20/(s+20)
(tau = 50 ms), except ``pi_lead``, which carries the RTHS benchmark's published coefficients
(designed for the benchmark's servo-hydraulic plant, not this one).

    python bench/compensators.py [--seconds 60]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from rtht.config import TestConfig, load_scenario
from rtht.log.reader import open_log
from rtht.metrics import delay_xcorr, nrms_pct
from rtht.runner import run_fast

REPO = Path(__file__).resolve().parents[1]
CASES = {
    "Case 1 (fig12)": REPO / "sims/scenarios/fig12-mcsmd-case1-initial-gains-noise.yaml",
    "Case 2 (fig17)": REPO / "sims/scenarios/fig17-mcsmd-case2-initial-gains-noise.yaml",
}
ACTUATOR = {"num": [20.0], "den": [1.0, 20.0]}  # the paper's 20/(s + 20)


def compensators(mcsmd: dict) -> dict[str, dict]:
    return {
        "direct": {"kind": "direct"},
        "mcsmd (the scenario's)": mcsmd,
        "pi_lead (benchmark coeffs)": {"kind": "pi_lead"},
        "feedforward 20/(s+20)": {"kind": "feedforward", "plant": ACTUATOR},
        "feedforward + PI": {"kind": "feedforward", "plant": ACTUATOR, "kp": 0.5, "ki": 5.0},
        "ats order 1, window 200": {"kind": "ats", "order": 1, "window": 200},
        "ats order 1, filter 5 Hz": {"kind": "ats", "order": 1, "window": 1000, "filter_hz": 5.0},
        "ats order 2, window 1000": {"kind": "ats", "order": 2, "window": 1000},
        "ats order 2, filter 10 Hz": {"kind": "ats", "order": 2, "window": 1000, "filter_hz": 10.0},
        "direct + extrapolation 50 ms": {
            "kind": "direct",
            "stages": [{"kind": "extrapolation", "order": 2, "delay": 0.05}],
        },
        "mcsmd + tf lead": {
            **mcsmd,
            "stages": [{"kind": "tf", "num": [0.02, 1.0], "den": [0.01, 1.0]}],
        },
    }


def run(scenario, ctrl: dict, seconds: float, out: Path) -> dict:
    data = scenario.test.model_dump()
    data["controller"], data["duration"] = ctrl, seconds
    sc = scenario.model_copy(update={"test": TestConfig.model_validate(data)})
    result = run_fast(sc, out)
    log = open_log(out)
    c, s = log.cycles, log.sim
    half = slice(c.size // 2, None)
    x_num, x_meas = c["x_num"][half], c["x_meas"][half]
    comp = c["compute"] * 1e6
    return {
        "cycles": int(c.size),
        "fault": result.fault or "",
        "tracking": nrms_pct(x_meas, x_num),
        "fidelity": nrms_pct(x_num, s["emu_x1"][half]),
        "delay_ms": delay_xcorr(x_num, x_meas, 1e-3) * 1e3 if c.size > 100 else float("nan"),
        "p50": float(np.median(comp)),
        "p99": float(np.percentile(comp, 99)),
    }


def law_cost(ctrl: dict, n: int = 100_000, repeat: int = 5) -> float:
    """Best-of-``repeat`` µs per call of the compensator's command (law and stages) alone, in a
    hot loop on realistic arguments: its own cost, without the rig, the log or the pacing."""
    import time

    from rtht.config import validate
    from rtht.control import make_compensator

    test = validate(
        TestConfig,
        {
            "name": "c",
            "duration": 1.0,
            "controller": ctrl,
            "substructure": {
                "kind": "chain",
                "masses": [1.0],
                "springs": [100.0],
                "dampers": [0.15],
            },
        },  # fmt: skip
        "bench",
    )
    rng = np.random.default_rng(1)
    args = [tuple(a) for a in rng.normal(0.0, 0.01, (n, 7)).tolist()]
    best = float("inf")
    for _ in range(repeat):
        command = make_compensator(test.controller, 1e-3).command
        t0 = time.perf_counter()
        for a in args:
            command(*a)
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated time per run")
    args = ap.parse_args()
    sc = load_scenario(CASES["Case 1 (fig12)"])
    table = compensators(sc.test.controller.model_dump())
    base = law_cost(table["direct"])
    print("compute of the compensator alone (command, best of 5 x 100 000 calls, us per call)")
    for name, ctrl in table.items():
        cost = law_cost(ctrl)
        print(f"  {name:<30} {cost:7.3f}   beyond direct {cost - base:+7.3f}")
    with tempfile.TemporaryDirectory() as tmp:
        for case, path in CASES.items():
            sc = load_scenario(path)
            print(f"\n{case}, {args.seconds:g} s per run, metrics over the second half")
            print(
                f"  {'compensator':<30} {'cycles':>7} {'track %':>9} {'fidel %':>9} "
                f"{'delay ms':>9} {'comp p50':>9} {'p99 us':>7}  trip"
            )
            rows = {}
            for name, ctrl in compensators(sc.test.controller.model_dump()).items():
                out = Path(tmp) / f"{len(rows)}-{case[:6]}.mcap"
                r = rows[name] = run(sc, ctrl, args.seconds, out)
                print(
                    f"  {name:<30} {r['cycles']:>7} {r['tracking']:>9.3g} {r['fidelity']:>9.3g} "
                    f"{r['delay_ms']:>9.3g} {r['p50']:>9.2f} {r['p99']:>7.2f}  {r['fault']}"
                )
            base = rows["direct"]["p50"]
            worst = max(r["p50"] - base for r in rows.values())
            print(f"  largest compute median beyond direct: {worst:.2f} us")


if __name__ == "__main__":
    main()
