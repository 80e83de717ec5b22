"""The metrics table printed after a test, computed from the log as written (read back)."""

from __future__ import annotations

from typing import Any

import numpy as np

from rtht.log.reader import LogData
from rtht.metrics import nrms_pct, peak_abs, peak_pct

TAIL_S = 30.0  # the settled part of a run: adaptive tests are judged after they adapt


def _errors(signal: np.ndarray, reference: np.ndarray, tail: int) -> dict[str, float]:
    return {
        "nrms_pct": nrms_pct(signal, reference),
        "peak_pct": peak_pct(signal, reference),
        "peak_m": peak_abs(signal, reference),
        "tail_nrms_pct": nrms_pct(signal[-tail:], reference[-tail:]),
    }


def _last(records: np.ndarray, name: str) -> float:
    """A field's last value; NaN when the log has no such field (a law that declares none)."""
    return float(records[name][-1]) if name in (records.dtype.names or ()) else float("nan")


def test_metrics(log: LogData) -> dict[str, Any]:
    """Fidelity (x_num vs emulated x1), tracking (x_num vs x_meas), gains and trips; each
    error over the whole run and over its last ``TAIL_S`` seconds (at most half the run)."""
    c = log.cycles
    out: dict[str, Any] = {"cycles": int(c.size)}
    if c.size == 0:
        return out
    x_num, x_meas = c["x_num"], c["x_meas"]
    dt = float(c["t"][1] - c["t"][0]) if c.size > 1 else 1.0
    tail = max(1, min(int(round(TAIL_S / dt)), c.size // 2))
    out["tail_s"] = tail * dt
    out["tracking"] = _errors(x_meas, x_num, tail)
    sim = log.sim
    if sim.size and "emu_x1" in (sim.dtype.names or ()) and np.any(np.isfinite(sim["emu_x1"])):
        n = min(sim.size, c.size)
        out["fidelity"] = _errors(x_num[:n], sim["emu_x1"][:n], min(tail, n))
    out["gains"] = {"k_final": _last(c, "k"), "kr_final": _last(c, "kr")}
    out["faults"] = [
        {"name": e["name"], "text": e["text"]} for e in log.events if e["name"].startswith("fault")
    ]
    return out


def _fmt(v: float, unit: str = "") -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.4g}{unit}"


def format_metrics(m: dict[str, Any]) -> str:
    rows = [("cycles", str(m.get("cycles", 0)))]
    for key, label in (("fidelity", "x_num - emulated x1"), ("tracking", "x_num - x_meas")):
        if key in m:
            d = m[key]
            rows.append((f"{label}: NRMS", _fmt(d["nrms_pct"], " %")))
            rows.append(
                (f"{label}: NRMS, last {m['tail_s']:.4g} s", _fmt(d["tail_nrms_pct"], " %"))
            )
            rows.append(
                (f"{label}: peak", f"{_fmt(d['peak_pct'], ' %')}  ({_fmt(d['peak_m'], ' m')})")
            )
    if "gains" in m:
        rows.append(("final gain K", _fmt(m["gains"]["k_final"])))
        rows.append(("final gain K_r", _fmt(m["gains"]["kr_final"])))
    faults = m.get("faults") or []
    rows.append(("limit tripped", "; ".join(f"{f['name']}: {f['text']}" for f in faults) or "none"))
    width = max(len(r[0]) for r in rows)
    return "\n".join(f"  {name:<{width}}  {value}" for name, value in rows)


def timing_metrics(log: LogData) -> dict[str, Any]:
    """Per-cycle timing from the records: lateness and compute percentiles, missed deadlines,
    and whether ``seq`` is contiguous (a gap means records were dropped)."""
    from rtht.safety import Flag

    c = log.cycles
    if c.size == 0:
        return {"cycles": 0}
    late, comp = c["lateness"], c["compute"]
    seq = c["seq"].astype(np.int64)
    return {
        "cycles": int(c.size),
        "lateness": {
            "p50": float(np.percentile(late, 50)),
            "p99": float(np.percentile(late, 99)),
            "p99.9": float(np.percentile(late, 99.9)),
            "max": float(late.max()),
        },
        "compute": {"p50": float(np.percentile(comp, 50)), "p99": float(np.percentile(comp, 99))},
        "missed_deadlines": int(np.count_nonzero(c["flags"] & int(Flag.LATE))),
        "seq_gaps": int(np.count_nonzero(np.diff(seq) != 1)) + int(seq[0] != 0),
    }


_LATE_KEYS = ("p50", "p99", "p99.9", "max")


def format_timing(m: dict[str, Any], log_overflows: int | None = None) -> str:
    if not m.get("cycles"):
        return "  timing  n/a (no cycles)"
    us = lambda v: f"{v * 1e6:.1f} us"  # noqa: E731
    la, co = m["lateness"], m["compute"]
    rows = [
        ("lateness p50/p99/p99.9/max", " / ".join(us(la[k]) for k in _LATE_KEYS)),
        ("compute p50/p99", f"{us(co['p50'])} / {us(co['p99'])}"),
        ("missed deadlines", str(m["missed_deadlines"])),
    ]
    if log_overflows is not None:
        rows.append(("log ring overflows", str(log_overflows)))
    width = max(len(r[0]) for r in rows)
    return "\n".join(f"  {name:<{width}}  {value}" for name, value in rows)
