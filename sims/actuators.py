"""Transfer systems: what moves the specimen's attachment from the controller's command u.

Displacement-driven (``kinematic``): the rod's position follows u through a dynamic and is
imposed on the attachment; the load cell reads the specimen's restoring force.

- :class:`FirstOrder`: the paper's lag bandwidth / (s + bandwidth), or an ``ideal`` rod that
  reaches each command exactly at the next sample (a constant speed over the cycle); optional
  ``stroke`` (end stops) and ``velocity`` saturation.
- :class:`TransferFunction`: any strictly proper num(s) / den(s) from u to the rod.

Force-driven: :class:`ServoHydraulic`, the RTHS benchmark's servo-hydraulic actuator with
control-structure interaction (Silva et al. 2020; ``../shared/benchmarks``): an inner
displacement loop u_sv = g u - x, a servo-valve Q = a1β0 / (s² + β1 s + β2) u_sv and the
actuator's force F' = Q - a2 ẋ - a3 F, pushing the specimen, whose motion x closes both loops.
Its ``force_limit`` saturates F. The CSI is the specimen's own dynamics in x and ẋ.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

from sims.system import Builder, Lin, lin_add


@dataclass(frozen=True)
class FirstOrder:
    """A servo-hydraulic actuator under its inner position loop, the paper's kind (also the
    two-mass rig's, there without saturation).

    ``bandwidth`` (rad/s) gives the first-order lag bandwidth/(s + bandwidth), the paper's
    20/(s+20). ``ideal`` replaces the lag by a perfect transfer system: the rod moves at
    constant speed from where it is to the command within one cycle, so it reaches each command
    exactly at the next sample (a zero-order hold cannot be followed exactly by a rod of finite
    speed, and a ramp keeps the specimen's dampers free of impulses).
    """

    bandwidth: float = 20.0  # rad/s
    ideal: bool = False
    stroke: float | None = None  # m, end stops at ±stroke
    velocity: float | None = None  # m/s, rod speed saturation

    kinematic: ClassVar[Literal[True]] = True

    def __post_init__(self) -> None:
        if self.bandwidth <= 0.0:
            raise ValueError("the actuator's bandwidth must be positive")
        if self.ideal and (self.stroke is not None or self.velocity is not None):
            raise ValueError("an ideal actuator has no saturation")

    def build(self, b: Builder, u: str, dt: float) -> tuple[Lin, Lin]:
        """The rod's state and derivative; returns its displacement and velocity."""
        x = b.state("act_x")
        if self.ideal:  # constant speed from where it is to the command, over the cycle
            v = {b.held_value("act_vc", f"({u} - {x}) * {1.0 / dt!r}"): 1.0}
        else:
            v = {u: self.bandwidth, x: -self.bandwidth}
            if self.velocity is not None:
                lim = self.velocity
                rate = f"min(max({b.source(v)}, {-lim!r}), {lim!r})"
                v = {b.term("act_v", rate): 1.0}
            if self.stroke is not None:
                v = {end_stop(b, "act_vs", x, b.symbol("act_vr", v), self.stroke): 1.0}
                b.clamp(x, self.stroke)
        b.deriv(x, v)
        return {x: 1.0}, v


def end_stop(b: Builder, name: str, x: str, rate: str, limit: float) -> str:
    """A term: ``rate``, or 0 where ``x`` is at ±limit and ``rate`` would take it further."""
    lo, hi = -limit, limit
    src = f"0.0 if ({x} >= {hi!r} and {rate} > 0.0) or ({x} <= {lo!r} and {rate} < 0.0) else {rate}"
    return b.term(name, src)


@dataclass(frozen=True)
class TransferFunction:
    """num / den in descending powers of s, strictly proper (the rod has a velocity)."""

    num: tuple[float, ...]
    den: tuple[float, ...]

    kinematic: ClassVar[Literal[True]] = True

    def __post_init__(self) -> None:
        num, den = (
            np.trim_zeros(np.asarray(self.num, float), "f"),
            np.trim_zeros(np.asarray(self.den, float), "f"),
        )
        if len(den) < 2 or len(num) >= len(den) or not len(num):
            raise ValueError("the actuator's transfer function must be strictly proper")

    def build(self, b: Builder, u: str, dt: float) -> tuple[Lin, Lin]:
        num = np.trim_zeros(np.asarray(self.num, float), "f")
        den = np.trim_zeros(np.asarray(self.den, float), "f")
        num, den = num / den[0], den / den[0]
        n = len(den) - 1
        num = np.concatenate([np.zeros(n - len(num)), num])[::-1]  # ascending: n0 + n1 s + ...
        a = den[1:][::-1]  # ascending: a0 + a1 s + ... + s^n
        xs = [b.state(f"act_x{i}") for i in range(n)]  # controllable canonical form
        for i in range(n - 1):
            b.deriv(xs[i], {xs[i + 1]: 1.0})
        last = lin_add((1.0, {u: 1.0}), *((-a[i], {xs[i]: 1.0}) for i in range(n)))
        b.deriv(xs[-1], last)
        x = {xs[i]: num[i] for i in range(n) if num[i] != 0.0}
        v = lin_add(*((num[i], {xs[i + 1]: 1.0}) for i in range(n - 1)), (num[-1], last))
        return x, v


@dataclass(frozen=True)
class ServoHydraulic:
    """The benchmark's nominal actuator (Silva et al. 2020) unless told otherwise."""

    g: float = 1.0261
    a1b0: float = 2.1283e13
    a2: float = 4.2297e6
    a3: float = 3.3
    beta1: float = 425.0
    beta2: float = 9.9976e4
    force_limit: float | None = None  # N, |F| saturates there

    kinematic: ClassVar[Literal[False]] = False

    def build(self, b: Builder, u: str, x: Lin, v: Lin) -> Lin:
        """The valve and force states, driven by u and the attachment's x and ẋ; returns
        the force F on the specimen."""
        q, qd, f = b.state("hyd_q"), b.state("hyd_qd"), b.state("hyd_f")
        b.deriv(q, {qd: 1.0})
        b.deriv(qd, lin_add((1.0, {qd: -self.beta1, q: -self.beta2, u: self.a1b0 * self.g}),
                            (-self.a1b0, x)))  # fmt: skip
        rate = lin_add((1.0, {q: 1.0, f: -self.a3}), (-self.a2, v))
        if self.force_limit is None:
            b.deriv(f, rate)
            return {f: 1.0}
        lim = self.force_limit
        b.deriv(f, {end_stop(b, "hyd_fs", f, b.symbol("hyd_fr", rate), lim): 1.0})
        b.clamp(f, lim)  # the force state itself stays within ±lim
        return {f: 1.0}

    def transfer_function(self, m: float, c: float, k: float) -> tuple[np.ndarray, np.ndarray]:
        """u -> x on an SDOF specimen (m, c, k), fifth order: the benchmark notes' plant,
        g a1β0 / ([(s + a3)(m s² + c s + k) + a2 s](s² + β1 s + β2) + a1β0)."""
        inner = np.polyadd(np.polymul([1.0, self.a3], [m, c, k]), [self.a2, 0.0])
        den = np.polyadd(np.polymul(inner, [1.0, self.beta1, self.beta2]), [self.a1b0])
        return np.array([self.g * self.a1b0]), den


Actuator = FirstOrder | TransferFunction | ServoHydraulic
