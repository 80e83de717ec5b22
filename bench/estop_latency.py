"""How soon ``rtht estop`` reaches the daemon's socket after exec, beside its baseline: the same
request line sent by a minimal raw-socket ``python -c`` client (the floor: the interpreter's
start-up and one connect). Also beside the CLI as it was at af4ecec, which imported ``hal`` and
``rtht.config`` (and with them numpy, scipy and pydantic) before it sent anything.

    python bench/estop_latency.py [--n 20] [--no-eager]

The bench serves the socket itself, with the daemon's own transport
(:class:`rtht.daemon.transport.LineServer`), and answers as the daemon does
(``{"ok": true, "message": "e-stop"}``). A sample is CLOCK_MONOTONIC from just before the
fork/exec of the client to the moment its request line reaches the handler; the clients run
interleaved, so a load that comes and goes falls on all of them alike. Prints the median and
p90 per client, the ratios, and whether ``rtht estop`` met issue 21's target (the socket within
0.2 s of exec on an idle machine). Exit 1 if a client failed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from rtht.config import DaemonConfig
from rtht.daemon.transport import Answer, LineServer

TARGET_S = 0.2  # issue 21: rtht estop reaches the socket within 0.2 s of exec (idle machine)
RAW = """
import socket, sys
s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
s.connect(sys.argv[1])
s.sendall(b'{"cmd": "estop"}\\n')
s.recv(65536)
"""
# af4ecec's main() began with these two imports, before parsing or sending anything
EAGER = "import sys, hal, rtht.config; from rtht.cli import main; sys.exit(main())"


def clients(sock: str, eager: bool) -> dict[str, list[str]]:
    exe = sys.executable
    found = {
        "raw socket (python -c)": [exe, "-c", RAW, sock],
        "rtht estop": [str(Path(exe).with_name("rtht")), "estop", "--socket", sock],
    }
    if eager:
        found["rtht estop, af4ecec's imports"] = [exe, "-c", EAGER, "estop", "--socket", sock]
    return found


class Listener:
    """The daemon's transport on a temp socket, in a thread; each request's arrival time."""

    def __init__(self, path: str) -> None:
        self.arrivals: queue.Queue[tuple[float, bytes]] = queue.Queue()
        self.rfd, self.wfd = os.pipe()
        self.server = LineServer(Path(path), DaemonConfig(), self.handle, self.log)
        self.server.open(self.rfd)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def handle(self, line: bytes, answer: Answer) -> dict:
        self.arrivals.put((time.monotonic(), line))
        return {"ok": True, "message": "e-stop"}

    @staticmethod
    def log(text: str) -> None:
        print(f"listener: {text}", file=sys.stderr)

    def run(self) -> None:
        while not self.stop.is_set():
            self.server.poll(0.05)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5.0)
        self.server.close()
        os.close(self.rfd)
        os.close(self.wfd)


def sample(listener: Listener, argv: list[str]) -> float:
    """Seconds from exec to the request's arrival (raises if the client failed)."""
    t0 = time.monotonic()
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    if proc.returncode != 0:
        raise RuntimeError(f"{argv[0]} exited {proc.returncode}: {proc.stderr.strip()}")
    arrived, line = listener.arrivals.get(timeout=10.0)
    if json.loads(line) != {"cmd": "estop"}:
        raise RuntimeError(f"unexpected request {line!r}")
    return arrived - t0


def p90(xs: list[float]) -> float:
    s = sorted(xs)
    return s[max(0, math.ceil(0.9 * len(s)) - 1)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20, help="runs per client (default 20)")
    ap.add_argument("--no-eager", action="store_true", help="skip the af4ecec-imports client")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        sock = str(Path(tmp) / "rtht.sock")
        listener = Listener(sock)
        try:
            runs = clients(sock, not args.no_eager)
            times: dict[str, list[float]] = {name: [] for name in runs}
            for argv in runs.values():  # one warm-up each: the page cache, not counted
                sample(listener, argv)
            for _ in range(args.n):
                for name, argv in runs.items():
                    times[name].append(sample(listener, argv))
        except (RuntimeError, subprocess.TimeoutExpired, queue.Empty) as exc:
            print(f"estop_latency: {exc}", file=sys.stderr)
            return 1
        finally:
            listener.close()
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"exec -> request on the socket, {args.n} runs per client, interleaved; "
          f"load average {load} on {os.cpu_count()} CPUs")  # fmt: skip
    print(f"{'client':34s} {'median':>9s} {'p90':>9s}")
    med = {name: statistics.median(xs) for name, xs in times.items()}
    for name, xs in times.items():
        print(f"{name:34s} {med[name] * 1e3:7.1f} ms {p90(xs) * 1e3:7.1f} ms")
    raw, cli = med["raw socket (python -c)"], med["rtht estop"]
    print(f"ratio rtht estop / raw socket: {cli / raw:.2f} (medians)")
    eager = med.get("rtht estop, af4ecec's imports")
    if eager is not None:
        print(f"ratio af4ecec's imports / rtht estop: {eager / cli:.2f} (medians)")
    verdict = ", ".join(
        f"{what} {'met' if x <= TARGET_S else 'NOT met'}"
        for what, x in (("median", cli), ("p90", p90(times["rtht estop"])))
    )
    print(f"target, rtht estop on the socket within {TARGET_S:g} s of exec: {verdict} "
          f"(the target is for an idle machine: see the load average above)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
