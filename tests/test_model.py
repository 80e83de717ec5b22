"""The discretized numerical substructure (rtht.model) against the continuous model.

The continuous equations M x'' + C x' + K x = k_r r1 + c_r r1' - M ι ẍg + e_i F are written out
here from the substructure description (not taken from rtht.model), and solved with
scipy.signal.lsim: with inputs held over each cycle (zero-order hold) the discrete model must
agree to rounding, on every kernel and at every size; with smooth inputs it must converge to
the continuous response as the cycle shrinks.
"""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pydantic
import pytest
from scipy.signal import lsim

from rtht.config import ChainSubstructure, MCKSubstructure
from rtht.model import KERNELS, UNROLLED_MAX_DOF, NumericalModel, NumericalSubstructure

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


def state_space(m, c, k, kr, cr, interface, iota=None):
    """z = [x, x'], inputs [r1, r1', ẍg, F]: ẍg through -M ι (ι all ones unless given), F on
    the interface DOF."""
    n = m.shape[0]
    minv = np.linalg.inv(m)
    a = np.block([[np.zeros((n, n)), np.eye(n)], [-minv @ k, -minv @ c]])
    e = np.zeros(n)
    e[interface] = 1.0
    iota = np.ones(n) if iota is None else np.asarray(iota, dtype=float)
    b = np.zeros((2 * n, 4))
    b[n:, 0], b[n:, 1], b[n:, 2], b[n:, 3] = minv @ kr, minv @ cr, -minv @ m @ iota, minv @ e
    return a, b


def run_model(model: NumericalModel, u: np.ndarray) -> np.ndarray:
    """States z_0..z_N and interface (x, v, a) for held inputs u[k] = (r1, r1', ẍg, F)."""
    out = [model.state]
    xva = [(model.x, model.v, model.a)]
    for r1, r1d, xg, f in u:
        model.advance(float(r1), float(r1d), float(xg), float(f))
        out.append(model.state)
        xva.append((model.x, model.v, model.a))
    return np.array(out), np.array(xva)[:, 0], np.array(xva)


def inputs(n: int, seed: int = 0, ground: bool = True) -> np.ndarray:
    """Rich, held inputs: a few sines plus noise on r1, r1', ẍg (unless not ``ground``), F."""
    t = np.arange(n) * DT
    rng = np.random.default_rng(seed)
    r1 = 0.01 * np.sin(2 * np.pi * 0.7 * t) + 0.004 * np.sin(2 * np.pi * 3.1 * t)
    r1d = np.gradient(r1, DT)
    xg = 0.8 * np.sin(2 * np.pi * 1.3 * t + 1.0) + 0.2 * rng.standard_normal(n)
    f = 2.0 * np.sin(2 * np.pi * 1.9 * t + 0.4) + 0.3 * rng.standard_normal(n)
    return np.column_stack([r1, r1d, xg if ground else np.zeros(n), f])


def lsim_zoh(a, b, u, z0=None):
    n = len(u)
    t = np.arange(n + 1) * DT
    uu = np.vstack([u, u[-1]])
    _, _, z = lsim(
        (a, b, np.eye(a.shape[0]), np.zeros((a.shape[0], b.shape[1]))),
        uu, t, X0=z0, interp=False,
    )  # fmt: skip
    return z


CHAIN3 = dict(masses=[1.5, 1.0, 0.8], springs=[300.0, 200.0, 150.0], dampers=[1.2, 0.8, 0.5])


@pytest.mark.parametrize(("interface", "index"), [("mid", 1), (1, 1), ("top", 2), (-1, 2)])
def test_chain_matches_continuous_zoh_solution(interface, index):
    sub = ChainSubstructure(**CHAIN3, dofs=["base", "mid", "top"], interface=interface)
    model = NumericalModel(sub, DT)
    u = inputs(3000)
    z, x, _ = run_model(model, u)
    a, b = state_space(*chain_matrices(**CHAIN3), index)
    z_ref = lsim_zoh(a, b, u)
    np.testing.assert_allclose(z, z_ref, rtol=1e-8, atol=1e-11)
    np.testing.assert_array_equal(x, z[:, index])  # model.x is the named interface DOF
    assert model.v == z[-1, 3 + index]


def test_interface_name_selects_where_the_force_enters():
    """The same force on a different DOF gives a different response: the choice matters."""
    u = inputs(2000)
    u[:, :3] = 0.0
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
    z, x, _ = run_model(model, u)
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
    z_chain, *_ = run_model(NumericalModel(chain, DT), u)
    z_mck, *_ = run_model(NumericalModel(shear_frame("roof"), DT), u)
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
                0.5 * np.sin(2 * np.pi * 1.4 * t),
                3.0 * np.sin(2 * np.pi * 2.2 * t),
            ]
        )

    _, _, z_fine = lsim((a, b, np.eye(6), np.zeros((6, 4))), u_of(fine_t), fine_t)
    errors = []
    for dt in (2e-3, 1e-3, 5e-4):
        n = int(round(t_end / dt))
        model = NumericalModel(sub, dt)
        z, *_ = run_model(model, u_of(np.arange(n) * dt))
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


# --- The model seam: kernels by size, the ground acceleration, the protocol -------------------

SIZES = (1, 3, 10, 40)


def random_chain(n: int, *, iota=True, interface=None) -> ChainSubstructure:
    """A chain of n DOFs with uneven masses, springs and dampers and, unless ``iota`` is
    False, a non-default ground influence vector (one entry zero, one negative)."""
    rng = np.random.default_rng(100 + n)
    g = list(rng.uniform(0.3, 1.5, n))  # drawn either way: the same chain with or without ι
    g[0] = 0.0 if n > 1 else 0.7
    g[-1] = -0.4 if n > 2 else g[-1]
    return ChainSubstructure(
        masses=list(rng.uniform(0.5, 2.0, n)),
        springs=list(rng.uniform(100.0, 800.0, n)),
        dampers=list(rng.uniform(0.1, 2.0, n)),
        dofs=[f"m{i}" for i in range(n)],
        interface=interface if interface is not None else n // 2,
        ground_influence=g if iota else None,
    )


def reference(sub: ChainSubstructure, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The continuous model, from the test's own matrices, solved by lsim (ZOH): the states,
    and the interface acceleration at each sample's left limit (inputs of the cycle before)."""
    mats = chain_matrices(sub.masses, sub.springs, sub.dampers)
    idx = sub.interface % len(sub.masses)
    a, b = state_space(*mats, idx, sub.ground_influence)
    z = lsim_zoh(a, b, u)
    n = len(sub.masses)
    acc = np.zeros(len(z))
    acc[1:] = z[1:] @ a[n + idx] + u @ b[n + idx]
    return z, acc


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("kernel", sorted(KERNELS))
def test_every_kernel_matches_the_continuous_model_with_ground_acceleration(n, kernel):
    sub = random_chain(n)
    u = inputs(1500 if n < 40 else 600, seed=n)
    model = NumericalModel(sub, DT, kernel=kernel)
    assert model.kernel == kernel
    z, _, xva = run_model(model, u)
    z_ref, acc_ref = reference(sub, u)
    scale = np.max(np.abs(z_ref), axis=0)
    np.testing.assert_allclose(z, z_ref, rtol=1e-8, atol=1e-9 * scale.max())
    idx, n_dof = sub.interface, len(sub.masses)
    np.testing.assert_array_equal(xva[:, 0], z[:, idx])
    np.testing.assert_array_equal(xva[:, 1], z[:, n_dof + idx])
    np.testing.assert_allclose(xva[1:, 2], acc_ref[1:], rtol=1e-7, atol=1e-8 * max(acc_ref))


@pytest.mark.parametrize("n", SIZES)
def test_the_kernels_agree_with_each_other(n):
    sub = random_chain(n)
    u = inputs(800, seed=7 + n)
    runs = [run_model(NumericalModel(sub, DT, kernel=k), u) for k in sorted(KERNELS)]
    (z0, _, a0), (z1, _, a1) = runs
    np.testing.assert_allclose(z0, z1, rtol=1e-12, atol=1e-13 * np.max(np.abs(z0)))
    np.testing.assert_allclose(a0, a1, rtol=1e-12, atol=1e-13 * np.max(np.abs(a0)))


def test_the_ground_acceleration_enters_as_minus_m_iota():
    """A constant ẍg is a constant force -M ι ẍg: its static solution -K^-1 M ι ẍg is a rest
    state (and no other is); with ι zero on every DOF the ground motion does nothing."""
    sub = random_chain(3)
    m, _, k, _, _ = chain_matrices(sub.masses, sub.springs, sub.dampers)
    xg = 2.5
    static = -np.linalg.solve(k, m @ np.array(sub.ground_influence) * xg)
    for kernel in sorted(KERNELS):
        model = NumericalModel(sub, DT, kernel=kernel)
        model.reset([*static, 0.0, 0.0, 0.0])
        for _ in range(2000):
            model.advance(0.0, 0.0, xg, 0.0)
        np.testing.assert_allclose(model.state, [*static, 0.0, 0.0, 0.0], atol=1e-13)
        assert abs(model.a) < 1e-10
        ones = NumericalModel(random_chain(3, iota=False), DT, kernel=kernel)
        ones.reset([*static, 0.0, 0.0, 0.0])
        ones.advance(0.0, 0.0, xg, 0.0)
        assert abs(ones.a) > 0.1  # ι = 1 is another load: the same state is not at rest
        zero = NumericalModel(random_chain(3).model_copy(update={"ground_influence": [0.0] * 3}),
                              DT, kernel=kernel)  # fmt: skip
        for _ in range(100):
            zero.advance(0.0, 0.0, xg, 0.0)
        assert zero.state == [0.0] * 6


def test_the_kernel_follows_the_size():
    for n in range(1, 12):
        want = "unrolled" if n <= UNROLLED_MAX_DOF else "numpy"
        assert NumericalModel(random_chain(n), DT).kernel == want, n
    assert NumericalModel(random_chain(1), DT).kernel == "unrolled"  # the paper's mass B
    assert NumericalModel(random_chain(40), DT).kernel == "numpy"
    assert NumericalModel(random_chain(1), DT, kernel="numpy").kernel == "numpy"
    with pytest.raises(ValueError, match="kernel 'fast'"):
        NumericalModel(random_chain(1), DT, kernel="fast")


def peak_bytes(fn, u: list) -> int:
    """Peak traced memory of calling fn on every input row, after a warm-up pass (measured
    over the same loop, so a function that allocates nothing costs only the loop's own)."""
    for row in u:
        fn(*row)
    tracemalloc.start()
    try:
        for r1, r1d, xg, f in u:
            fn(r1, r1d, xg, f)
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        for r1, r1d, xg, f in u:
            fn(r1, r1d, xg, f)
        return tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()


def test_the_small_kernel_allocates_nothing_per_cycle():
    u = [tuple(float(v) for v in row) for row in inputs(3000)]

    def nothing(r1, r1_dot, xg_ddot, force):
        return None

    floor = peak_bytes(nothing, u)
    rows = [((0.5, 0.25), 0.1, 0.2, 0.3, 0.4)] * 2

    def generic_loop(r1, r1_dot, xg_ddot, force):  # the loop the unrolled kernel replaces
        for _i, (row, g0, g1, g2, g3) in enumerate(rows):
            acc = g0 * r1 + g1 * r1_dot + g2 * xg_ddot + g3 * force
            for p, zj in zip(row, row, strict=True):
                acc += p * zj

    assert peak_bytes(generic_loop, u) > floor  # the measurement sees an allocation
    for n in range(1, UNROLLED_MAX_DOF + 1):
        model = NumericalModel(random_chain(n), DT)
        assert model.kernel == "unrolled"
        assert peak_bytes(model.advance, u) == floor, n
    # The numpy kernel writes into its preallocated buffers: nothing per cycle either.
    assert peak_bytes(NumericalModel(random_chain(10), DT).advance, u) == floor


def test_the_full_state_by_dof_name():
    sub = random_chain(3, interface="m2")
    model = NumericalModel(sub, DT)
    assert model.dofs == ("m0", "m1", "m2")
    u = inputs(300)
    for r1, r1d, xg, f in u:
        model.advance(float(r1), float(r1d), float(xg), float(f))
    disp = model.displacements()
    assert list(disp) == ["m0", "m1", "m2"]
    assert list(disp.values()) == model.state[:3]
    assert disp["m2"] == model.x and disp["m0"] != disp["m1"] != disp["m2"]
    unnamed = NumericalModel(ChainSubstructure(masses=[1.0, 2.0], springs=[1.0, 1.0],
                                               dampers=[0.0, 0.0]), DT)  # fmt: skip
    assert unnamed.dofs == ("dof0", "dof1")
    assert unnamed.displacements() == {"dof0": 0.0, "dof1": 0.0}


@pytest.mark.parametrize("kernel", sorted(KERNELS))
def test_both_kernels_are_the_protocol_and_reset_alike(kernel):
    sub = random_chain(3)
    model = NumericalModel(sub, DT, kernel=kernel)
    assert isinstance(model, NumericalSubstructure)
    state = [0.01, -0.02, 0.03, 0.1, 0.0, -0.1]
    model.reset(state)
    m, c, k, _, _ = chain_matrices(sub.masses, sub.springs, sub.dampers)
    i = sub.interface
    acc = np.linalg.solve(m, -k @ state[:3] - c @ state[3:])[i]
    assert (model.x, model.v) == (state[i], state[3 + i])
    assert model.a == pytest.approx(acc, rel=1e-12)
    assert model.state == state
    with pytest.raises(ValueError, match="6 values"):
        model.reset([0.0] * 5)


@pytest.mark.parametrize("kind", ["chain", "mck"])
def test_ground_influence_needs_one_entry_per_dof(kind):
    sub = shear_frame("roof") if kind == "mck" else random_chain(2, iota=False)
    data = sub.model_dump()
    cls = type(sub)
    assert cls.model_validate({**data, "ground_influence": [1.0, 0.5]}).ground_influence == [
        1.0, 0.5,
    ]  # fmt: skip
    with pytest.raises(pydantic.ValidationError, match="ground_influence needs 2 entries"):
        cls.model_validate({**data, "ground_influence": [1.0, 0.5, 1.0]})
