"""The excitation's settings: the signals (sine, sweep, CSV time history, none) and the recorded
motions, and the test's ``excitation`` section that holds one for each input.

Pydantic models only, with no import of :mod:`rtht.config` or of a backend: the config builds
its test file from them, and :mod:`rtht.excitation` samples them, so neither imports the other.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import Field, model_validator

from hal.settings import FilePath, Finite, PositiveFloat
from hal.settings import Settings as Model

MAX_HISTORY_BYTES = 64 << 20  # a recorded motion: a day at 100 Hz is ~20 MB of CSV


class NoExcitation(Model):
    kind: Literal["none"] = "none"


def _finite_rate(amplitude: float, rate: float, what: str) -> None:
    """The signal's derivative (r1' drives the model) must be finite: amplitude x rate."""
    if not math.isfinite(abs(amplitude) * rate):
        raise ValueError(f"{what} overflows (amplitude {amplitude:g}): the derivative is inf")


class Sine(Model):
    kind: Literal["sine"]
    amplitude: Finite
    frequency_hz: PositiveFloat
    phase: Finite = 0.0

    @model_validator(mode="after")
    def _rate(self) -> Sine:
        _finite_rate(self.amplitude, 2.0 * math.pi * self.frequency_hz, "amplitude x 2 pi f")
        return self


class RampedSine(Model):
    """A sine whose amplitude rises linearly from zero over ``ramp`` seconds."""

    kind: Literal["ramped_sine"]
    amplitude: Finite
    frequency_hz: PositiveFloat
    ramp: PositiveFloat
    phase: Finite = 0.0

    @model_validator(mode="after")
    def _rate(self) -> RampedSine:
        w = 2.0 * math.pi * self.frequency_hz
        _finite_rate(self.amplitude, w + 1.0 / self.ramp, "amplitude x (2 pi f + 1/ramp)")
        return self


class Sweep(Model):
    """Linear sweep from f0_hz to f1_hz over ``sweep_time`` seconds (then constant at f1)."""

    kind: Literal["sweep"]
    amplitude: Finite
    f0_hz: PositiveFloat
    f1_hz: PositiveFloat
    sweep_time: PositiveFloat

    @model_validator(mode="after")
    def _rate(self) -> Sweep:
        w = 2.0 * math.pi * max(self.f0_hz, self.f1_hz)
        _finite_rate(self.amplitude, w, "amplitude x 2 pi max(f0, f1)")
        if not math.isfinite(self.f1_hz - self.f0_hz):
            raise ValueError("f1_hz - f0_hz overflows")
        return self


class TimeHistory(Model):
    """A recorded motion from CSV (columns time and value: s, and the signal's unit: m for
    r1/r2, m/s² for ground_acceleration), scaled (``scale: 9.81`` for a record in g)."""

    kind: Literal["csv"]
    path: FilePath
    time_column: str | int = 0
    value_column: str | int = 1
    scale: Finite = 1.0


MAX_PAD = 3600.0  # s of zeros either side of a record: an hour, far past any settling


class RecordedMotion(Model):
    """A recorded ground acceleration (docs/ground-motions.md): a PEER NGA AT2 file (in g) or a
    uniformly sampled CSV (``unit`` required), converted to m/s² (g = 9.80665), times
    ``scale``, with ``pad_before``/``pad_after`` seconds of zeros; delivered as the
    acceleration (for ground_acceleration) or its baseline-corrected double integral, m
    (``quantity: displacement``, for r1 or r2)."""

    kind: Literal["record"]
    path: FilePath
    format: Literal["at2", "csv"] = "csv"  # by suffix when not given: .AT2/.at2 -> at2
    unit: Literal["g", "m/s^2"] | None = None
    time_column: str | int | None = None  # csv: default 0 (value_column 1), or use dt
    value_column: str | int | None = None
    dt: PositiveFloat | None = None  # csv: one value per row at this step, no time column
    scale: Finite = 1.0
    pad_before: Annotated[float, Field(ge=0.0, le=MAX_PAD, allow_inf_nan=False)] = 0.0
    pad_after: Annotated[float, Field(ge=0.0, le=MAX_PAD, allow_inf_nan=False)] = 0.0
    quantity: Literal["acceleration", "displacement"] = "acceleration"

    @model_validator(mode="before")
    @classmethod
    def _format_by_suffix(cls, data: Any) -> Any:
        if isinstance(data, dict) and data.get("format") is None and "path" in data:
            at2 = isinstance(data["path"], str) and data["path"].lower().endswith(".at2")
            data = {**data, "format": "at2" if at2 else "csv"}
        return data

    @model_validator(mode="after")
    def _fields(self) -> RecordedMotion:
        if self.format == "at2":
            if self.unit not in (None, "g"):
                raise ValueError("an AT2 record is in g (PEER NGA): leave unit out or set g")
            if (self.time_column, self.value_column, self.dt) != (None, None, None):
                raise ValueError("an AT2 record has no columns or dt: NPTS and DT are its own")
        elif self.unit is None:
            raise ValueError("a csv record needs its unit: g or m/s^2")
        elif self.dt is not None and self.time_column is not None:
            raise ValueError("a csv record has a time_column or a dt, not both")
        return self


Signal = Annotated[
    NoExcitation | Sine | RampedSine | Sweep | TimeHistory | RecordedMotion,
    Field(discriminator="kind"),
]


class ExcitationConfig(Model):
    """The test's inputs: base motion r1 at the numerical end (m), the excitation actuator's
    r2 (m), and the ground acceleration ẍg (m/s²) acting on the numerical model as −M ι ẍg."""

    r1: Signal = NoExcitation()
    r2: Signal = NoExcitation()
    ground_acceleration: Signal = NoExcitation()

    @model_validator(mode="after")
    def _record_quantity(self) -> ExcitationConfig:
        """A record's quantity is its input's unit: m for r1 and r2, m/s² for the ground (an
        acceleration in m/s² taken as metres would be a gross command)."""
        for name in EXCITATION_INPUTS:
            sig = getattr(self, name)
            want = "acceleration" if name == "ground_acceleration" else "displacement"
            if isinstance(sig, RecordedMotion) and sig.quantity != want:
                raise ValueError(f"the record for {name} must be quantity: {want}")
        return self


EXCITATION_INPUTS = ("r1", "r2", "ground_acceleration")
