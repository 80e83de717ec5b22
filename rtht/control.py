"""Transfer-system controllers: direct, substructuring MCS, and MCS with modified demand.

Every controller sees, at cycle k: the numerical model's interface displacement at t_k (the
reference for the tracking error), the measured interface displacement at t_k, and the model's
demand for t_k+1, which is what the command held over [t_k, t_k+1] should reach. The adaptive
laws (paper eqs. 7-9, 16-17) are the continuous ones sampled at t_k with the integral as a sum
of y_e * x * dt:

    y_e = C_e (x_num - x)            K  = K(0)  + alpha * sum(y_e x dt)  + beta * y_e x
    u   = K x + K_r r                K_r = K_r(0) + alpha * sum(y_e r dt) + beta * y_e r

with r = r1 for ``mcs`` and r = r' = (x_num' + a_m x_num) / b_m for ``mcsmd`` (DESIGN.md:
b_m/(s+a_m) r' = x_num, from the model's own state).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

from rtht.config import ControllerConfig, Stage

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
    ) -> float:
        """The interface actuator's command for [t_k, t_k+1], relative to hold: from the
        model's displacement at t_k (``x_num``, the tracking reference), the measured one
        (``x_meas``), the base-motion demand at t_k and t_k+1 (``r1``, ``r1_next``) and the
        model's next displacement and velocity (``x_next``, ``v_next``: what the command
        should reach). Stages apply after it (:class:`Compensator`)."""


class Compensator:
    """The controller's law followed by its stages: what the cycle calls. With no stage it
    is the law's own bound method (no call added to the hot path)."""

    def __init__(self, law: Controller, stages: list[Stage]) -> None:
        self.law = law
        gains = [(s.gain, s.offset) for s in stages]  # every Stage kind is a GainStage today
        if not gains:
            self.command = law.command
            return
        g, o = 1.0, 0.0
        for gain, offset in gains:  # composed once: u -> g u + o
            g, o = gain * g, gain * o + offset
        law_command = law.command

        def command(x_num, x_meas, r1, r1_next, x_next, v_next):
            return g * law_command(x_num, x_meas, r1, r1_next, x_next, v_next) + o

        self.command = command


class DirectController(Controller):
    """No compensation: the command is the numerical model displacement."""

    def command(self, x_num, x_meas, r1, r1_next, x_next, v_next):  # noqa: D102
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

    def command(self, x_num, x_meas, r1, r1_next, x_next, v_next):  # noqa: D102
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


CONTROLLERS: dict[str, type[Controller]] = {
    "direct": DirectController,
    "mcs": MCSController,
    "mcsmd": MCSMDController,
}


def make_controller(cfg: ControllerConfig, dt: float) -> Controller:
    return CONTROLLERS[cfg.kind](cfg, dt)


def make_compensator(cfg: ControllerConfig, dt: float) -> Compensator:
    return Compensator(make_controller(cfg, dt), cfg.stages)
