"""Post-test analysis of one rtht log: metrics, paper-style plots, exports, comparison.

Everything is computed from the log alone (its metadata record holds the resolved config), so a
log from last year replays the same way. See docs/replay.md for the JSON keys and formulas.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from rtht.config import RigConfig, SimRigConfig, TestConfig, migrate_test_v1
from rtht.log.reader import LogData, SchemaError, open_log
from rtht.log.schema import CYCLE_FIELDS, SIM_FIELDS
from rtht.metrics import (
    delay_xcorr,
    frequency_evaluation_index,
    longest_run,
    nrms_pct,
    peak_abs,
    peak_pct,
    settling_time,
    tracking_indicator,
)
from rtht.safety import Flag, State

FORMAT = "rtht-replay-1"
#: Channels that the emulated-system recomputation provides when the log has no /rtht/sim.
EMULATED = ("x_r2", "emu_x1", "emu_x2", "emu_f")
SIM_CHANNELS = tuple(f for f in SIM_FIELDS if f != "seq")
CHANNELS = (*CYCLE_FIELDS, *SIM_CHANNELS)
DEFAULT_EXPORT = ("t", "r1", "r2", "x_num", "x_meas", "f_meas", "u", "u_r2", "k", "kr")


class ReplayError(ValueError):
    """Bad replay input (window, channel, file); printed as one line."""


@dataclass
class Replay:
    """One log, read, with its config and (when available) the emulated system's response."""

    path: Path
    log: LogData
    test: TestConfig | None
    rig: RigConfig | None
    dt: float
    #: Channel name -> full-length array: the cycle fields, then /rtht/sim or recomputed.
    channels: dict[str, np.ndarray]
    #: Where the emulated response came from: "log" (/rtht/sim), "recomputed", or None.
    emulated_source: str | None
    emulated_note: str
    #: Index range [i0, i1) of the analysis window.
    i0: int = 0
    i1: int = 0

    def window(self, name: str) -> np.ndarray:
        return self.channels[name][self.i0 : self.i1]

    def has(self, name: str) -> bool:
        return name in self.channels and bool(np.any(np.isfinite(self.channels[name])))


def parse_window(text: str | None) -> tuple[float, float] | None:
    """``T0:T1`` in seconds of model time; either side may be empty (start / end of the log)."""
    if text is None:
        return None
    a, sep, b = text.partition(":")
    try:
        if not sep:
            raise ValueError
        t0 = float(a) if a.strip() else -math.inf
        t1 = float(b) if b.strip() else math.inf
    except ValueError:
        raise ReplayError(f"--window must be T0:T1 in seconds (e.g. 30:60), got {text!r}") from None
    if not t0 < t1:
        raise ReplayError(f"--window {text!r}: T0 must be less than T1")
    return t0, t1


def parse_channels(text: str | None) -> tuple[str, ...]:
    if not text:
        return DEFAULT_EXPORT
    names = tuple(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))
    bad = [n for n in names if n not in CHANNELS]
    if bad or not names:
        raise ReplayError(f"unknown channels {bad}; known: {', '.join(CHANNELS)}")
    return names


def _configs(log: LogData) -> tuple[TestConfig | None, RigConfig | None, str]:
    md = log.metadata
    test = rig = None
    notes = []
    for key, model in (("test", TestConfig), ("rig", RigConfig)):
        try:
            value = None
            if key in md:
                data = json.loads(md[key])
                if key == "test" and md.get("config_version") is None:
                    data = migrate_test_v1(data)  # a version-1 log's flat controller model
                value = model.model_validate(data)
        except (ValidationError, ValueError):
            value = None
            notes.append(f"metadata {key!r} is not a valid {model.__name__}")
        if key == "test":
            test = value
        else:
            rig = value
    return test, rig, "; ".join(notes)


def emulate(
    sim: SimRigConfig,
    dt: float,
    r1: np.ndarray,
    r1_dot: np.ndarray,
    u_r2: np.ndarray,
) -> dict[str, np.ndarray]:
    """The emulated (whole) system driven as the test drove it, rebuilt with :mod:`sims`.

    The emulated system's boundary motions are r1 and the excitation actuator's position x_r2.
    x_r2 is not in the cycle record, so the configured excitation actuator model is driven by
    the logged command ``u_r2`` (the command actually sent, after the interlocks) to recompute
    it. Sample k is the state at cycle k's read, before cycle k's commands act, as in
    ``/rtht/sim``. Sensor noise is off: this is the reference, not a measurement.
    """
    from sims import Actuator, EmulatedPart, SimulatedRig, Specimen

    if sim.emulated is None:
        raise ReplayError("the rig's sim section has no emulated part")
    rig = SimulatedRig(
        specimen=Specimen(**sim.specimen.model_dump()),
        interface=Actuator(**sim.interface_actuator.model_dump()),
        excitation=Actuator(**sim.excitation_actuator.model_dump()),
        emulated=EmulatedPart(**sim.emulated.model_dump()),
        dt=dt,
        substeps=sim.substeps,
    )
    # The interface command does not reach the emulated system: the bulk run leaves it out.
    out = rig.run_emulated(
        np.asarray(u_r2, float), np.asarray(r1, float), np.asarray(r1_dot, float)
    )
    return {name: out[name] for name in EMULATED}


def _r1_dot(test: TestConfig | None, t: np.ndarray, r1: np.ndarray, dt: float) -> np.ndarray:
    """r1' as the loop had it: resampled from the logged excitation config when that
    reproduces the logged r1, else the numerical derivative of the logged r1."""
    from rtht.excitation import sample

    if test is not None:
        try:
            k = np.rint(t / dt)
            val, dot = sample(test.excitation.r1, k * dt)
            if np.allclose(val, r1, rtol=0.0, atol=1e-12 + 1e-9 * float(np.max(np.abs(r1)))):
                return dot
        except Exception:  # noqa: BLE001 - a missing CSV etc.: fall back to the derivative
            pass
    return np.gradient(r1, dt) if len(r1) > 1 else np.zeros_like(r1)


def _increasing(seq: np.ndarray) -> bool:
    return bool(np.all(np.diff(seq.astype(np.int64)) > 0)) if seq.size > 1 else True


def _pair(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indexes (into a, into b) of the sequence numbers both increasing arrays hold."""
    _, ia, ib = np.intersect1d(a, b, assume_unique=True, return_indices=True)
    return ia, ib


def damage_report(log: LogData, t: np.ndarray) -> list[dict[str, Any]]:
    """The log's damaged stretches, on the model time axis when the log has cycles (as
    events are placed: the first cycle's model time ``t[0]`` is its log time ``t0_ns``)."""

    def model(ns: int | None) -> float | None:
        if ns is None or log.t0_ns is None or not t.size:
            return None
        return _num(float(t[0]) + (ns - log.t0_ns) * 1e-9)

    return [
        {
            "t_start_s": model(d.start_ns),
            "t_end_s": model(d.end_ns),
            "log_start_ns": d.start_ns,
            "log_end_ns": d.end_ns,
            "offset": d.offset,
            "bytes": d.length,
            "reason": d.reason,
        }
        for d in log.damaged
    ]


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


def load(
    path: str | Path,
    window: tuple[float, float] | None = None,
    specimen: SimRigConfig | None = None,
    extra: tuple[str, ...] = (),
) -> Replay:
    """Read a log and prepare its channels; ``specimen`` overrides the logged rig.sim."""
    path = Path(path)
    if not path.is_file():
        raise ReplayError(f"{path}: no such log file")
    try:
        log = open_log(path)
    except SchemaError as exc:  # CRC-valid messages of another layout: not ours to analyse
        raise ReplayError(f"{path}: not an rtht log of this version ({exc})") from None
    test, rig, note = _configs(log)
    c = log.cycles
    channels: dict[str, np.ndarray] = {name: c[name] for name in CYCLE_FIELDS}
    if rig is not None:
        dt = 1.0 / rig.loop.rate_hz
    elif c.size > 1:
        dt = float(np.median(np.diff(c["t"])))
    else:
        dt = 1e-3
    source: str | None = None
    n = c.size
    sim = log.sim
    if sim.size and np.any(np.isfinite(sim["emu_x1"])):
        m = min(n, sim.size)
        if np.array_equal(sim["seq"][:m], c["seq"][:m]):
            at, src = np.arange(m), np.arange(m)
        elif log.damaged and _increasing(c["seq"]) and _increasing(sim["seq"]):
            # A skipped chunk can cut a cycle from its sim message: pair them by sequence.
            at, src = _pair(c["seq"], sim["seq"])
        else:
            raise ReplayError(f"{path}: /rtht/sim and /rtht/cycle sequences do not line up")
        for name in SIM_CHANNELS:
            arr = np.full(n, np.nan)
            arr[at] = sim[name][src]
            channels[name] = arr
        source, note = "log", "from /rtht/sim"
    else:
        model = specimen or (rig.sim if rig is not None else None)
        if model is not None and model.emulated is not None and n:
            r1dot = _r1_dot(test, c["t"], c["r1"], dt)
            channels.update(emulate(model, dt, c["r1"], r1dot, c["u_r2"]))
            source = "recomputed"
            note = (
                "recomputed with sims from the "
                + ("given specimen model" if specimen else "logged rig.sim")
                + "; x_r2 from u_r2 through the excitation actuator model"
            )
        else:
            note = note or "no /rtht/sim and no specimen model (pass --specimen)"
    missing = [e for e in extra if e not in channels]
    if missing:
        raise ReplayError(f"channels {missing} are not in this log (and cannot be recomputed)")
    rp = Replay(path, log, test, rig, dt, channels, source, note, 0, n)
    if window is not None and n:
        t = c["t"]
        rp.i0 = int(np.searchsorted(t, window[0], "left"))
        rp.i1 = int(np.searchsorted(t, window[1], "right"))
        if rp.i1 - rp.i0 < 2:
            raise ReplayError(
                f"--window {window[0]:g}:{window[1]:g} holds fewer than 2 cycles "
                f"(log spans {t[0]:g} to {t[-1]:g} s)"
            )
    return rp


def _num(v: Any) -> float | None:
    """JSON-safe float: NaN and infinities become null."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _pct(a: np.ndarray, q: float) -> float | None:
    a = a[np.isfinite(a)]
    return _num(np.percentile(a, q)) if a.size else None


def analyse(rp: Replay) -> dict[str, Any]:
    """The summary as one JSON-ready dict with the stable keys of docs/replay.md."""
    w = rp.window
    t = w("t")
    n = int(t.size)
    test = rp.test
    t0_ns = rp.log.t0_ns
    t_first = float(rp.channels["t"][0]) if rp.channels["t"].size else 0.0

    def event_t(e: dict[str, Any]) -> float | None:
        return None if t0_ns is None else t_first + (e["t_ns"] - t0_ns) * 1e-9

    t_lo, t_hi = (float(t[0]), float(t[-1])) if n else (0.0, 0.0)
    windowed = rp.i0 > 0 or rp.i1 < rp.channels["t"].size
    events = []
    for e in rp.log.events:
        te = event_t(e)
        if windowed and te is not None and not t_lo - rp.dt <= te <= t_hi + rp.dt:
            continue
        events.append({"t_s": _num(te), "level": e["level"], "name": e["name"], "text": e["text"]})
    out: dict[str, Any] = {
        "format": FORMAT,
        "file": str(rp.path),
        "complete": rp.log.complete,
        "truncation": None if rp.log.complete else rp.log.error,
        "damaged": damage_report(rp.log, rp.channels["t"]),
        "test": {
            "name": test.name if test else None,
            "description": test.description if test else None,
            "controller": test.controller.kind if test else None,
            "rig": rp.rig.name if rp.rig else None,
            "backend": rp.rig.backend if rp.rig else None,
        },
        "cycles": n,
        "duration_s": n * rp.dt,
        "dt_s": rp.dt,
        "t_start_s": _num(t_lo) if n else None,
        "t_end_s": _num(t_hi) if n else None,
        "window_s": [_num(t_lo), _num(t_hi)] if windowed else None,
    }
    states = w("state")
    out["states"] = {
        State(s).label if s in State._value2member_map_ else str(int(s)): int(c)
        for s, c in zip(*np.unique(states, return_counts=True), strict=True)
    }
    out["events"] = events
    out["faults"] = [e for e in events if e["name"].startswith("fault")]
    late = (w("flags") & int(Flag.LATE)) != 0
    lateness, compute = w("lateness"), w("compute")
    out["timing"] = {
        "lateness_p50_s": _pct(lateness, 50),
        "lateness_p99_s": _pct(lateness, 99),
        "lateness_p999_s": _pct(lateness, 99.9),
        "lateness_max_s": _pct(lateness, 100),
        "compute_p50_s": _pct(compute, 50),
        "compute_p99_s": _pct(compute, 99),
        "compute_p999_s": _pct(compute, 99.9),
        "compute_max_s": _pct(compute, 100),
        "missed_deadlines": int(late.sum()),
        "max_consecutive_misses": longest_run(late),
    }
    x_num, x_meas = w("x_num"), w("x_meas")
    ti = tracking_indicator(x_num, x_meas)
    fei = frequency_evaluation_index(x_num, x_meas, rp.dt)
    out["tracking"] = {
        "nrms_pct": _num(nrms_pct(x_meas, x_num)),
        "peak_pct": _num(peak_pct(x_meas, x_num)),
        "peak_m": _num(peak_abs(x_meas, x_num)),
        "delay_s": _num(delay_xcorr(x_num, x_meas, rp.dt)),
        "ti_m2": _num(ti[-1]) if ti.size else None,
        "ti_max_abs_m2": _num(np.max(np.abs(ti))) if ti.size else None,
        "fei_frequency_hz": _num(fei["f_eq_hz"]),
        "dominant_hz": _num(fei["peak_hz"]),
        "amplitude_ratio": _num(fei["amplitude"]),
        "amplitude_error_pct": _num(100.0 * (fei["amplitude"] - 1.0)),
        "phase_error_deg": _num(math.degrees(fei["phase_rad"])),
        "fei_delay_s": _num(fei["delay_s"]),
    }
    fid: dict[str, Any] = {"source": rp.emulated_source, "note": rp.emulated_note}
    if rp.emulated_source is not None:
        emu = w("emu_x1")
        fid.update(
            nrms_pct=_num(nrms_pct(x_num, emu)),
            peak_pct=_num(peak_pct(x_num, emu)),
            peak_m=_num(peak_abs(x_num, emu)),
        )
    else:
        fid.update(nrms_pct=None, peak_pct=None, peak_m=None)
    out["fidelity"] = fid
    k, kr = w("k"), w("kr")
    out["gains"] = {
        "k_start": _num(k[0]) if n else None,
        "kr_start": _num(kr[0]) if n else None,
        "k_final": _num(k[-1]) if n else None,
        "kr_final": _num(kr[-1]) if n else None,
        "k_settling_s": _num(settling_time(t, k)) if n else None,
        "kr_settling_s": _num(settling_time(t, kr)) if n else None,
    }
    return out


def to_json(obj: Any) -> str:
    return json.dumps(obj, indent=2, allow_nan=False)


# --- text -------------------------------------------------------------------------------------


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
    if m["window_s"]:
        rows.insert(4, ("window", f"{m['window_s'][0]:g} to {m['window_s'][1]:g} s"))
    return rows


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


# --- exports ----------------------------------------------------------------------------------


def export(rp: Replay, out: str | Path, names: tuple[str, ...]) -> None:
    """Write the chosen channels over the window: ``.csv`` (header row) or ``.npz``."""
    missing = [n for n in names if n not in rp.channels]
    if missing:
        raise ReplayError(f"channels {missing} are not in this log (and cannot be recomputed)")
    out = Path(out)
    cols = {n: rp.window(n) for n in names}
    if out.suffix == ".npz":
        np.savez(out, **cols)
        return
    ints = {"seq", "state", "flags"}
    table = np.column_stack([cols[n].astype(float) for n in names])  # exact below 2**53
    fmt = ["%d" if n in ints else "%.17g" for n in names]
    np.savetxt(out, table, fmt=fmt, delimiter=",", header=",".join(names), comments="")


# --- plots ------------------------------------------------------------------------------------

_MAX_POINTS = 20_000  # per line: a denser line draws the same pixels, only slower


def _thin(n: int) -> slice:
    return slice(None, None, max(1, n // _MAX_POINTS))


def _plot_state(log: LogData) -> str:
    return "" if log.complete else ", DAMAGED" if log.damaged else ", TRUNCATED"


def plot(rp: Replay, out: str | Path) -> None:
    """Paper-style figure: interface displacement (numerical, emulated, measured) and their
    differences, interface force, the gains K and K_r, the synchronization subspace plot and
    the lateness histogram. Six panels, large fonts, SI units scaled to mm and ms."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = rp.window
    t = w("t")
    sl = _thin(t.size)
    ts = t[sl]
    has_emu = rp.emulated_source is not None
    title = rp.test.name if rp.test else rp.path.name
    with plt.rc_context({"font.size": 13, "axes.grid": True, "lines.linewidth": 1.4}):
        fig, ax = plt.subplots(3, 2, figsize=(16, 13), layout="constrained")
        fig.suptitle(f"{title}  ({rp.path.name}{_plot_state(rp.log)})", fontsize=15)
        a = ax[0, 0]
        a.plot(ts, 1e3 * w("x_num")[sl], label="numerical $x_{num}$")
        if has_emu:
            a.plot(ts, 1e3 * w("emu_x1")[sl], "--", label=f"emulated $x_1$ ({rp.emulated_source})")
        a.plot(ts, 1e3 * w("x_meas")[sl], ":", label="measured $x_{meas}$")
        a.set(title="Interface displacement", xlabel="time (s)", ylabel="displacement (mm)")
        a.legend(loc="upper right")
        a = ax[0, 1]
        a.plot(ts, 1e3 * (w("x_num") - w("x_meas"))[sl], label="$x_{num} - x_{meas}$ (tracking)")
        if has_emu:
            a.plot(
                ts, 1e3 * (w("x_num") - w("emu_x1"))[sl], label="$x_{num} - x_1^{emu}$ (fidelity)"
            )
        a.set(title="Differences", xlabel="time (s)", ylabel="error (mm)")
        a.legend(loc="upper right")
        a = ax[1, 0]
        a.plot(ts, w("f_meas")[sl], label="measured $F$")
        if has_emu:
            a.plot(ts, w("emu_f")[sl], "--", label="emulated $F$")
        a.set(title="Interface force", xlabel="time (s)", ylabel="force (N)")
        a.legend(loc="upper right")
        a = ax[1, 1]
        a.plot(ts, w("k")[sl], label="$K$")
        a.plot(ts, w("kr")[sl], label="$K_r$")
        a.set(title="Adaptive gains", xlabel="time (s)", ylabel="gain (-)")
        a.legend(loc="upper right")
        a = ax[2, 0]
        a.plot(1e3 * w("x_num")[sl], 1e3 * w("x_meas")[sl], lw=0.8)
        a.set(
            title="Synchronization subspace",
            xlabel="numerical $x_{num}$ (mm)",
            ylabel="measured $x_{meas}$ (mm)",
        )
        a.set_aspect("equal", adjustable="datalim")
        a = ax[2, 1]
        late = 1e3 * w("lateness")
        late = late[np.isfinite(late)]
        if late.size and np.ptp(late) > 0:
            a.hist(late, bins=100, color="tab:purple", log=True)
        else:
            a.hist(late, bins=10, color="tab:purple")
            a.text(
                0.5,
                0.9,
                "no lateness recorded (as-fast-as-possible run?)",
                transform=a.transAxes,
                ha="center",
            )
        a.axvline(
            1e3 * rp.dt, color="tab:red", ls="--", label=f"deadline miss ({rp.dt * 1e3:g} ms)"
        )
        a.set(title="Lateness", xlabel="wake-up lateness (ms)", ylabel="cycles")
        a.legend(loc="center right")
        fig.savefig(out, dpi=100)
        plt.close(fig)
