"""Where the real-time cycle's time goes: each phase, per cycle, beside the fast path's.

In one invocation, on the paper's Case 1 scenario (sim backend, logging on), it runs:
- the fast path (``rtht sim``'s loop: step after step, no pacing) for the same cycles;
- the real-time loop process (``rtht sim --realtime``) at each rate.
Both time every phase of the cycle with :class:`rtht.rt.profile.PhaseProfiler`:
- wake: from the wake-up clock read to the step;
- the phases inside ``Cycle.step``: read, sample (the model and truth payloads), model,
  controller, interlocks, write (the sim rig's physics), record, commit;
- step: the whole step;
- between: from the step to the next sleep (status, heartbeat, mailbox).
It prints median and p99 per phase side by side, with each real-time/fast ratio. Each timed
phase includes the profiler's own wrapper, one call and two clock reads, the same on both
paths.

    python bench/loop_profile.py [--duration 10] [--rates 1000,4096] [--spins 0,0.0004]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

import hal
from rtht.config import Scenario, backend_settings, load_yaml, validate
from rtht.cycle import Cycle, rig_layout
from rtht.log.writer import LogWriter
from rtht.rt.profile import ENV, PHASES, PhaseProfiler
from rtht.rt.run import run_realtime
from rtht.runner import LogRecorder

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "sims" / "scenarios" / "fig11-mcsmd-case1-zero-gains.yaml"


def scenario(rate: float, duration: float, spin: float = 0.0) -> Scenario:
    data = load_yaml(SCENARIO)
    data["rig"]["loop"] = {
        "rate_hz": rate, "lateness_bound": 1.0, "max_consecutive_misses": 10**6, "spin": spin,
    }  # fmt: skip
    data["rig"]["limits"] = {**data["rig"].get("limits", {}), "stroke": 10.0, "velocity": 100.0,
                             "force": 1e6}  # fmt: skip
    data["test"]["duration"] = duration
    return validate(Scenario, data, "bench")


def fast(sc: Scenario, out: Path) -> dict[str, np.ndarray]:
    """The fast path's loop, profiled the same way."""
    rig, test = sc.rig, sc.test
    dt = 1.0 / rig.loop.rate_hz
    backend = hal.create(rig.backend, backend_settings(rig), dt)
    backend.configure()
    writer = LogWriter(out, {}, rig_layout(test, rig))
    cycle = Cycle(test, rig, backend, LogRecorder(writer, 0, dt))
    prof = PhaseProfiler(cycle, cycle.n_cycles)
    backend.activate()
    step, clock = cycle.step, time.perf_counter_ns
    for k in range(cycle.n_cycles):
        step(k, 0.0, clock())
    backend.close()
    writer.close()
    dump = out.with_suffix(".npz")
    prof.dump(dump)
    return dict(np.load(dump))


def realtime(sc: Scenario, out: Path) -> dict[str, np.ndarray]:
    dump = out.with_suffix(".npz")
    run_realtime(sc, out, env={ENV: str(dump)})
    return dict(np.load(dump))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--rates", default="1000,4096")
    ap.add_argument(
        "--spins", default="0", help="loop.spin values (s) to run the real-time loop with"
    )
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for rate in (float(r) for r in args.rates.split(",")):
            f = fast(scenario(rate, args.duration), Path(tmp) / f"fast-{rate:g}.mcap")
            for spin in (float(v) for v in args.spins.split(",")):
                out = Path(tmp) / f"rt-{rate:g}-{spin:g}.mcap"
                report(rate, spin, f, realtime(scenario(rate, args.duration, spin), out))


def report(rate: float, spin: float, f: dict, r: dict) -> None:
    """One real-time run's phases beside the fast path's."""
    n = min(len(r["step"]), len(f["step"]))
    print(f"\n{rate:g} Hz, spin {spin * 1e6:g} µs, {n} cycles, µs per cycle (median / p99)")
    print(f"  {'phase':<11} {'real-time':>17} {'fast path':>17} {'ratio p50':>10}")
    for p in PHASES:
        paced = p in ("wake", "between")  # the fast path has no pacing around its step
        fa = np.zeros(1) if paced else f[p][:n] / 1e3
        ra = r[p][:n] / 1e3
        rm, fm = np.median(ra), np.median(fa)
        ratio = f"{rm / fm:10.2f}" if fm > 0 else f"{'':>10}"
        print(
            f"  {p:<11} {rm:8.2f} / {np.percentile(ra, 99):6.2f} "
            f"{fm:8.2f} / {np.percentile(fa, 99):6.2f} {ratio}"
        )
    inner = sum(np.median(r[p][:n]) for p in PHASES[1:-2]) / 1e3
    print(f"  sum of the step's phases (real-time, medians): {inner:.2f} µs")


if __name__ == "__main__":
    main()
