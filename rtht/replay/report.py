"""The tables printed after ``rtht sim``: a view of the replay's summary, never a second one.

:func:`rtht.replay.analysis.analyse` is the one function that summarizes a log; ``rtht sim``
shows a few of its numbers, over the whole run and over its settled tail (``analyse`` of the
last ``TAIL_S`` seconds, as ``rtht replay --window`` would give them), so the two commands
cannot disagree.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from rtht.replay.analysis import analyse
from rtht.replay.loader import Replay

TAIL_S = 30.0  # the settled part of a run: adaptive tests are judged after they adapt
ERROR_KEYS = ("nrms_pct", "peak_pct", "peak_m")


def _nan(v: float | None) -> float:
    """The summary's JSON null (a metric of a channel the log lacks, or NaN) as NaN."""
    return float("nan") if v is None else v


def _errors(whole: dict[str, Any], tail: dict[str, Any]) -> dict[str, float]:
    out = {k: _nan(whole[k]) for k in ERROR_KEYS}
    out["tail_nrms_pct"] = _nan(tail["nrms_pct"])
    return out


def run_metrics(rp: Replay, summary: dict[str, Any] | None = None) -> dict[str, Any]:
    """Fidelity (x_num vs the logged emulated x1), tracking (x_num vs x_meas), final gains and
    trips, from ``summary`` (``analyse(rp)``, computed when not given); each error over the
    whole run and over its last ``TAIL_S`` seconds (at most half the run)."""
    m = analyse(rp) if summary is None else summary
    n = int(m["cycles"])
    out: dict[str, Any] = {"cycles": n}
    if n == 0:
        return out
    t = rp.window("t")
    dt = float(t[1] - t[0]) if n > 1 else 1.0  # the logged step (a 1-cycle run: 1 s, as ever)
    tail = max(1, min(int(round(TAIL_S / dt)), n // 2))
    settled = analyse(dataclasses.replace(rp, i0=rp.i1 - tail))
    out["tail_s"] = tail * dt
    out["tracking"] = _errors(m["tracking"], settled["tracking"])
    if m["fidelity"]["source"] == "log":  # as logged: rtht sim recomputes nothing
        out["fidelity"] = _errors(m["fidelity"], settled["fidelity"])
    out["gains"] = {k: _nan(m["gains"][k]) for k in ("k_final", "kr_final")}
    out["faults"] = [{"name": e["name"], "text": e["text"]} for e in m["faults"]]
    return out


def _fmt(v: float | None, unit: str = "") -> str:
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


_LATE_KEYS = ("lateness_p50_s", "lateness_p99_s", "lateness_p999_s", "lateness_max_s")


def format_timing(summary: dict[str, Any], log_overflows: int | None = None) -> str:
    """The per-cycle timing of ``summary`` (``analyse``'s ``timing``): lateness and compute
    percentiles, missed deadlines, and the log ring's overflows when known."""
    if not summary.get("cycles"):
        return "  timing  n/a (no cycles)"
    tm = summary["timing"]
    us = lambda v: "n/a" if v is None else f"{v * 1e6:.1f} us"  # noqa: E731
    rows = [
        ("lateness p50/p99/p99.9/max", " / ".join(us(tm[k]) for k in _LATE_KEYS)),
        ("compute p50/p99", f"{us(tm['compute_p50_s'])} / {us(tm['compute_p99_s'])}"),
        ("missed deadlines", str(tm["missed_deadlines"])),
    ]
    if log_overflows is not None:
        rows.append(("log ring overflows", str(log_overflows)))
    width = max(len(r[0]) for r in rows)
    return "\n".join(f"  {name:<{width}}  {value}" for name, value in rows)
