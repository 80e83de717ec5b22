"""The HAL contract: a small lifecycle and a read/write pair, like a ros2_control component.

Lifecycle: ``configure`` (open communication, check the devices) -> ``activate`` (power on,
commands accepted) -> ``deactivate`` -> ``close``. ``read`` returns the same preallocated
:class:`SensorFrame` every cycle, updated in place, and ``write`` takes a
:class:`CommandFrame`; neither allocates, so they fit the hard loop.

``estop`` is one final method for every backend: from INACTIVE or ACTIVE it calls the
backend's ``on_estop`` hook (hydraulics off), and the backend is then INACTIVE, e-stopped:
``activate`` is refused until it is closed (a new instance must be configured to run again).
From UNCONFIGURED or FINALIZED nothing is open, so nothing is sent and the state stays.

A backend class declares what rtht needs to know without instantiating it:

- ``settings_model``: the pydantic model (built on :class:`hal.settings.Settings`) of its
  section in the rig file;
- ``section``: the name of that section, by default the backend's own registry name; two
  backends may share one (``can`` and ``can-emulated`` both read ``can``);
- ``uses``: other sections it needs (``can-emulated`` plays the ``sim`` rig);
- ``provides_truth``: whether :meth:`truth` gives the simulated rig's truth every cycle (the
  log's ``/rtht/sim`` topic is written exactly when this is true, in every mode).

``settings`` is the validated section as a plain mapping with every default filled in, plus
``limits`` (the rig's software limits, also filled in) and one entry per name in ``uses``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from enum import IntEnum, IntFlag
from typing import Any, ClassVar, final

from pydantic import BaseModel

from hal.settings import NoSettings

NAN = float("nan")


class HalError(Exception):
    """A backend that cannot be configured or driven; the message is for the operator."""


class Health(IntFlag):
    """Bits describing the sensor frame; any bit set is a fault for the loop."""

    OK = 0
    STALE = 1  # a value older than the allowed number of cycles
    MALFORMED = 2  # a frame with the wrong length or an unknown id
    BUS_ERROR = 4  # the transport reported an error or went bus-off
    DEVICE_FAULT = 8  # a device reported a fault in its status
    MISSING = 16  # a device never answered, or its heartbeat stopped
    FROZEN = 32  # a sensor value stopped changing (a stuck transducer)


class Lifecycle(IntEnum):
    UNCONFIGURED = 0
    INACTIVE = 1
    ACTIVE = 2
    FINALIZED = 3


class SensorFrame:
    """Latest sensor values (SI) and their health; NaN marks a value the rig does not have."""

    __slots__ = ("x1", "f", "x2", "x_r2", "health")

    def __init__(self) -> None:
        self.x1 = self.f = self.x2 = self.x_r2 = NAN
        self.health = 0


class CommandFrame:
    """Commands for one cycle: actuator positions (m), and the numerical-end demand r1.

    ``r1``/``r1_dot`` drive no actuator; a simulated rig uses them to run the emulated whole
    system alongside as the reference, and real backends ignore them.
    """

    __slots__ = ("u", "u_r2", "r1", "r1_dot")

    def __init__(self) -> None:
        self.u = self.u_r2 = self.r1 = self.r1_dot = 0.0


class HardwareInterface(ABC):
    """Base of every backend; subclasses implement the ``on_*`` hooks, read and write."""

    settings_model: ClassVar[type[BaseModel]] = NoSettings
    section: ClassVar[str | None] = None  # None: the backend's registry name
    uses: ClassVar[tuple[str, ...]] = ()
    provides_truth: ClassVar[bool] = False

    def __init__(self, settings: dict[str, Any], dt: float) -> None:
        self.settings, self.dt = settings, dt
        self.state = Lifecycle.UNCONFIGURED
        self.estopped = False
        self.sensors = SensorFrame()

    def _move(self, allowed: tuple[Lifecycle, ...], target: Lifecycle, hook) -> None:
        if self.state not in allowed:
            raise HalError(f"cannot go from {self.state.name} to {target.name}")
        if target == Lifecycle.ACTIVE and self.estopped:
            raise HalError("e-stopped: close the backend and configure a new one to run again")
        hook()
        self.state = target

    def configure(self) -> None:
        self._move((Lifecycle.UNCONFIGURED,), Lifecycle.INACTIVE, self.on_configure)

    def activate(self) -> None:
        self._move((Lifecycle.INACTIVE,), Lifecycle.ACTIVE, self.on_activate)

    def deactivate(self) -> None:
        self._move((Lifecycle.ACTIVE,), Lifecycle.INACTIVE, self.on_deactivate)

    def close(self) -> None:
        """Release everything; safe to call in any state, including after a failure."""
        if self.state == Lifecycle.FINALIZED:
            return
        if self.state == Lifecycle.ACTIVE:
            try:
                self.on_deactivate()
            finally:
                self.state = Lifecycle.INACTIVE
        try:
            self.on_close()
        finally:
            self.state = Lifecycle.FINALIZED

    def on_configure(self) -> None:  # noqa: B027 - optional hook
        """Open communication and check that the devices answer."""

    def on_activate(self) -> None:  # noqa: B027 - optional hook
        """Power on; commands are accepted from now on."""

    def on_deactivate(self) -> None:  # noqa: B027 - optional hook
        """Stop accepting commands and hold."""

    def on_close(self) -> None:  # noqa: B027 - optional hook
        """Release the transport."""

    @abstractmethod
    def read(self) -> SensorFrame:
        """Return the latest sensor values at the start of this cycle."""

    @abstractmethod
    def write(self, commands: CommandFrame) -> None:
        """Send this cycle's commands; they are held until the next write."""

    @final
    def estop(self) -> None:
        """Emergency stop: hydraulics off at once, from any state; INACTIVE and e-stopped after
        it (see the module docstring). Backends implement :meth:`on_estop`, never this."""
        if self.state not in (Lifecycle.INACTIVE, Lifecycle.ACTIVE):
            return
        try:
            self.on_estop()
        finally:
            self.estopped = True
            self.state = Lifecycle.INACTIVE

    def on_estop(self) -> None:
        """The e-stop action. The default stops accepting commands (``on_deactivate``), never
        nothing; a backend with a real e-stop (hydraulics off) overrides it."""
        self.on_deactivate()

    def health_text(self) -> str:
        """Which sensor or frame made the health bad, for the fault event; "" if unknown."""
        return ""

    @classmethod
    def check_report(cls, settings: dict[str, Any], dt: float) -> list[str]:
        """Validate the backend settings beyond the schema, for ``rtht check``; lines to print."""
        return []

    def truth(self) -> tuple[float, float, float, float, float, float, float] | None:
        """With ``provides_truth`` (after configure): (x1, x2, f, x_r2, emu_x1, emu_x2, emu_f)
        for /rtht/sim; None otherwise."""
        return None
