"""Per-channel sensor model: noise, A/D saturation and quantization, transport delay.

A :class:`Sensor` turns the true value of one channel into its reading, once per sample::

    true value -> + noise -> saturation at +-range -> quantization (mid-tread) -> delay line

The order is the physical one: the noise is the transducer's (and its conditioning
amplifier's), so it is added to the true value before anything digital; the A/D then clips
what it is given to its full scale and rounds it to a level; the delay is transport (filter
group delay, bus, buffering) of the *digitized* reading, so what comes out late is an A/D
level, already clipped. Clipping before rounding is what a converter does, and it makes a
saturated reading exactly +-range whenever range is a multiple of the quantum (always the case
with ``bits``); with an explicit ``quantum`` that does not divide the range it is the level
nearest +-range (within q/2). The quantizer rounds to the nearest level, exactly (via
``math.remainder``), ties to the even level; zero is a level (mid-tread).

Reproducibility: every sensor owns its generator, seeded from its spec; two sensors with the
same spec give the same sequence, and :meth:`Sensor.reset` replays it from the start.

Per-sample cost: ``measure`` is generated once per spec as a closure holding only the stages
the spec asks for, with every constant precomputed; a call does float arithmetic, one list read
and write for the delay and, for noise, one generator call or list read; no container is built
per call. Gaussian draws come from numpy in blocks of :data:`BLOCK` (refilled in place when
used up, once every BLOCK calls), uniform draws from ``random.Random.random``: each measured
faster than the other source (below). A spec that does nothing gives the identity and
``is_identity`` so the caller can skip the call.

Measured with ``python -m sims.sensors`` (CPython 3.11.7, the development machine, best of 5
runs of 10**6 calls; ns per call including the call itself; an empty loop iteration is ~17 ns)::

    identity (callers may skip it: is_identity)          ~41
    gaussian, numpy block of BLOCK draws (kept)         ~130    random.Random.gauss: ~510
    uniform, random.Random.random (kept)                ~120    numpy block:         ~132
    quantum only                                        ~110
    full chain (gaussian, range + bits, delay 3)        ~330
"""

from __future__ import annotations

import math
import numbers
import random
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from sims.codegen import define

NOISE_KINDS = ("none", "gaussian", "uniform")
# Gaussian draws per numpy refill. The per-call cost is flat from ~256 up (131 ns at 256, 128 at
# 4096) but a refill is a pause in that one sample (9 us at 256, 118 us at 4096): keep it short.
BLOCK = 256
MAX_BITS = 64


def _identity(x: float) -> float:
    """The reading of a sensor that does nothing: the true value."""
    return x


def _is_int(v: object) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _is_real(v: object) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


@dataclass(frozen=True)
class SensorSpec:
    """What one channel's sensor does to the true value (see the module docstring for order).

    ``noise`` is ``"none"``, ``"gaussian"`` (standard deviation ``sigma``) or ``"uniform"``
    (on [-peak, peak)). ``range`` is the A/D's full scale: readings saturate at +-range.
    Quantization is given either by ``bits`` over the full span 2*range (q = 2*range/2**bits,
    so it needs ``range``) or by an explicit ``quantum`` (with or without a range); at most one
    of the two. ``delay`` is in samples. ``seed`` seeds the noise generator.
    """

    noise: str = "none"
    sigma: float = 0.0
    peak: float = 0.0
    range: float | None = None
    bits: int | None = None
    quantum: float | None = None
    delay: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.noise not in NOISE_KINDS:
            raise ValueError(f"noise must be one of {NOISE_KINDS}, not {self.noise!r}")
        for name in ("sigma", "peak"):
            v = getattr(self, name)
            if not _is_real(v) or not math.isfinite(v) or v < 0.0:
                raise ValueError(f"{name} must be a finite number >= 0, not {v!r}")
        # what the reading adds: 2 peak (the uniform span), sigma times a draw (|z| < 40)
        if not math.isfinite(2.0 * self.peak) or not math.isfinite(40.0 * self.sigma):
            raise ValueError("the noise overflows a float: sigma or peak far too large")
        # A level given for a kind of noise that is not selected is a spec that does not do
        # what it reads as: refuse it rather than ignore it.
        if self.sigma > 0.0 and self.noise != "gaussian":
            raise ValueError(f"sigma is the gaussian noise's std, but noise is {self.noise!r}")
        if self.peak > 0.0 and self.noise != "uniform":
            raise ValueError(f"peak is the uniform noise's half-width, but noise is {self.noise!r}")
        if self.range is not None and (
            not _is_real(self.range) or not math.isfinite(self.range) or self.range <= 0.0
        ):
            raise ValueError(f"range must be a finite number > 0 or None, not {self.range!r}")
        if self.bits is not None and self.quantum is not None:
            raise ValueError("give either bits (with range) or quantum, not both")
        if self.bits is not None:
            if not _is_int(self.bits) or not 1 <= self.bits <= MAX_BITS:
                raise ValueError(f"bits must be an int in 1..{MAX_BITS}, not {self.bits!r}")
            if self.range is None:
                raise ValueError("bits needs range: the quantum is 2*range/2**bits")
        if self.quantum is not None and (
            not _is_real(self.quantum) or not math.isfinite(self.quantum) or self.quantum <= 0.0
        ):
            raise ValueError(f"quantum must be a finite number > 0 or None, not {self.quantum!r}")
        if not _is_int(self.delay) or self.delay < 0:
            raise ValueError(f"delay must be an int number of samples >= 0, not {self.delay!r}")
        if not _is_int(self.seed) or self.seed < 0:
            raise ValueError(f"seed must be an int >= 0, not {self.seed!r}")
        q = self.q
        if q is not None and not (math.isfinite(q) and q > 0.0):
            raise ValueError(f"the quantization step must be finite and > 0, got {q!r}")

    @property
    def q(self) -> float | None:
        """The quantization step, from ``bits`` and ``range`` or ``quantum``; None if none."""
        if self.bits is not None:
            return 2.0 * float(self.range) / 2.0**self.bits  # type: ignore[arg-type]
        return None if self.quantum is None else float(self.quantum)

    @property
    def noisy(self) -> bool:
        """True if a noise of nonzero level is added (a zero sigma or peak adds nothing)."""
        return (self.noise == "gaussian" and self.sigma > 0.0) or (
            self.noise == "uniform" and self.peak > 0.0
        )

    @property
    def is_identity(self) -> bool:
        """True if the reading is the true value: no noise, range, quantization or delay."""
        return not self.noisy and self.range is None and self.q is None and self.delay == 0


def _measure_source(
    gaussian: bool, uniform: bool, saturate: bool, quantize: bool, delay: bool
) -> str:
    """Source of a factory ``make(...) -> (measure, restart)`` with only the stages asked for.

    Generated rather than branched at run time: a skipped stage then costs nothing per call
    (flags tested per call measured ~40 ns slower on the full chain than this).
    """
    state = [v for v, used in (("i", delay), ("j", gaussian)) if used]
    lines = ["def make(block, refill, n_block, rnd, lo_n, span_n, hi, lo, q, rem, buf, d):"]
    lines += ["    i = 0", "    j = 0", "", "    def measure(x):"]
    if state:
        lines.append("        nonlocal " + ", ".join(state))
    if gaussian:  # pre-scaled draws; refilled in place when used up
        lines += [
            "        x += block[j]",
            "        j += 1",
            "        if j == n_block:",
            "            refill()",
            "            j = 0",
        ]
    if uniform:  # the same arithmetic as random.uniform(-peak, peak)
        lines.append("        x += lo_n + span_n * rnd()")
    if saturate:  # comparisons: a NaN passes through, as a failed reading should
        lines += ["        if x > hi:", "            x = hi"]
        lines += ["        elif x < lo:", "            x = lo"]
    if quantize:  # exact nearest level (remainder is exact); +-inf has none and passes
        lines += [
            "        try:",
            "            x -= rem(x, q)",
            "        except ValueError:",
            "            pass",
        ]
    if delay:
        lines += [
            "        y = buf[i]",
            "        buf[i] = x",
            "        i += 1",
            "        if i == d:",
            "            i = 0",
            "        return y",
        ]
    else:
        lines.append("        return x")
    lines += ["", "    def restart():"]
    if state:
        lines += ["        nonlocal " + ", ".join(state)] + [f"        {v} = 0" for v in state]
    else:
        lines.append("        pass")
    lines += ["", "    return measure, restart"]
    return "\n".join(lines) + "\n"


class Sensor:
    """One channel's sensor, built from a :class:`SensorSpec` and the initial true value.

    ``measure(x)`` is called once per sample with the true value and returns the reading. It is
    a plain function attribute (not a method), generated for the spec, so a call costs no
    attribute binding. ``is_identity`` is True when the reading is the true value, so a caller
    may skip the call. Before ``delay`` samples have gone in, the reading is the initial value
    as the A/D gives it (saturated and quantized, without noise: the noise stream stays the
    same whatever the delay).
    """

    measure: Callable[[float], float]

    def __init__(self, spec: SensorSpec | None = None, x0: float = 0.0) -> None:
        self.spec = spec = SensorSpec() if spec is None else spec
        self.x0 = float(x0)
        self.q = spec.q
        self.is_identity = spec.is_identity
        gaussian = spec.noisy and spec.noise == "gaussian"
        uniform = spec.noisy and spec.noise == "uniform"
        self._rng = random.Random(spec.seed) if uniform else None
        self._gen = np.random.default_rng(spec.seed) if gaussian else None
        # the generator's state at its seed, restored by reset (empty: no generator to restore)
        self._gen_state0: Mapping[str, Any] = (
            {} if self._gen is None else self._gen.bit_generator.state
        )
        self._draws = np.empty(BLOCK if gaussian else 0)
        self._block: list[float] = [0.0] * len(self._draws)
        self._buf: list[float] = [0.0] * spec.delay
        self.source: str | None = None  # the generated measure, for reading and debugging
        if self.is_identity:
            self.measure, self._restart = _identity, _nothing
            return
        hi = float(spec.range) if spec.range is not None else math.inf
        self.source = _measure_source(
            gaussian, uniform, spec.range is not None, self.q is not None, spec.delay > 0
        )
        make = define("make", self.source.splitlines(), "sims.sensors")
        self.measure, self._restart = make(
            self._block,
            self._refill,
            BLOCK,
            None if self._rng is None else self._rng.random,
            -spec.peak,
            2.0 * spec.peak,
            hi,
            -hi,
            self.q,
            math.remainder,
            self._buf,
            spec.delay,
        )
        self.reset()

    def _refill(self) -> None:
        """Next block of gaussian draws, scaled by sigma, into the same list (amortized)."""
        self._gen.standard_normal(out=self._draws)  # type: ignore[union-attr]
        np.multiply(self._draws, self.spec.sigma, out=self._draws)
        self._block[:] = self._draws.tolist()

    def adc(self, x: float) -> float:
        """The A/D's reading of ``x`` without noise: saturated at +-range, then quantized."""
        x = float(x)
        r, q = self.spec.range, self.q
        if r is not None and not math.isnan(x):
            x = min(max(x, -float(r)), float(r))
        if q is not None and math.isfinite(x):
            x -= math.remainder(x, q)
        return x

    def reset(self, x0: float | None = None) -> None:
        """Restart: the delay line full of ``x0`` (default: the initial value given at
        construction) as the A/D reads it, and the noise generator at its seed, so that the
        run that follows is the same as the first."""
        if x0 is not None:
            self.x0 = float(x0)
        self._buf[:] = [self.adc(self.x0)] * len(self._buf)  # in place: measure holds it
        if self._rng is not None:
            self._rng.seed(self.spec.seed)
        if self._gen is not None:
            self._gen.bit_generator.state = self._gen_state0
            self._refill()
        self._restart()


def _nothing() -> None:
    """The restart of a sensor with no state."""


def _bench(n: int = 1_000_000) -> dict[str, float]:
    """ns per ``measure`` call (best of 5 runs of n calls), with the rejected alternatives for
    the noise draws, to keep the choice honest: ``python -m sims.sensors``."""
    import timeit

    def per_call(f: Callable[[float], float]) -> float:
        env = {"f": f, "r": range(n)}
        return min(timeit.repeat("for _ in r: f(0.3)", number=1, repeat=5, globals=env)) / n * 1e9

    gauss, uniform_np = random.Random(0).gauss, np.random.default_rng(0)
    draws, k = uniform_np.uniform(-0.1, 0.1, BLOCK).tolist(), 0

    def gauss_random(x: float) -> float:
        return x + gauss(0.0, 0.1)

    def uniform_block(x: float) -> float:
        nonlocal k
        x += draws[k]
        k += 1
        if k == BLOCK:
            draws[:] = uniform_np.uniform(-0.1, 0.1, BLOCK).tolist()
            k = 0
        return x

    full = SensorSpec(noise="gaussian", sigma=0.1, range=1.0, bits=16, delay=3, seed=1)
    cases: dict[str, Callable[[float], float]] = {
        "identity": Sensor().measure,
        "gaussian (numpy block)": Sensor(SensorSpec(noise="gaussian", sigma=0.1)).measure,
        "gaussian (random.Random.gauss)": gauss_random,
        "uniform (random.Random.random)": Sensor(SensorSpec(noise="uniform", peak=0.1)).measure,
        "uniform (numpy block)": uniform_block,
        "quantum only": Sensor(SensorSpec(quantum=2.0**-18)).measure,
        "full chain (gaussian, range+bits, delay 3)": Sensor(full).measure,
    }
    empty = timeit.repeat("for _ in r: pass", number=1, repeat=5, globals={"r": range(n)})
    return {"empty loop iteration": min(empty) / n * 1e9} | {
        name: per_call(f) for name, f in cases.items()
    }


if __name__ == "__main__":
    for name, ns in _bench().items():
        print(f"{name:44s} {ns:7.1f} ns")
