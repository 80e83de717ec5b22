"""States, limit flags and the per-cycle interlocks.

A limit trips, never clamps silently: the offending command is not sent, the flag is set in the
cycle record, and the caller logs an event with the values that tripped it. These software
limits do not replace the rig's hardware interlocks (stroke end switches, pressure relief,
the e-stop chain).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from enum import IntEnum, IntFlag
from typing import ClassVar, Protocol

from hal.base import Health
from rtht.config import LimitsConfig


class State(IntEnum):
    IDLE = 0
    HOLD = 1
    RAMP_IN = 2
    RUNNING = 3
    RAMP_OUT = 4
    FAULT_STOP = 5
    ESTOP = 6
    PAUSED = 7  # rtht pause: the ramp to hold in place, the hold, the ramp back (model frozen)
    JOG = 8  # rtht jog: one actuator moved between tests (no test, no log)

    @property
    def label(self) -> str:
        return self.name.lower().replace("_", "-")


class Flag(IntFlag):
    """Bits of the cycle record's ``flags``: which limits or faults are active."""

    NONE = 0
    STROKE_COMMAND = 1 << 0
    STROKE_FEEDBACK = 1 << 1
    VELOCITY = 1 << 2
    FORCE = 1 << 3
    TRACKING = 1 << 4
    GAIN = 1 << 5
    NONFINITE = 1 << 6
    SENSOR_HEALTH = 1 << 7
    DEADLINE = 1 << 8
    LATE = 1 << 9  # this cycle missed its deadline (counted, not a fault by itself)
    LOG_OVERFLOW = 1 << 10
    INTERNAL = 1 << 11  # an exception in a cycle (model, law, stage, backend): fault.internal

    @property
    def code(self) -> str:
        return (self.name or "none").lower()


TRIP_FLAGS = ~(Flag.LATE | Flag.LOG_OVERFLOW) & 0xFFFFFFFF

# Which flag names a trip when several are set in one cycle: what was measured first (a bad
# force reading also makes that cycle's command jump), then the model, then the commands.
CAUSE_ORDER = (
    Flag.INTERNAL,
    Flag.NONFINITE,
    Flag.SENSOR_HEALTH,
    Flag.FORCE,
    Flag.STROKE_FEEDBACK,
    Flag.TRACKING,
    Flag.DEADLINE,
    Flag.GAIN,
    Flag.STROKE_COMMAND,
    Flag.VELOCITY,
)


def _health_names(health: float) -> str:
    bits = int(health)
    names = [(h.name or "").lower() for h in Health if h and bits & h]
    return ", ".join(names) if names else str(bits)


class Adaptive(Protocol):
    """What the interlocks watch of a law: the names of its adaptive parameters (its class's
    declaration, :class:`rtht.control.base.Controller`), each an attribute it updates."""

    adaptive: ClassVar[tuple[str, ...]]


class Interlocks:
    """Per-cycle limit checks on plain floats, thresholds precomputed from the rig limits.

    The law's adaptive parameters (``law.adaptive``: MCS's K and K_r) are checked finite and
    bounded by ``limits.gain_bound``, read from the law by the names it declares; ``check`` is
    generated for them at configure time (no names, loop or tuple per cycle), and a law that
    declares none has no gain interlock."""

    def __init__(self, limits: LimitsConfig, dt: float, law: Adaptive | None = None) -> None:
        self.limits = limits
        self._stroke = limits.stroke
        self._dmax = limits.velocity * dt  # largest command step per cycle
        self._force = limits.force
        self._track = limits.tracking_error if limits.tracking_error is not None else math.inf
        self.adaptive = adaptive = tuple(law.adaptive) if law is not None else ()
        self.check = self._check_function(law, adaptive)

    def _check_function(
        self, law: Adaptive | None, adaptive: tuple[str, ...]
    ) -> Callable[[float, float, float, float, float, float, float, int], int]:
        """``check(u, u_prev, u_r2, u_r2_prev, x_meas, f_meas, x_num, health)``: the trip
        flags for this cycle's candidate commands and measurements, the law's adaptive
        parameters read as ``law.<name>``."""
        from rtht.codegen import define

        gains = [f"g{i}" for i in range(len(adaptive))]
        lines = [
            "def check(u, u_prev, u_r2, u_r2_prev, x_meas, f_meas, x_num, health):",
            "    flags = check_sensors(x_meas, f_meas, health)",
            *(f"    {g} = law.{name}" for g, name in zip(gains, adaptive, strict=True)),
            "    total = u + u_r2 + x_num",
        ]
        if gains:
            lines.append(f"    total += {' + '.join(gains)}")
        lines += [
            "    if total - total != 0.0:  # NaN or infinity in a command, the model or a gain",
            "        flags |= NONFINITE",
            "    if abs(u) > stroke or abs(u_r2) > stroke:",
            "        flags |= STROKE_COMMAND",
            "    if abs(u - u_prev) > dmax or abs(u_r2 - u_r2_prev) > dmax:",
            "        flags |= VELOCITY",
            "    if abs(x_num - x_meas) > track:",
            "        flags |= TRACKING",
        ]
        if gains:
            lines += [f"    if {' or '.join(f'abs({g}) > gain' for g in gains)}:",
                      "        flags |= GAIN"]  # fmt: skip
        lines.append("    return flags")
        namespace = {
            "check_sensors": self.check_sensors, "law": law, "stroke": self._stroke,
            "dmax": self._dmax, "track": self._track, "gain": self.limits.gain_bound,
            "NONFINITE": Flag.NONFINITE, "STROKE_COMMAND": Flag.STROKE_COMMAND,
            "VELOCITY": Flag.VELOCITY, "TRACKING": Flag.TRACKING, "GAIN": Flag.GAIN,
        }  # fmt: skip
        return define("check", lines, "rtht.safety", namespace)

    def trip_values(self, law: object) -> dict[str, float]:
        """The law's adaptive parameters by name, for a trip's event (rare path)."""
        return {name: getattr(law, name) for name in self.adaptive}

    def beyond_stroke(self, u: float, u_r2: float) -> bool:
        """A command outside the stroke, or not a number (which no comparison catches)."""
        stroke = self._stroke
        return not (abs(u) <= stroke and abs(u_r2) <= stroke)

    def check_sensors(self, x_meas: float, f_meas: float, health: int) -> int:
        """The checks on the measurements alone: every cycle, including hold and ramp ones."""
        flags = 0
        if (x_meas + f_meas) - (x_meas + f_meas) != 0.0:
            flags |= Flag.NONFINITE
        if abs(x_meas) > self._stroke:
            flags |= Flag.STROKE_FEEDBACK
        if abs(f_meas) > self._force:
            flags |= Flag.FORCE
        if health:
            flags |= Flag.SENSOR_HEALTH
        return flags

    def describe(self, flags: int, values: dict[str, float]) -> tuple[str, str, dict]:
        """Event code, human text and details for a trip, with the values that tripped it."""
        lim = self.limits
        names = [f.code for f in Flag if f and flags & f]
        texts = {
            Flag.STROKE_COMMAND: f"command beyond stroke {lim.stroke} m "
            f"(u={values['u']:.6g}, u_r2={values['u_r2']:.6g})",
            Flag.STROKE_FEEDBACK: f"measured position beyond stroke {lim.stroke} m "
            f"(x_meas={values['x_meas']:.6g})",
            Flag.VELOCITY: f"command rate beyond {lim.velocity} m/s",
            Flag.FORCE: f"force beyond {lim.force} N (f_meas={values['f_meas']:.6g})",
            Flag.TRACKING: f"tracking error beyond {lim.tracking_error} m "
            f"(x_num={values['x_num']:.6g}, x_meas={values['x_meas']:.6g})",
            Flag.GAIN: f"adaptive gain beyond {lim.gain_bound} ("
            + ", ".join(f"{n}={values[n]:.6g}" for n in self.adaptive) + ")",
            Flag.NONFINITE: "non-finite sensor or state value",
            Flag.SENSOR_HEALTH: f"sensor health bad ({_health_names(values.get('health', 0))})",
            Flag.DEADLINE: "too many deadline misses",
            Flag.INTERNAL: "exception in the cycle",
        }
        text = "; ".join(texts[f] for f in Flag if f and flags & f and f in texts)
        details = {"flags": int(flags), "limits": names}
        details.update({k: (v if math.isfinite(v) else str(v)) for k, v in values.items()})
        cause = next((f.code for f in CAUSE_ORDER if flags & f), names[0] if names else "unknown")
        return "fault." + cause, text, details


SUMMARY_CHARS = 200  # an exception's summary in a fault.internal event


def exception_summary(exc: BaseException) -> str:
    """``ExcType: message``, the message's first line, at most SUMMARY_CHARS: what a
    ``fault.internal`` event carries (rare path: may allocate)."""
    text = str(exc).strip().split("\n", 1)[0]
    line = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return line if len(line) <= SUMMARY_CHARS else line[: SUMMARY_CHARS - 3] + "..."


def raised_in(exc: BaseException, func: object) -> bool:
    """Whether ``exc`` passed through a call of ``func`` (a function or method of a class):
    the loop's test of "the backend's write failed" (then nothing may be sent through it)."""
    code = getattr(func, "__code__", None)
    tb = exc.__traceback__
    while tb is not None and code is not None:
        if tb.tb_frame.f_code is code:
            return True
        tb = tb.tb_next
    return False


def raised_where(exc: BaseException) -> str:
    """The innermost frame the exception came from, ``function (file:line)``, for the event."""
    tb = exc.__traceback__
    if tb is None:
        return "unknown"
    while tb.tb_next is not None:
        tb = tb.tb_next
    code = tb.tb_frame.f_code
    return f"{code.co_name} ({code.co_filename.rsplit('/', 1)[-1]}:{tb.tb_lineno})"
