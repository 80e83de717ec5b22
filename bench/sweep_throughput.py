"""Runs per second of ``rtht sweep`` on one worker and on every core, in one invocation.

A Monte Carlo of ``--runs`` short runs (the specimen's k_e ~ N(1.19e6, 5e4), re-partitioned as
the perturbed benchmark sweep does) of the RTHS benchmark's CSI rig under its sample controller
(``sims/scenarios/rths-benchmark-case1.yaml``: the 3-DOF frame under El Centro x0.4 at 4096 Hz,
the servo-hydraulic actuator with control-structure interaction, the benchmark's sensors), each
``--seconds`` of simulated time, through :func:`rtht.sweep.run.run_sweep` exactly as ``rtht
sweep`` runs it: log written, replayed and analysed, the row appended and fsynced to the CSV as
the run finishes, the Parquet at the end (in a temporary folder). First with one worker (in this
process), then on a local process pool of ``--workers`` (default: every CPU), with the same
inputs; each rate is runs over the sweep's whole wall time, the pool's start-up included. The
rows of the two are checked equal (the same runs, whoever ran them).

    python bench/sweep_throughput.py [--runs 8] [--seconds 10] [--workers N]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from rtht.sweep.run import run_sweep  # noqa: E402
from rtht.sweep.spec import sweep_from_dict  # noqa: E402

SCENARIO = REPO / "sims" / "scenarios" / "rths-benchmark-case1.yaml"


def sweep(runs: int, seconds: float):
    return sweep_from_dict(
        {
            "name": "throughput",
            "scenario": str(SCENARIO),
            "seed": 1,
            "runs": runs,
            "parameters": {"k_e": {"normal": [1.19e6, 5.0e4]}},
            "set": {
                "test.duration": seconds,
                "rig.sim.specimen.k": "k_e",
                "test.substructure.k.0.0": "base + 1.19e6 - k_e",
            },
        },
        REPO / "bench" / "throughput.yaml",
    )


def one(sw, out: Path, workers: int, cycles: int) -> tuple[float, list[dict]]:
    """One sweep with ``workers``: its rate (runs/s over its whole wall time) and its rows."""
    res = run_sweep(sw, out, workers=workers)
    bad = [r for r in res.rows if not r["stable"]]
    rate = len(res.rows) / res.wall_s
    per_run = sum(r["wall_s"] for r in res.rows) / len(res.rows)
    print(
        f"  {workers:>2} worker{'s' if workers > 1 else ' '}: {len(res.rows)} runs in "
        f"{res.wall_s:6.2f} s = {rate:5.2f} runs/s "
        f"({per_run:.2f} s a run in its worker, {cycles * rate:,.0f} cycles/s)"
        + (f"; {len(bad)} not stable" if bad else "")
    )
    return rate, [{k: v for k, v in r.items() if k != "wall_s"} for r in res.rows]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds a run")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    sw = sweep(args.runs, args.seconds)
    cycles = round(args.seconds * 4096)
    print(
        f"sweep throughput: {args.runs} runs x {args.seconds:g} s simulated ({cycles} cycles) "
        f"of {SCENARIO.name}, {os.cpu_count()} CPUs"
    )
    rates, rows = {}, {}
    with tempfile.TemporaryDirectory(prefix="sweep-bench-") as out:
        for workers in dict.fromkeys([1, args.workers]):
            rates[workers], rows[workers] = one(sw, Path(out) / f"w{workers}", workers, cycles)
    if len(rates) == 2:
        ratio = rates[args.workers] / rates[1]
        same = rows[1] == rows[args.workers]
        print(
            f"  ratio {ratio:.2f} on {args.workers} workers (ideal {args.workers}); "
            f"rows {'identical' if same else 'DIFFER'} between the two"
        )
        return 0 if same else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
