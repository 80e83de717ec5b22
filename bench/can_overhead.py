"""Per-cycle cost of the CAN backend (encode + send + drain + decode) beside the sim backend's.

Both backends run the same scenario's rig in one invocation. The CAN backend runs on python-can's
virtual bus with the in-process rig emulator; the emulator's own step (the "hardware", cantools
encode/decode and the physics) is timed apart and not charged to the backend. The sim backend's
read + write includes its rig integration: it is the baseline the loop already pays.

    .venv/bin/python bench/can_overhead.py [SCENARIO.yaml] [--cycles N]
"""

from __future__ import annotations

import argparse
import gc
import statistics
import time
from pathlib import Path

import hal
from rtht.cli import with_rig
from rtht.config import backend_settings, load_scenario

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "sims/scenarios/fig12-mcsmd-case1-initial-gains-noise.yaml"
RIG = REPO / "deploy/rig-can-virtual.yaml"


def sine_commands(k: int, cmd: hal.CommandFrame) -> None:
    c = cmd.values
    c[0] = 0.01 * ((k % 1000) / 1000.0 - 0.5)
    if len(c) > 1:
        c[1] = -c[0]


def time_backend(backend: hal.HardwareInterface, n: int, split_emulator: bool) -> list[int]:
    backend.configure()
    backend.activate()
    emulator = getattr(backend, "emulator", None) if split_emulator else None
    write = backend.write
    if emulator is not None:  # the CAN backend's own write; the emulator stepped untimed
        from hal.can.backend import CanBackend

        write = CanBackend.write.__get__(backend)
    cmd, clock, out = backend.new_commands(), time.perf_counter_ns, []
    gc.collect()
    gc.freeze()
    try:
        for k in range(n):
            sine_commands(k, cmd)
            t0 = clock()
            s = backend.read()
            write(cmd)
            out.append(clock() - t0)
            if emulator is not None:
                emulator.step(backend.drive.r1, backend.drive.r1_dot)
            if s.health:
                raise SystemExit(f"health went bad at cycle {k}: {backend.health_text()}")
    finally:
        gc.unfreeze()
        backend.close()
    return out


def summary(name: str, ns: list[int]) -> float:
    q = statistics.quantiles(ns, n=100)
    med = statistics.median(ns) / 1e3
    print(
        f"  {name:<28} median {med:7.2f} us   p90 {q[89] / 1e3:7.2f} us   p99 {q[98] / 1e3:7.2f} us"
    )
    return med


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario", nargs="?", default=str(SCENARIO))
    p.add_argument("--cycles", type=int, default=20000)
    args = p.parse_args()
    scenario = load_scenario(args.scenario)
    dt = 1.0 / scenario.rig.loop.rate_hz
    can_scenario = with_rig(scenario, str(RIG))
    print(f"bench/can_overhead: {args.cycles} cycles of read+write, {Path(args.scenario).name}")
    sim = hal.create("sim", backend_settings(scenario.rig), dt)
    can_ = hal.create("can-emulated", backend_settings(can_scenario.rig), dt)
    sim_ns = time_backend(sim, args.cycles, False)
    can_ns = time_backend(can_, args.cycles, True)
    m_sim = summary("sim backend (baseline)", sim_ns)
    m_can = summary("can backend (virtual bus)", can_ns)
    print(
        f"  ratio can/sim median: {m_can / m_sim:.2f}x; CAN target <= 30 us median: "
        f"{'met' if m_can <= 30.0 else 'NOT met'}"
    )


if __name__ == "__main__":
    main()
