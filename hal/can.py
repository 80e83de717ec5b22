"""The ``can`` backend: actuators and load cell on a CAN bus, via python-can and a DBC file.

Its settings model is :class:`CanConfig`, the rig file's ``can`` section; ``settings`` is that
section validated and dumped to a plain mapping, plus the rig's ``limits`` (see
``rtht.runner.backend_settings``). At configure time the DBC is loaded with cantools and every
mapped frame gets a precomputed integer codec (:class:`FrameCodec`), checked against cantools in
the tests; the cycle then does a handful of shifts and multiplies per frame, no dict, no
cantools call. Each cycle ``write`` sends the command frames and ``read`` drains what arrived
without blocking and keeps the latest value of every signal with its age.

Health, never a silently stale value: a data frame older than ``limits.stale_cycles`` (by
arrival, or by the command counter it echoes) sets STALE; a status heartbeat older than
``heartbeat_timeout_cycles`` sets MISSING; a frame with an unknown id or the wrong length counts
as malformed (MALFORMED beyond ``malformed_tolerance``); an error frame or a failed send sets
BUS_ERROR; a device status in fault sets DEVICE_FAULT; a value that stops changing for its
``frozen_cycles`` sets FROZEN. The loop's interlock (``Flag.SENSOR_HEALTH``) trips on any bit.

``can-emulated`` (:class:`EmulatedCanBackend`) is the same backend with the CAN rig emulator
(:mod:`sims.can_emulator`) beside it in the process, playing the rig's ``sim`` section and
stepped once after each write: deterministic offline runs of the whole CAN path. The real
backend's ``write`` knows nothing of it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

import can
import cantools
from pydantic import Field, model_validator

from hal.base import (
    ESTOP_CHAIN,
    Channel,
    Channels,
    CommandFrame,
    HalError,
    HardwareInterface,
    Health,
    NumericalPart,
    SensorFrame,
)
from hal.settings import FilePath, Finite, NonNegFloat, PositiveFloat, Settings

#: The sensor channels a map may name, in frame order; x1 and f (the interface) are required.
SENSOR_CHANNELS = {
    "x1": Channel("x1", "interface_displacement", "m", "interface actuator position"),
    "f": Channel("f", "interface_force", "N", "load cell"),
    "x2": Channel("x2", "monitor", "m", "specimen displacement (mass A)"),
    "x_r2": Channel("x_r2", "excitation_displacement", "m", "excitation actuator position"),
    "pressure": Channel("pressure", "monitor", "Pa", "hydraulic supply pressure"),
    ESTOP_CHAIN: Channel(ESTOP_CHAIN, "monitor", "1", "hardware e-stop chain: 1 closed, 0 open"),
}
#: The command channels, in frame order; u (the interface actuator) is required.
COMMAND_CHANNELS = {
    "u": Channel("u", "interface", "m", "interface actuator command"),
    "u_r2": Channel("u_r2", "excitation", "m", "excitation actuator command, plays r2"),
}
STATE_FAULT = 3  # device State values >= this are a fault (3 fault, 4 estop)
ROD_CHANNELS = ("x1", "x_r2")  # the actuators' rods, whose motion gates frozen_motion
_INF, _NINF = math.inf, -math.inf
MAX_DRAIN = 256  # frames handled per read; a babbling node cannot stall the cycle

# --- settings: the rig file's ``can`` section --------------------------------------------------


class CanSignalMap(Settings):
    """One HAL channel on one DBC signal: ``hal = sign * scale * dbc + offset`` (SI units).

    The load cell's sign convention lives here (``sign: -1`` for a compression-positive cell).
    ``frozen_cycles`` flags a sensor whose value stops changing for that many cycles (a stuck
    transducer); leave it unset for noise-free simulated sensors, which repeat at rest.
    ``frozen_motion`` (m) flags it only once an actuator rod (x1, or x_r2 where mapped) has
    also moved that far (max - min) while the value stood still: a load cell on the specimen
    must change as a rod moves it, while a noise-free emulated one repeats at rest
    (docs/can.md, "A stuck load cell").
    """

    signal: str = Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]*\.[A-Za-z_][A-Za-z0-9_]*$")
    scale: Finite = 1.0
    offset: Finite = 0.0
    sign: Literal[1, -1] = 1
    frozen_cycles: int | None = Field(default=None, ge=2)
    frozen_motion: PositiveFloat | None = None

    @model_validator(mode="after")
    def _nonzero(self) -> CanSignalMap:
        if self.scale == 0.0:
            raise ValueError("scale must not be zero")
        if self.frozen_motion is not None and self.frozen_cycles is None:
            raise ValueError("frozen_motion needs frozen_cycles")
        return self


class CanFaultsConfig(Settings):
    """Faults the CAN rig emulator injects (times in s from the emulator's first cycle)."""

    frame_loss_pct: float = Field(default=0.0, ge=0.0, le=100.0)
    seed: int = 0
    latency_cycles: int = Field(default=0, ge=0, le=1000)
    stuck_signal: (
        Literal["IF_Feedback.Position", "EX_Feedback.Position", "LC_Force.Force"] | None
    ) = None
    stuck_after: NonNegFloat = 0.0
    silence_after: NonNegFloat | None = None
    bus_off_after: NonNegFloat | None = None


class CanEmulatorConfig(Settings):
    """The CAN rig emulator (sims.can_emulator) playing the rig's ``sim`` section: in the
    controller's process with backend ``can-emulated``, or standalone (``rtht emulate-rig``)."""

    heartbeat_cycles: int = Field(default=10, ge=1)
    controller_timeout_cycles: int = Field(default=100, ge=1)
    load_cell_sign: Literal[1, -1] = -1  # the emulated cell reads compression positive
    faults: CanFaultsConfig = CanFaultsConfig()

    @model_validator(mode="before")
    @classmethod
    def _moved(cls, data: Any) -> Any:
        if isinstance(data, dict) and "in_process" in data:
            raise ValueError(
                "'in_process' is gone: backend 'can-emulated' runs the emulator in the "
                "controller's process, backend 'can' never does (rtht emulate-rig runs one apart)"
            )
        return data


class CanConfig(Settings):
    """The ``can`` backend: python-can bus, DBC file, signal map and health thresholds."""

    interface: str = Field(default="socketcan", min_length=1)
    channel: str | int = "can0"
    bitrate: int = Field(default=1_000_000, gt=0)
    fd: bool = False
    data_bitrate: int = Field(default=5_000_000, gt=0)  # CAN FD data phase (with fd only)
    options: dict[str, Any] = {}  # extra keyword arguments for can.Bus
    dbc: FilePath  # relative to the file that names it
    sync: bool = False
    heartbeat_cycles: int = Field(default=10, ge=1)
    heartbeat_timeout_cycles: int = Field(default=30, ge=1)
    answer_timeout: PositiveFloat = 1.0
    malformed_tolerance: int = Field(default=0, ge=0)
    sensors: dict[Literal["x1", "f", "x2", "x_r2", "pressure", "estop_chain"], CanSignalMap]
    commands: dict[Literal["u", "u_r2"], CanSignalMap]
    status: list[str] = ["IF_Status", "EX_Status", "LC_Status"]
    emulator: CanEmulatorConfig = CanEmulatorConfig()

    @model_validator(mode="before")
    @classmethod
    def _no_emulator(cls, data: Any) -> Any:
        if isinstance(data, dict) and data.get("emulator", 0) is None:
            return {k: v for k, v in data.items() if k != "emulator"}  # null: the defaults
        return data

    @model_validator(mode="after")
    def _channels(self) -> CanConfig:
        missing = [c for c in ("x1", "f") if c not in self.sensors]
        missing += [c for c in ("u",) if c not in self.commands]
        if missing:
            raise ValueError(f"map needs channels {missing}")
        rods = [c for c in ROD_CHANNELS if c in self.sensors]
        bad = [c for c in rods if self.sensors[c].frozen_motion is not None]
        if bad:
            raise ValueError(
                f"sensors.{bad[0]}.frozen_motion: it is the rods' ({', '.join(rods)}) motion, "
                "which gates the channels they drive (f, x2), not the rods themselves"
            )
        if "u_r2" not in self.commands and not self.sync:
            raise ValueError(
                "a map without u_r2 (one actuator) needs sync: true: without SYNC the devices "
                "sample on the excitation actuator's command frame, which it never sends"
            )
        return self

    def resolved(self, base: Path) -> CanConfig:
        """The DBC path made absolute, relative to ``base`` (the directory of the file)."""
        if Path(self.dbc).is_absolute():
            return self
        return self.model_copy(update={"dbc": str((Path(base) / self.dbc).resolve())})


# --- the backend -------------------------------------------------------------------------------


def load_dbc(path: str) -> cantools.database.can.Database:
    try:
        return cantools.database.load_file(path, database_format="dbc", strict=True)
    except FileNotFoundError:
        raise HalError(f"{path}: DBC file not found") from None
    except Exception as exc:  # cantools raises several parse error types
        raise HalError(f"{path}: cannot load DBC: {str(exc).splitlines()[0]}") from None


class FrameCodec:
    """Integer bit-field codec for one DBC message with Intel-order integer signals.

    ``decode(data)`` returns the physical values in DBC signal order; ``encode(values)`` the
    payload. Precomputed shifts, masks and scales make both a few integer operations, which
    is what keeps the per-cycle cost small; cantools remains the reference (tests compare).
    """

    def __init__(self, message: Any) -> None:
        self.name, self.frame_id, self.length = message.name, message.frame_id, message.length
        self.is_extended = message.is_extended_frame
        fields = []
        for sig in message.signals:
            if sig.byte_order != "little_endian" or sig.is_float or sig.multiplexer_ids:
                raise HalError(
                    f"DBC message {message.name}: signal {sig.name} must be an Intel-order "
                    "integer without multiplexing"
                )
            mask = (1 << sig.length) - 1
            sbit = 1 << (sig.length - 1) if sig.is_signed else 0
            lo, hi = (-sbit, sbit - 1) if sig.is_signed else (0, mask)
            fields.append(
                (sig.name, sig.start, mask, sbit, float(sig.scale), float(sig.offset), lo, hi)
            )
        self.fields = tuple(fields)
        self.index = {f[0]: i for i, f in enumerate(fields)}
        self.signals = {sig.name: sig for sig in message.signals}

    def message(self, fd: bool) -> can.Message:
        """A reusable frame for this message (zero payload), built once at configure time."""
        return can.Message(
            arbitration_id=self.frame_id,
            is_extended_id=self.is_extended,
            data=bytes(self.length),
            is_fd=fd,
            bitrate_switch=fd,
        )

    def decode(self, data: bytes | bytearray) -> list[float]:
        word = int.from_bytes(data, "little")
        out = []
        for _, start, mask, sbit, scale, offset, _, _ in self.fields:
            r = (word >> start) & mask
            if r & sbit:
                r -= sbit << 1
            out.append(r * scale + offset)
        return out

    def encode(self, values: Mapping[str, float]) -> bytes:
        """Payload for ``values`` (missing signals are 0); raw values saturate at the field."""
        word = 0
        for name, start, mask, _, scale, offset, lo, hi in self.fields:
            r = round((values.get(name, 0.0) - offset) / scale)
            r = lo if r < lo else hi if r > hi else r
            word |= (r & mask) << start
        return word.to_bytes(self.length, "little")


class _Rx:
    """A received message the backend listens to: decode slots, arrival cycle, echo counter."""

    __slots__ = (
        "codec",
        "name",
        "length",
        "slots",
        "counter",
        "arrived",
        "echo",
        "frames",
        "lost",
        "status",
    )

    def __init__(self, codec: FrameCodec, status: bool) -> None:
        self.codec, self.name, self.length, self.status = codec, codec.name, codec.length, status
        self.slots: tuple = ()
        self.counter: tuple[int, int] | None = None
        self.arrived = -(1 << 30)  # never
        self.echo = -1
        self.frames = self.lost = 0


class _Tx:
    """A command frame: one mapped position signal and the cycle counter."""

    __slots__ = ("msg", "length", "shift", "mask", "lo", "hi", "gain", "bias", "cshift")

    def __init__(self, codec: FrameCodec, signal: str, cal: Mapping[str, Any], fd: bool) -> None:
        _, start, mask, _, scale, offset, lo, hi = codec.fields[codec.index[signal]]
        sign, cscale, coffset = cal["sign"], cal["scale"], cal["offset"]
        # dbc = (hal - offset_cal) / (sign * scale_cal); raw = (dbc - offset_dbc) / scale_dbc
        self.gain = 1.0 / (sign * cscale * scale)
        self.bias = -coffset * self.gain - offset / scale
        self.shift, self.mask, self.lo, self.hi, self.length = start, mask, lo, hi, codec.length
        counter = codec.fields[codec.index["Counter"]] if "Counter" in codec.index else None
        self.cshift = counter[1] if counter is not None else -1
        self.msg = codec.message(fd)


def _cal_gain(sig_fields: tuple, cal: Mapping[str, Any]) -> tuple[float, float]:
    """(a, b) with hal = a * raw + b, folding the DBC scale/offset and the calibration."""
    _, _, _, _, scale, offset, _, _ = sig_fields
    k = cal["sign"] * cal["scale"]
    return k * scale, k * offset + cal["offset"]


def _split(ref: str) -> tuple[str, str]:
    msg, _, sig = ref.partition(".")
    return msg, sig


class CanBackend(HardwareInterface):
    """HAL backend over python-can; see the module docstring for the health rules."""

    settings_model = CanConfig
    section = "can"

    @classmethod
    def channels(cls, settings: dict[str, Any]) -> Channels:
        """The mapped channels: x1, f and u always, x2, x_r2 and u_r2 where the map has them."""
        commands = tuple(c for n, c in COMMAND_CHANNELS.items() if n in settings["commands"])
        sensors = tuple(c for n, c in SENSOR_CHANNELS.items() if n in settings["sensors"])
        if "u_r2" not in settings["commands"]:  # a rod without its actuator: watched only
            sensors = tuple(replace(c, role="monitor") if c.name == "x_r2" else c for c in sensors)
        return Channels(sensors, commands)

    def __init__(self, settings: dict[str, Any], dt: float) -> None:
        super().__init__(settings, dt)
        self.bus: can.BusABC | None = None
        self.counters = {
            "malformed": 0,
            "unknown_id": 0,
            "wrong_length": 0,
            "bus_errors": 0,
            "send_errors": 0,
            "bad_commands": 0,
        }
        self._detail = ""

    # --- configure time ----------------------------------------------------------------------

    def _build(self) -> None:
        st = self.settings
        self.db = db = load_dbc(st["dbc"])
        self.fd = bool(st["fd"])
        codecs: dict[str, FrameCodec] = {}

        def codec(name: str) -> FrameCodec:
            if name not in codecs:
                try:
                    codecs[name] = FrameCodec(db.get_message_by_name(name))
                except KeyError:
                    raise HalError(f"{st['dbc']}: no message {name!r} in the DBC") from None
            return codecs[name]

        def field(ref: str) -> tuple[FrameCodec, str]:
            msg, sig = _split(ref)
            c = codec(msg)
            if sig not in c.index:
                raise HalError(f"{st['dbc']}: message {msg} has no signal {sig!r}")
            return c, sig

        limits = st["limits"]
        self.stale = int(limits["stale_cycles"])
        stroke = float(limits["stroke"])
        names = self.sensors.names
        # The decode table: the declared sensors first, in frame order, then the status words.
        # It is the sensor frame's own list, so a decoded value is read without a copy.
        self.values = self.sensors.values = [math.nan] * len(names)
        rx: dict[int, _Rx] = {}
        slots: dict[int, list] = {}
        self.frozen: list[tuple[int, int, float]] = []  # (sensor, cycles, rods' motion)
        self.rods = tuple(c for c in ROD_CHANNELS if c in st["sensors"])
        for ch, cal in st["sensors"].items():
            c, sig = field(cal["signal"])
            entry = rx.setdefault(c.frame_id, _Rx(c, status=False))
            i = names.index(ch)
            a, b = _cal_gain(c.fields[c.index[sig]], cal)
            _, start, mask, sbit, _, _, _, _ = c.fields[c.index[sig]]
            if ch == "f":  # the tare is part of the force's calibration (on_tare)
                self._f_slot = (c.frame_id, len(slots.get(c.frame_id, ())), b)
                b -= self.force_tare
            slots.setdefault(c.frame_id, []).append((i, start, mask, sbit, a, b))
            if "Counter" in c.index:
                entry.counter = (c.fields[c.index["Counter"]][1], 0xFF)
            if cal.get("frozen_cycles"):
                motion = float(cal.get("frozen_motion") or 0.0)
                self.frozen.append((i, int(cal["frozen_cycles"]), motion))
        self.status_slots: list[tuple[_Rx, int, int]] = []
        for name in st["status"]:
            c = codec(name)
            for need in ("State", "Fault"):
                if need not in c.index:
                    raise HalError(f"{st['dbc']}: status message {name} needs signal {need}")
            entry = rx.setdefault(c.frame_id, _Rx(c, status=True))
            entry.status = True
            i_state, i_fault = len(self.values), len(self.values) + 1
            self.values += [math.nan, math.nan]
            for i, sig in ((i_state, "State"), (i_fault, "Fault")):
                _, start, mask, sbit, _, _, _, _ = c.fields[c.index[sig]]
                slots.setdefault(c.frame_id, []).append((i, start, mask, sbit, 1.0, 0.0))
            self.status_slots.append((entry, i_state, i_fault))
        for fid, entry in rx.items():
            entry.slots = tuple(slots.get(fid, ()))
        self.rx = rx
        self.data_rx = tuple(e for e in rx.values() if not e.status)
        self.tx = []
        for ch in (c.name for c in self.declared.commands):
            cal = st["commands"][ch]
            c, sig = field(cal["signal"])
            sgn = c.signals[sig]
            for end in (stroke, -stroke):
                dbc_value = (end - cal["offset"]) / (cal["sign"] * cal["scale"])
                lo = sgn.minimum if sgn.minimum is not None else -math.inf
                hi = sgn.maximum if sgn.maximum is not None else math.inf
                if not lo <= dbc_value <= hi:
                    raise HalError(
                        f"command {ch}: stroke limit {stroke} m maps to {dbc_value:g} "
                        f"outside {c.name}.{sig} range [{lo:g}, {hi:g}]"
                    )
            self.tx.append(_Tx(c, sig, cal, self.fd))
        self.tx = tuple(self.tx)
        self.sync = codec("SYNC") if st["sync"] else None
        self.ctrl = codec("CTRL_Enable")
        self._ctrl_cshift = self.ctrl.fields[self.ctrl.index["Counter"]][1]
        self._ctrl_state: tuple[int, int] | None = None
        self._ctrl_word = 0
        self._ctrl_msg = self.ctrl.message(self.fd)
        # built once; each cycle only its counter byte changes
        self._sync_msg = self.sync.message(self.fd) if self.sync is not None else None
        self.hb_cycles = int(st["heartbeat_cycles"])
        self.hb_timeout = int(st["heartbeat_timeout_cycles"])
        self.tolerance = int(st["malformed_tolerance"])

    def _open_bus(self) -> can.BusABC:
        st = self.settings
        kwargs: dict[str, Any] = dict(st["options"])
        kwargs.update(interface=st["interface"], channel=st["channel"], bitrate=st["bitrate"])
        if self.fd:
            kwargs.update(fd=True, data_bitrate=st["data_bitrate"])
        try:
            return can.Bus(**kwargs)
        except (
            can.CanError,
            OSError,
            ValueError,
            TypeError,
            ImportError,
            NotImplementedError,
        ) as e:
            raise HalError(f"cannot open CAN bus {st['interface']}:{st['channel']}: {e}") from None

    def on_configure(self) -> None:
        self._build()
        self.bus = self._open_bus()
        self._recv = self.bus.recv
        self._send = self.bus.send
        self._cycle = 0
        self._writes = 0
        self._last_counter = 0xFF  # no command yet: the echo is not checked until the first
        self._enable = 0
        self._estop = 0
        self._same = [0] * len(self.sensors.names)
        self._prev = [math.nan] * len(self.sensors.names)
        # each rod's range while a frozen_motion channel's value stood still, and the largest
        n = len(self.sensors.names)
        self._rod_slots = tuple(enumerate(self.sensors.names.index(c) for c in self.rods))
        self._lo = [[math.inf] * len(self.rods) for _ in range(n)]
        self._hi = [[-math.inf] * len(self.rods) for _ in range(n)]
        self._moved = [0.0] * n
        self._power_on_devices()
        self._await_devices()

    def _power_on_devices(self) -> None:
        """The devices on the bus are powered already; an emulated rig starts here."""

    def _await_devices(self) -> None:
        """Configure's check that the devices answer: every mapped frame arrives once."""
        deadline = time.monotonic() + float(self.settings["answer_timeout"])
        while True:
            waiting = [e.name for e in self.rx.values() if e.frames == 0]
            if not waiting:
                break
            left = deadline - time.monotonic()
            if left <= 0:
                self.close_bus()
                raise HalError(
                    f"CAN devices did not answer within {self.settings['answer_timeout']}"
                    f" s on {self.settings['interface']}:{self.settings['channel']}: "
                    f"no {', '.join(waiting)}"
                )
            msg = self._recv(min(left, 0.05))
            if msg is not None:
                self._handle(msg)
        self._update_health()

    # --- lifecycle ---------------------------------------------------------------------------

    def _send_ctrl(self) -> None:
        """CTRL_Enable with the current enable/e-stop bits and the cycle counter."""
        state = (self._enable, self._estop)
        if state != self._ctrl_state:  # re-encode only when the bits change (rare)
            self._ctrl_state = state
            self._ctrl_word = int.from_bytes(
                self.ctrl.encode({"Enable_IF": state[0], "Enable_EX": state[0], "EStop": state[1]}),
                "little",
            )
        msg = self._ctrl_msg
        word = self._ctrl_word | ((self._writes & 0xFF) << self._ctrl_cshift)
        msg.data = word.to_bytes(self.ctrl.length, "little")
        try:
            self._send(msg, 0.0)
        except can.CanError:
            self.counters["send_errors"] += 1

    def on_activate(self) -> None:
        self._enable = 1
        self._send_ctrl()

    def on_deactivate(self) -> None:
        self._enable = 0
        self._send_ctrl()

    def on_estop(self) -> None:
        """Tell every device to drop hydraulics now; the EStop bit stays set from here on."""
        if self.bus is None:
            return
        self._enable, self._estop = 0, 1
        for _ in range(3):  # a lost frame must not lose the e-stop
            self._send_ctrl()

    def close_bus(self) -> None:
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    def on_close(self) -> None:
        self.close_bus()

    # --- the cycle ---------------------------------------------------------------------------

    def _handle(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self.counters["bus_errors"] += 1
            return
        entry = self.rx.get(msg.arbitration_id)
        if entry is None or msg.is_extended_id != entry.codec.is_extended:
            if self._known(msg):
                return  # a frame of ours (another node's command, our own echo): not malformed
            self.counters["unknown_id"] += 1
            self.counters["malformed"] += 1
            return
        data = msg.data
        if len(data) != entry.length:
            self.counters["wrong_length"] += 1
            self.counters["malformed"] += 1
            return
        word = int.from_bytes(data, "little")
        values = self.values
        for i, start, mask, sbit, a, b in entry.slots:
            r = (word >> start) & mask
            if r & sbit:
                r -= sbit << 1
            values[i] = a * r + b
        if entry.counter is not None:
            echo = (word >> entry.counter[0]) & 0xFF
            if entry.frames and (echo - entry.echo) & 0xFF > 1:
                entry.lost += ((echo - entry.echo) & 0xFF) - 1
            entry.echo = echo
        entry.frames += 1
        entry.arrived = self._cycle

    def _known(self, msg: can.Message) -> bool:
        try:
            m = self.db.get_message_by_frame_id(msg.arbitration_id)
        except KeyError:
            return False
        return m.is_extended_frame == msg.is_extended_id

    def _update_health(self) -> int:
        cyc, health = self._cycle, 0
        stale, last, echoing = self.stale, self._last_counter, self._writes > 0
        for e in self.data_rx:
            age = cyc - e.arrived
            if echoing and e.counter is not None:
                lag = (last - e.echo) & 0xFF
                age = lag if lag > age else age
            if age > stale:
                health |= Health.STALE
        values = self.values
        for e, i_state, i_fault in self.status_slots:
            if cyc - e.arrived > self.hb_timeout:
                health |= Health.MISSING
            if values[i_state] >= STATE_FAULT or values[i_fault] != 0.0:
                health |= Health.DEVICE_FAULT
        c = self.counters
        if c["malformed"] > self.tolerance:
            health |= Health.MALFORMED
        if c["bus_errors"] or c["send_errors"]:
            health |= Health.BUS_ERROR
        same, prev, slots = self._same, self._prev, self._rod_slots
        for i, limit, motion in self.frozen:
            v = values[i]
            if v == prev[i]:
                same[i] += 1
            else:
                same[i] = 0
                prev[i] = v
            if not motion:
                if same[i] >= limit:
                    health |= Health.FROZEN
                continue
            lo, hi, reset, moved = self._lo[i], self._hi[i], same[i] == 0, 0.0
            for j, r in slots:  # each rod's range since the value last changed
                if reset:
                    lo[j], hi[j] = _INF, _NINF
                x = values[r]
                if x < lo[j]:  # a NaN (no frame yet) leaves the range as it was
                    lo[j] = x
                if x > hi[j]:
                    hi[j] = x
                if hi[j] - lo[j] > moved:
                    moved = hi[j] - lo[j]
            self._moved[i] = moved
            if same[i] >= limit and moved >= motion:
                health |= Health.FROZEN
        self.sensors.health = health
        if health and not self._detail:  # only on the way into a fault: off the normal path
            self._detail = self._explain()
        return health

    def _drain(self) -> None:
        """Every frame waiting (at most MAX_DRAIN) into the readings."""
        recv, handle = self._recv, self._handle
        for _ in range(MAX_DRAIN):
            msg = recv(0.0)
            if msg is None:
                break
            handle(msg)

    def read(self) -> SensorFrame:
        self._drain()
        self._update_health()
        self._cycle += 1
        return self.sensors

    def on_tare(self) -> None:
        """The force slot's offset is its calibration's less the tare (once configured)."""
        where = getattr(self, "_f_slot", None)
        if where is None:
            return
        fid, j, b = where
        entry = self.rx[fid]
        slots = list(entry.slots)
        i, start, mask, sbit, a, _ = slots[j]
        slots[j] = (i, start, mask, sbit, a, b - self.force_tare)
        entry.slots = tuple(slots)

    def read_holding(self) -> SensorFrame:
        """Between tests: the frames drained into the readings, the cycle count and health
        left alone (staleness is counted in a test's reads), for the at-rest check."""
        self._drain()
        return self.sensors

    def write(self, commands: CommandFrame) -> None:
        k = self._writes
        counter = k & 0xFF
        send = self._send
        for tx, value in zip(self.tx, commands.values, strict=True):
            if value - value != 0.0:  # NaN or inf: the interlock holds such; never send one
                self.counters["bad_commands"] += 1
                continue
            r = round(value * tx.gain + tx.bias)
            r = tx.lo if r < tx.lo else tx.hi if r > tx.hi else r
            word = (r & tx.mask) << tx.shift
            if tx.cshift >= 0:
                word |= counter << tx.cshift
            msg = tx.msg
            msg.data = word.to_bytes(tx.length, "little")
            try:
                send(msg, 0.0)
            except can.CanError:
                self.counters["send_errors"] += 1
        if self.sync is not None:
            self._send_sync(counter)
        self._last_counter = counter
        self._writes = k + 1
        if not k % self.hb_cycles:
            self._send_ctrl()

    def _send_sync(self, counter: int) -> None:
        msg = self._sync_msg
        msg.data = bytes((counter,))  # a new payload: a queued frame is never changed
        try:
            self._send(msg, 0.0)
        except can.CanError:
            self.counters["send_errors"] += 1

    def health_text(self) -> str:
        """Which frames made the health bad, as first seen (the cause of a trip)."""
        return self._detail

    def _explain(self) -> str:
        parts = []
        cyc, last = self._cycle, self._last_counter
        for e in self.data_rx:
            age = cyc - e.arrived
            if self._writes > 0 and e.counter is not None:
                age = max(age, (last - e.echo) & 0xFF)
            if age > self.stale:
                parts.append(f"{e.name} stale ({age} cycles > {self.stale})")
        for e, i_state, i_fault in self.status_slots:
            if cyc - e.arrived > self.hb_timeout:
                parts.append(f"{e.name} heartbeat missing ({cyc - e.arrived} cycles)")
            if self.values[i_state] >= STATE_FAULT or self.values[i_fault] != 0.0:
                parts.append(
                    f"{e.name} fault (state {self.values[i_state]:g}, "
                    f"bits {self.values[i_fault]:g})"
                )
        c = self.counters
        if c["malformed"] > self.tolerance:
            parts.append(
                f"{c['malformed']} malformed frames ({c['unknown_id']} unknown id, "
                f"{c['wrong_length']} wrong length)"
            )
        if c["bus_errors"] or c["send_errors"]:
            parts.append(
                f"bus error ({c['bus_errors']} error frames, {c['send_errors']} failed sends)"
            )
        for i, limit, motion in self.frozen:
            moved = self._moved[i]
            if self._same[i] >= limit and (not motion or moved >= motion):
                rods = "/".join(self.rods)
                while_moving = f" while a rod ({rods}) moved {moved * 1e3:.3g} mm" if motion else ""
                parts.append(
                    f"{self.sensors.names[i]} frozen for {self._same[i]} cycles{while_moving}"
                )
        return "; ".join(parts)

    # --- rtht check --------------------------------------------------------------------------

    @classmethod
    def check_settings(
        cls, settings: dict[str, Any], dt: float, part: NumericalPart | None = None
    ) -> None:
        """The DBC and the map, resolved as configure resolves them (no bus opened)."""
        cls(settings, dt)._build()

    @classmethod
    def check_report(cls, settings: dict[str, Any], dt: float) -> list[str]:
        """Validate the DBC and map, and report the bus load at this rate."""
        backend = cls(settings, dt)
        backend._build()
        return bus_load_lines(backend, dt)


def frame_bits(
    length: int, extended: bool, fd: bool, nominal: int, data: int
) -> tuple[float, float]:
    """(nominal, worst-case stuffed) frame time in nominal bit times, incl. 3 bits interframe.

    Classic CAN: 47 + 8n bits for an 11-bit id (67 + 8n for 29-bit), worst-case stuffing adds
    floor((34 + 8n - 1) / 4) (54 for 29-bit). CAN FD with bit-rate switch: about 30 bits at the
    nominal rate (arbitration, ACK, EOF, IFS), the rest at the data rate; an estimate.
    """
    if not fd:
        head = 67 if extended else 47
        body = 54 if extended else 34
        bits = head + 8 * length
        return float(bits), float(bits + (body + 8 * length - 1) // 4)
    arb = (49 if extended else 29) + 3
    crc = 17 if length <= 16 else 21
    data_bits = 1 + 4 + 8 * length + 4 + crc + (crc + 4) // 4
    ratio = nominal / data
    return arb + data_bits * ratio, arb + (arb - 3) // 4 + (
        data_bits + (5 + 8 * length) // 4
    ) * ratio


def bus_load_lines(backend: CanBackend, dt: float) -> list[str]:
    st = backend.settings
    nominal = int(st["bitrate"])
    data = int(st["data_bitrate"]) if backend.fd else nominal
    rows: list[tuple[str, int, float]] = []  # name, length, frames per cycle
    for tx in backend.tx:
        rows.append((backend.db.get_message_by_frame_id(tx.msg.arbitration_id).name, tx.length, 1))
    if backend.sync is not None:
        rows.append(("SYNC", backend.sync.length, 1))
    rows.append(("CTRL_Enable", backend.ctrl.length, 1 / backend.hb_cycles))
    for e in backend.rx.values():
        if e.status:
            period = backend.db.get_message_by_name(e.name).cycle_time or 10
            rows.append((e.name, e.length, min(1.0, dt * 1000.0 / period)))
        else:
            rows.append((e.name, e.length, 1))
    nom = worst = 0.0
    lines = []
    for name, length, per in rows:
        b, w = frame_bits(length, False, backend.fd, nominal, data)
        nom += b * per
        worst += w * per
        lines.append(f"  {name:<12} {length} B  {per * 1000 / (dt * 1000):7.0f} /s  {b:5.0f} bits")
    cycle_bits = nominal * dt
    mode = (
        f"CAN FD {nominal / 1e6:g}/{data / 1e6:g} Mbit/s"
        if backend.fd
        else (f"CAN 2.0 {nominal / 1e6:g} Mbit/s")
    )
    head = (
        f"bus load at {1 / dt:g} Hz on {mode}: {100 * nom / cycle_bits:.1f} % "
        f"({100 * worst / cycle_bits:.1f} % with worst-case bit stuffing)"
    )
    return [head, *lines]


class EmulatedCanBackend(CanBackend):
    """``can-emulated``: :class:`CanBackend` with the CAN rig emulator in lock step beside it.

    The emulator (``sims.can_emulator``) plays the rig's ``sim`` section on the same bus (use
    python-can's ``virtual`` interface) and is stepped once after each write, so a run is
    deterministic; its rig's truth is this backend's :meth:`truth` (``/rtht/sim``).
    """

    uses = ("sim",)
    provides_truth = True

    @classmethod
    def channels(cls, settings: dict[str, Any]) -> Channels:
        """The map's channels, which must be the emulated rig's: no excitation actuator in
        the map when the ``sim`` rig has none (its anchor would otherwise be commanded)."""
        declared = super().channels(settings)
        no_ex = settings["sim"].get("excitation_actuator", {}) is None
        mapped = set(settings["commands"]) | set(settings["sensors"])
        if no_ex and {"u_r2", "x_r2"} & mapped:
            raise HalError(
                "can-emulated: the sim rig has no excitation actuator (excitation_actuator: "
                "null), so the CAN map must not name u_r2 or x_r2"
            )
        return declared

    def __init__(self, settings: dict[str, Any], dt: float) -> None:
        super().__init__(settings, dt)
        self.emulator = None
        self._truth = None

    def _power_on_devices(self) -> None:
        from hal.sim import truth_getter
        from sims.can_emulator import CanRigEmulator

        self._truth = truth_getter(self.settings["sim"])
        try:
            self.emulator = CanRigEmulator(self.settings, self.settings["sim"], self.dt)
        except ValueError as exc:  # a rig model the loop rate cannot integrate
            self.close_bus()
            raise HalError(f"can-emulated: the sim rig: {exc}") from None
        except BaseException:
            self.close_bus()
            raise
        self.emulator.start()

    def write(self, commands: CommandFrame) -> None:
        super().write(commands)
        d = self.drive
        self.emulator.step(d.r1, d.r1_dot, d.xg_ddot, d.xg_ddot_next)

    @classmethod
    def check_settings(
        cls, settings: dict[str, Any], dt: float, part: NumericalPart | None = None
    ) -> None:
        """The map, and the sim rig the emulator plays (and its reference) built at ``dt``."""
        from hal.sim import check_sim_rig

        super().check_settings(settings, dt, part)
        check_sim_rig(settings["sim"], dt, part, "can-emulated: the sim rig")

    @classmethod
    def truth_fields(
        cls, settings: dict[str, Any], part: NumericalPart | None = None
    ) -> tuple[tuple[str, str], ...]:
        from hal.sim import truth_fields

        return truth_fields(settings["sim"], part)

    def prepare(self, part: NumericalPart) -> None:
        from hal.sim import prepare_reference

        if self.emulator is not None:
            prepare_reference(self.emulator.rig, self.settings["sim"], part)

    def truth(self):
        return self._truth(self.emulator.rig) if self.emulator is not None else None

    def close_bus(self) -> None:
        if self.emulator is not None:
            self.emulator.close()
            self.emulator = None
        super().close_bus()
