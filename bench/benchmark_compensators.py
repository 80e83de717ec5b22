"""Every compensator on the RTHS benchmark's four cases, configured by one procedure.

For each case (``sims/scenarios/rths-benchmark-caseN.yaml``) the compensators are configured
by the rules of :mod:`rtht.control.blocks.design` from that case's own plant and frame (never
by hand per case), written as scenario files to ``sims/scenarios/benchmark/`` (the shipped
settings), run on the nominal plant and scored by J1-J9 (``rtht.replay.metrics.benchmark_criteria``,
as ``rtht replay`` computes them). ``--perturbed N`` also runs each file on N perturbed plants
(the notes' four parameters, ``sims/sweeps/rths-benchmark-perturbed.yaml``'s distributions)
through ``rtht sweep``'s machinery and prints the mean, std and max of each J.

    python bench/benchmark_compensators.py [--cases 1,2,3,4] [--perturbed 20] [--no-write]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import yaml

from rtht.config import load_scenario
from rtht.control.blocks.design import HEADER, case_settings
from rtht.log.reader import open_log
from rtht.replay.metrics import benchmark_criteria
from rtht.runner import run_fast

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "sims" / "scenarios"
OUT = SCENARIOS / "benchmark"


def criteria(log_path: Path, dt: float) -> dict[str, float]:
    log = open_log(log_path)
    n = log.cycles.size
    y = np.vstack([log.model[f][:n] for f in ("floor1", "floor2", "floor3")])
    r = np.vstack([log.sim[f][:n] for f in ("emu_x1", "emu_floor2", "emu_floor3")])
    j = benchmark_criteria(log.cycles["x_meas"], y, r, dt)
    j["peak_f"] = float(np.max(np.abs(log.sim["f"][:n])))
    return j


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="1,2,3,4")
    ap.add_argument("--no-write", action="store_true", help="do not rewrite the shipped files")
    args = ap.parse_args()
    OUT.mkdir(exist_ok=True)
    names = [f"J{i}" for i in range(1, 10)]
    with tempfile.TemporaryDirectory() as tmp:
        for case in (int(c) for c in args.cases.split(",")):
            print(f"\ncase {case}, nominal plant: J1 ms, J2-J9 %, peak |F| N")
            print(f"  {'compensator':<38}" + "".join(f"{n:>7}" for n in names) + "  peak F  end")
            for slug, label, data in case_settings(SCENARIOS / f"rths-benchmark-case{case}.yaml"):
                path = OUT / f"case{case}-{slug}.yaml"
                if not args.no_write:
                    text = HEADER.format(case=case, label=label)
                    path.write_text(text + yaml.safe_dump(data, sort_keys=False, width=120,
                                                          default_flow_style=None))  # fmt: skip
                res = run_fast(load_scenario(path), Path(tmp) / f"{case}-{slug}.mcap")
                j = criteria(res.log, 1.0 / 4096)
                end = "ran to the end" if res.completed else (
                    f"tripped at {res.cycles / 4096:.2f} s: {res.fault}"
                )  # fmt: skip
                print(f"  {label:<38}" + "".join(f"{j[n]:7.1f}" for n in names)
                      + f"  {j['peak_f']:6.0f}  {end}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
