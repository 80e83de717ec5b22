"""Replay throughput: rtht's chunk decoder against mcap-ros2-support's decoded iteration.

Builds (once, cached in the temp dir) a synthetic one-hour log at 1 kHz in the version-2 layout of
the paper's scenarios (the 19-field ``/rtht/cycle`` of the two-actuator rig under MCSMD, a
one-DOF ``/rtht/model``): 3.6 M messages on each plus a few events, written with
:class:`rtht.log.writer.LogWriter` exactly as the loop writes them (no ``/rtht/sim``: a real-rig
log). The reader builds its decoder from the file's schema records. Then, in the same run:

- rtht: ``open_log`` of the whole file: all cycle fields, a few chosen ones, and everything
  (cycle and model);
- baseline: ``mcap.reader.make_reader(..., decoder_factories=[mcap_ros2 DecoderFactory])``
  ``.iter_decoded_messages()`` over the first ``--baseline-cycles`` cycle messages (default
  200 000), timed and extrapolated as a rate (the full hour would take minutes);

and prints both rates and their ratio. Memory: each channel set is read in a fresh child
process that reports its peak RSS and the tracemalloc peak, to show that memory follows the
chosen channels, not the file.

With ``--against TREE`` (another checkout of rtht, e.g. ``git worktree add /tmp/old af4ecec``)
it also reads the same file with that tree's reader, each read in a fresh child process,
alternating the two trees for ``--rounds`` rounds, and prints each one's best time and their
ratio: a change to the reader measured beside its baseline on a busy machine.

    python bench/replay_throughput.py [--cycles N] [--baseline-cycles M] [--cache DIR]
                                      [--against TREE [--rounds R]]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHILD = r"""
import json, sys, time, tracemalloc
from rtht.log.reader import open_log
def hwm():  # peak RSS of this process image (VmHWM resets at exec, unlike ru_maxrss)
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
path, fields = sys.argv[1], sys.argv[2]
fields = None if fields == "ALL" else [f for f in fields.split(",") if f]
rss0 = hwm()
tracemalloc.start()
t0 = time.perf_counter()
log = open_log(path, cycle_fields=fields, sim_fields=[], model_fields=[])
wall = time.perf_counter() - t0
_, peak = tracemalloc.get_traced_memory()
tracemalloc.stop()
print(json.dumps({"cycles": len(log.cycles), "wall_s": wall, "tracemalloc_peak": peak,
                  "array_bytes": log.cycles.nbytes, "rss_imports": rss0, "rss_peak": hwm()}))
"""


#: The paper's two-actuator rig under MCSMD as version 2 declares it, after the core fields.
PAPER_DECLARED = (
    ("r1", "m, base motion demand at the numerical end"),
    ("r2", "m, excitation demand r2"),
    ("x2_meas", "m, measured: mass A"),
    ("u_r2", "m, excitation actuator command, plays r2"),
    ("k", "adaptive gain K (dimensionless)"),
    ("kr", "adaptive gain K_r (dimensionless)"),
    ("y_e", "C_e times the tracking error"),
    ("r_prime", "m, MCSMD demand r'"),
)


def make_log(path: Path, n: int) -> None:
    """Write ``n`` cycles of a plausible test (sines, noise-free) with the real writer."""
    from rtht.log.schema import (
        CDR_HEADER,
        LEVEL_INFO,
        LEVEL_WARNING,
        LogLayout,
        cycle_layout,
        model_layout,
    )
    from rtht.log.writer import LogWriter

    layout = LogLayout(cycle_layout(PAPER_DECLARED), model_layout(["b"]), None)
    assert len(layout.cycle.fields) == 19
    tmp = path.with_suffix(".part")
    tmp.unlink(missing_ok=True)
    pack, pack_model = layout.cycle.struct.pack, layout.model.struct.pack
    t0 = 1_700_000_000_000_000_000
    sin, cos = math.sin, math.cos
    with LogWriter(tmp, {"test": "{}", "rig": "{}", "format": "rtht-log-2"}, layout) as w:
        w.event(t0, LEVEL_INFO, "state", "running", {"state": "running"})
        write, write_model = w.write_cycle, w.write_model
        for k in range(n):
            t = k * 1e-3
            x = 0.02 * sin(3.14159 * t)
            # core: seq t lateness compute state flags x_num v_num x_meas f_meas u
            # declared: r1 r2 x2_meas u_r2 k kr y_e r_prime
            write(
                t0 + k * 1_000_000,
                pack(
                    CDR_HEADER,
                    k,
                    t,
                    1e-5,
                    2e-5,
                    3,
                    0,
                    x,
                    0.0,
                    x * 0.99,
                    4.7 * x,
                    x,
                    0.0,
                    0.02 * cos(t),
                    float("nan"),
                    0.0,
                    0.1,
                    1.0,
                    0.0,
                    x,
                ),
            )
            write_model(t0 + k * 1_000_000, pack_model(CDR_HEADER, k, x))
            if k % 600_000 == 599_999:
                w.event(t0 + k * 1_000_000, LEVEL_WARNING, "warning.late", "late cycle")
                w.flush()
        w.event(t0 + n * 1_000_000, LEVEL_INFO, "state", "complete", {"state": "hold"})
    tmp.rename(path)


def baseline_rate(path: Path, limit: int) -> tuple[float, int]:
    """Cycles/s of mcap_ros2's decoded iteration over ``limit`` cycle messages (the clock starts
    at the first message, so opening the file and reading its summary are not charged)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    n = 0
    total = 0.0
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        t0 = 0.0
        for _, _, _, decoded in reader.iter_decoded_messages(
            topics=["/rtht/cycle"], log_time_order=False
        ):
            total += decoded.x_num  # touch a field, as replay would
            n += 1
            if n == 1:  # start the clock here: the summary read at open is not counted
                t0 = time.perf_counter()
            if n > limit:
                break
        wall = time.perf_counter() - t0
    return (n - 1) / wall, n - 1


def child(path: Path, fields: str, tree: str | None = None) -> dict:
    """One read in a fresh process; ``tree``: import rtht from that checkout instead."""
    env = None
    if tree is not None:
        env = {**os.environ, "PYTHONPATH": tree}
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(path), fields],
        check=True,
        capture_output=True,
        text=True,
        env=env,
        cwd=tree,
    )
    return json.loads(out.stdout)


def against(path: Path, tree: str, rounds: int) -> None:
    """This tree's reader beside ``tree``'s, alternating, best of ``rounds`` each."""
    here = str(Path(__file__).resolve().parents[1])
    print(f"this reader ({here}) against {tree}, {rounds} alternating rounds, best of each:")
    for fields in ("ALL", "t,x_num,x_meas"):
        best: dict[str, list[float]] = {"this": [math.inf, 0.0], "base": [math.inf, 0.0]}
        for _ in range(rounds):
            for key, where in (("base", tree), ("this", here)):
                m = child(path, fields, where)
                b = best[key]
                b[0] = min(b[0], m["wall_s"])
                b[1] = max(b[1], (m["rss_peak"] - m["rss_imports"]) / 2**20)
        (t_new, rss_new), (t_old, rss_old) = best["this"], best["base"]
        print(
            f"  {fields:<16} this {t_new:6.3f} s, base {t_old:6.3f} s: speed ratio this/base "
            f"{t_old / t_new:5.2f}; RSS growth {rss_new:.0f} / {rss_old:.0f} MiB"
        )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=3_600_000, help="cycles in the synthetic log")
    ap.add_argument("--baseline-cycles", type=int, default=200_000)
    ap.add_argument("--cache", default=os.path.join(tempfile.gettempdir(), "rtht-bench"))
    ap.add_argument("--against", metavar="TREE", help="another rtht checkout to compare with")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()

    from rtht.log.reader import open_log

    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    path = cache / f"replay-v2-{args.cycles}.mcap"  # v2: the layout is in the file name
    if not path.exists():
        print(f"writing {args.cycles:,} cycles to {path} (cached for next time) ...", flush=True)
        t0 = time.perf_counter()
        make_log(path, args.cycles)
        print(f"  written in {time.perf_counter() - t0:.1f} s", flush=True)
    size = path.stat().st_size
    print(f"log: {path}  {size / 2**20:.0f} MiB, {args.cycles:,} cycles")

    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        log = open_log(path, model_fields=[])
        best = min(best, time.perf_counter() - t0)
        assert len(log.cycles) == args.cycles and log.complete, log.error
        assert len(log.layouts["/rtht/cycle"].fields) == 19
        del log
    rate = args.cycles / best
    print(
        f"rtht open_log, all 19 fields:    {rate / 1e6:6.2f} M cycles/s  "
        f"({best:.2f} s for the file, best of 3)"
    )
    t0 = time.perf_counter()
    log = open_log(path, cycle_fields=["t", "x_num", "x_meas"], model_fields=[])
    sub = time.perf_counter() - t0
    print(f"rtht open_log, t,x_num,x_meas:    {args.cycles / sub / 1e6:6.2f} M cycles/s")
    del log
    t0 = time.perf_counter()
    log = open_log(path)
    whole = time.perf_counter() - t0
    assert len(log.model) == args.cycles
    print(f"rtht open_log, cycle + model:     {args.cycles / whole / 1e6:6.2f} M cycles/s")
    del log

    base, nb = baseline_rate(path, args.baseline_cycles)
    print(
        f"baseline mcap_ros2 decoded iter: {base / 1e6:6.3f} M cycles/s  "
        f"(measured on the first {nb:,} cycles, extrapolated as a rate: "
        f"{args.cycles / base:.0f} s for the file)"
    )
    ratio = rate / base
    print(
        f"ratio rtht/baseline: {ratio:.0f}x   target >= 40x and >= 1.5 M cycles/s: "
        f"{'MET' if ratio >= 40 and rate >= 1.5e6 else 'NOT MET'}"
    )

    print("memory, each read in a fresh process:")
    heads = ("arrays", "tracemalloc", "RSS growth", "RSS peak")
    print(f"  {'fields':<24}" + "".join(f"{h:>12}" for h in heads))
    for fields in ("t", "t,x_num,x_meas,f_meas", "ALL"):
        m = child(path, fields)
        sizes = (
            m["array_bytes"],
            m["tracemalloc_peak"],
            m["rss_peak"] - m["rss_imports"],
            m["rss_peak"],
        )
        print(f"  {fields:<24}" + "".join(f"{v / 2**20:8.1f} MiB" for v in sizes))
    if args.against:
        against(path, args.against, args.rounds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
