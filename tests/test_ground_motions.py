"""Recorded ground motions (``kind: record``, docs/ground-motions.md): the AT2 and CSV readers,
units, padding and interpolation onto the loop grid, the displacement with its baseline
correction, the shipped El Centro record, and the excitation table's blocks.

Every file is real (written to tmp_path) and every config goes through the loaders the
operator's start goes through; a bad file must be one ConfigError line, never a traceback.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from rtht import config
from rtht.cli import main
from rtht.config import (
    ConfigError,
    load_scenario,
    load_test,
    validate,
)
from rtht.excitation import (
    STANDARD_GRAVITY,
    ExcitationTable,
    integrate_twice,
    load_record,
    read_at2,
    read_record,
    sample,
)
from rtht.excitation.models import RecordedMotion

REPO = Path(__file__).resolve().parents[1]
ELCENTRO = REPO / "sims" / "motions" / "elcentro_ns_chopra.csv"
FRAME3 = REPO / "sims" / "examples" / "frame3-one-actuator-ground-motion.yaml"
G = 9.80665

#: The test section every scenario here shares: the frame3 example's model and controller.
TEST = {
    "name": "record",
    "duration": 2.0,
    "substructure": {
        "kind": "mck",
        "m": [[1.0]],
        "c": [[0.1]],
        "k": [[100.0]],
        "base_stiffness": [100.0],
        "base_damping": [0.1],
    },
    "controller": {"kind": "direct"},
}


def at2_text(values, dt: float, form: str = "new", units: str = "UNITS OF G") -> str:
    """A PEER NGA AT2 file: four header lines, then five values a line (E15.7, as PEER)."""
    n = len(values)
    line4 = f"NPTS={n:7d}, DT={dt:10.8f} SEC," if form == "new" else f"{n:7d}{dt:12.8f}    NPTS, DT"
    head = [
        "PEER NGA STRONG MOTION DATABASE RECORD",
        "Synthetic, 1/1/2000, Test Station, 000",
        f"ACCELERATION TIME SERIES IN {units}",
        line4,
    ]
    body = ["".join(f"{x:15.7E}" for x in values[i : i + 5]) for i in range(0, n, 5)]
    return "\n".join(head + body) + "\n"


def record(path: Path, **fields) -> RecordedMotion:
    return RecordedMotion(kind="record", path=str(path), **fields)


def scenario(tmp_path: Path, inputs: dict, name: str = "scenario.yaml", **test) -> Path:
    """A scenario file in tmp_path whose excitation is ``inputs`` (paths relative to it)."""
    data = {"test": {**TEST, **test, "excitation": inputs}}
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


# --- AT2 --------------------------------------------------------------------------------------

VALUES = [0.0012, -0.0034, 0.25, -0.5, 1.0e-5, 0.0, 0.125, -0.0625, 0.03125, -0.1, 0.2]


@pytest.mark.parametrize("form", ["new", "old"])
def test_at2_both_header_forms(tmp_path, form):
    path = tmp_path / "motion.AT2"
    path.write_text(at2_text(VALUES, 0.005, form))
    dt, g = read_at2(path)
    assert dt == 0.005
    np.testing.assert_array_equal(g, np.array([float(f"{x:15.7E}") for x in VALUES]))
    sig = validate(RecordedMotion, {"kind": "record", "path": str(path), "scale": 0.4}, "t")
    assert sig.format == "at2" and sig.unit is None  # by suffix; g by the PEER convention
    step, acc = read_record(sig)
    assert step == 0.005
    np.testing.assert_allclose(acc, g * G * 0.4, rtol=1e-15)
    assert STANDARD_GRAVITY == G


def test_at2_as_peer_writes_it(tmp_path):
    """PEER's own layout: CRLF lines, Fortran numbers without a leading zero, a short last
    line padded with blanks, units on line 3; a lower-case suffix is still AT2."""
    text = (
        "PEER NGA STRONG MOTION DATABASE RECORD\r\n"
        "Imperial Valley-02, 5/19/1940, El Centro Array #9, 180\r\n"
        "ACCELERATION TIME SERIES IN UNITS OF G\r\n"
        "NPTS=      7, DT=   .0100 SEC,                                             \r\n"
        "   .9984852E-03   .9991426E-03   .9997266E-03  -.1000268E-02   .1000757E-02\r\n"
        "  -.1788528E-03  -.1790158E-03                                             \r\n"
    )
    path = tmp_path / "RSN6.at2"
    path.write_bytes(text.encode())
    sig = record(path)
    assert sig.format == "at2"
    step, acc = read_record(sig)
    assert step == 0.01 and len(acc) == 7
    assert acc[3] == pytest.approx(-0.1000268e-2 * G, rel=1e-15)
    assert acc[-1] == pytest.approx(-0.1790158e-3 * G, rel=1e-15)


def test_at2_format_can_be_named_for_another_suffix(tmp_path):
    path = tmp_path / "motion.txt"
    path.write_text(at2_text(VALUES, 0.01))
    assert record(path, unit="g").format == "csv"  # by suffix
    sig = record(path, format="at2")
    assert read_record(sig)[0] == 0.01


#: name -> (file text, what the message must say)
BAD_AT2 = {
    "fewer-values": (at2_text(VALUES, 0.01).replace("NPTS=     11", "NPTS=     12"), "fewer"),
    "more-values": (at2_text(VALUES, 0.01).replace("NPTS=     11", "NPTS=     10"), "more"),
    "zero-dt": (at2_text(VALUES, 0.0), "line 4: DT must be a positive"),
    "negative-dt": (at2_text(VALUES, 0.01).replace("DT=0.01", "DT=-0.01"), "line 4: DT"),
    "text-dt": (at2_text(VALUES, 0.01).replace("DT=0.01000000", "DT=fast"), "line 4: DT"),
    "no-npts": (at2_text(VALUES, 0.01).replace("NPTS=", "N="), "line 4: no NPTS and DT"),
    "npts-not-whole": (at2_text(VALUES, 0.01).replace("NPTS=     11", "NPTS=   11.5"), "NPTS"),
    # str.isdigit() is true of a superscript two and int() refuses it (was a ValueError)
    "npts-superscript": (
        at2_text(VALUES, 0.01).replace("NPTS=     11", "NPTS= \u00b2"),
        "line 4: NPTS '\u00b2' is not a whole number",
    ),
    "npts-other-digits": (
        at2_text(VALUES, 0.01).replace("NPTS=     11", "NPTS= \u0661\u0661"),
        "line 4: NPTS '\u0661\u0661' is not a whole number",
    ),
    "npts-5000-digits": (  # int() refuses a string over 4300 digits (was a ValueError)
        at2_text(VALUES, 0.01).replace("NPTS=     11", "NPTS= " + "9" * 5000),
        "line 4: NPTS '99999",
    ),
    "npts-too-many": (
        at2_text(VALUES, 0.01).replace("NPTS=     11", "NPTS= 8388609"),
        "line 4: NPTS '8388609' is not in 2..8388608",
    ),
    "text-value": (at2_text(VALUES, 0.01).replace("1.2000000E-03", "abc", 1), "line 5: 'abc'"),
    "nan-value": (at2_text(VALUES, 0.01).replace("1.2000000E-03", "NaN", 1), "line 5: non-fin"),
    "other-unit": (at2_text(VALUES, 0.01, units="UNITS OF CM/SEC/SEC"), "line 3: the header"),
    "short-header": ("PEER NGA\nSynthetic\nUNITS OF G\n", "4 header lines"),
}


@pytest.mark.parametrize("name", sorted(BAD_AT2))
def test_a_broken_at2_is_a_one_line_config_error(tmp_path, name):
    text, needle = BAD_AT2[name]
    path = tmp_path / "bad.AT2"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        read_record(record(path))
    msg = str(err.value)
    assert msg.startswith(f"{path}: ") and needle in msg and "\n" not in msg, msg


def test_a_broken_at2_stops_the_start_naming_the_input(tmp_path, capsys):
    (tmp_path / "bad.AT2").write_text(BAD_AT2["fewer-values"][0])
    path = scenario(tmp_path, {"ground_acceleration": {"kind": "record", "path": "bad.AT2"}})
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    want = f"{path}: test.excitation.ground_acceleration: {tmp_path / 'bad.AT2'}: 11 values"
    assert str(err.value).startswith(want), err.value
    with pytest.raises(ConfigError, match="test.excitation.ground_acceleration"):
        load_test(path)  # the daemon's loader reads it too
    # rtht check: exit 2, one line, no traceback.
    assert main(["check", str(path)]) == 2
    out = capsys.readouterr()
    lines = out.err.splitlines()
    assert len(lines) == 1 and "Traceback" not in out.err, out.err
    assert lines[0] == f"rtht: error: {err.value}"


@pytest.mark.parametrize("name", ["npts-superscript", "npts-5000-digits"])
def test_rtht_check_on_a_hostile_npts_is_one_line_naming_file_and_line(tmp_path, capsys, name):
    (tmp_path / "bad.AT2").write_text(BAD_AT2[name][0])
    path = scenario(tmp_path, {"ground_acceleration": {"kind": "record", "path": "bad.AT2"}})
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    assert err.startswith(f"rtht: error: {path}: test.excitation.ground_acceleration: ")
    assert f"{tmp_path / 'bad.AT2'}: line 4: NPTS " in err


def test_config_refuses_an_at2_in_another_unit_and_inconsistent_fields(tmp_path):
    def refused(fields: dict, needle: str) -> None:
        data = {"kind": "record", "path": "m.AT2", **fields}
        with pytest.raises(ConfigError, match=needle):
            validate(
                config.TestConfig, {**TEST, "excitation": {"ground_acceleration": data}}, "f.yaml"
            )

    refused({"unit": "m/s^2"}, r"ground_acceleration: .*AT2 record is in g")
    refused({"dt": 0.01}, "no columns or dt")
    refused({"path": "m.csv"}, "needs its unit")
    refused({"path": "m.csv", "unit": "g", "dt": 0.01, "time_column": 0}, "not both")
    refused({"unit": "furlong"}, "unit")
    refused({"pad_before": -1.0}, "pad_before")
    refused({"pad_after": 3601.0}, "pad_after")
    refused({"pad_after": math.inf}, "pad_after")
    refused({"quantity": "displacement"}, "ground_acceleration must be quantity: acceleration")
    for name in ("r1", "r2"):
        with pytest.raises(ConfigError, match=f"{name} must be quantity: displacement"):
            validate(
                config.TestConfig,
                {**TEST, "excitation": {name: {"kind": "record", "path": "m.AT2"}}},
                "f.yaml",
            )


# --- CSV --------------------------------------------------------------------------------------


@pytest.mark.parametrize("unit, factor", [("g", G), ("m/s^2", 1.0)])
def test_csv_with_a_time_column_in_either_unit(tmp_path, unit, factor):
    path = tmp_path / "motion.csv"
    # Times start at 10 s: a record's first row is its t = 0 (placed at pad_before).
    path.write_text(
        "# station X\ntime,acc\n"
        + "".join(f"{10 + 0.01 * i:.2f},{x}\n" for i, x in enumerate(VALUES))
    )
    sig = record(path, unit=unit, scale=2.0, time_column="time", value_column="acc")
    step, acc = read_record(sig)
    assert step == pytest.approx(0.01, rel=1e-12)
    np.testing.assert_allclose(acc, np.array(VALUES) * factor * 2.0, rtol=1e-15)
    x, _ = sample(sig, np.array([0.0, 0.02, 0.1]))
    np.testing.assert_allclose(x, np.array(VALUES)[[0, 2, 10]] * factor * 2.0, rtol=1e-12)


def test_csv_with_dt_one_value_a_row(tmp_path):
    path = tmp_path / "motion.csv"
    path.write_text("acc\n" + "".join(f"{x}\n" for x in VALUES))
    sig = record(path, unit="g", dt=0.02)
    step, acc = read_record(sig)
    assert step == 0.02
    np.testing.assert_allclose(acc, np.array(VALUES) * G, rtol=1e-15)
    path.write_text("".join(f"{i},{x}\n" for i, x in enumerate(VALUES)))  # no header
    np.testing.assert_array_equal(
        read_record(record(path, unit="g", dt=0.02, value_column=1))[1], acc
    )


BAD_CSV = {
    "text-value": ("0,0\n0.01,abc\n0.02,0\n", {}, "line 2: 'abc' is not a number"),
    "nan": ("0,0\n0.01,nan\n0.02,0\n", {}, "line 2: non-finite"),
    "not-uniform": (
        "0,0\n0.01,1\n0.03,0\n0.04,0\n",
        {},
        "line 3: time 0.03 s is 0.02 s after the row before",
    ),
    "time-back": ("0,0\n0.01,1\n0.01,0\n", {}, "line 3: time 0.01 s does not increase"),
    "one-row": ("0,0\n", {}, "needs 2.."),
    "missing-column": ("0,0\n0.01\n", {}, "line 2: no column 1"),
    "no-such-name": ("t,a\n0,0\n0.01,1\n", {"value_column": "acc"}, "no column named 'acc'"),
}


@pytest.mark.parametrize("name", sorted(BAD_CSV))
def test_a_broken_csv_record_is_a_config_error(tmp_path, name):
    text, fields, needle = BAD_CSV[name]
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        read_record(record(path, unit="g", **fields))
    assert str(err.value).startswith(f"{path}: ") and needle in str(err.value), err.value


# --- padding and interpolation onto the loop grid ----------------------------------------------


@pytest.mark.parametrize(
    "rate_hz, step", [(4096.0, 1.0 / 256.0), (1000.0, 0.01), (4096.0, 0.02), (1000.0, 0.02)]
)
def test_padding_and_linear_interpolation_on_the_loop_grid(tmp_path, rate_hz, step):
    """Record samples are delivered exactly, between them the straight line, zeros in the
    pads (a record starting or ending off zero ramps over the one step to its pad's zero) and
    after the padded record (a test longer than it)."""
    rng = np.random.default_rng(3)
    g = rng.uniform(-0.5, 0.5, 40)
    g[0], g[-1] = 0.3, -0.2  # off zero at both ends
    path = tmp_path / "m.AT2"
    path.write_text(at2_text(g, step))
    g = read_at2(path)[1]  # as written (7 digits)
    a = g * G * 0.4
    pad_before, pad_after = 25 * step, 50 * step
    sig = record(path, scale=0.4, pad_before=pad_before, pad_after=pad_after)
    start, end = pad_before, pad_before + 39 * step
    n = int(round((end + pad_after + 1.0) * rate_hz))  # 1 s past the padded record
    t = np.arange(n + 1) * (1.0 / rate_hz)
    x, dx = sample(sig, t)
    # Ground truth: the padded record's samples, joined by straight lines, zero outside.
    ts = np.concatenate(([start - step], start + np.arange(40) * step, [end + step]))
    want = np.interp(t, ts, np.concatenate(([0.0], a, [0.0])), left=0.0, right=0.0)
    np.testing.assert_allclose(x, want, rtol=0, atol=1e-12 * np.max(np.abs(a)))
    # Exactly the record's values at its samples (those the grid meets).
    k = np.arange(40) * step * rate_hz + pad_before * rate_hz
    on = np.abs(k - np.rint(k)) < 1e-9
    assert on.sum() >= 2
    np.testing.assert_array_equal(x[np.rint(k[on]).astype(int)], a[on])
    # Midpoints of segments the grid meets: the mean of the two samples.
    km = k[:-1] + 0.5 * step * rate_hz
    mid = np.abs(km - np.rint(km)) < 1e-9
    if rate_hz * step >= 2:
        assert mid.sum() >= 2
        np.testing.assert_allclose(
            x[np.rint(km[mid]).astype(int)], 0.5 * (a[:-1] + a[1:])[mid], rtol=1e-13
        )
    # Zeros in the pads and after the end, the ramps of one step beside the record.
    assert np.all(x[t <= start - step + 1e-12] == 0.0) and np.all(dx[t < start - step] == 0.0)
    assert np.all(x[t >= end + step - 1e-12] == 0.0) and np.all(dx[t > end + step] == 0.0)
    assert np.all(x[(t > start - step + 1e-9) & (t < start)] > 0.0)  # 0 -> 0.3 g
    # The derivative: each segment's slope.
    seg = (t > start + 1e-9) & (t < end - 1e-9)
    j = np.floor((t[seg] - start) / step + 1e-9).astype(int)
    np.testing.assert_allclose(dx[seg], np.diff(a)[j] / step, rtol=1e-9)


def test_a_record_starts_on_its_first_value_without_pads(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text("0.3\n0.1\n-0.2\n")
    sig = record(path, unit="m/s^2", dt=0.01)
    x, _ = sample(sig, np.array([0.0, 0.005, 0.02, 0.0201, 5.0]))
    np.testing.assert_allclose(x, [0.3, 0.2, -0.2, 0.0, 0.0], rtol=1e-12, atol=0)


def test_a_pad_that_is_not_a_whole_number_of_steps_is_refused(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text("0\n1\n0\n")
    with pytest.raises(ConfigError, match=r"pad_before 0.015 s is not a whole number .*\(0.01 s\)"):
        load_record(record(path, unit="g", dt=0.01, pad_before=0.015))


def test_record_path_is_relative_to_the_scenario_file(tmp_path, monkeypatch):
    sub = tmp_path / "tests" / "a"
    (sub / "motions").mkdir(parents=True)
    (sub / "motions" / "m.AT2").write_text(at2_text(VALUES, 0.01))
    path = scenario(sub, {"ground_acceleration": {"kind": "record", "path": "motions/m.AT2"}})
    monkeypatch.chdir(tmp_path)
    sig = load_scenario(path).test.excitation.ground_acceleration
    assert sig.path == str((sub / "motions" / "m.AT2").resolve()) and sig.format == "at2"
    assert load_test(path).excitation.ground_acceleration == sig  # the daemon's loader too


# --- displacement: double integration and baseline correction ----------------------------------


def test_integration_is_exact_for_an_acceleration_linear_between_samples():
    """The velocity and displacement of a piecewise-linear acceleration, from rest: here a
    ramp a = a0 + s t, whose v = a0 t + s t²/2 and d = a0 t²/2 + s t³/6 exactly."""
    h, a0, s = 0.01, -0.7, 3.0
    t = np.arange(501) * h
    v, d = integrate_twice(a0 + s * t, h)
    np.testing.assert_allclose(v, a0 * t + s * t**2 / 2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d, a0 * t**2 / 2 + s * t**3 / 6, rtol=0, atol=1e-12)


def _csv_accel(tmp_path: Path, a: np.ndarray, step: float, **fields) -> RecordedMotion:
    path = tmp_path / "a.csv"
    path.write_text("".join(f"{float(x)!r}\n" for x in a))
    return record(path, unit="m/s^2", dt=step, quantity="displacement", **fields)


def test_sine_acceleration_gives_the_sine_displacement_up_to_the_baseline_correction(tmp_path):
    """a = -A w² sin(w t) over whole cycles, from rest, is d = A sin(w t) - A w t: the drift
    A w t (the record starts at rest, the sine does not) is what the correction removes. The
    delivered displacement differs from the closed form by a quintic p, p(0) = p'(0) = 0,
    within the sampling error (w h)²/4 A; it starts and ends at rest; and it is the least
    squares choice: orthogonal, over the record's samples, to the two free directions."""
    A, f, cycles, per_cycle = 0.01, 2.0, 5, 100
    w, h = 2 * np.pi * f, 1.0 / (per_cycle * f)
    ts = np.arange(cycles * per_cycle + 1) * h
    sig = _csv_accel(tmp_path, -A * w * w * np.sin(w * ts), h)
    rec = load_record(sig)
    t = np.arange(int(round(rec.duration * 4096)) + 1) / 4096
    x, v = sample(sig, t, rec)
    diff = A * np.sin(w * t) - A * w * t - x
    basis = np.stack([t**k for k in range(2, 6)], axis=1)
    coef = np.linalg.lstsq(basis, diff, rcond=None)[0]
    assert np.max(np.abs(diff - basis @ coef)) < (w * h) ** 2 / 4 * A
    assert np.max(np.abs(diff)) > 10 * A  # the drift was there, and is gone
    assert x[0] == 0.0 and v[0] == 0.0 and x[-1] == 0.0 and v[-1] == 0.0
    xs = np.arange(len(rec.value)) / (len(rec.value) - 1)
    bump = xs**2 * (1 - xs) ** 2
    for free in (bump, bump * xs):
        assert abs(rec.value @ free) < 1e-9 * np.linalg.norm(rec.value) * np.linalg.norm(free)


def test_a_motion_that_starts_and_ends_at_rest_is_delivered_as_it_is(tmp_path):
    """d = A sin²(π t/T) sin(w t) has no drift: the correction leaves it (to 1e-3 A) and the
    delivered displacement is its closed form; r1' its closed-form derivative."""
    A, f, cycles, per_cycle = 0.01, 2.0, 10, 100
    w, h = 2 * np.pi * f, 1.0 / (per_cycle * f)
    T = cycles / f
    ts = np.arange(cycles * per_cycle + 1) * h

    def parts(t):
        e, e1 = np.sin(np.pi * t / T) ** 2, (np.pi / T) * np.sin(2 * np.pi * t / T)
        e2 = 2 * (np.pi / T) ** 2 * np.cos(2 * np.pi * t / T)
        s, s1 = np.sin(w * t), w * np.cos(w * t)
        return A * e * s, A * (e1 * s + e * s1), A * (e2 * s + 2 * e1 * s1 - e * w * w * s)

    sig = _csv_accel(tmp_path, parts(ts)[2], h)
    t = np.arange(int(T * 1000) + 1) * 1e-3
    x, v = sample(sig, t)
    d, dd, _ = parts(t)
    assert np.max(np.abs(x - d)) < 1e-3 * A
    assert np.max(np.abs(v - dd)) < 1e-3 * A * w


def test_elcentro_displacement_ends_at_rest_and_is_the_double_integral(tmp_path):
    """The benchmark's setting (×0.4, 5 s of zeros either side) at 4096 Hz: the corrected
    displacement and velocity come back to zero at the padded record's end and stay there;
    the velocity delivered is the displacement's derivative (central differences) and its
    derivative the record's acceleration (to the cubic correction, < 0.1 % of the PGA)."""
    base = {"path": str(ELCENTRO), "unit": "g", "scale": 0.4, "pad_before": 5.0, "pad_after": 5.0}
    acc, dis = record(**base), record(**base, quantity="displacement")
    raw_v, raw_d = integrate_twice(load_record(acc).value, 0.02)
    assert abs(raw_d[-1]) > 5e-4 and abs(raw_v[-1]) > 2e-4  # uncorrected: it does not
    rec = load_record(dis)
    assert rec.duration == pytest.approx(41.18)
    fs = 4096.0
    t = np.arange(int(50 * fs) + 1) / fs
    x, v = sample(dis, t, rec)
    ag, _ = sample(acc, t)
    peak = np.max(np.abs(x))
    assert 0.03 < peak < 0.15  # El Centro's ground displacement: decimetres, ×0.4
    assert np.all(x[t >= rec.duration] == 0.0) and np.all(v[t >= rec.duration] == 0.0)
    near = (t > rec.duration - 0.1) & (t < rec.duration)
    assert np.max(np.abs(x[near])) < 1e-5 * peak and np.max(np.abs(v[near])) < 1e-5
    assert x[0] == 0.0 and v[0] == 0.0  # from rest
    dt = 1.0 / fs
    fd = (x[2:] - x[:-2]) / (2 * dt)
    assert np.max(np.abs(fd - v[1:-1])) < 1e-5 * np.max(np.abs(v))
    fa = (v[2:] - v[:-2]) / (2 * dt)
    assert np.max(np.abs(fa - ag[1:-1])) < 5e-3 * np.max(np.abs(ag))


# --- the shipped El Centro record ---------------------------------------------------------------


def test_the_shipped_elcentro_record():
    """1560 samples at 0.02 s (31.18 s), PGA 0.31882 g = 3.1266 m/s² at 2.04 s, as
    sims/motions/PROVENANCE.md says; the benchmark's (different) record has 3.135 m/s²."""
    sig = record(ELCENTRO, unit="g", time_column="time", value_column="acc (g)")
    step, a = read_record(sig)
    assert len(a) == 1560 and step == pytest.approx(0.02, rel=1e-12)
    i = int(np.argmax(np.abs(a)))
    assert a[i] / G == pytest.approx(-0.31882, abs=1e-12)
    assert abs(a[i]) == pytest.approx(3.12656, abs=1e-5) and i * step == pytest.approx(2.04)
    assert abs(a[i]) == pytest.approx(3.135, rel=0.10)
    assert a[0] == 0.0 and a[-1] == 0.0
    # By index (the defaults) the same.
    np.testing.assert_array_equal(read_record(record(ELCENTRO, unit="g"))[1], a)


def test_the_benchmark_excitation_loads_from_a_scenario(tmp_path):
    path = scenario(
        tmp_path,
        {
            "ground_acceleration": {
                "kind": "record",
                "path": str(ELCENTRO),
                "unit": "g",
                "scale": 0.4,
                "pad_before": 5.0,
                "pad_after": 5.0,
            }
        },
        duration=41.18,
    )
    test = load_scenario(path).test
    t = np.array([0.0, 5.0, 5.0 + 2.04, 41.18])
    x, _ = sample(test.excitation.ground_acceleration, t)
    np.testing.assert_allclose(x, [0.0, 0.0, -0.31882 * G * 0.4, 0.0], atol=1e-12)


# --- the excitation table: blocks -------------------------------------------------------------


def test_excitation_table_blocks_equal_the_whole_grid(tmp_path):
    """At 4096 Hz over several blocks, the table holds exactly the samples of the whole grid:
    the ground acceleration, and a displacement record on r1 with its velocity r1'."""
    base = {"path": str(ELCENTRO), "unit": "g", "pad_before": 0.5}
    xg, r1 = record(**base, scale=0.4), record(**base, scale=0.4, quantity="displacement")
    r2 = record(**base, quantity="displacement", scale=-0.1)
    dt, n = 1.0 / 4096.0, 12_000  # 11 blocks and a part, the strong motion within
    table = ExcitationTable(r1, r2, dt, n, block=1024, xg=xg)
    t = np.arange(n + 1) * dt
    want = [sample(s, t) for s in (r1, r2, xg)]
    got = np.empty((4, n + 1))
    for k in range(n + 1):
        i = table.index(k)
        got[:, k] = table.r1[i], table.r1_dot[i], table.r2[i], table.xg[i]
    np.testing.assert_array_equal(got[0], want[0][0])
    np.testing.assert_array_equal(got[1], want[0][1])
    np.testing.assert_array_equal(got[2], want[1][0])
    np.testing.assert_array_equal(got[3], want[2][0])
    assert np.max(np.abs(got[3])) > 1.0  # the record's strong part is in the table
    k = 4096  # t = 1 s: the record's sample 25 (0.5 s after its start), on the grid
    assert got[3][k] == read_record(xg)[1][25] * 1.0


def test_a_ground_motion_test_runs_and_logs_the_record(tmp_path):
    """``rtht sim`` of the frame3 example under El Centro: the logged ẍg is the record."""
    text = FRAME3.read_text()
    old = "ground_acceleration: {kind: ramped_sine, amplitude: 0.3, frequency_hz: 0.6, ramp: 5.0}"
    assert old in text
    new = (
        f"ground_acceleration: {{kind: record, path: '{ELCENTRO}', unit: g, scale: 0.4, "
        "pad_before: 0.5}"
    )
    path = tmp_path / "frame3-elcentro.yaml"
    path.write_text(text.replace(old, new))
    out = tmp_path / "run.mcap"
    assert main(["sim", str(path), "--out", str(out), "--duration", "3"]) == 0
    from rtht.replay.loader import load

    log = load(out)
    sig = load_scenario(path).test.excitation.ground_acceleration
    t = np.rint(log.channels["t"] / log.dt) * log.dt
    np.testing.assert_allclose(log.channels["xg_ddot"], sample(sig, t)[0], rtol=0, atol=1e-12)
    assert np.max(np.abs(log.channels["xg_ddot"])) > 0.5
