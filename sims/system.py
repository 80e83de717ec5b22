"""A continuous system assembled from parts, and its two integrators.

Parts (actuators, specimens, nonlinear elements, the numerical substructure) add their states,
derivatives and outputs to a :class:`Builder` as affine combinations of named symbols:

- ``state``: integrated (ṡ = A s + B w + E φ);
- ``input``: held over each cycle (the command u; r1, r1', ẍg);
- ``held``: an affine expression of the inputs and the state at the cycle's start, held over
  the cycle like an input (the ideal actuator's rod velocity (u - x) / dt);
- ``term``: a nonlinear expression φ of states, inputs and earlier terms, evaluated at every
  stage (a Bouc-Wen ż, a saturation), Python source with the constants folded in.

A system with no term is linear and is integrated exactly: the zero-order-hold map of a whole
cycle, computed once (:func:`sims.linear.zoh_state_space`). A nonlinear one is integrated by the
classical fourth-order Runge-Kutta method at ``dt / substeps``, the inputs held over the cycle
(global error O(h⁴) for smooth right-hand sides; first order across a saturation's switch).
Either way the cycle is one generated straight-line function of floats: no list, array or dict
per call.
"""

from __future__ import annotations

import keyword
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from sims.codegen import affine_source, check_expression, define
from sims.linear import zoh_state_space

Lin = dict[str, float]  # an affine combination of symbols: {name: coefficient}

_RESERVED = {"s", "y", "abs", "min", "max", "dt"}


def lin_add(*parts: tuple[float, Lin]) -> Lin:
    """sum of coefficient * combination, zeros dropped."""
    out: Lin = {}
    for coef, lin in parts:
        for name, c in lin.items():
            out[name] = out.get(name, 0.0) + coef * c
    return {n: c for n, c in out.items() if c != 0.0}


@dataclass(frozen=True)
class System:
    """ṡ = A s + B w + E φ and y = C s + D w + F φ over the symbols' names; w holds the inputs
    then the held symbols, φ the terms in evaluation order."""

    states: tuple[str, ...]
    inputs: tuple[str, ...]
    held: tuple[tuple[str, str], ...]  # (name, source at the cycle's start)
    terms: tuple[tuple[str, str], ...]  # (name, source at each stage)
    outputs: tuple[str, ...]
    clamps: tuple[tuple[str, float], ...]  # (state, limit): |state| <= limit after each step
    a: np.ndarray
    b: np.ndarray
    e: np.ndarray
    c: np.ndarray
    d: np.ndarray
    f: np.ndarray

    @property
    def linear(self) -> bool:
        return not self.terms and not self.clamps

    def frequency_response(self, output: str, input: str, freq_hz: ArrayLike) -> np.ndarray:
        """Continuous-time response of ``output`` to ``input`` at these frequencies (a linear
        system without held symbols: for tests against transfer functions)."""
        if not self.linear or self.held:
            raise ValueError("the frequency response is for linear systems without held inputs")
        i, j = self.outputs.index(output), self.inputs.index(input)
        n = len(self.states)
        out = []
        for f in np.atleast_1d(freq_hz):
            s = 2j * np.pi * f
            x = np.linalg.solve(s * np.eye(n) - self.a, self.b[:, j])
            out.append(self.c[i] @ x + self.d[i, j])
        return np.array(out)


class Builder:
    """Collects a system's symbols, derivatives and outputs (see the module docstring)."""

    def __init__(self) -> None:
        self.states: list[str] = []
        self.inputs: list[str] = []
        self.held: list[tuple[str, str]] = []
        self.terms: list[tuple[str, str]] = []
        self.derivs: dict[str, Lin] = {}
        self.outputs: dict[str, Lin] = {}
        self.clamps: list[tuple[str, float]] = []
        self._names: set[str] = set()

    def _new(self, name: str) -> str:
        if not name.isidentifier() or keyword.iskeyword(name) or name in _RESERVED:
            raise ValueError(f"bad symbol name {name!r}")
        if name in self._names:
            raise ValueError(f"symbol {name!r} declared twice")
        self._names.add(name)
        return name

    def state(self, name: str) -> str:
        self.states.append(self._new(name))
        return name

    def input(self, name: str) -> str:
        self.inputs.append(self._new(name))
        return name

    def held_value(self, name: str, source: str) -> str:
        self.held.append((self._new(name), source))
        return name

    def term(self, name: str, source: str) -> str:
        self.terms.append((self._new(name), source))
        return name

    def source(self, lin: Lin) -> str:
        """Python source of an affine combination (for a term's expression)."""
        names = list(lin)
        return affine_source([lin[n] for n in names], names)

    def symbol(self, name: str, lin: Lin) -> str:
        """A symbol equal to ``lin``: the symbol itself when lin is one with coefficient 1,
        else a new term (used where a nonlinear expression needs it by name)."""
        if len(lin) == 1 and next(iter(lin.values())) == 1.0:
            return next(iter(lin))
        return self.term(name, self.source(lin))

    def deriv(self, state: str, lin: Lin) -> None:
        if state in self.derivs:
            raise ValueError(f"derivative of {state!r} given twice")
        self.derivs[state] = dict(lin)

    def clamp(self, state: str, limit: float) -> None:
        """Hold ``state`` within ±limit after every integration step (an end stop: the rate
        term stops the motion there, this keeps a step from carrying it past)."""
        self.clamps.append((state, float(limit)))

    def output(self, name: str, lin: Lin) -> None:
        if name in self.outputs:
            raise ValueError(f"output {name!r} given twice")
        self.outputs[name] = dict(lin)

    def build(self) -> System:
        missing = [s for s in self.states if s not in self.derivs]
        if missing:
            raise ValueError(f"states without a derivative: {missing}")
        cols = {n: ("s", i) for i, n in enumerate(self.states)}
        w_names = [*self.inputs, *(n for n, _ in self.held)]
        cols.update({n: ("w", i) for i, n in enumerate(w_names)})
        cols.update({n: ("p", i) for i, (n, _) in enumerate(self.terms)})
        n, m, nt = len(self.states), len(w_names), len(self.terms)

        def rows(lins: list[Lin]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            mats = {"s": np.zeros((len(lins), n)), "w": np.zeros((len(lins), m))}
            mats["p"] = np.zeros((len(lins), nt))
            for r, lin in enumerate(lins):
                for name, coef in lin.items():
                    if name not in cols:
                        raise ValueError(f"unknown symbol {name!r}")
                    kind, j = cols[name]
                    mats[kind][r, j] += coef
            return mats["s"], mats["w"], mats["p"]

        a, b, e = rows([self.derivs[s] for s in self.states])
        c, d, f = rows(list(self.outputs.values()))
        return System(
            tuple(self.states), tuple(self.inputs), tuple(self.held), tuple(self.terms),
            tuple(self.outputs), tuple(self.clamps), a, b, e, c, d, f,
        )  # fmt: skip


def check_finite(system: System) -> None:
    """Every coefficient the stepper folds into its code finite, or a ValueError that names
    the state, output or term whose coefficient is not (a parameter whose product with
    another, or with 1/dt, overflows): generated code must never see ``inf``."""
    rows = (
        (system.states, (system.a, system.b, system.e), "the derivative of"),
        (system.outputs, (system.c, system.d, system.f), "output"),
    )
    for names, mats, what in rows:
        for r, name in enumerate(names):
            if not all(np.all(np.isfinite(m[r])) for m in mats):
                raise ValueError(f"the rig's model is not finite: {what} {name!r} has inf or nan")
    for name, src in (*system.held, *system.terms):
        try:
            check_expression(src, f"the rig's term {name!r}")
        except ValueError as exc:
            raise ValueError(f"the rig's model is not finite: {exc}") from None


def check_rk4_step(a: np.ndarray, h: float, substeps: int) -> None:
    """RK4 at step ``h`` is stable on the linear part's modes, or a ValueError that says how
    many substeps would be: a mode with |λ h| > 1 outside RK4's stability region
    (|1 + z + z²/2 + z³/6 + z⁴/24| > 1, z = λ h: |z| < 2.78 on the real axis) makes the rig's
    state overflow to inf within a few cycles (a bandwidth or stiffness far too large for dt)."""
    if not a.size:
        return
    lam = np.linalg.eigvals(a)
    z = lam * h
    growth = np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)
    bad = ~(growth <= 1.0 + 1e-9) & (np.abs(z) > 1.0)  # an overflowing growth (nan) too
    if np.any(bad):
        fast = float(np.max(np.abs(lam[bad])))
        need = fast * h / 2.5 * substeps
        big = f"{need:.3g}: a parameter far too large?"
        more = f"at least {math.ceil(need)}" if need < 1e6 else big
        raise ValueError(
            f"the rig's model is too stiff for its integration step (a mode at {fast:.3g} rad/s, "
            f"RK4 at dt/{substeps}): substeps would have to be {more}"
        )


def compile_stepper(
    system: System, dt: float, substeps: int, y: list[float], offset: int = 0
) -> Callable[..., None]:
    """``step(s, *inputs)``: advance the state list ``s`` one cycle of ``dt`` with the inputs
    held, then write the outputs at the cycle's end to ``y[offset:]`` (the held symbols and
    inputs still at the cycle's values, as a sensor samples them). Exact for a linear system,
    RK4 at ``dt / substeps`` otherwise."""
    n = len(system.states)
    st, inp = list(system.states), list(system.inputs)
    w_names = [*inp, *(h for h, _ in system.held)]
    args = ", ".join(["s", *inp])
    lines = [f"def step({args}):"]
    if n:
        lines.append(f"    {', '.join(st)}{',' if n == 1 else ''} = s")
    lines += [f"    {name} = {src}" for name, src in system.held]
    terms = [f"    {name} = {src}" for name, src in system.terms]
    t_names = [t for t, _ in system.terms]
    check_finite(system)
    if system.linear:
        phi, gamma = zoh_state_space(system.a, system.b, dt)
        if not (np.all(np.isfinite(phi)) and np.all(np.isfinite(gamma))):
            raise ValueError(
                "the rig's discretized model is not finite at this loop rate (a stiffness, "
                "bandwidth or gain far too large for dt?)"
            )
        lines += [
            f"    n_{x} = {affine_source([*phi[i], *gamma[i]], [*st, *w_names])}"
            for i, x in enumerate(st)
        ]
        lines += [f"    {x} = n_{x}" for x in st]
    else:
        h = dt / substeps
        check_rk4_step(system.a, h, substeps)
        deriv = [
            affine_source([*system.a[i], *system.b[i], *system.e[i]], [*st, *w_names, *t_names])
            for i in range(n)
        ]
        lines.append(f"    for _ in range({substeps}):")
        lines += [f"        {x}_0 = {x}" for x in st]
        ks = []
        for stage, frac in enumerate((0.5, 0.5, 1.0, None)):
            lines += ["    " + t for t in terms]
            k = [f"k{stage}_{i}" for i in range(n)]
            ks.append(k)
            lines += [f"        {k[i]} = {deriv[i]}" for i in range(n)]
            if frac is not None:  # the next stage's state
                lines += [f"        {x} = {x}_0 + {h * frac!r} * {k[i]}" for i, x in enumerate(st)]
        lines += [
            f"        {x} = {x}_0 + {h / 6.0!r} * ({ks[0][i]} + 2.0 * {ks[1][i]} + "
            f"2.0 * {ks[2][i]} + {ks[3][i]})"
            for i, x in enumerate(st)
        ]
        lines += [
            f"        {x} = {-lim!r} if {x} < {-lim!r} else {lim!r} if {x} > {lim!r} else {x}"
            for x, lim in system.clamps
        ]
        lines += terms  # the outputs' terms at the cycle's end
    lines += [f"    s[{i}] = {x}" for i, x in enumerate(st)]
    names = [*st, *w_names, *t_names]
    for r in range(len(system.outputs)):
        coefs = [*system.c[r], *system.d[r], *system.f[r]]
        lines.append(f"    y[{offset + r}] = {affine_source(coefs, names)}")
    return define("step", lines, "sims.system", {"y": y})
