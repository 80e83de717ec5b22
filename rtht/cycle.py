"""One cycle of a hybrid test: read -> model -> control -> limits -> write -> record.

Everything is built in :class:`Cycle`'s constructor (configure time): the discretized model,
the controller, the excitation table and the interlock thresholds. :meth:`Cycle.step` is the
hot path, plain Python on floats, exactly as the real-time loop runs it; only the pacing around
it differs between ``rtht sim`` and ``--realtime``.
"""

from __future__ import annotations

import math
from time import perf_counter_ns
from typing import Protocol

from hal import CommandFrame, HardwareInterface
from rtht.config import ConfigError, RigConfig, TestConfig
from rtht.control import make_compensator
from rtht.excitation import ExcitationTable
from rtht.log.schema import CYCLE_FIELDS
from rtht.model import NumericalModel, NumericalSubstructure
from rtht.safety import Flag, Interlocks, State


class Recorder(Protocol):
    """Where cycle records go: an MCAP writer directly, or the shared-memory log ring.
    ``cycle`` takes the /rtht/cycle fields by name (rtht.log.schema.CYCLE_FIELDS), keyword
    only: a missing, unknown or misspelt field is a TypeError at the first cycle."""

    def cycle(self, **fields: float) -> None: ...

    def sim(self, seq: int, truth: tuple[float, ...]) -> None: ...


def cycle_count(duration: float, dt: float) -> int:
    return max(1, int(math.floor(duration / dt + 1e-9)))


class Cycle:
    """A configured test on a configured HAL, stepped once per deadline."""

    def __init__(
        self,
        test: TestConfig,
        rig: RigConfig,
        hal: HardwareInterface,
        duration: float | None = None,
        recorder: Recorder | None = None,
    ) -> None:
        self.dt = dt = 1.0 / rig.loop.rate_hz
        self.n_cycles = cycle_count(duration if duration is not None else test.duration, dt)
        self.hal = hal
        self.recorder: Recorder = recorder  # set before the first step
        self.model: NumericalSubstructure = NumericalModel(test.substructure, dt)
        compensator = make_compensator(test.controller, dt)
        self.controller = ctrl = compensator.law
        unloggable = set(ctrl.fields) - set(CYCLE_FIELDS)
        if unloggable:  # the version-1 record has a column for each field it may declare
            raise ConfigError(f"controller {test.controller.kind}: no log field for {unloggable}")
        self._command = compensator.command  # the law and its stages
        self.excitation = ExcitationTable(test.excitation.r1, test.excitation.r2, dt, self.n_cycles)
        self.interlocks = Interlocks(rig.limits, dt, adaptive=bool(ctrl.adaptive))
        self.commands = CommandFrame()
        self.state = State.RUNNING
        self.trip_flags = 0
        self.trip_values: dict[str, float] = {}
        self.with_truth = hal.provides_truth  # the backend's declaration: /rtht/sim or not
        self._u_prev = self._u_r2_prev = 0.0
        # Sequencing (the daemon): the test runs relative to the actuators' hold position,
        # and its records follow ramp-in records. Zero for ``rtht sim``: no change there.
        self.hold_u = self.hold_u_r2 = 0.0
        self.seq0 = 0

    def set_hold(self, hold_u: float, hold_u_r2: float, seq0: int) -> None:
        """Run relative to the hold offsets, the first running record being ``seq0``."""
        self.hold_u, self.hold_u_r2, self.seq0 = hold_u, hold_u_r2, seq0
        self._u_prev, self._u_r2_prev = hold_u, hold_u_r2

    @property
    def last_command(self) -> tuple[float, float]:
        """The commands last written to the HAL (absolute)."""
        return self._u_prev, self._u_r2_prev

    def record_trip(
        self, flags: int, t: float, u: float, u_r2: float, x_meas: float, f_meas: float,
        x_num: float, k: float, kr: float, health: int,
    ) -> None:
        """Keep what tripped and the values that tripped it, for the fault event (rare)."""
        self.trip_flags = flags
        self.trip_values = {
            "t": t, "u": u, "u_r2": u_r2, "x_meas": x_meas, "f_meas": f_meas, "x_num": x_num,
            "k": k, "kr": kr, "health": float(health),
        }  # fmt: skip

    def record_hold_trip(self, flags: int, seq: int, u: float, u_r2: float) -> None:
        """A trip in a hold or ramp cycle: the model is frozen, the commands were the ramp's."""
        s, ctrl = self.hal.sensors, self.controller
        self.record_trip(
            flags, (seq - self.seq0) * self.dt, u, u_r2, s.x1, s.f, self.model.x + self.hold_u,
            ctrl.k, ctrl.kr, s.health,
        )  # fmt: skip

    def step_hold(
        self, seq: int, u: float, u_r2: float, state: int, lateness: float, t_wake_ns: int
    ) -> int:
        """A cycle outside the running phase (ramp-in, ramp-out, fault ramp, hold): the model
        is frozen, the commands come from the caller's ramp. Returns the sensor trip flags."""
        hal, model, ctrl = self.hal, self.model, self.controller
        s = hal.read()
        if self.with_truth:
            self.recorder.sim(seq, hal.truth())
        flags = self.interlocks.check_sensors(s.x1, s.f, s.health)
        if self.interlocks.beyond_stroke(u, u_r2):  # never expected: ramps stay in stroke
            flags |= Flag.STROKE_COMMAND
            u, u_r2 = self._u_prev, self._u_r2_prev
        if lateness > self.dt:
            flags |= Flag.LATE
        k = seq - self.seq0
        exc = self.excitation
        r1 = exc.r1[exc.index(k)]
        cmd = self.commands
        cmd.u, cmd.u_r2, cmd.r1, cmd.r1_dot = u, u_r2, r1, 0.0
        hal.write(cmd)
        compute = (perf_counter_ns() - t_wake_ns) * 1e-9
        self._u_prev, self._u_r2_prev = u, u_r2
        self.recorder.cycle(
            seq=seq,
            t=k * self.dt,
            lateness=lateness,
            compute=compute,
            state=state,
            flags=flags,
            r1=r1,
            r2=u_r2 - self.hold_u_r2,
            x_num=model.x + self.hold_u,
            v_num=model.v,
            r_prime=ctrl.r_prime,
            x_meas=s.x1,
            f_meas=s.f,
            x2_meas=s.x2,
            u=u,
            u_r2=u_r2,
            k=ctrl.k,
            kr=ctrl.kr,
            y_e=ctrl.y_e,
        )
        return flags

    def step(self, k: int, lateness: float, t_wake_ns: int) -> int:
        """Run cycle k; return its trip flags (0 when every limit holds)."""
        hal, model, ctrl, exc = self.hal, self.model, self.controller, self.excitation
        s = hal.read()
        h, seq = self.hold_u, k + self.seq0
        x_abs, f_meas, health = s.x1, s.f, s.health
        x_meas = x_abs - h  # the model and controller work relative to hold
        if self.with_truth:
            self.recorder.sim(seq, hal.truth())
        x_num, v_num = model.x, model.v
        i = k - exc.k0  # the excitation block holds samples k0 .. k0 + last
        r1 = exc.r1[i]
        model.advance(r1, exc.r1_dot[i], 0.0, f_meas)  # no ground motion until it has a channel
        u = self._command(x_num, x_meas, r1, exc.r1[i + 1], model.x, model.v) + h
        u_r2 = exc.r2[i + 1] + self.hold_u_r2
        gk, gkr = ctrl.k, ctrl.kr
        x_num += h  # logged and checked in rig coordinates, like every position
        trip = self.interlocks.check(
            u, self._u_prev, u_r2, self._u_r2_prev, x_abs, f_meas, x_num, gk, gkr, health
        )
        flags = trip
        if trip:
            self.record_trip(trip, k * self.dt, u, u_r2, x_abs, f_meas, x_num, gk, gkr, health)
            u, u_r2 = self._u_prev, self._u_r2_prev  # never send the offending command
            self.state = State.FAULT_STOP
        if lateness > self.dt:
            flags |= Flag.LATE
        cmd = self.commands
        cmd.u, cmd.u_r2, cmd.r1, cmd.r1_dot = u, u_r2, r1, exc.r1_dot[i]
        hal.write(cmd)
        compute = (perf_counter_ns() - t_wake_ns) * 1e-9
        self._u_prev, self._u_r2_prev = u, u_r2
        self.recorder.cycle(
            seq=seq,
            t=k * self.dt,
            lateness=lateness,
            compute=compute,
            state=int(self.state),
            flags=flags,
            r1=r1,
            r2=exc.r2[i],
            x_num=x_num,
            v_num=v_num,
            r_prime=ctrl.r_prime,
            x_meas=x_abs,
            f_meas=f_meas,
            x2_meas=s.x2,
            u=u,
            u_r2=u_r2,
            k=gk,
            kr=gkr,
            y_e=ctrl.y_e,
        )
        if i + 2 > exc.last:  # the next cycle needs samples k+1, k+2: after the write
            exc.fill(k + 1)
        return trip
