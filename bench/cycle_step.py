"""The cost of one ``Cycle.step`` (read, model, law and stages, interlocks, write, record), this
tree beside another checkout of rtht, alternating child processes in one invocation so the
ratio holds on a noisy machine.

Each child configures a shipped scenario on its own rig (the simulated one) with an in-process
log writer, as ``rtht sim`` does, steps ``--cycles`` cycles after a warm-up and reports the
median ns per cycle over blocks of 1000. Scenarios: ``fig11-mcsmd-case1-zero-gains`` (MCSMD,
two adaptive gains under the gain interlock), ``rths-benchmark-case1`` (``pi_lead``, no
adaptive parameter) and ``frame3-linear-csi-direct-elcentro`` (direct).

    python bench/cycle_step.py --against TREE [--cycles 20000] [--rounds 5]

``TREE``: another checkout, e.g. ``git worktree add /tmp/base d5f0a14`` (or ``git archive``
into a directory): its ``rtht``, ``hal`` and ``sims`` are imported in its child.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
SCENARIOS = (
    "fig11-mcsmd-case1-zero-gains",
    "rths-benchmark-case1",
    "frame3-linear-csi-direct-elcentro",
)

CHILD = """
import json, statistics, sys, tempfile, time
from pathlib import Path
import hal
from rtht.config import backend_settings, load_scenario
from rtht.cycle import Cycle, rig_layout
from rtht.log.writer import LogWriter
from rtht.runner import LogRecorder

path, cycles = Path(sys.argv[1]), int(sys.argv[2])
sc = load_scenario(path)
rig, test = sc.rig, sc.test
dt = 1.0 / rig.loop.rate_hz
be = hal.create(rig.backend, backend_settings(rig), dt)
be.configure()
with tempfile.TemporaryDirectory() as tmp:
    writer = LogWriter(Path(tmp) / "x.mcap", {}, rig_layout(test, rig))
    cycle = Cycle(test, rig, be, LogRecorder(writer, 0, dt), duration=(cycles + 2000) * dt)
    be.activate()
    step, clock, per = cycle.step, time.perf_counter_ns, []
    for k in range(2000):
        step(k, 0.0, clock())
    for b in range(cycles // 1000):
        t0 = clock()
        for k in range(2000 + b * 1000, 3000 + b * 1000):
            step(k, 0.0, t0)
        per.append((clock() - t0) / 1000)
    be.deactivate()
    be.close()
    writer.close()
print(json.dumps({"ns": statistics.median(per), "state": int(cycle.state)}))
"""


def child(tree: Path, scenario: str, cycles: int) -> dict:
    """One child process of ``tree``: the median ns per cycle of the scenario."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    path = tree / "sims" / "scenarios" / f"{scenario}.yaml"
    cmd = [sys.executable, "-c", CHILD, str(path), str(cycles)]
    out = subprocess.run(
        cmd, check=True, capture_output=True, text=True, env=env, cwd=tree, timeout=600
    )
    return json.loads(out.stdout.splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", metavar="TREE", required=True, help="the checkout to compare")
    ap.add_argument("--cycles", type=int, default=20_000)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    base = Path(args.against).resolve()
    print(f"Cycle.step, this tree ({HERE}) against {base}: median ns/cycle, best of "
          f"{args.rounds} alternating rounds of {args.cycles} cycles")  # fmt: skip
    for scenario in SCENARIOS:
        best = {"this": float("inf"), "base": float("inf")}
        for _ in range(args.rounds):
            for key, tree in (("base", base), ("this", HERE)):
                m = child(tree, scenario, args.cycles)
                if m["state"] != 3:  # a run that tripped measures something else
                    raise SystemExit(f"{scenario} on {tree}: the run tripped (state {m['state']})")
                best[key] = min(best[key], m["ns"])
        print(f"  {scenario:<36} this {best['this'] / 1e3:6.2f} us, base "
              f"{best['base'] / 1e3:6.2f} us: ratio this/base {best['this'] / best['base']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
