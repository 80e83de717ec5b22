"""What the Foxglove live stream costs the hard loop: its per-cycle compute, with and without.

In one invocation, on the paper's Case 1 scenario (sim backend, logging on, the real-time
loop process at 1 kHz), it runs the same test with:
- live off (no ``live`` section: the logger as before);
- live on at the default 100 Hz, with a Foxglove WebSocket client connected and subscribed
  to every channel;
- live on at full rate (``rate_hz: null``), with the client.
The runs are interleaved (off, 100 Hz, full, off, ...) ``--repeat`` times, so a drift of the
host shows in every configuration alike. It prints, per configuration, compute and lateness
p50/p99 (from the log's ``compute`` and ``lateness`` fields, all runs pooled), missed
deadlines and the messages the client received, each live/off ratio, and each run's compute
p50 (the spread between runs of one configuration is the host's noise, which a ratio must
exceed before it means anything).

    python bench/live_overhead.py [--duration 10] [--repeat 2]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from rtht.config import Scenario, load_yaml, validate
from rtht.log import open_log
from rtht.rt.host import LoopHost
from rtht.runner import config_metadata
from rtht.safety import Flag

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "sims" / "scenarios" / "fig11-mcsmd-case1-zero-gains.yaml"
CONFIGS = {"off": None, "live 100 Hz": {"port": 0}, "live full": {"port": 0, "rate_hz": None}}
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


def scenario(duration: float, live: dict | None) -> Scenario:
    data = load_yaml(SCENARIO)
    data["test"]["duration"] = duration
    data["rig"]["loop"] = {
        "rate_hz": 1000.0,
        "lateness_bound": 10.0,
        "max_consecutive_misses": 10**9,
    }
    if live is not None:
        data["rig"]["live"] = live
    return validate(Scenario, data, "bench")


def live_url(path: Path, limit: float = 60.0) -> str:
    end = time.monotonic() + limit
    while time.monotonic() < end:
        if path.exists():
            try:
                events = open_log(path).events
            except Exception:  # a file mid-write: try again
                events = []
            for e in events:
                if e["name"] == "live.started":
                    return e["details"]["url"]
                if e["name"] == "warning.live":
                    raise SystemExit(f"live stream did not start: {e['text']}")
        time.sleep(0.05)
    raise SystemExit("no live.started event in the log")


class Viewer(threading.Thread):
    """A Foxglove client subscribed to every channel, reading until the server closes."""

    def __init__(self, url: str, cpus: set[int] | None) -> None:
        super().__init__(daemon=True)
        self.url, self.cpus = url, cpus
        self.count, self.subscribed = 0, threading.Event()

    def run(self) -> None:
        if self.cpus:  # this thread only (Linux): off the loop's CPU, as the logger is
            os.sched_setaffinity(0, self.cpus)
        with connect(self.url, subprotocols=SUBPROTOCOLS, max_size=None) as ws:
            channels: dict[int, dict] = {}
            while len(channels) < 4:  # cycle, model, sim, events
                msg = json.loads(ws.recv(timeout=30))
                if msg["op"] == "advertise":
                    channels.update({c["id"]: c for c in msg["channels"]})
            subs = [{"id": i + 1, "channelId": cid} for i, cid in enumerate(channels)]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            self.subscribed.set()
            try:
                while True:
                    frame = ws.recv(timeout=120)
                    if isinstance(frame, bytes) and frame[0] == 0x01:  # message data
                        self.count += 1
            except (ConnectionClosed, TimeoutError):
                pass


def run(duration: float, live: dict | None, out: Path, pin_client: bool) -> dict:
    sc = scenario(duration, live)
    viewer = None
    with LoopHost(sc.rig) as host:
        host.start()
        handle = host.start_test(sc.test, out, config_metadata(sc.test, sc.rig, "bench"))
        if live is not None:
            viewer = Viewer(live_url(out), host.other_cpus if pin_client else None)
            viewer.start()
            viewer.subscribed.wait(60)
        st = host.wait_test(handle)
    if viewer is not None:
        viewer.join(60)
    log = open_log(out)
    c = log.cycles
    skip = int(1.0 * 1000)  # the first second: the client connects and subscribes meanwhile
    return {
        "compute": c["compute"][skip:],
        "lateness": c["lateness"][skip:],
        "misses": int(np.count_nonzero(c["flags"] & int(Flag.LATE))),
        "cycles": int(c.size),
        "planned": st.planned,
        "overflows": st.overflows,
        "received": viewer.count if viewer is not None else 0,
    }


def us(v: float) -> str:
    return f"{v * 1e6:7.1f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per run")
    ap.add_argument("--repeat", type=int, default=2, help="interleaved runs per configuration")
    ap.add_argument(
        "--client-anywhere",
        action="store_true",
        help="let the client thread run on any CPU, the loop's too (default: the logger's CPUs)",
    )
    args = ap.parse_args()
    runs: dict[str, list[dict]] = {name: [] for name in CONFIGS}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeat):
            for name, live in CONFIGS.items():
                out = Path(tmp) / f"{name.replace(' ', '-')}-{r}.mcap"
                runs[name].append(run(args.duration, live, out, not args.client_anywhere))
    print(
        f"rtht loop at 1000 Hz, {args.duration:g} s x {args.repeat} runs per configuration "
        "(fig11 Case 1, sim backend, logging on; first second of each run left out)"
    )
    where = "any CPU" if args.client_anywhere else "the logger's CPUs (off the loop's)"
    print(f"client: a Foxglove WebSocket client in this process, on {where}")
    print(
        f"{'':12} {'compute p50':>11} {'p99':>7} {'ratio':>11} {'lateness p50':>12} {'p99':>7} "
        f"{'misses':>6} {'cycles':>13} {'overflows':>9} {'received':>8}"
    )
    base = None
    for name, rs in runs.items():
        comp = np.concatenate([r["compute"] for r in rs])
        late = np.concatenate([r["lateness"] for r in rs])
        p50, p99 = np.percentile(comp, 50), np.percentile(comp, 99)
        l50, l99 = np.percentile(late, 50), np.percentile(late, 99)
        base = base or (p50, p99)
        ratio = f"{p50 / base[0]:.2f}/{p99 / base[1]:.2f}"
        cycles = f"{sum(r['cycles'] for r in rs)}/{sum(r['planned'] for r in rs)}"
        print(
            f"{name:12} {us(p50):>11} {us(p99):>7} {ratio:>11} {us(l50):>12} {us(l99):>7} "
            f"{sum(r['misses'] for r in rs):>6} {cycles:>13} "
            f"{sum(r['overflows'] for r in rs):>9} {sum(r['received'] for r in rs):>8}"
        )
    print("(us; ratio: compute p50/p99 against live off; received: messages the client got)")
    print("compute p50 of each run, in the order run (the spread is the host's noise):")
    for name, rs in runs.items():
        print(f"  {name:12} " + " ".join(us(float(np.median(r["compute"]))) for r in rs))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
