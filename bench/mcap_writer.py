"""MCAP writing cost per message: mcap's own ``Writer`` against rtht's ``ChunkedWriter``.

Writes the same N messages (default 300 000) with each writer to a file in a temp dir, 1 MiB
chunks: three channels like rtht's (``/rtht/cycle``, ``/rtht/model``, ``/rtht/sim`` with 100,
150 and 200-byte payloads of float64 signals), one cycle's three messages sharing a log time,
1 kHz. ``--signals noise`` (default) is sines plus sensor noise, which zstd barely shrinks (like
a real log, see ``rtht.log.writer.log_bytes_bound``); ``quantized`` is noise-free sines on a
1e-4 grid, which it does. Each run includes ``start``, the registrations, every
``add_message`` with its chunk closes (compression, CRCs, indexes) and ``finish``; payloads
are built before the clock starts. Runs alternate between the writers and the best of
``--repeat`` (default 3) is kept.

The comparison is the first two rows, both zstd at level 3 (what LogWriter writes). Two more
rows split ChunkedWriter's time: zstd level 1, and no compression (the writer's own cost).
Every file is read back with mcap's reader and must hold every message.

    python bench/mcap_writer.py [--messages N] [--repeat R] [--chunk-size B] [--signals KIND]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from rtht.log.mcap_writer import ChunkedWriter

TOPICS = (("/rtht/cycle", 100), ("/rtht/model", 150), ("/rtht/sim", 200))
T0_NS = 1_700_000_000_000_000_000
DT_NS = 1_000_000  # 1 kHz
BASELINE, OURS = "mcap.writer.Writer", "ChunkedWriter"


class _Level1(ChunkedWriter):
    ZSTD_LEVEL = 1


WRITERS: dict[str, Callable[[Any, int], Any]] = {
    BASELINE: lambda f, chunk: Writer(f, chunk_size=chunk, compression=CompressionType.ZSTD),
    OURS: lambda f, chunk: ChunkedWriter(f, chunk_size=chunk, compression=CompressionType.ZSTD),
    "  ... zstd level 1": lambda f, chunk: _Level1(
        f, chunk_size=chunk, compression=CompressionType.ZSTD
    ),
    "  ... no compression": lambda f, chunk: ChunkedWriter(
        f, chunk_size=chunk, compression=CompressionType.NONE
    ),
}


def payloads(cycles: int, signals: str) -> list[list[bytes]]:
    """Per topic, one payload per cycle: float64 sines, cut to the topic's size."""
    rng = np.random.default_rng(1)
    t = np.arange(cycles)[:, None] * 1e-3
    out = []
    for k, (_, size) in enumerate(TOPICS):
        cols = (size + 7) // 8
        values = np.sin(t * (1.0 + np.arange(cols)) * (k + 1))
        if signals == "noise":
            values += 1e-3 * rng.standard_normal((cycles, cols))
        else:
            values = np.round(values * 1e4) / 1e4
        raw = values.tobytes()
        row = cols * 8
        out.append([raw[i * row : i * row + size] for i in range(cycles)])
    return out


def write(
    make: Callable[[Any, int], Any], path: Path, data: list[list[bytes]], chunk: int
) -> float:
    """Seconds to write every payload of ``data`` to ``path`` with the writer ``make`` builds."""
    cycles = len(data[0])
    with open(path, "wb") as f:
        t0 = time.perf_counter()
        w = make(f, chunk)
        w.start(profile="ros2", library="bench")
        schema = w.register_schema("rtht/msg/Bench", "ros2msg", b"float64[] v")
        c0, c1, c2 = (w.register_channel(topic, "cdr", schema) for topic, _ in TOPICS)
        add = w.add_message
        p0, p1, p2 = data
        for i in range(cycles):
            ts = T0_NS + i * DT_NS
            add(c0, ts, p0[i], ts, i)
            add(c1, ts, p1[i], ts, i)
            add(c2, ts, p2[i], ts, i)
        w.finish()
        return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=300_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--chunk-size", type=int, default=1 << 20)
    parser.add_argument("--signals", choices=("noise", "quantized"), default="noise")
    args = parser.parse_args()
    cycles = max(1, args.messages // len(TOPICS))
    n = cycles * len(TOPICS)
    data = payloads(cycles, args.signals)
    raw = sum(len(p) + 31 for topic in data for p in topic) / 2**20
    best = dict.fromkeys(WRITERS, float("inf"))
    print(f"{n} messages ({raw:.1f} MiB of records, {args.signals}), {args.chunk_size} B chunks,")
    print(f"best of {args.repeat}:")
    with tempfile.TemporaryDirectory() as tmp:
        paths = {name: Path(tmp) / f"{i}.mcap" for i, name in enumerate(WRITERS)}
        for _ in range(args.repeat):
            for name, make in WRITERS.items():
                best[name] = min(best[name], write(make, paths[name], data, args.chunk_size))
        for name, path in paths.items():
            with open(path, "rb") as f:
                got = sum(1 for _ in make_reader(f).iter_messages())
            if got != n:
                raise SystemExit(f"{name}: read back {got} messages, wrote {n}")
            per = best[name] / n * 1e6
            size = path.stat().st_size / 2**20
            print(f"  {name:22s} {per:6.2f} µs/message  ({best[name]:.3f} s, {size:5.1f} MiB)")
    base, ours = best[BASELINE], best[OURS]
    print(f"ratio (zstd level 3 both): {OURS} takes {ours / base:.3f} of the time,")
    print(f"{base / ours:.1f}x faster")


if __name__ == "__main__":
    main()
