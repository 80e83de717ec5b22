"""The discretized numerical substructure (rtht.model) against the continuous model.

The continuous equations are written out here from the substructure description (not taken
from rtht.model), and solved with scipy.signal.lsim: with inputs held over each cycle (zero-
order hold) the discrete model must agree to rounding; with smooth inputs it must converge to
the continuous response as the cycle shrinks.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import lsim

from rtht.config import ChainSubstructure, MCKSubstructure
from rtht.model import NumericalModel

DT = 1e-3


def chain_matrices(masses, springs, dampers):
    """M, C, K and the base vectors of r1 -s0- m0 -s1- m1 -s2- m2 ... (free far end)."""
    n = len(masses)
    m = np.diag(masses)
    k = np.zeros((n, n))
    c = np.zeros((n, n))
    for i in range(n):
        for mat, val in ((k, springs[i]), (c, dampers[i])):
            mat[i, i] += val
            if i > 0:
                mat[i - 1, i - 1] += val
                mat[i - 1, i] -= val
                mat[i, i - 1] -= val
    kr, cr = np.zeros(n), np.zeros(n)
    kr[0], cr[0] = springs[0], dampers[0]
    return m, c, k, kr, cr


def state_space(m, c, k, kr, cr, interface):
    """z = [x, x'], inputs [r1, r1', F] with F acting on the interface DOF."""
    n = m.shape[0]
    minv = np.linalg.inv(m)
    a = np.block([[np.zeros((n, n)), np.eye(n)], [-minv @ k, -minv @ c]])
    e = np.zeros(n)
    e[interface] = 1.0
    b = np.zeros((2 * n, 3))
    b[n:, 0], b[n:, 1], b[n:, 2] = minv @ kr, minv @ cr, minv @ e
    return a, b


def run_model(model: NumericalModel, u: np.ndarray) -> np.ndarray:
    """States z_0..z_N for held inputs u[k] = (r1, r1', F) over cycle k."""
    out = [model.state]
    xs = [model.x]
    for r1, r1d, f in u:
        model.advance(float(r1), float(r1d), 0.0, float(f))
        out.append(model.state)
        xs.append(model.x)
    return np.array(out), np.array(xs)


def inputs(n: int, seed: int = 0) -> np.ndarray:
    """Rich, held inputs: a few sines plus noise on r1, r1' and F."""
    t = np.arange(n) * DT
    rng = np.random.default_rng(seed)
    r1 = 0.01 * np.sin(2 * np.pi * 0.7 * t) + 0.004 * np.sin(2 * np.pi * 3.1 * t)
    r1d = np.gradient(r1, DT)
    f = 2.0 * np.sin(2 * np.pi * 1.9 * t + 0.4) + 0.3 * rng.standard_normal(n)
    return np.column_stack([r1, r1d, f])


def lsim_zoh(a, b, u, z0=None):
    n = len(u)
    t = np.arange(n + 1) * DT
    uu = np.vstack([u, u[-1]])
    _, _, z = lsim(
        (a, b, np.eye(a.shape[0]), np.zeros((a.shape[0], 3))), uu, t, X0=z0, interp=False
    )
    return z


CHAIN3 = dict(masses=[1.5, 1.0, 0.8], springs=[300.0, 200.0, 150.0], dampers=[1.2, 0.8, 0.5])


@pytest.mark.parametrize(("interface", "index"), [("mid", 1), (1, 1), ("top", 2), (-1, 2)])
def test_chain_matches_continuous_zoh_solution(interface, index):
    sub = ChainSubstructure(**CHAIN3, dofs=["base", "mid", "top"], interface=interface)
    model = NumericalModel(sub, DT)
    u = inputs(3000)
    z, x = run_model(model, u)
    a, b = state_space(*chain_matrices(**CHAIN3), index)
    z_ref = lsim_zoh(a, b, u)
    np.testing.assert_allclose(z, z_ref, rtol=1e-8, atol=1e-11)
    np.testing.assert_array_equal(x, z[:, index])  # model.x is the named interface DOF
    assert model.v == z[-1, 3 + index]


def test_interface_name_selects_where_the_force_enters():
    """The same force on a different DOF gives a different response: the choice matters."""
    u = inputs(2000)
    u[:, :2] = 0.0
    runs = {}
    for name in ("base", "mid", "top"):
        model = NumericalModel(
            ChainSubstructure(**CHAIN3, dofs=["base", "mid", "top"], interface=name), DT
        )
        runs[name] = run_model(model, u)[0]
    assert not np.allclose(runs["base"], runs["mid"])
    assert not np.allclose(runs["mid"], runs["top"])
    # Static check: K^-1 e_i F is a rest state under a constant force F on DOF i, and only
    # for the DOF the interface names.
    _, _, k, _, _ = chain_matrices(**CHAIN3)
    for name, i in (("base", 0), ("top", 2)):
        e = np.zeros(3)
        e[i] = 5.0
        static = np.linalg.solve(k, e)
        model = NumericalModel(
            ChainSubstructure(**CHAIN3, dofs=["base", "mid", "top"], interface=name), DT
        )
        model.reset([*static, 0.0, 0.0, 0.0])
        for _ in range(2000):
            model.advance(0.0, 0.0, 0.0, 5.0)
        np.testing.assert_allclose(model.state, [*static, 0.0, 0.0, 0.0], atol=1e-13)
        assert model.x == pytest.approx(static[i], rel=1e-12)


SHEAR = dict(m1=2.0, m2=1.5, k1=800.0, k2=600.0, c1=2.0, c2=1.5)


def shear_frame(interface) -> MCKSubstructure:
    s = SHEAR
    return MCKSubstructure(
        m=[[s["m1"], 0.0], [0.0, s["m2"]]],
        c=[[s["c1"] + s["c2"], -s["c2"]], [-s["c2"], s["c2"]]],
        k=[[s["k1"] + s["k2"], -s["k2"]], [-s["k2"], s["k2"]]],
        base_stiffness=[s["k1"], 0.0],
        base_damping=[s["c1"], 0.0],
        dofs=["floor1", "roof"],
        interface=interface,
    )


@pytest.mark.parametrize(("interface", "index"), [("roof", 1), ("floor1", 0)])
def test_mck_shear_frame_matches_continuous_zoh_solution(interface, index):
    s = SHEAR
    model = NumericalModel(shear_frame(interface), DT)
    u = inputs(4000, seed=2)
    z, x = run_model(model, u)
    m = np.diag([s["m1"], s["m2"]])
    k = np.array([[s["k1"] + s["k2"], -s["k2"]], [-s["k2"], s["k2"]]])
    c = np.array([[s["c1"] + s["c2"], -s["c2"]], [-s["c2"], s["c2"]]])
    a, b = state_space(m, c, k, np.array([s["k1"], 0.0]), np.array([s["c1"], 0.0]), index)
    np.testing.assert_allclose(z, lsim_zoh(a, b, u), rtol=1e-8, atol=1e-11)
    np.testing.assert_array_equal(x, z[:, index])


def test_mck_and_chain_forms_of_one_frame_agree():
    s = SHEAR
    chain = ChainSubstructure(
        masses=[s["m1"], s["m2"]],
        springs=[s["k1"], s["k2"]],
        dampers=[s["c1"], s["c2"]],
        dofs=["floor1", "roof"],
        interface="roof",
    )
    u = inputs(3000, seed=4)
    z_chain, _ = run_model(NumericalModel(chain, DT), u)
    z_mck, _ = run_model(NumericalModel(shear_frame("roof"), DT), u)
    np.testing.assert_allclose(z_chain, z_mck, rtol=1e-10, atol=1e-13)


def test_single_mass_free_response_is_the_damped_oscillation():
    """The paper's mass B alone: m_B x'' + c_b x' + k_b x = 0 from (x0, v0)."""
    m, k, c = 1.0, 100.0, 1.0
    model = NumericalModel(
        ChainSubstructure(masses=[m], springs=[k], dampers=[c], dofs=["B"], interface="B"), DT
    )
    x0, v0 = 0.02, -0.1
    model.reset([x0, v0])
    assert (model.x, model.v) == (x0, v0)
    n = 5000
    xs, vs = np.empty(n + 1), np.empty(n + 1)
    xs[0], vs[0] = x0, v0
    for i in range(n):
        model.advance(0.0, 0.0, 0.0, 0.0)
        xs[i + 1], vs[i + 1] = model.x, model.v
    t = np.arange(n + 1) * DT
    wn = math.sqrt(k / m)
    sigma = c / (2 * m)
    wd = math.sqrt(wn * wn - sigma * sigma)
    c2 = (v0 + sigma * x0) / wd
    x_exact = np.exp(-sigma * t) * (x0 * np.cos(wd * t) + c2 * np.sin(wd * t))
    v_exact = np.exp(-sigma * t) * (
        (wd * c2 - sigma * x0) * np.cos(wd * t) - (sigma * c2 + wd * x0) * np.sin(wd * t)
    )
    np.testing.assert_allclose(xs, x_exact, atol=1e-12)
    np.testing.assert_allclose(vs, v_exact, atol=1e-10)


def test_smooth_inputs_converge_to_the_continuous_response():
    """Against lsim with linearly interpolated (smooth) inputs, the held-input model's error
    shrinks in proportion to the cycle: first order, as a zero-order hold must be."""
    sub = ChainSubstructure(**CHAIN3, dofs=["base", "mid", "top"], interface="top")
    a, b = state_space(*chain_matrices(**CHAIN3), 2)
    t_end = 2.0
    fine = 2.5e-5
    fine_t = np.arange(int(round(t_end / fine)) + 1) * fine

    def u_of(t):
        r1 = 0.01 * np.sin(2 * np.pi * 0.8 * t)
        return np.column_stack(
            [
                r1,
                0.01 * 2 * np.pi * 0.8 * np.cos(2 * np.pi * 0.8 * t),
                3.0 * np.sin(2 * np.pi * 2.2 * t),
            ]
        )

    _, _, z_fine = lsim((a, b, np.eye(6), np.zeros((6, 3))), u_of(fine_t), fine_t)
    errors = []
    for dt in (2e-3, 1e-3, 5e-4):
        n = int(round(t_end / dt))
        model = NumericalModel(sub, dt)
        z, _ = run_model(model, u_of(np.arange(n) * dt))
        ref = z_fine[:: int(round(dt / fine))][: n + 1]
        errors.append(np.max(np.abs(z[:, 2] - ref[:, 2])) / np.max(np.abs(ref[:, 2])))
    assert errors[0] < 0.05
    assert errors[1] == pytest.approx(errors[0] / 2, rel=0.15)
    assert errors[2] == pytest.approx(errors[1] / 2, rel=0.15)


def test_reset_clears_the_state():
    model = NumericalModel(shear_frame("roof"), DT)
    for _ in range(100):
        model.advance(0.01, 0.0, 0.0, 1.0)
    assert model.x != 0.0
    model.reset()
    assert model.state == [0.0] * 4 and model.x == 0.0 and model.v == 0.0
