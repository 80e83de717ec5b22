"""The ``sim`` backend: the simulated hydraulic rig from :mod:`sims` behind the HAL contract.

Its settings model is :class:`SimRigConfig`, the rig file's ``sim`` section (also what the CAN
rig emulator plays, and what replay recomputes the emulated system from). ``settings`` is that
section validated and dumped to a plain mapping, plus the rig's ``limits``. The rig is
integrated in ``write``, so ``read`` at the next cycle returns the sensors at that cycle's
deadline.

Faults (``settings["faults"]``) are injected here, not in :mod:`sims`, which stays pure physics.
Each is scheduled at a cycle counted from :meth:`activate` (test time ``t`` -> cycle
``K = round(t / dt)``) and acts on the ``read`` of that cycle (docs/faults.md):

- ``stall``: ``read`` blocks for ``duration`` (a hung sensor read), ``repeat`` times,
  ``period`` apart (default: every cycle);
- ``nan_force``: the force reading is NaN for ``duration`` (default: to the end);
- ``force_spike``: the force reading is replaced by ``value`` for ``duration``;
- ``stale_sensor``: the channel's reading at K is its last fresh one and repeats from then on;
  once it is older than ``limits.stale_cycles`` (from K + stale_cycles + 1) the health gets
  STALE, as the CAN backend reports an old frame;
- ``stuck_actuator``: the interface rod freezes where it is (``SimulatedRig.stick_interface``).

``read`` costs one int compare while no fault is due or active; a cycle with a fault due or
active takes the slow path.
"""

from __future__ import annotations

import dataclasses
import math
import time
from operator import attrgetter
from typing import Annotated, Any, Literal

from pydantic import Field, create_model

from hal.base import Channel, Channels, CommandFrame, HardwareInterface, Health, SensorFrame
from hal.settings import Finite, NonNegFloat, PositiveFloat, Settings
from sims.rig import SUBSTEPS, Actuator, EmulatedPart, Noise, Specimen, build_rig

# --- settings: the rig file's ``sim`` section --------------------------------------------------
# Physical defaults come from sims (the reference rig, the paper's actuators): one source.


class ActuatorConfig(Settings):
    bandwidth: PositiveFloat = Actuator.bandwidth
    ideal: bool = Actuator.ideal


def _physical(name: str, part: type, doc: str) -> type[Settings]:
    """The settings model of one of sims' physical parts: its fields, masses positive, the
    rest (stiffnesses, dampings) non-negative, the defaults sims' own (the reference rig's)."""
    fields: dict[str, Any] = {
        f.name: (PositiveFloat if f.name.startswith("m_") else NonNegFloat, f.default)
        for f in dataclasses.fields(part)
    }
    return create_model(name, __base__=Settings, __doc__=doc, __module__=__name__, **fields)


SpecimenConfig = _physical("SpecimenConfig", Specimen, "The simulated specimen (c, mass A, a).")
EmulatedConfig = _physical("EmulatedConfig", EmulatedPart, "The emulated system's mass B (B, b).")


class NoiseConfig(Settings):
    """Peak amplitudes of uniform white noise added to the displacement and force sensors."""

    displacement: NonNegFloat = Noise.displacement
    force: NonNegFloat = Noise.force
    seed: int = Noise.seed


class StallFault(Settings):
    """Block the backend's ``read`` for ``duration`` seconds in the cycle at test time ``t``:
    a hung sensor read, to exercise deadline handling. ``repeat`` stalls, ``period`` seconds
    apart (default one cycle: back to back), make a burst of missed deadlines."""

    kind: Literal["stall"]
    t: NonNegFloat
    duration: Annotated[float, Field(gt=0.0, le=60.0, allow_inf_nan=False)]
    repeat: int = Field(default=1, ge=1, le=100_000)
    period: PositiveFloat | None = None


class NanForceFault(Settings):
    """The force reading is NaN from ``t`` for ``duration`` seconds (unset: to the end)."""

    kind: Literal["nan_force"]
    t: NonNegFloat
    duration: PositiveFloat | None = None


class ForceSpikeFault(Settings):
    """The force reading is replaced by ``value`` (N, not added to it) for ``duration`` s."""

    kind: Literal["force_spike"]
    t: NonNegFloat
    duration: PositiveFloat
    value: Finite


class StaleSensorFault(Settings):
    """The channel's reading stops updating at ``t`` (``all``: every sensor); the health gets
    STALE once the value is older than ``limits.stale_cycles``, as a real backend reports it."""

    kind: Literal["stale_sensor"]
    t: NonNegFloat
    channel: Literal["x1", "f", "all"]


class StuckActuatorFault(Settings):
    """The actuator's rod freezes where it is at ``t`` (a seized servo valve), to the end."""

    kind: Literal["stuck_actuator"]
    t: NonNegFloat
    actuator: Literal["interface"]


SimFault = Annotated[
    StallFault | NanForceFault | ForceSpikeFault | StaleSensorFault | StuckActuatorFault,
    Field(discriminator="kind"),
]


class SimRigConfig(Settings):
    """The simulated rig: the sim backend's settings, and what the CAN rig emulator plays."""

    specimen: SpecimenConfig = SpecimenConfig()
    emulated: EmulatedConfig | None = EmulatedConfig()
    interface_actuator: ActuatorConfig = ActuatorConfig()
    # null: a one-actuator rig, spring/damper a anchored to the floor (no u_r2, no r2)
    excitation_actuator: ActuatorConfig | None = ActuatorConfig()
    substeps: int = Field(default=SUBSTEPS, ge=1, le=1000)
    noise: NoiseConfig = NoiseConfig()
    faults: list[SimFault] = []  # injected by the sim backend (here), never by sims


# --- the backend -------------------------------------------------------------------------------

_NEVER = 1 << 62
_CHANNELS = {"x1": (0,), "f": (1,), "all": (0, 1, 2, 3)}  # sensor frame indices

SENSORS = (
    Channel("x1", "interface_displacement", "m", "interface actuator rod (spring c's end)"),
    Channel("f", "interface_force", "N", "load cell: spring/damper c on the interface"),
    Channel("x2", "monitor", "m", "mass A"),
    Channel("x_r2", "excitation_displacement", "m", "excitation actuator (a) rod"),
)
INTERFACE = Channel("u", "interface", "m", "interface actuator (b) command")
EXCITATION = Channel("u_r2", "excitation", "m", "excitation actuator (a) command, plays r2")


def cycles_of(seconds: float, dt: float) -> int:
    """Seconds -> whole cycles, saturating at "never" (a fault beyond any test)."""
    n = seconds / dt
    return int(round(n)) if n < _NEVER else _NEVER


def fault_schedule(settings: dict[str, Any], dt: float) -> list[tuple[int, int, str, Any]]:
    """Every fault's actions as (cycle, fault index, action, argument), in cycle order.

    Actions: ``stall`` (seconds), ``force`` (value on), ``force_off``, ``freeze`` (channels),
    ``stick``. A fault with a duration lasts at least one cycle.
    """
    events: list[tuple[int, int, str, Any]] = []
    for i, f in enumerate(settings.get("faults") or []):
        k, kind = cycles_of(f["t"], dt), f["kind"]
        if kind == "stall":
            period = max(1, cycles_of(f.get("period") or dt, dt))
            events += [
                (k + j * period, i, "stall", f["duration"]) for j in range(f.get("repeat", 1))
            ]
        elif kind in ("nan_force", "force_spike"):
            value = math.nan if kind == "nan_force" else float(f["value"])
            events.append((k, i, "force", value))
            if f.get("duration") is not None:
                events.append((k + max(1, cycles_of(f["duration"], dt)), i, "force_off", None))
        elif kind == "stale_sensor":
            events.append((k, i, "freeze", _CHANNELS[f["channel"]]))
        elif kind == "stuck_actuator":
            events.append((k, i, "stick", f["actuator"]))
        else:  # pragma: no cover - the config schema admits only the kinds above
            raise ValueError(f"unknown sim fault kind {kind!r}")
    return sorted((e for e in events if e[0] < _NEVER), key=lambda e: (e[0], e[1]))


def truth_fields(settings: dict[str, Any]) -> tuple[tuple[str, str], ...]:
    """/rtht/sim of a simulated rig (a ``sim`` section): its true values, and the emulated
    whole system's where the rig has one. Shared with the CAN rig emulator (``can-emulated``)."""
    fields = [
        ("x1", "m, true interface displacement"),
        ("x2", "m, true displacement of mass A"),
        ("f", "N, true interface force on the numerical substructure"),
    ]
    if settings.get("excitation_actuator", {}) is not None:
        fields.append(("x_r2", "m, true displacement of the r2 actuator"))
    if settings.get("emulated", {}) is not None:
        fields += [
            ("emu_x1", "m, emulated (whole) system: displacement of mass B"),
            ("emu_x2", "m, emulated (whole) system: displacement of mass A"),
            ("emu_f", "N, emulated (whole) system: force of spring/damper c on mass B"),
        ]
    return tuple(fields)


def truth_getter(settings: dict[str, Any]) -> attrgetter:
    """``getter(rig)`` -> the truth tuple: the SimulatedRig attributes of the truth fields'
    names, in one C call a cycle."""
    return attrgetter(*(n for n, _ in truth_fields(settings)))


class SimBackend(HardwareInterface):
    settings_model = SimRigConfig
    provides_truth = True

    @classmethod
    def channels(cls, settings: dict[str, Any]) -> Channels:
        """x1, f, x2 and u; x_r2 and u_r2 too unless the rig has no excitation actuator."""
        if settings.get("excitation_actuator", {}) is not None:
            return Channels(SENSORS, (INTERFACE, EXCITATION))
        return Channels(SENSORS[:3], (INTERFACE,))

    @classmethod
    def truth_fields(cls, settings: dict[str, Any]) -> tuple[tuple[str, str], ...]:
        return truth_fields(settings)

    def on_configure(self) -> None:
        self.rig = build_rig(self.settings, self.dt)
        self._two = self.rig.has_excitation
        self._truth = truth_getter(self.settings)
        self.stale_cycles = int(self.settings["limits"]["stale_cycles"])
        self._schedule = fault_schedule(self.settings, self.dt)
        self._sample()
        self.on_activate()

    def on_activate(self) -> None:
        self._k = 0  # cycles since activate: the fault clock
        self._next_fault = 0
        self._forces: list[tuple[int, float]] = []  # active force overrides, latest last
        self._frozen: dict[str, tuple[float, int]] = {}  # channel -> (value, last fresh cycle)
        self.rig.stick_interface(False)
        self.sensors.health = 0
        self._detail = ""
        self._next_fault_k = self._schedule[0][0] if self._schedule else _NEVER

    def _apply_faults(self) -> None:
        """Start the faults due at this cycle and impose the active ones (off the fast path)."""
        sched, k, s = self._schedule, self._k, self.sensors
        while self._next_fault < len(sched) and sched[self._next_fault][0] <= k:
            _, i, action, arg = sched[self._next_fault]
            if action == "stall":
                time.sleep(arg)
            elif action == "force":
                self._forces.append((i, arg))
            elif action == "force_off":
                self._forces = [f for f in self._forces if f[0] != i]
            elif action == "freeze":
                for ch in arg:
                    if ch < len(s.values) and ch not in self._frozen:
                        self._frozen[ch] = (math.nan, k)  # value taken below, after overrides
            elif action == "stick":
                self.rig.stick_interface(True)
            self._next_fault += 1
        if self._forces:
            s.values[1] = self._forces[-1][1]
        health, stale = 0, []
        values = s.values
        for ch, (value, fresh) in self._frozen.items():  # ch: a sensor index
            if fresh == k:
                self._frozen[ch] = (values[ch], k)
                continue
            values[ch] = value
            if k - fresh > self.stale_cycles:
                health |= Health.STALE
                name = SENSORS[ch].name
                stale.append(f"{name} stale ({k - fresh} cycles > {self.stale_cycles})")
        if health and not self._detail:
            self._detail = ", ".join(stale)
        s.health = health
        nxt = self._next_fault
        if self._forces or self._frozen:
            self._next_fault_k = k + 1  # still active: take this path again next cycle
        else:
            self._next_fault_k = sched[nxt][0] if nxt < len(sched) else _NEVER

    def _sample(self) -> None:
        rig, v = self.rig, self.sensors.values
        v[0], v[1], v[2] = rig.x1_meas, rig.f_meas, rig.x2_meas
        if self._two:
            v[3] = rig.x_r2

    def read(self) -> SensorFrame:
        if self._k >= self._next_fault_k:
            self._apply_faults()
        return self.sensors

    def write(self, commands: CommandFrame) -> None:
        c, d = commands.values, self.drive
        self.rig.step(c[0], c[1] if self._two else 0.0, d.r1, d.r1_dot)
        self._sample()
        self._k += 1

    def health_text(self) -> str:
        """The stale channels, as first seen (the cause of a trip); "" while healthy."""
        return self._detail

    def on_estop(self) -> None:
        """Hydraulics off: both rods lock where they are; later commands move nothing."""
        self.rig.hydraulics_off()

    def truth(self) -> tuple[float, ...]:
        return self._truth(self.rig)
