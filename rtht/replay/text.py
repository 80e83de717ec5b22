"""The replay as text: the summary, the side-by-side comparison, and JSON."""

from __future__ import annotations

import json
from typing import Any


def to_json(obj: Any) -> str:
    return json.dumps(obj, indent=2, allow_nan=False)


def format_damage(damaged: list[dict[str, Any]]) -> str:
    """``t 3.764-7.527 s (chunk CRC mismatch), ...``: the damaged time ranges, one line."""

    def q(v: float | int | None, fmt: str) -> str:
        return "?" if v is None else format(v, fmt)

    def when(d: dict[str, Any]) -> str:
        if d["t_start_s"] is not None or d["t_end_s"] is not None:
            return f"t {q(d['t_start_s'], '.3f')} to {q(d['t_end_s'], '.3f')} s"
        if d["log_start_ns"] is not None or d["log_end_ns"] is not None:
            return f"log time {q(d['log_start_ns'], 'd')} to {q(d['log_end_ns'], 'd')} ns"
        return f"byte {d['offset']}"

    return ", ".join(f"{when(d)} ({d['reason'].split(';')[0]})" for d in damaged)


def _f(v: Any, unit: str = "", scale: float = 1.0, digits: int = 4) -> str:
    return "n/a" if v is None else f"{v * scale:.{digits}g}{unit}"


def _log_state(m: dict[str, Any]) -> str:
    if m["complete"]:
        return "complete"
    if m["damaged"]:
        return f"DAMAGED, {len(m['damaged'])} region(s) skipped: {format_damage(m['damaged'])}"
    return f"TRUNCATED: {m['truncation']}"


def _rows(m: dict[str, Any]) -> list[tuple[str, str]]:
    tm, tr, fi, g = m["timing"], m["tracking"], m["fidelity"], m["gains"]
    rows = [
        ("test", f"{m['test']['name'] or '?'} ({m['test']['controller'] or '?'})"),
        ("log", _log_state(m)),
        ("cycles", str(m["cycles"])),
        ("duration", _f(m["duration_s"], " s")),
        ("states", ", ".join(f"{k} {v}" for k, v in m["states"].items()) or "none"),
        ("faults", "; ".join(f"{f['name']}: {f['text']}" for f in m["faults"]) or "none"),
        (
            "lateness p50/p99/max",
            "/".join(
                _f(tm[k], "", 1e3, 3)
                for k in ("lateness_p50_s", "lateness_p99_s", "lateness_max_s")
            )
            + " ms",
        ),
        (
            "compute p50/p99/max",
            "/".join(
                _f(tm[k], "", 1e3, 3) for k in ("compute_p50_s", "compute_p99_s", "compute_max_s")
            )
            + " ms",
        ),
        (
            "missed deadlines",
            f"{tm['missed_deadlines']} (longest run {tm['max_consecutive_misses']})",
        ),
        ("tracking NRMS", _f(tr["nrms_pct"], " %")),
        ("tracking peak", f"{_f(tr['peak_pct'], ' %')} ({_f(tr['peak_m'], ' mm', 1e3)})"),
        ("delay (xcorr)", _f(tr["delay_s"], " ms", 1e3)),
        ("tracking indicator", _f(tr["ti_m2"], " mm^2", 1e6)),
        (
            "FEI at f_eq",
            f"{_f(tr['fei_frequency_hz'], ' Hz')}: amplitude "
            f"{_f(tr['amplitude_error_pct'], ' %')}, phase "
            f"{_f(tr['phase_error_deg'], ' deg')}, delay "
            f"{_f(tr['fei_delay_s'], ' ms', 1e3)}",
        ),
        ("fidelity NRMS", _f(fi["nrms_pct"], " %")),
        ("fidelity peak", f"{_f(fi['peak_pct'], ' %')} ({_f(fi['peak_m'], ' mm', 1e3)})"),
        *(
            (f"fidelity {dof} NRMS/peak", f"{_f(d['nrms_pct'], ' %')} / {_f(d['peak_pct'], ' %')}")
            for dof, d in fi.get("dofs", {}).items()
        ),
        ("emulated system", fi["note"] or "n/a"),
        (
            "K start -> final",
            f"{_f(g['k_start'])} -> {_f(g['k_final'])} (settled at {_f(g['k_settling_s'], ' s')})",
        ),
        (
            "K_r start -> final",
            f"{_f(g['kr_start'])} -> {_f(g['kr_final'])} "
            f"(settled at {_f(g['kr_settling_s'], ' s')})",
        ),
    ]
    if "model" in m:
        rows.append(("model DOFs, peak |x|", _dofs(m["model"])))
    if m["window_s"]:
        rows.insert(4, ("window", f"{m['window_s'][0]:g} to {m['window_s'][1]:g} s"))
    return rows


_MAX_DOFS = 6  # on the summary line; --json has them all


def _dofs(model: dict[str, Any]) -> str:
    peaks = model["peak_abs_m"]
    shown = [f"{d} {_f(peaks[d], ' mm', 1e3)}" for d in model["dofs"][:_MAX_DOFS]]
    more = len(model["dofs"]) - _MAX_DOFS
    return ", ".join(shown) + (f", +{more} more (--json)" if more > 0 else "") or "none"


def format_summary(m: dict[str, Any]) -> str:
    rows = _rows(m)
    width = max(len(k) for k, _ in rows)
    return "\n".join([f"rtht replay: {m['file']}"] + [f"  {k:<{width}}  {v}" for k, v in rows])


def format_compare(a: dict[str, Any], b: dict[str, Any]) -> str:
    ra, rb = _rows(a), dict(_rows(b))
    width = max(len(k) for k, _ in ra)
    wa = max(12, *(len(v) for _, v in ra if len(v) < 60))
    lines = [
        f"  {'':<{width}}  {'A':<{wa}}  B",
        f"  {'file':<{width}}  {a['file']:<{wa}}  {b['file']}",
    ]
    for k, v in ra:
        lines.append(f"  {k:<{width}}  {v:<{wa}}  {rb.get(k, 'n/a')}")
    return "\n".join(lines)
