"""The per-channel sensor model: noise statistics, A/D saturation and quantization, delay, the
order of the chain, reproducibility by seed, and the spec's validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sims.sensors import BLOCK, Sensor, SensorSpec

N = 200_000
Q18 = 2.0**-18  # the RTHS benchmark's quantum


def run(sensor: Sensor, xs) -> np.ndarray:
    """The readings of ``sensor`` for the true values ``xs``, one call per sample."""
    measure = sensor.measure
    return np.array([measure(float(x)) for x in xs])


def test_gaussian_noise_has_the_spec_mean_and_std():
    sigma, x = 0.05, 1.25
    y = run(Sensor(SensorSpec(noise="gaussian", sigma=sigma, seed=3)), [x] * N)
    assert abs(y.mean() - x) < 4 * sigma / math.sqrt(N)
    assert y.std() == pytest.approx(sigma, rel=0.01)


def test_gaussian_blocks_are_fresh_draws_not_a_repeated_block():
    y = run(Sensor(SensorSpec(noise="gaussian", sigma=1.0, seed=0)), [0.0] * (3 * BLOCK))
    assert not np.array_equal(y[:BLOCK], y[BLOCK : 2 * BLOCK])
    assert not np.array_equal(y[BLOCK : 2 * BLOCK], y[2 * BLOCK :])
    assert len(np.unique(y)) == len(y)


def test_uniform_noise_stays_within_its_bounds_with_the_spec_std():
    peak, x = 0.5, 2.0  # 1.5 and 2.5 are exact, so the bounds hold to the last bit
    y = run(Sensor(SensorSpec(noise="uniform", peak=peak, seed=5)), [x] * N)
    assert y.min() >= x - peak and y.max() <= x + peak
    assert y.min() < x - 0.99 * peak and y.max() > x + 0.99 * peak  # it fills the interval
    assert y.std() == pytest.approx(peak / math.sqrt(3.0), rel=0.01)


@pytest.mark.parametrize("spec", [SensorSpec(quantum=Q18), SensorSpec(range=10.0, bits=16)])
def test_a_ramp_through_the_quantizer_steps_by_exactly_q(spec: SensorSpec):
    q = spec.q
    xs = np.arange(-400, 401) * (q / 16.0)  # -25 q .. 25 q in sixteenths of a step
    y = run(Sensor(spec), xs)
    assert np.all(np.abs(y - xs) <= q / 2)
    steps = np.diff(y)
    assert set(steps[steps != 0.0]) == {q}  # monotone, and every step exactly one quantum
    assert np.all(y / q == np.round(y / q))  # every reading is a level
    assert len(np.unique(y)) == 51


def test_quantizer_is_mid_tread():
    s = Sensor(SensorSpec(quantum=Q18))
    assert s.measure(0.0) == 0.0
    assert s.measure(0.49 * Q18) == 0.0 and s.measure(-0.49 * Q18) == 0.0  # a tread at zero
    assert s.measure(0.51 * Q18) == Q18 and s.measure(-0.51 * Q18) == -Q18


def test_bits_over_the_range_give_the_quantum():
    assert SensorSpec(range=10.0, bits=16).q == 20.0 / 2**16
    assert SensorSpec(range=1.0, bits=1).q == 1.0
    s = Sensor(SensorSpec(range=10.0, bits=12))
    q = 20.0 / 4096
    assert s.measure(3.4 * q) == 3 * q and s.measure(-7.6 * q) == -8 * q


def test_saturation_at_plus_minus_range():
    s = Sensor(SensorSpec(range=2.0))
    xs = (5.0, -5.0, 2.0, -2.0, 1.99, -1.99, 0.3)
    assert [s.measure(x) for x in xs] == [2.0, -2.0, 2.0, -2.0, 1.99, -1.99, 0.3]
    s = Sensor(SensorSpec(range=2.0, bits=10))  # a saturated reading is the full scale exactly
    assert s.measure(1e9) == 2.0 and s.measure(-1e9) == -2.0


def test_a_failed_value_passes_through_as_nan():
    s = Sensor(SensorSpec(range=1.0, bits=8))
    assert math.isnan(s.measure(math.nan))
    assert s.measure(math.inf) == 1.0
    assert Sensor(SensorSpec(quantum=Q18)).measure(-math.inf) == -math.inf


@pytest.mark.parametrize("d", [1, 3, 17])
def test_delay_shifts_by_d_with_the_initial_value_before(d: int):
    xs = np.random.default_rng(9).normal(size=200)
    y = run(Sensor(SensorSpec(delay=d), x0=0.7), xs)
    assert np.array_equal(y[:d], [0.7] * d)
    assert np.array_equal(y[d:], xs[:-d])


def test_the_chain_is_noise_then_saturation_then_quantization_then_delay():
    """Each check fails for another order of the stages."""
    chain = {"noise": "gaussian", "sigma": 0.05, "range": 1.0, "quantum": 0.3, "seed": 4}
    xs = np.linspace(0.0, 3.0, 3001)
    y = run(Sensor(SensorSpec(**chain, delay=2), x0=2.0), xs)
    undelayed = run(Sensor(SensorSpec(**chain)), xs)
    top = 3 * 0.3  # the highest level inside the range, as the quantizer computes it
    # Delay last: the delayed readings are the undelayed ones shifted, noise included (delaying
    # the true value before the noise would pair sample k-d with noise draw k), and the first
    # are the initial value as the A/D reads it, noiseless: 2.0 -> 1.0 -> 0.9 (top).
    assert np.array_equal(y[2:], undelayed[:-2])
    assert list(y[:2]) == [top, top]
    # Saturation before quantization: 1.0 is not a level of 0.3, so clipping to +-1 and then
    # rounding tops out at 0.9; rounding first and then clipping would read 1.0.
    assert undelayed.max() == top
    assert np.allclose(undelayed / 0.3, np.round(undelayed / 0.3), rtol=0, atol=1e-12)
    # Noise before saturation: far above the range every reading is the full-scale level;
    # noise added after the A/D would scatter them.
    assert len(set(undelayed[xs >= 1.5])) == 1
    # Noise before quantization: near zero the readings are levels, not level + noise.
    assert set(np.round(undelayed[xs < 0.05], 12)) <= {0.0, 0.3, -0.3}


def test_noise_at_the_saturation_limit_is_clipped():
    y = run(Sensor(SensorSpec(noise="gaussian", sigma=0.1, range=1.0, seed=2)), [1.0] * 10_000)
    assert y.max() == 1.0  # noise then clipping; clipping then noise would exceed 1
    assert 0.45 < np.mean(y == 1.0) < 0.55 and y.min() < 0.9


@pytest.mark.parametrize(
    "spec",
    [
        SensorSpec(noise="gaussian", sigma=0.1, range=1.0, bits=12, delay=2, seed=11),
        SensorSpec(noise="uniform", peak=0.1, quantum=Q18, seed=11),
    ],
)
def test_same_seed_same_sequence_other_seed_differs(spec: SensorSpec):
    xs = np.sin(np.arange(3 * BLOCK + 5) * 0.01)
    a, b = run(Sensor(spec), xs), run(Sensor(spec), xs)
    assert np.array_equal(a, b)
    other = SensorSpec(**{**spec.__dict__, "seed": 12})
    assert not np.array_equal(a, run(Sensor(other), xs))


def test_reset_restarts_the_same_sequence():
    spec = SensorSpec(noise="gaussian", sigma=0.1, range=1.0, bits=12, delay=3, seed=8)
    xs = np.cos(np.arange(2 * BLOCK + 7) * 0.02)
    s = Sensor(spec, x0=0.25)
    first = run(s, xs)
    s.reset()
    assert np.array_equal(run(s, xs), first)
    s.reset(-0.5)  # a new initial value fills the delay line; the noise restarts the same
    again = run(s, xs)
    q = spec.q
    assert np.array_equal(again[:3], [round(-0.5 / q) * q] * 3)
    assert np.array_equal(again[3:], first[3:])
    u = Sensor(SensorSpec(noise="uniform", peak=0.2, seed=1))
    first = run(u, xs)
    u.reset()
    assert np.array_equal(run(u, xs), first)


def test_a_spec_that_does_nothing_is_the_identity():
    assert SensorSpec().is_identity and Sensor().is_identity
    assert SensorSpec(noise="gaussian", sigma=0.0).is_identity
    s = Sensor()
    assert all(s.measure(x) == x for x in (0.0, -3.5, 1e300))
    for spec in (
        SensorSpec(delay=1),
        SensorSpec(range=5.0),
        SensorSpec(quantum=Q18),
        SensorSpec(noise="uniform", peak=0.01),
    ):
        assert not spec.is_identity and not Sensor(spec).is_identity


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"bits": 12}, "bits needs range"),
        ({"range": 1.0, "bits": 12, "quantum": Q18}, "either bits .* or quantum, not both"),
        ({"noise": "gaussian", "sigma": -0.1}, "sigma must be a finite number >= 0"),
        ({"delay": -1}, "delay must be an int number of samples >= 0"),
        ({"delay": 1.5}, "delay must be an int"),
        ({"noise": "pink"}, "noise must be one of"),
        ({"noise": "uniform", "sigma": 0.1}, "sigma is the gaussian noise's std"),
        ({"peak": 0.1}, "peak is the uniform noise's half-width"),
        ({"noise": "uniform", "peak": math.nan}, "peak must be a finite number"),
        ({"range": 0.0}, "range must be a finite number > 0"),
        ({"range": 1.0, "bits": 0}, "bits must be an int in 1..64"),
        ({"quantum": -Q18}, "quantum must be a finite number > 0"),
        ({"seed": -1}, "seed must be an int >= 0"),
    ],
)
def test_invalid_specs_are_refused_with_a_message(kwargs: dict, message: str):
    with pytest.raises(ValueError, match=message):
        SensorSpec(**kwargs)
