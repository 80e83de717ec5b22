"""Discrete-time transfer functions for the hard loop: discretization at configure time and a
filter whose per-sample ``step`` is straight-line Python on floats.

Coefficients are polynomials in descending powers (numpy / scipy.signal convention): a
numerator shorter than the denominator is padded with leading zeros, i.e.
``H(z) = (b0 z^m + ... + bm) / (a0 z^n + ... + an)`` with m <= n. Everything that costs
(polynomial algebra, scipy, code generation) happens in the constructors; ``step`` touches
neither numpy nor the allocator beyond the float objects CPython recycles.
"""

from __future__ import annotations

import cmath
import math
import warnings
from collections.abc import Callable, Sequence

import numpy as np

from rtht.codegen import define, linear_source

#: filters up to this order get generated straight-line code; above it, a loop
UNROLL_MAX = 4

Coeffs = Sequence[float] | np.ndarray


def _trimmed(c: Coeffs, what: str) -> list[float]:
    """Finite float coefficients with leading zeros removed (an empty list for zero)."""
    out = [float(v) for v in np.atleast_1d(np.asarray(c, dtype=float)).ravel()]
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{what}: coefficients must be finite, got {out}")
    while out and out[0] == 0.0:
        out.pop(0)
    return out


def _proper(num: Coeffs, den: Coeffs, domain: str) -> tuple[list[float], list[float]]:
    """(num, den) trimmed, den nonzero, deg num <= deg den, num padded to len(den)."""
    b, a = _trimmed(num, f"{domain} numerator"), _trimmed(den, f"{domain} denominator")
    if not a:
        raise ValueError(f"{domain} denominator is zero")
    if len(b) > len(a):
        raise ValueError(
            f"improper transfer function: numerator degree {len(b) - 1} > denominator degree "
            f"{len(a) - 1}; only proper ones (deg num <= deg den) can be realized causally"
        )
    return [0.0] * (len(a) - len(b)) + b, a


def tustin(num_s: Coeffs, den_s: Coeffs, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The bilinear (Tustin) transform, s = (2/dt) (z - 1)/(z + 1), without pre-warping.

    Multiplying num and den by (z + 1)^n turns each s^p into (2/dt)^p (z-1)^p (z+1)^(n-p).
    It maps the continuous response at w_a = (2/dt) tan(w dt / 2) to the discrete one at w
    (the frequency warping of the method). Returns (num_z, den_z), den_z[0] == 1.
    """
    if not dt > 0.0:
        raise ValueError(f"dt must be > 0, got {dt}")
    b, a = _proper(num_s, den_s, "continuous")
    n, c = len(a) - 1, 2.0 / dt
    num_z, den_z = np.zeros(n + 1), np.zeros(n + 1)
    for i in range(n + 1):
        p = n - i  # power of s of coefficient i
        term = np.polymul(np.poly(np.ones(p)), np.poly(-np.ones(n - p))) * c**p
        num_z += b[i] * term
        den_z += a[i] * term
    if den_z[0] == 0.0:
        raise ValueError(f"a pole at s = 2/dt = {c:g} maps to z = infinity under Tustin")
    return num_z / den_z[0], den_z / den_z[0]


def zoh(num_s: Coeffs, den_s: Coeffs, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold (step-invariant) discretization: the discrete step response equals
    the continuous one at the samples, as for a command held over each cycle.

    Via scipy.signal.cont2discrete; the leading numerator coefficient is set to the exact
    direct feedthrough (num[0]/den[0] if biproper, else 0) rather than its state-space round
    trip. Returns (num_z, den_z), den_z[0] == 1.
    """
    from scipy.signal import BadCoefficients, cont2discrete

    if not dt > 0.0:
        raise ValueError(f"dt must be > 0, got {dt}")
    b, a = _proper(num_s, den_s, "continuous")
    if len(a) == 1:  # a static gain: nothing to hold
        return np.array([b[0] / a[0]]), np.array([1.0])
    with warnings.catch_warnings():  # about the ~1e-17 leading coefficient replaced below
        warnings.simplefilter("ignore", BadCoefficients)
        num_d, den_d, _ = cont2discrete((b, a), dt, method="zoh")
    num_z = np.asarray(num_d, dtype=float).ravel()
    den_z = np.asarray(den_d, dtype=float).ravel()
    num_z = np.concatenate([np.zeros(len(den_z) - len(num_z)), num_z]) / den_z[0]
    num_z[0] = b[0] / a[0]
    return num_z, den_z / den_z[0]


def frequency_response(num_z: Coeffs, den_z: Coeffs, f_hz: float, dt: float) -> complex:
    """H(e^{j 2 pi f dt}): the gain and phase a sine of f_hz sees in steady state."""
    b, a = _proper(num_z, den_z, "discrete")
    z = cmath.exp(2j * math.pi * f_hz * dt)
    return complex(np.polyval(b, z) / np.polyval(a, z))


def _source(b: Sequence[float], a: Sequence[float]) -> str:
    """Generated DF2T kernel of order len(a)-1, coefficients as float literals.

    y = b0 x + z0;  z_i = b_{i+1} x - a_{i+1} y + z_{i+1};  z_{n-1} = b_n x - a_n y.
    State lives in closure cells (``nonlocal``), the fastest variables CPython has.
    """
    n = len(a) - 1
    names = [f"z{i}" for i in range(n)]
    lines = ["def _factory():"]
    lines += [f"    {z} = 0.0" for z in names]
    lines.append("    def step(x):")
    if n:
        lines.append(f"        nonlocal {', '.join(names)}")
    lines.append(f"        y = {linear_source([b[0], 1.0 if n else 0.0], ['x', 'z0'])}")
    for i in range(n):
        nxt = [f"z{i + 1}"] if i + 1 < n else []
        coefs = [b[i + 1], -a[i + 1], *(1.0 for _ in nxt)]
        lines.append(f"        z{i} = {linear_source(coefs, ['x', 'y', *nxt])}")
    lines.append("        return y")
    lines.append("    def set_state(s):")
    if n:
        lines.append(f"        nonlocal {', '.join(names)}")
        lines.append(f"        {', '.join(names)}, = s")
    else:
        lines.append("        pass")
    lines.append("    def get_state():")
    lines.append(f"        return ({''.join(z + ', ' for z in names)})")
    lines.append("    return step, set_state, get_state")
    return "\n".join(lines) + "\n"


def _build(source: str, what: str) -> tuple:
    """The kernels of a generated ``_factory`` (rtht.codegen), made once per filter."""
    return define("_factory", source.splitlines(), what)()


def _loop_kernel(b: Sequence[float], a: Sequence[float]) -> tuple:
    """DF2T of any order as a plain loop over preallocated lists (same arithmetic, same
    operation order as the generated code, so the two agree bit for bit)."""
    n = len(a) - 1
    z = [0.0] * n
    b0, bn, an = b[0], b[n], a[n]
    mids = tuple((i, b[i + 1], a[i + 1]) for i in range(n - 1))

    def step(x: float) -> float:
        y = b0 * x + z[0]
        for i, bi, ai in mids:
            z[i] = bi * x - ai * y + z[i + 1]
        z[n - 1] = bn * x - an * y
        return y

    def set_state(s: Sequence[float]) -> None:
        z[:] = s

    def get_state() -> tuple[float, ...]:
        return tuple(z)

    return step, set_state, get_state


class DiscreteTF:
    """H(z) = num_z/den_z as a direct-form-II-transposed filter, one sample per ``step``.

    ``step(x) -> y`` is an instance attribute (a closure, so a call is one function call,
    no bound-method object): straight-line code with the coefficients as float literals
    for order <= UNROLL_MAX (exact zeros dropped, unit coefficients without a multiply),
    a loop above. ``source`` holds the generated code (None for the loop).

    Numerics: a transfer function in coefficient form is sensitive when its poles cluster
    near z = 1, i.e. bandwidth far below the sample rate at high order (a 4th-order 1 rad/s
    filter at 1 kHz: ~1e-6 relative in its response). Keep orders low, or cascade several
    DiscreteTF of order 1-2 (second-order sections).
    """

    step: Callable[[float], float]

    def __init__(self, num_z: Coeffs, den_z: Coeffs) -> None:
        b, a = _proper(num_z, den_z, "discrete")
        b, a = [v / a[0] for v in b], [v / a[0] for v in a]
        if not all(math.isfinite(v) for v in (*b, *a)):  # a tiny a0: the step would see inf
            raise ValueError(
                f"discrete transfer function: its coefficients divided by den[0] are not "
                f"finite: num {b}, den {a}"
            )
        self.num, self.den = tuple(b), tuple(a)
        self.order = len(a) - 1
        if self.order <= UNROLL_MAX:
            self.source: str | None = _source(b, a)
            self.step, self._set, self._get = _build(self.source, "DiscreteTF")
        else:
            self.source = None
            self.step, self._set, self._get = _loop_kernel(b, a)
        self.u_steady = 0.0
        self.reset()

    @property
    def state(self) -> tuple[float, ...]:
        """The DF2T delay-line contents (z0, ..., z_{n-1})."""
        return self._get()

    def reset(self, y0: float | None = None) -> None:
        """Zero state (None), or the steady state in which a constant input gives output y0
        (bumpless start from a held value); that input is left in ``u_steady``.

        In steady state y0 sum(a) = u sum(b) (den normalized, a0 = 1); the state is
        z_i = sum_{j>i} (b_j u - a_j y0). A pole at z = 1 (sum(a) == 0, an integrator) holds
        any y0 with u = 0; a zero at z = 1 without one (a high-pass) reaches only y0 = 0.
        """
        if y0 is None or y0 == 0.0:
            self.u_steady = 0.0
            self._set([0.0] * self.order)
            return
        y0 = float(y0)
        if not math.isfinite(y0):
            raise ValueError(f"reset({y0}): the output to hold must be finite")
        sa, sb = math.fsum(self.den), math.fsum(self.num)
        if sa == 0.0:
            u = 0.0
        elif sb == 0.0:
            raise ValueError(
                f"reset({y0}): the filter's DC gain is 0 (a zero at z = 1), no constant input "
                "holds a nonzero output"
            )
        else:
            u = y0 * sa / sb
        b, a, n = self.num, self.den, self.order
        self._set([sum(b[j] * u - a[j] * y0 for j in range(i + 1, n + 1)) for i in range(n)])
        self.u_steady = u
