"""The paper's two-mass rig as a simulated servo-hydraulic test: actuators, specimen, truth.

Layout (docs/design.md): ``r1 --(k_b,c_b)-- m_B --(k_c,c_c)-- m_A --(k_a,c_a)-- r2``. A rig
without an excitation actuator (one actuator: the interface's) anchors spring/damper a to the floor
(r2 = 0 always). The physical
specimen is spring/damper c, mass A and spring/damper a; actuator b (the interface actuator)
drives the free end of spring c, actuator a (the excitation actuator) drives r2. The emulated
whole system adds mass B with spring/damper b and is driven by the same applied boundary
motions: the demand r1 and the excitation actuator's actual position. It is the reference every
test is judged against. Its actuators are :class:`sims.actuators.FirstOrder` without
saturation, the first-order kind an assembled rig uses too.

State s = [x_b, x_a, x2, v2, e1, ev1, e2, ev2]: the two actuator rods, mass A, and the emulated
masses B and A. Inputs w = [w_b, w_a, r1, r1'], held over a cycle. The whole linear system is
discretized once (exact zero-order hold) at the internal step h = ``dt / substeps``; since the
inputs are held over a cycle, the ``substeps`` steps of one cycle compose into a single map,
computed at configure time, so a cycle costs one update whatever the internal step.
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from sims import reference as ref
from sims.actuators import FirstOrder
from sims.codegen import compile_update
from sims.linear import compose_substeps, zoh_state_space


@dataclass(frozen=True)
class TwoMassSpecimen:
    """Physical substructure: spring/damper c (to the interface), mass A, spring/damper a.
    The defaults are the reference rig's (:mod:`sims.reference`)."""

    m_a: float = ref.M_A
    k_a: float = ref.K_A
    c_a: float = ref.C_A
    k_c: float = ref.K_C
    c_c: float = ref.C_C


@dataclass(frozen=True)
class EmulatedPart:
    """The numerically modelled part of the emulated system: mass B and spring/damper b.
    The defaults are the reference rig's (:mod:`sims.reference`)."""

    m_b: float = ref.M_B
    k_b: float = ref.K_B
    c_b: float = ref.C_B


@dataclass(frozen=True)
class Noise:
    """Uniform white sensor noise of the given peak amplitude, reproducible by seed."""

    displacement: float = 0.0
    force: float = 0.0
    seed: int = 0


_NAN = float("nan")
SUBSTEPS = 10  # internal steps per cycle unless the rig says otherwise


class TwoMassRig:
    """Integrates the rig between cycles and samples its (noisy) sensors.

    Call :meth:`step` once per cycle with the commands held over that cycle; then read the
    true values (``x1``, ``x2``, ``f``, ``x_r2``, ``emu_x1``, ``emu_x2``, ``emu_f``) and the
    sensor readings (``x1_meas``, ``f_meas``, ``x2_meas``), all at the end of the cycle.
    """

    def __init__(
        self,
        specimen: TwoMassSpecimen,
        interface: FirstOrder,
        excitation: FirstOrder | None,
        emulated: EmulatedPart | None,
        dt: float,
        substeps: int = SUBSTEPS,
        noise: Noise = Noise(),
    ) -> None:
        if dt <= 0.0 or substeps < 1:
            raise ValueError("dt must be positive and substeps at least 1")
        for act in (interface, excitation):
            if act is not None and (act.stroke is not None or act.velocity is not None):
                raise ValueError("the two-mass rig's actuators have no saturation")
        self.specimen, self.emulated, self.noise = specimen, emulated, noise
        # No excitation actuator: spring/damper a is anchored to the floor. An ideal rod
        # commanded to 0 from rest at 0 is exactly that, so the matrices need no second form.
        self.has_excitation = excitation is not None
        self.interface, self.excitation = interface, excitation or FirstOrder(ideal=True)
        self.dt, self.substeps = dt, substeps
        a, b = self._continuous()
        self.phi_h, self.gamma_h = zoh_state_space(a, b, dt / substeps)
        phi, gamma = compose_substeps(self.phi_h, self.gamma_h, substeps)
        self._update = compile_update(phi, gamma, "rig_update")
        self.phi, self.gamma = phi, gamma  # the per-cycle map, for bulk runs
        # Actuator rod velocity = act_a * x + act_b * w, for the force through the dampers.
        self._vel_b = (float(a[0, 0]), float(b[0, 0]))  # floats: a numpy scalar here would make
        # every value downstream (force, model, controller) a numpy scalar, several times slower
        self._rng = random.Random(noise.seed)
        self._stuck = self._stuck_excitation = False
        self.reset()

    def _continuous(self) -> tuple[np.ndarray, np.ndarray]:
        sp, em = self.specimen, self.emulated or EmulatedPart()
        a = np.zeros((8, 8))
        b = np.zeros((8, 4))
        for idx, act in ((0, self.interface), (1, self.excitation)):
            if act.ideal:
                b[idx, idx] = 1.0  # input is the rod velocity for this cycle
            else:
                a[idx, idx] = -act.bandwidth
                b[idx, idx] = act.bandwidth
        # Rod velocities as rows over (s, w): dx_b = a00 x_b + b00 w_b, dx_a likewise.
        dxb = np.concatenate([a[0], b[0]])
        dxa = np.concatenate([a[1], b[1]])
        sw = np.zeros((8, 12))  # d(state)/dt as a linear map of [s, w]
        sw[0], sw[1] = dxb, dxa
        sw[2, 3] = 1.0
        # Mass A: k_c (x_b - x2) + c_c (dx_b - v2) + k_a (x_a - x2) + c_a (dx_a - v2)
        row = sp.c_c * dxb + sp.c_a * dxa
        row[0] += sp.k_c
        row[1] += sp.k_a
        row[2] -= sp.k_c + sp.k_a
        row[3] -= sp.c_c + sp.c_a
        sw[3] = row / sp.m_a
        # Emulated mass B: k_b (r1 - e1) + c_b (r1' - ev1) + k_c (e2 - e1) + c_c (ev2 - ev1)
        sw[4, 5] = 1.0
        row = np.zeros(12)
        row[10], row[11] = em.k_b, em.c_b
        row[4] -= em.k_b + sp.k_c
        row[5] -= em.c_b + sp.c_c
        row[6] += sp.k_c
        row[7] += sp.c_c
        sw[5] = row / em.m_b
        # Emulated mass A: k_c (e1 - e2) + c_c (ev1 - ev2) + k_a (x_a - e2) + c_a (dx_a - ev2)
        sw[6, 7] = 1.0
        row = sp.c_a * dxa
        row[1] += sp.k_a
        row[4] += sp.k_c
        row[5] += sp.c_c
        row[6] -= sp.k_c + sp.k_a
        row[7] -= sp.c_c + sp.c_a
        sw[7] = row / sp.m_a
        return sw[:, :8], sw[:, 8:]

    def reset(self, x1: float = 0.0, x_r2: float = 0.0) -> None:
        """Put every mass at rest in static equilibrium with the rods at x1 and x_r2; the
        noise restarts from its seed (as an assembled rig's sensors do), so a rig reset is
        the rig as built."""
        if not self.has_excitation and x_r2 != 0.0:
            raise ValueError("this rig has no excitation actuator: spring a is anchored at 0")
        sp, em = self.specimen, self.emulated or EmulatedPart()
        x2 = (sp.k_c * x1 + sp.k_a * x_r2) / (sp.k_c + sp.k_a)
        kk = np.array([[em.k_b + sp.k_c, -sp.k_c], [-sp.k_c, sp.k_c + sp.k_a]])
        e1, e2 = np.linalg.solve(kk, [0.0, sp.k_a * x_r2])
        self._s = [x1, x_r2, x2, 0.0, float(e1), 0.0, float(e2), 0.0]
        self._w = [
            0.0 if self.interface.ideal else x1,
            0.0 if self.excitation.ideal else x_r2,
            0.0,
            0.0,
        ]
        self._stuck = self._stuck_excitation = False
        self._rng.seed(self.noise.seed)
        self._sample()

    def run_emulated(
        self, u_r2: np.ndarray, r1: np.ndarray, r1_dot: np.ndarray
    ) -> dict[str, np.ndarray]:
        """The emulated system and the excitation rod over a whole record, from rest at zero.

        The same per-cycle map as :meth:`step` (which the emulated part and the excitation
        actuator do not share with the interface side), run in bulk: in modal coordinates each
        mode is a first-order recursion, done by ``scipy.signal.lfilter``. Sample k is the state
        before cycle k's inputs act, as :meth:`step` samples it. For post-test analysis: hours
        of record in about a second, where stepping takes minutes.
        """
        from scipy.signal import lfilter

        if self.emulated is None:
            raise ValueError("this rig has no emulated part")
        idx = [1, 4, 5, 6, 7]  # x_a, e1, ev1, e2, ev2
        phi = self.phi[np.ix_(idx, idx)]
        gam = self.gamma[idx][:, 1:]  # inputs w_a, r1, r1'
        if self.excitation.ideal:  # w_a = (u_r2 - x_a) / dt: close that loop
            phi = phi - np.outer(gam[:, 0], np.eye(5)[0]) / self.dt
            gam = gam * np.array([1.0 / self.dt, 1.0, 1.0])
        lam, vec = np.linalg.eig(phi)
        drive = np.linalg.solve(vec, gam) @ np.vstack([u_r2, r1, r1_dot])  # modal inputs
        modes = np.array(
            [lfilter([0.0, 1.0], [1.0, -lv], d) for lv, d in zip(lam, drive, strict=True)]
        )
        x_a, e1, ev1, e2, ev2 = np.real(vec @ modes)
        sp = self.specimen
        return {
            "x_r2": x_a,
            "emu_x1": e1,
            "emu_x2": e2,
            "emu_f": sp.k_c * (e2 - e1) + sp.c_c * (ev2 - ev1),
        }

    def stick_interface(self, stuck: bool = True) -> None:
        """Freeze the interface actuator's rod where it is (a seized valve), for fault tests."""
        self._stuck = stuck

    def hydraulics_off(self) -> None:
        """E-stop: pressure off, the servo valves closed, both rods locked where they are."""
        self._stuck = self._stuck_excitation = True

    def step(
        self, u: float, u_r2: float, r1: float, r1_dot: float, xg: float = 0.0,
        xg_next: float = 0.0,
    ) -> None:  # fmt: skip
        """Advance one cycle with the actuator commands and the r1 demand held over it (the
        emulated system's input; this rig's emulated part takes no ground motion ``xg``,
        ``xg_next``: the config refuses one).
        Without an excitation actuator ``u_r2`` is ignored: spring a stays anchored whatever a
        caller (the CAN emulator, say) passes."""
        s, w = self._s, self._w
        if not self.has_excitation:
            u_r2 = 0.0
        if self._stuck:
            w[0] = 0.0 if self.interface.ideal else s[0]
        else:
            w[0] = (u - s[0]) / self.dt if self.interface.ideal else u
        if self._stuck_excitation:
            w[1] = 0.0 if self.excitation.ideal else s[1]
        else:
            w[1] = (u_r2 - s[1]) / self.dt if self.excitation.ideal else u_r2
        w[2] = r1
        w[3] = r1_dot
        self._update(s, w)
        self._sample()

    def _sample(self) -> None:
        s, w, sp = self._s, self._w, self.specimen
        xb, xa, x2, v2 = s[0], s[1], s[2], s[3]
        dxb = self._vel_b[0] * xb + self._vel_b[1] * w[0]
        self.x1, self.x2, self.x_r2 = xb, x2, xa
        self.f = sp.k_c * (x2 - xb) + sp.c_c * (v2 - dxb)
        if self.emulated is None:
            self.emu_x1 = self.emu_x2 = self.emu_f = _NAN
        else:
            self.emu_x1, self.emu_x2 = s[4], s[6]
            self.emu_f = sp.k_c * (s[6] - s[4]) + sp.c_c * (s[7] - s[5])
        nz = self.noise
        uniform = self._rng.uniform
        if nz.displacement > 0.0:
            d = nz.displacement
            self.x1_meas = xb + uniform(-d, d)
            self.x2_meas = x2 + uniform(-d, d)
        else:
            self.x1_meas, self.x2_meas = xb, x2
        self.f_meas = self.f + uniform(-nz.force, nz.force) if nz.force > 0.0 else self.f


def _first_order(settings: Mapping[str, Any]) -> FirstOrder:
    """The paper rig's actuator from its settings (a first-order one, unsaturated: the
    config refuses anything else for this rig)."""
    return FirstOrder(
        bandwidth=settings.get("bandwidth", FirstOrder.bandwidth),
        ideal=settings.get("ideal", FirstOrder.ideal),
    )


def build_two_mass(settings: Mapping[str, Any], dt: float) -> TwoMassRig:
    """The paper's two-mass rig from a ``sim`` settings mapping whose specimen is ``two_mass``
    (built through :func:`sims.build_rig`, which chooses the family)."""
    specimen = {k: v for k, v in settings.get("specimen", {}).items() if k != "kind"}
    em = settings.get("emulated")
    ex = settings.get("excitation_actuator", {})
    return TwoMassRig(
        specimen=TwoMassSpecimen(**specimen),
        interface=_first_order(settings.get("interface_actuator", {})),
        excitation=None if ex is None else _first_order(ex),
        emulated=EmulatedPart(**em) if em is not None else None,
        dt=dt,
        substeps=int(settings.get("substeps", SUBSTEPS)),
        noise=Noise(**(settings.get("noise") or {})),
    )
