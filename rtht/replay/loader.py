"""Reading one rtht log into the replay structure: its channels, its config and (when the log
has no /rtht/sim) the emulated system's response, recomputed."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from rtht.config import RigConfig, SimRigConfig, TestConfig, migrate_rig_v1, migrate_test_v1
from rtht.log.reader import LogData, SchemaError, open_log
from rtht.log.schema import CYCLE_FIELDS, SIM_FIELDS

#: Channels that the emulated-system recomputation provides when the log has no /rtht/sim.
EMULATED = ("x_r2", "emu_x1", "emu_x2", "emu_f")
SIM_CHANNELS = tuple(f for f in SIM_FIELDS if f != "seq")
CHANNELS = (*CYCLE_FIELDS, *SIM_CHANNELS)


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


def _configs(log: LogData) -> tuple[TestConfig | None, RigConfig | None, str]:
    md = log.metadata
    test = rig = None
    notes = []
    for key, model in (("test", TestConfig), ("rig", RigConfig)):
        try:
            value = None
            if key in md:
                data = json.loads(md[key])
                if md.get("config_version") is None:  # a version-1 log's shapes
                    data = (migrate_test_v1 if key == "test" else migrate_rig_v1)(data)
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
