"""Compensator settings for a servo-hydraulic rig with CSI, by rules computed from the plant.

A lab compares compensators on equal terms only if each is configured by a stated procedure,
not by hand per case against the results. These are the procedures, used by
``bench/compensators.py`` and ``bench/benchmark_compensators.py`` (which ships the settings of
the RTHS benchmark's cases as scenario files); they read the rig's actuator and specimen (the
plant u -> x: the actuator's chain closed by the specimen's dynamic stiffness K_d(s) at small
amplitude, :func:`specimen_stiffness`; for a linear specimen exactly
``sims.actuators.ServoHydraulic.transfer_function``) and the scenario's frame:

- f1: the whole frame's first natural frequency (numerical part + specimen, undamped);
  tau1 = -arg P(j w1) / w1, the plant's phase delay there;
- ``pi_lead``: the benchmark's published lead and PI (the config default);
- ``feedforward``: b0 / (c2 s^2 + c1 s + c0) with b0 = 1, c0 = 1 / P(0) (the DC gain
  matched) and c1, c2 from 1/P(j w1) = c0 - c2 w1^2 + j c1 w1 (magnitude and phase matched
  at f1): the second-order inverse exact at DC and at the first mode;
- ``feedforward + PI``: the same, with pi_lead's kp = 2, ki = 95: the feedback loop
  1 + (kp + ki/s) P is then the benchmark's (stable on this plant by its design), and the
  feedforward replaces the lead as the reference path;
- ``direct + extrapolation``: the polynomial extrapolator (order 2, 3) ``tau1`` ahead;
- ``ats`` (order 1, 2): window = 2 first-mode periods (2 / f1 in samples), the same low-pass
  at 3 f1 on both sides of the regression (filter_hz), initial coefficients direct (the
  default), no bounds, and no identification while the measured displacement's RMS over the
  window is below 10 times the displacement sensor's noise (``min_rms``: noise alone, rich and
  uncorrelated with the command, identifies a0 = 0 and collapses the command in a quiet pad);
- ``mcsmd``: reference model b_m/(s + a_m) with a_m = b_m = w1 / tan(-arg P(j w1)), the
  first-order lag with the plant's DC gain 1 and its phase at f1, so that k0 = 0, kr0 = 1
  (started there) are its ideal gains: the command starts as r' = x + x'/a_m, a first-order
  lead, not the bare direct command. The gain laws integrate y_e x = c_e e x, which scales
  with the displacement squared, so the paper's weightings (alpha 5, beta = alpha/10,
  c_e 400, for its Case 1 reference of X_PAPER peak) are kept with alpha, beta scaled by
  (X_PAPER / x_ref)^2, x_ref the peak of this test's reference (the whole frame's floor-1
  displacement under the record, computed here: the emulated reference does not depend on
  the controller);
- ``mcsmd + lead``: the same, then the benchmark's lead G_T as a ``tf`` stage (composition).

"""

from __future__ import annotations

import math

import numpy as np

from rtht.control.pi_lead import BENCHMARK_LEAD

X_PAPER = 9.2e-3  # m: peak of the paper Case 1 reference (fig12's emu_x1, its 20 mm excitation)
PAPER_MCSMD = {"alpha": 5.0, "c_e": 400.0}  # the paper's weightings (beta = alpha / 10)


def specimen_stiffness(spec) -> tuple[np.ndarray, np.ndarray]:
    """(num, den) of the specimen's dynamic stiffness K_d(s) = R(s) / x(s) about rest: a linear
    SDOF m s^2 + c s + k; an MR damper before it yields (z ~ A (x - y), docs/physical.md),
    m s^2 + k1 + c1 s (c0 s + K') / ((c0 + c1) s + K'), K' = alpha A + k0: at rest it is a
    28.6 kN s/m dashpot (1 V), which is what a controller meets in a quiet pad."""
    if spec.kind == "mr_damper":
        from sims.specimens import MRDamper

        mr = MRDamper(**spec.model_dump(exclude={"kind"}))
        alpha, c0, c1 = mr.coefficients
        kp = alpha * mr.A + mr.k0
        den = np.array([c0 + c1, kp])
        num = np.polyadd(np.polymul([mr.m, 0.0, mr.k1], den), np.polymul([c1, 0.0], [c0, kp]))
        return num, den
    if spec.kind != "linear":
        raise ValueError(f"no small-amplitude stiffness rule for a {spec.kind} specimen")
    return np.array([spec.m, spec.c, spec.k], float), np.array([1.0])


def specimen_mck(spec) -> tuple[float, float, float]:
    """The specimen as an SDOF (m, c, k) well below its own dynamics: itself when linear; an
    MR damper at rest, (m, c1, k1) (K_d above for w << K' / (c0 + c1), 810 rad/s at 1 V)."""
    if spec.kind == "mr_damper":
        num, den = specimen_stiffness(spec)
        return float(num[0] / den[0]), float(num[1] / den[0]), float(num[-1] / den[-1])
    return float(spec.m), float(spec.c), float(spec.k)


def plant(sc) -> tuple[np.ndarray, np.ndarray]:
    """(num, den) of u -> x: the rig's servo-hydraulic actuator on its specimen about rest,
    g a1b0 D / ([(s + a3) N + a2 s D](s^2 + b1 s + b2) + a1b0 D) with K_d = N / D (for a linear
    specimen the benchmark notes' fifth-order plant, term for term)."""
    from sims.actuators import ServoHydraulic

    act = ServoHydraulic(**sc.rig.sim.interface_actuator.model_dump(exclude={"kind"}))
    kn, kd = specimen_stiffness(sc.rig.sim.specimen)
    inner = np.polyadd(np.polymul([1.0, act.a3], kn), np.polymul([act.a2, 0.0], kd))
    den = np.polyadd(np.polymul(inner, [1.0, act.beta1, act.beta2]), act.a1b0 * kd)
    return act.g * act.a1b0 * kd, den


def pi_lead_loop_at_rest(sc, kp: float, ki: float, freq_hz) -> np.ndarray:
    """The open loop of a ``pi_lead`` test about rest, L(jw) = (kp + ki/s) P (1 + G_T H K_d)
    e^(-s dt/2): the PI on the plant, whose measured displacement x also moves the target,
    since the specimen's force -K_d x drives the numerical model (H: its interface compliance)
    and G_T, the lead, passes that on; the half sample is the command's hold. Stable as a
    single loop when |L| < 1 where its phase crosses -180 degrees (docs/physical.md: the MR
    damper frame)."""
    sub = sc.test.substructure
    m, c, k = (np.array(a, float) for a in (sub.m, sub.c, sub.k))
    i = sub.dofs.index(sub.interface)
    num, den = plant(sc)
    kn, kd = specimen_stiffness(sc.rig.sim.specimen)
    lead = sc.test.controller.lead
    dt = 1.0 / sc.rig.loop.rate_hz
    out = []
    for f in np.atleast_1d(freq_hz):
        s = 2j * np.pi * f
        h = np.linalg.inv(m * s * s + c * s + k)[i, i]
        gt = np.polyval(lead.num, s) / np.polyval(lead.den, s)
        p = np.polyval(num, s) / np.polyval(den, s)
        stiff = np.polyval(kn, s) / np.polyval(kd, s)
        out.append((kp + ki / s) * p * (1.0 + gt * h * stiff) * np.exp(-s * dt / 2))
    return np.array(out)


def whole_frame(sc) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """M, C, K of the numerical part with the specimen (as an SDOF, :func:`specimen_mck`) added
    at the interface, and the test's ground load vector -M_n iota_n (for the benchmark's
    iota_n = M_n^-1 M 1, the reference's -M 1 on every mass: docs/physical.md)."""
    sub = sc.test.substructure
    m, c, k = (np.array(a, float) for a in (sub.m, sub.c, sub.k))
    ground = -(m @ np.array(sub.ground_influence, float))
    i = sub.dofs.index(sub.interface)
    for mat, v in zip((m, c, k), specimen_mck(sc.rig.sim.specimen), strict=True):
        mat[i, i] += v
    return m, c, k, ground


def reference_peak(sc, dt: float) -> float:
    """Peak floor-1 displacement of the whole frame under the test's ground acceleration,
    held over each cycle (zero-order hold, the matrix exponential): the scale of the emulated
    reference (which takes the record linear within the cycle; a rule needs only the scale,
    and the shipped settings keep the figure they were made with)."""
    from scipy.linalg import expm

    from rtht.excitation import sample

    m, c, k, ground = whole_frame(sc)
    n = len(m)
    mi = np.linalg.inv(m)
    a = np.zeros((2 * n + 1, 2 * n + 1))
    a[:n, n : 2 * n] = np.eye(n)
    a[n : 2 * n, :n], a[n : 2 * n, n : 2 * n] = -mi @ k, -mi @ c
    a[n : 2 * n, 2 * n] = mi @ ground
    g = expm(a * dt)
    phi, gam = g[: 2 * n, : 2 * n], g[: 2 * n, 2 * n]
    steps = int(round(sc.test.duration / dt))
    xg = sample(sc.test.excitation.ground_acceleration, np.arange(steps) * dt)[0]
    i = sc.test.substructure.dofs.index(sc.test.substructure.interface)
    z, peak = np.zeros(2 * n), 0.0
    for u in xg.tolist():
        z = phi @ z + gam * u
        peak = max(peak, abs(z[i]))
    return peak


def design(sc, dt: float) -> dict:
    """Every number the CSI compensators are built from, by the rules of the module doc."""
    num, den = plant(sc)
    m, _, k, _ = whole_frame(sc)
    f1 = float(np.sqrt(np.min(np.linalg.eigvals(np.linalg.solve(m, k)).real)) / (2 * np.pi))
    w1 = 2 * np.pi * f1

    def p(w: float) -> complex:
        return complex(np.polyval(num, 1j * w) / np.polyval(den, 1j * w))

    dc = p(0.0).real
    phase1 = -math.atan2(p(w1).imag, p(w1).real)
    inv = 1.0 / p(w1)
    c0 = 1.0 / dc
    c1, c2 = inv.imag / w1, (c0 - inv.real) / w1**2
    x_ref = float(reference_peak(sc, dt))
    scale = (X_PAPER / x_ref) ** 2
    alpha = PAPER_MCSMD["alpha"] * scale
    return {
        "plant": (num, den),
        "p": p,
        "dc": dc,
        "f1": f1,
        "tau1": phase1 / w1,
        "ff": {"num": [1.0], "den": [c2, c1, c0]},
        "a_m": w1 / math.tan(phase1),
        "x_ref": x_ref,
        "alpha": alpha,
        "beta": alpha / 10.0,
        "window": int(round(2.0 / (f1 * dt))),
        "filter_hz": 3.0 * f1,
        "min_rms": 10.0 * noise_rms(sc),
    }


def noise_rms(sc) -> float:
    """The RMS of the rig's displacement-sensor noise (0 for a rig without one)."""
    sensors = getattr(sc.rig.sim, "sensors", None) or {}
    x1 = sensors.get("x1")
    if x1 is None or x1.noise == "none":
        return 0.0
    return x1.sigma if x1.noise == "gaussian" else x1.peak / math.sqrt(3.0)


def compensators(d: dict) -> dict[str, dict]:
    ff, tau = d["ff"], d["tau1"]
    ats = {
        "kind": "ats", "window": d["window"], "filter_hz": d["filter_hz"],
        "min_rms": d["min_rms"],
    }  # fmt: skip
    mcsmd = {
        "kind": "mcsmd", "a_m": d["a_m"], "b_m": d["a_m"], "alpha": d["alpha"],
        "beta": d["beta"], "c_e": PAPER_MCSMD["c_e"], "k0": 0.0, "kr0": 1.0,
    }  # fmt: skip
    lead = BENCHMARK_LEAD.model_dump()
    return {
        "direct": {"kind": "direct"},
        "pi_lead (benchmark coeffs)": {"kind": "pi_lead"},
        "feedforward (fit)": {"kind": "feedforward", "plant": ff},
        "feedforward (fit) + PI 2, 95": {"kind": "feedforward", "plant": ff, "kp": 2.0, "ki": 95.0},
        "direct + extrap. order 2": {
            "kind": "direct",
            "stages": [{"kind": "extrapolation", "order": 2, "delay": tau}],
        },
        "direct + extrap. order 3": {
            "kind": "direct",
            "stages": [{"kind": "extrapolation", "order": 3, "delay": tau}],
        },
        "ats order 1, filtered": {**ats, "order": 1},
        "ats order 2, filtered": {**ats, "order": 2},
        "mcsmd (scaled, K 0, K_r 1)": mcsmd,
        "mcsmd + benchmark lead": {**mcsmd, "stages": [{"kind": "tf", **lead}]},
    }


#: (slug, label, the design table's key or a fixed config)
ROSTER = (
    ("direct", "direct", "direct"),
    ("sample-controller", "sample controller (benchmark timing)", None),
    ("pi-lead", "pi_lead, rtht's timing", "pi_lead (benchmark coeffs)"),
    ("feedforward", "feedforward (fit)", "feedforward (fit)"),
    ("feedforward-pi", "feedforward (fit) + PI", "feedforward (fit) + PI 2, 95"),
    ("extrapolation-3", "direct + extrapolation, order 3", "direct + extrap. order 3"),
    ("ats-1", "ats order 1, filtered", "ats order 1, filtered"),
    ("mcsmd", "mcsmd (paper, scaled)", "mcsmd (scaled, K 0, K_r 1)"),
)

HEADER = """\
# RTHS benchmark case {case} with {label}: generated by bench/benchmark_compensators.py from
# rths-benchmark-case{case}.yaml, the controller configured by the rules of
# rtht/control/blocks/design.py from this case's plant and frame (docs/benchmark.md).
"""


def case_settings(path) -> list[tuple[str, str, dict]]:
    """(slug, label, scenario data) of every compensator of :data:`ROSTER` for a benchmark case
    file, each configured by these rules from the case's own plant and frame (the files of
    ``sims/scenarios/benchmark/``, one directory below the case file)."""
    import yaml

    from rtht.config import load_scenario, load_yaml

    data = load_yaml(path)
    sc = load_scenario(path)
    table = compensators(design(sc, 1.0 / sc.rig.loop.rate_hz))
    out = []
    for slug, label, key in ROSTER:
        ctrl = data["test"]["controller"] if key is None else table[key]
        d = yaml.safe_load(yaml.safe_dump(data))
        d["test"]["controller"] = ctrl
        d["test"]["name"] = f"{data['test']['name']}-{slug}"
        rec = d["test"]["excitation"]["ground_acceleration"]
        rec["path"] = "../" + rec["path"]  # one directory deeper
        out.append((slug, label, d))
    return out
