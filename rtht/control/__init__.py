"""Transfer-system compensators: direct, substructuring MCS, MCS with modified demand, the RTHS
benchmark's PI + phase lead, model-based feedforward and adaptive time series (ATS), each
followed by its configured stages (gain, discrete transfer function, polynomial extrapolation).

Every controller sees, at cycle k: the numerical model's interface displacement at t_k (the
reference for the tracking error), the measured interface displacement at t_k, and the model's
demand for t_k+1, which is what the command held over [t_k, t_k+1] should reach. The adaptive
laws (paper eqs. 7-9, 16-17) are the continuous ones sampled at t_k with the integral as a sum
of y_e * x * dt:

    y_e = C_e (x_num - x)            K  = K(0)  + alpha * sum(y_e x dt)  + beta * y_e x
    u   = K x + K_r r                K_r = K_r(0) + alpha * sum(y_e r dt) + beta * y_e r

with r = r1 for ``mcs`` and r = r' = (x_num' + a_m x_num) / b_m for ``mcsmd`` (docs/design.md:
b_m/(s+a_m) r' = x_num, from the model's own state).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import ClassVar

from rtht.config import (
    ConfigError,
    ControllerConfig,
    ExtrapolationStage,
    GainStage,
    Stage,
    strip_zeros,
)
from rtht.control.blocks.ats import ATSIdentifier
from rtht.control.blocks.discrete import DiscreteTF, tustin, zoh
from rtht.control.blocks.extrapolation import PolynomialExtrapolator
from sims.linear import define

NAN = float("nan")


class Controller(ABC):
    """A compensator: the feedback law of one ``kind``, then its configured stages.

    Declarations the rest of rtht works from (never from ``kind``):
    - ``fields``: the values it logs, as attributes of the same name (MCS/MCSMD: ``k``,
      ``kr``, ``y_e``, ``r_prime``); a field it does not have is logged as NaN;
    - ``adaptive``: the parameters it adapts online, which the interlocks bound by
      ``limits.gain_bound`` (MCS: K and K_r); none, no gain interlock.
    """

    fields: ClassVar[tuple[str, ...]] = ()
    adaptive: ClassVar[tuple[str, ...]] = ()
    #: whether its demand is the base motion r1 (MCS): a model without a base has none
    needs_base: ClassVar[bool] = False
    #: what each field is, with its unit: the comment of its line in the log's schema
    field_docs: ClassVar[dict[str, str]] = {
        "k": "adaptive gain K (dimensionless)",
        "kr": "adaptive gain K_r (dimensionless)",
        "y_e": "C_e times the tracking error",
        "r_prime": "m, MCSMD demand r'",
    }

    def __init__(self, cfg: ControllerConfig, dt: float) -> None:
        self.cfg, self.dt = cfg, dt
        self.k = self.kr = self.r_prime = NAN
        self.y_e = NAN
        self.reset()

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Back to the configured initial state (gains, integrals, remembered demand)."""

    @abstractmethod
    def command(
        self,
        x_num: float,
        x_meas: float,
        r1: float,
        r1_next: float,
        x_next: float,
        v_next: float,
        a_next: float = 0.0,
    ) -> float:
        """The interface actuator's command for [t_k, t_k+1], relative to hold: from the
        model's displacement at t_k (``x_num``, the tracking reference), the measured one
        (``x_meas``), the base-motion demand at t_k and t_k+1 (``r1``, ``r1_next``) and the
        model's next displacement, velocity and acceleration (``x_next``, ``v_next``,
        ``a_next``: what the command should reach). Stages apply after it
        (:class:`Compensator`)."""


_ARGS = "x_num, x_meas, r1, r1_next, x_next, v_next, a_next"


def stage_step(stage: Stage, dt: float) -> Callable[[float], float] | tuple[float, float]:
    """A stage as configured: ``(gain, offset)`` for a gain (composed into neighbours), else
    the ``step(u) -> u'`` of its discrete block, built now (discretized at the loop rate)."""
    if isinstance(stage, GainStage):
        return stage.gain, stage.offset
    if isinstance(stage, ExtrapolationStage):
        return PolynomialExtrapolator(stage.order, stage.delay, dt).step
    num, den = stage.num, stage.den
    if stage.domain == "s":
        num, den = (tustin if stage.method == "tustin" else zoh)(num, den, dt)
    return DiscreteTF(num, den).step


class Compensator:
    """The controller's law followed by its stages: what the cycle calls.

    With no stage it is the law's own bound method (no call added to the hot path); with
    stages, one function generated for the chain (``u = law(...)``, then each stage in
    order, neighbouring gains folded into one multiply-add): no loop, no per-cycle object."""

    def __init__(self, law: Controller, stages: list[Stage], dt: float) -> None:
        self.law = law
        if not stages:
            self.command = law.command
            return
        steps: list[Callable[[float], float] | tuple[float, float]] = []
        for st in stages:
            step = stage_step(st, dt)
            if isinstance(step, tuple) and steps and isinstance(steps[-1], tuple):
                (g0, o0), (g1, o1) = steps[-1], step
                step = (g1 * g0, g1 * o0 + o1)  # u -> g1 (g0 u + o0) + o1
                steps.pop()
            steps.append(step)
        namespace: dict[str, object] = {"law": law.command}
        lines = [f"def command({_ARGS}=0.0):", f"    u = law({_ARGS})"]  # a_next: as the law
        for i, step in enumerate(steps):
            if isinstance(step, tuple):
                lines.append(f"    u = {step[0]!r} * u + {step[1]!r}")
            else:
                namespace[f"s{i}"] = step
                lines.append(f"    u = s{i}(u)")
        lines.append("    return u")
        self.command = define("command", lines, "rtht.control", namespace)


class DirectController(Controller):
    """No compensation: the command is the numerical model displacement."""

    def command(self, x_num, x_meas, r1, r1_next, x_next, v_next, a_next=0.0):  # noqa: D102
        return x_next


class MCSController(Controller):
    """Substructuring MCS: the numerical model replaces the reference model, demand r1."""

    fields = ("k", "kr", "y_e")
    adaptive = ("k", "kr")
    needs_base = True

    def reset(self) -> None:
        cfg = self.cfg
        self.k, self.kr, self.y_e, self.r_prime = cfg.k0, cfg.kr0, 0.0, NAN
        self._int_k = self._int_kr = 0.0
        self._alpha, self._beta, self._ce = cfg.alpha, cfg.beta_value, cfg.c_e
        self._k0, self._kr0 = cfg.k0, cfg.kr0
        self._r = 0.0  # demand at t_k, kept from the previous cycle

    def _demand(self, r1_next: float, x_next: float, v_next: float) -> float:
        return r1_next

    def command(self, x_num, x_meas, r1, r1_next, x_next, v_next, a_next=0.0):  # noqa: D102
        y_e = self._ce * (x_num - x_meas)
        r = self._r
        yx, yr = y_e * x_meas, y_e * r
        dt = self.dt
        self._int_k += yx * dt
        self._int_kr += yr * dt
        k = self._k0 + self._alpha * self._int_k + self._beta * yx
        kr = self._kr0 + self._alpha * self._int_kr + self._beta * yr
        r_next = self._demand(r1_next, x_next, v_next)
        self._r = r_next
        self.k, self.kr, self.y_e = k, kr, y_e
        return k * x_meas + kr * r_next


class MCSMDController(MCSController):
    """MCS with modified demand r' = (x_num' + a_m x_num) / b_m (paper eqs. 20-24)."""

    fields = ("k", "kr", "y_e", "r_prime")
    needs_base = False  # its demand r' comes from the model

    def reset(self) -> None:
        super().reset()
        self._inv_bm, self._am = 1.0 / self.cfg.b_m, self.cfg.a_m
        self.r_prime = 0.0

    def _demand(self, r1_next: float, x_next: float, v_next: float) -> float:
        self.r_prime = self._r  # the record shows r' at t_k, beside x_num at t_k
        return (v_next + self._am * x_next) * self._inv_bm


class PILeadController(Controller):
    """The RTHS benchmark's sample controller (Silva et al. 2020): a phase lead G_T on the
    target (x_next, or with ``target: current`` x_num, the benchmark's own timing), then a PI
    G_C = kp + ki/s on (lead output - x_meas), both by Tustin."""

    def reset(self) -> None:
        cfg, dt = self.cfg, self.dt
        self._lead = DiscreteTF(*tustin(cfg.lead.num, cfg.lead.den, dt)).step
        self._pi = DiscreteTF(*tustin([cfg.kp, cfg.ki], [1.0, 0.0], dt)).step
        self._current = cfg.target == "current"

    def command(self, x_num, x_meas, r1, r1_next, x_next, v_next, a_next=0.0):  # noqa: D102
        return self._pi(self._lead(x_num if self._current else x_next) - x_meas)


class FeedforwardController(Controller):
    """Model-based feedforward: the inverse of plant = b0 / (c2 s^2 + c1 s + c0) applied to
    the model's own x, x', x'' at t_k+1 (no numerical differentiation), plus a PI on the
    tracking error x_num - x_meas when kp or ki is set."""

    def reset(self) -> None:
        cfg = self.cfg
        (b0,), den = strip_zeros(cfg.plant.num), strip_zeros(cfg.plant.den)  # validated shapes
        c = [0.0] * (3 - len(den)) + den  # c2, c1, c0
        self._c2, self._c1, self._c0 = c[0] / b0, c[1] / b0, c[2] / b0
        self._fb = DiscreteTF(*tustin([cfg.kp, cfg.ki], [1.0, 0.0], self.dt)).step
        self._feedback = bool(cfg.kp or cfg.ki)

    def command(self, x_num, x_meas, r1, r1_next, x_next, v_next, a_next=0.0):  # noqa: D102
        u = self._c0 * x_next + self._c1 * v_next + self._c2 * a_next
        if self._feedback:
            u += self._fb(x_num - x_meas)
        return u


class ATSController(Controller):
    """Adaptive time series (Chae, Kazemibidokhti and Ricles 2013): u = a0 x + a1 x' + a2 x''
    of the target at t_k+1, the coefficients identified each cycle from the command the law
    gave last cycle and the measured displacement now (:class:`ATSIdentifier`). Stages after
    it are, for the identification, part of the transfer system it inverts."""

    fields = ("a0", "a1", "a2")
    field_docs = {
        "a0": "ATS coefficient a0 (dimensionless)",
        "a1": "s, ATS coefficient a1",
        "a2": "s^2, ATS coefficient a2",
    }

    def reset(self) -> None:
        cfg = self.cfg
        self._id = ident = ATSIdentifier(
            self.dt, cfg.window, cfg.order, cfg.bounds, cfg.initial, cfg.min_excitation,
            cfg.min_rms,
        )
        self._update = ident.update
        self._u = 0.0
        self.a0, self.a1, self.a2 = ident.a0, ident.a1, ident.a2
        if cfg.filter_hz is not None:  # one low-pass on both sides of the regression
            tau = 1.0 / (2.0 * math.pi * cfg.filter_hz)
            fu = DiscreteTF(*tustin([1.0], [tau, 1.0], self.dt)).step
            fx = DiscreteTF(*tustin([1.0], [tau, 1.0], self.dt)).step
            update = ident.update

            def filtered(u: float, x: float) -> None:
                update(fu(u), fx(x))

            self._update = filtered

    def command(self, x_num, x_meas, r1, r1_next, x_next, v_next, a_next=0.0):  # noqa: D102
        ident = self._id
        self._update(self._u, x_meas)
        a0, a1, a2 = ident.a0, ident.a1, ident.a2
        self.a0, self.a1, self.a2 = a0, a1, a2
        u = self._u = a0 * x_next + a1 * v_next + a2 * a_next
        return u


CONTROLLERS: dict[str, type[Controller]] = {
    "direct": DirectController,
    "mcs": MCSController,
    "mcsmd": MCSMDController,
    "pi_lead": PILeadController,
    "feedforward": FeedforwardController,
    "ats": ATSController,
}


def make_controller(cfg: ControllerConfig, dt: float) -> Controller:
    try:
        law = CONTROLLERS[cfg.kind](cfg, dt)
    except ValueError as exc:  # a block refusing its parameters (bounds, a pole at 2/dt)
        raise ConfigError(f"test.controller ({cfg.kind}): {exc}") from None
    _check_derived(law)
    return law


#: the logged values a law may leave NaN (a field it does not have), not derived parameters
_LOGGED = frozenset(Controller.field_docs)


def _check_derived(law: Controller) -> None:
    """Every number a law precomputed at configure time finite (1 / b_m of a b_m of 1e-320,
    c2 / b0 of a feedforward plant): the hot path must never see inf or nan."""
    skip = _LOGGED | set(type(law).fields)
    for name, value in vars(law).items():
        if isinstance(value, float) and name not in skip and not math.isfinite(value):
            raise ConfigError(
                f"test.controller ({law.cfg.kind}): a derived parameter is not finite "
                f"({name.lstrip('_')} = {value}): a parameter far too large or too small?"
            )


def make_compensator(cfg: ControllerConfig, dt: float) -> Compensator:
    law = make_controller(cfg, dt)
    try:
        return Compensator(law, cfg.stages, dt)
    except ValueError as exc:
        raise ConfigError(f"test.controller.stages: {exc}") from None
