"""Polynomial extrapolation of a sampled signal a fixed time ahead: the delay compensation of
Horiuchi et al. (1999, Earthquake Engineering and Structural Dynamics), which commands the
actuator with the displacement predicted ``delay`` seconds ahead so that, delayed, it lands
where the numerical model wants it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from rtht.codegen import define, linear_source


def lagrange_weights(order: int, s: float) -> tuple[float, ...]:
    """Weights w_j (j = 0..order) of x_{k-j} in the degree-``order`` polynomial through the
    samples at t_k - j dt, evaluated at t_k + s dt.

    In units of dt the nodes are tau_j = -j and the point is tau = s, so the Lagrange basis is
    w_j = prod_{m != j} (s - tau_m)/(tau_j - tau_m) = prod_{m != j} (s + m)/(m - j),
    m = 0..order. E.g. order 1: (1 + s, -s); order 2: ((s+1)(s+2)/2, -s(s+2), s(s+1)/2).
    The weights sum to 1 (a constant is reproduced) and reproduce every polynomial of
    degree <= order exactly.
    """
    w = []
    for j in range(order + 1):
        p = 1.0
        for m in range(order + 1):
            if m != j:
                p *= (s + m) / (m - j)
        w.append(p)
    return tuple(w)


def _source(weights: list[tuple[float, ...]]) -> str:
    """Generated kernel: ``weights[d]`` is the set for degree d (d = 0..order); with ``seen``
    past samples stored (0..order) the degree used is ``seen``."""
    p = len(weights) - 1
    hist = [f"h{j}" for j in range(1, p + 1)]  # h_j = x_{k-j}

    def poly(d: int) -> str:
        return linear_source(weights[d], ["x", *hist[:d]])

    lines = ["def _factory():", "    seen = 0"]
    lines += [f"    {h} = 0.0" for h in hist]
    lines += ["    def step(x):", f"        nonlocal seen, {', '.join(hist)}"]
    lines += [f"        if seen == {p}:", f"            y = {poly(p)}"]
    for d in range(p - 1, -1, -1):
        lines += [f"        elif seen == {d}:", f"            y = {poly(d)}"]
    lines += ["        if seen < " + str(p) + ":", "            seen += 1"]
    for j in range(p, 1, -1):
        lines.append(f"        h{j} = h{j - 1}")
    lines += ["        h1 = x", "        return y"]
    lines += ["    def reset():", f"        nonlocal seen, {', '.join(hist)}", "        seen = 0"]
    lines += [f"        {h} = 0.0" for h in hist]
    lines += ["    return step, reset"]
    return "\n".join(lines) + "\n"


class PolynomialExtrapolator:
    """x(t_k + delay) from the polynomial of degree ``order`` through x_k .. x_{k-order}
    (:func:`lagrange_weights` with s = delay/dt, any real s >= 0), precomputed at
    construction; ``step`` is one generated expression.

    Start-up: with fewer than order+1 samples seen, the polynomial of the degree they allow
    (the first output is a hold, the second a linear extrapolation, ...), so a polynomial
    signal is reproduced exactly as soon as there are enough samples for its degree, and no
    fictitious history (zeros) is extrapolated.

    The price of the lead is noise: white noise on x is amplified by sqrt(sum w_j^2)
    (``noise_gain``), which grows quickly with order and s.
    """

    step: Callable[[float], float]

    def __init__(self, order: int, delay: float, dt: float) -> None:
        if isinstance(order, bool) or not isinstance(order, int) or not 1 <= order <= 3:
            raise ValueError(f"order must be an int in 1..3, got {order!r}")
        if not (math.isfinite(delay) and delay >= 0.0):
            raise ValueError(f"delay must be finite and >= 0 s, got {delay}")
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be finite and > 0 s, got {dt}")
        self.order, self.delay, self.dt = order, float(delay), float(dt)
        s = self.delay / self.dt
        self._all = [lagrange_weights(d, s) for d in range(order + 1)]
        self.weights = self._all[order]
        self.noise_gain = math.sqrt(sum(w * w for w in self.weights))
        self.source = _source(self._all)
        make = define("_factory", self.source.splitlines(), "PolynomialExtrapolator")
        self.step, self._reset = make()

    def reset(self) -> None:
        """Forget the history: the next sample starts over with a hold."""
        self._reset()
