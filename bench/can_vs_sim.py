"""The paper's MCSMD cases on the sim backend and over CAN (virtual bus + rig emulator), compared.

Runs each scenario twice in one invocation, reads both MCAP logs back and prints the metrics side
by side with the largest difference between the two runs' time histories (x_num, x_meas, f_meas,
gains). The CAN path quantizes positions to 0.1 um and forces to 1 mN; nothing else differs:
the CAN rig gets the scenario's limits (Figs. 11 and 16 raise the stroke so that the whole
adaptation burst runs), so both runs face the same interlocks.

    .venv/bin/python bench/can_vs_sim.py [SCENARIO.yaml ...] [--duration S]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from rtht.cli import with_rig
from rtht.config import load_scenario
from rtht.log.reader import open_log
from rtht.replay.loader import load
from rtht.replay.report import run_metrics
from rtht.runner import run_fast

REPO = Path(__file__).resolve().parents[1]
RIG = REPO / "deploy/rig-can-virtual.yaml"
CASES = [
    "fig11-mcsmd-case1-zero-gains",
    "fig12-mcsmd-case1-initial-gains-noise",
    "fig16-mcsmd-case2-zero-gains",
    "fig17-mcsmd-case2-initial-gains-noise",
]


def compare(path: Path, duration: float | None, tmp: Path) -> dict:
    """Run one scenario on both backends; return both metrics and the largest differences."""
    scenario = load_scenario(path)
    logs = {}
    can = with_rig(scenario, str(RIG))
    can = can.model_copy(update={"rig": can.rig.model_copy(update={"limits": scenario.rig.limits})})
    for name, sc in (("sim", scenario), ("can", can)):
        out = tmp / f"{path.stem}-{name}.mcap"
        result = run_fast(sc, out, duration)
        logs[name] = (result, open_log(out))
    (rs, ls), (rc, lc) = logs["sim"], logs["can"]
    n = min(ls.cycles.size, lc.cycles.size)
    diff = {}
    for f in ("x_num", "x_meas", "f_meas", "k", "kr"):
        a, b = ls.cycles[f][:n], lc.cycles[f][:n]
        scale = float(np.max(np.abs(a))) or 1.0
        diff[f] = (float(np.max(np.abs(a - b))), float(np.max(np.abs(a - b))) / scale)
    return {
        "sim": run_metrics(load(tmp / f"{path.stem}-sim.mcap")),
        "can": run_metrics(load(tmp / f"{path.stem}-can.mcap")),
        "diff": diff,
        "faults": (rs.fault, rc.fault),
        "cycles": (rs.cycles, rc.cycles),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenarios", nargs="*")
    p.add_argument("--duration", type=float)
    args = p.parse_args()
    paths = [Path(s) for s in args.scenarios] or [
        REPO / "sims/scenarios" / f"{c}.yaml" for c in CASES
    ]
    with tempfile.TemporaryDirectory() as tmp:
        for path in paths:
            r = compare(path, args.duration, Path(tmp))
            print(
                f"{path.stem}: cycles sim/can {r['cycles'][0]}/{r['cycles'][1]}, "
                f"faults {r['faults'][0]}/{r['faults'][1]}"
            )
            for key in ("fidelity", "tracking"):
                s, c = r["sim"].get(key), r["can"].get(key)
                if s and c:
                    print(
                        f"  {key:<9} NRMS sim {s['nrms_pct']:8.4f} %  can {c['nrms_pct']:8.4f} %"
                        f"   peak sim {s['peak_pct']:8.3f} %  can {c['peak_pct']:8.3f} %"
                    )
            gs, gc = r["sim"]["gains"], r["can"]["gains"]
            print(
                f"  final K sim {gs['k_final']:.5f} can {gc['k_final']:.5f}; "
                f"K_r sim {gs['kr_final']:.5f} can {gc['kr_final']:.5f}"
            )
            print(
                "  max |sim - can|: "
                + ", ".join(
                    f"{f} {a:.3g} ({100 * rel:.3g} % of peak)" for f, (a, rel) in r["diff"].items()
                )
            )


if __name__ == "__main__":
    main()
