"""The numerical substructure: a linear M, C, K model with named DOFs and one interface DOF.

Equations: M x'' + C x' + K x = k_r r1 + c_r r1' − M ι ẍg + e_i F, where r1 is the base motion
at the numerical end, ẍg the ground acceleration (ι its influence vector, all ones unless the
substructure gives ``ground_influence``) and F the measured force that the physical substructure
exerts on the interface DOF i. The model is discretized once at configure time (zero-order hold
on the inputs over each cycle) into one map of the state z = [x, x'] and the inputs, and the
per-cycle update runs on one of two kernels chosen by size (:data:`UNROLLED_MAX_DOF`).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np

from hal.base import NumericalPart
from rtht.config import ChainSubstructure, MCKSubstructure, TestConfig

INPUTS = ("r1", "r1_dot", "xg_ddot", "force")  # the held inputs, in this order

# Models of up to this many DOFs run the unrolled kernel, larger ones the numpy kernel.
# bench/model_kernels.py, µs per step, best of 9-15 (2-core machine, Python 3.11, shared load):
#   DOF   plain numpy   unrolled (speed-up)   numpy kernel (speed-up)
#     1      2.42         0.51 (4.77x)          1.73 (1.40x)
#     2      2.51         0.83 (3.03x)          1.59 (1.58x)
#     3      2.90         1.54 (1.88x)          1.38 (2.10x)
#    10      3.03         8.54 (0.35x)          1.61 (1.88x)
#    40      3.79        94.55 (0.04x)          2.75 (1.38x)
# The unrolled cost grows as (2n + 1)(2n + 4) multiply-adds, the numpy kernel's is ~1.4 µs of
# call overhead up to tens of DOFs: they cross between 2 and 3 DOFs.
UNROLLED_MAX_DOF = 2


@runtime_checkable
class NumericalSubstructure(Protocol):
    """What the cycle and the controllers need of a numerical substructure.

    ``x``, ``v`` and ``a`` are the interface DOF's displacement, velocity and acceleration at
    the current sample (the acceleration is the left limit, with the inputs held over the cycle
    that ended there). ``dofs`` names every DOF, in the order of :meth:`displacements`.
    """

    dofs: tuple[str, ...]
    x: float
    v: float
    a: float

    def advance(self, r1: float, r1_dot: float, xg_ddot: float, force: float) -> None:
        """Advance one cycle with the inputs held at these values over it: base motion r1 and
        its rate at the numerical end, ground acceleration ẍg, measured interface force F."""
        ...

    def displacements(self) -> dict[str, float]:
        """Every DOF's displacement at the current sample, by DOF name."""
        ...

    @property
    def state(self) -> list[float]:
        """The full state [x, x'] at the current sample (a pause logs it)."""
        ...


def mck_matrices(
    sub: ChainSubstructure | MCKSubstructure,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Return M, C, K, base stiffness and damping vectors, ground influence ι, and the
    interface index."""
    if isinstance(sub, ChainSubstructure):
        n = len(sub.masses)
        m = np.diag(sub.masses)
        c = np.zeros((n, n))
        k = np.zeros((n, n))
        for i, (ks, cs) in enumerate(zip(sub.springs, sub.dampers, strict=True)):
            k[i, i] += ks
            c[i, i] += cs
            if i > 0:
                k[i - 1, i - 1] += ks
                c[i - 1, i - 1] += cs
                k[i - 1, i] -= ks
                k[i, i - 1] -= ks
                c[i - 1, i] -= cs
                c[i, i - 1] -= cs
        kr = np.zeros(n)
        cr = np.zeros(n)
        kr[0], cr[0] = sub.springs[0], sub.dampers[0]
    else:
        n = len(sub.m)
        m, c, k = (np.array(x, dtype=float) for x in (sub.m, sub.c, sub.k))
        kr = np.array(sub.base_stiffness if sub.base_stiffness is not None else np.zeros(n))
        cr = np.array(sub.base_damping if sub.base_damping is not None else np.zeros(n))
    iota = np.array(sub.ground_influence if sub.ground_influence is not None else np.ones(n))
    if isinstance(sub.interface, str):
        if sub.dofs is None:  # refused when the config is read: a named interface needs dofs
            raise ValueError(f"interface {sub.interface!r} is named, but there are no dofs")
        idx = sub.dofs.index(sub.interface)
    else:
        idx = sub.interface
    return m, c, k, kr, cr, iota, idx % n


def numerical_part(test: TestConfig) -> NumericalPart:
    """The test's numerical substructure as plain numbers, for a simulated rig's emulated
    reference (:class:`hal.NumericalPart`)."""
    m, c, k, kr, cr, iota, idx = mck_matrices(test.substructure)

    def rows(a: np.ndarray) -> tuple[tuple[float, ...], ...]:
        return tuple(tuple(float(x) for x in r) for r in a)

    def vec(a: np.ndarray) -> tuple[float, ...]:
        return tuple(float(x) for x in a)

    return NumericalPart(
        dofs=dof_names(test.substructure), m=rows(m), c=rows(c), k=rows(k),
        base_stiffness=vec(kr), base_damping=vec(cr), ground_influence=vec(iota),
        interface=int(idx), ground_motion=test.excitation.ground_acceleration.kind != "none",
    )  # fmt: skip


def dof_names(sub: ChainSubstructure | MCKSubstructure) -> tuple[str, ...]:
    """The substructure's DOF names: its ``dofs``, or dof0, dof1, ... when it gives none."""
    n = len(sub.masses) if isinstance(sub, ChainSubstructure) else len(sub.m)
    return tuple(sub.dofs) if sub.dofs is not None else tuple(f"dof{i}" for i in range(n))


def continuous_state_space(
    sub: ChainSubstructure | MCKSubstructure,
) -> tuple[np.ndarray, np.ndarray, int]:
    """A, B for the state z = [x, x'] and the inputs :data:`INPUTS`; plus the interface index."""
    m, c, k, kr, cr, iota, idx = mck_matrices(sub)
    n = m.shape[0]
    minv = np.linalg.inv(m)
    a = np.zeros((2 * n, 2 * n))
    a[:n, n:] = np.eye(n)
    a[n:, :n] = -minv @ k
    a[n:, n:] = -minv @ c
    e = np.zeros(n)
    e[idx] = 1.0
    b = np.zeros((2 * n, len(INPUTS)))
    b[n:, 0] = minv @ kr
    b[n:, 1] = minv @ cr
    b[n:, 2] = -iota  # M^-1 (-M ι ẍg), exactly
    b[n:, 3] = minv @ e
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):  # M^-1 K of a tiny mass
        from rtht.config import ConfigError

        raise ConfigError(
            "test.substructure: its model is not finite (M^-1 K, M^-1 C or M^-1 overflows: a "
            "mass far too small for its stiffness or damping?)"
        )
    return a, b, idx


def discrete_map(a: np.ndarray, b: np.ndarray, idx: int, dt: float) -> np.ndarray:
    """The cycle's map G of [z_k, u_k] to [z_k+1, a_k+1] for the continuous (A, B) of
    :func:`continuous_state_space`, a being the interface acceleration at the end of the cycle
    (inputs still held); shape (2n + 1, 2n + 4)."""
    from scipy.signal import cont2discrete  # scipy: only when a test is built

    n2 = a.shape[0]
    # rtht's own discretization of its model (the simulated truth has sims.linear's): the
    # step-invariant map of the inputs held over the cycle, scipy.signal's augmented expm
    none = (np.zeros((0, n2)), np.zeros((0, b.shape[1])))
    phi, gamma, *_ = cont2discrete((a, b, *none), dt, method="zoh")
    acc = n2 // 2 + idx  # the interface's row of z' = A z + B u is its acceleration
    g = np.zeros((n2 + 1, n2 + len(INPUTS)))
    g[:n2, :n2], g[:n2, n2:] = phi, gamma
    g[n2, :n2] = a[acc] @ phi
    g[n2, n2:] = a[acc] @ gamma + b[acc]
    if not np.all(np.isfinite(g)):  # finite M, C, K whose map overflows (a stiffness of 1e300)
        from rtht.config import ConfigError

        raise ConfigError(
            "test.substructure: its discretized model is not finite at this loop rate "
            "(a stiffness or damping far too large for dt?)"
        )
    return g


def unrolled_kernel(
    g: np.ndarray, ix: int, iv: int, model: NumericalModel
) -> tuple[Callable, list[float]]:
    """``advance`` as straight-line float code with G's coefficients folded in, and the state
    list z it updates in place; it sets ``model.x``, ``model.v``, ``model.a``. No loop, no
    allocation. The inputs come first in each sum (the summation order of the paper scenarios'
    pins)."""
    from rtht.codegen import define, linear_source

    n2 = g.shape[0] - 1
    z = [0.0] * n2
    z_names = [f"z{j}" for j in range(n2)]
    names = [*INPUTS, *z_names]
    lines = [f"def advance({', '.join(INPUTS)}):", f"    {', '.join(z_names)} = z"]
    for i in range(n2 + 1):
        target = "model.a" if i == n2 else f"z[{i}]"
        target += " = model.x" if i == ix else " = model.v" if i == iv else ""
        lines.append(f"    {target} = {linear_source([*g[i, n2:], *g[i, :n2]], names)}")
    return define("advance", lines, "rtht.model", {"z": z, "model": model}), z


def numpy_kernel(
    g: np.ndarray, ix: int, iv: int, model: NumericalModel
) -> tuple[Callable, np.ndarray]:
    """``advance`` as one matrix-vector product into preallocated buffers, and the state view
    z it updates: ``w`` holds [z, u], G @ w goes to ``out`` and z is copied back."""
    n2 = g.shape[0] - 1
    w = np.zeros(n2 + len(INPUTS))
    out = np.zeros(n2 + 1)
    head = w[: n2 + 1]  # z and one input slot, rewritten by the next cycle's input
    i0, i1, i2, i3 = range(n2, n2 + len(INPUTS))
    dot, item = np.dot, out.item

    def advance(r1: float, r1_dot: float, xg_ddot: float, force: float) -> None:
        w[i0], w[i1], w[i2], w[i3] = r1, r1_dot, xg_ddot, force
        dot(g, w, out)
        head[...] = out  # a third of np.copyto's cost
        model.x, model.v, model.a = item(ix), item(iv), item(n2)

    return advance, w[:n2]


# A kernel: ``advance`` and the state it updates in place (a list of floats or an array).
Kernel = Callable[
    [np.ndarray, int, int, "NumericalModel"], tuple[Callable, list[float] | np.ndarray]
]
KERNELS: dict[str, Kernel] = {"unrolled": unrolled_kernel, "numpy": numpy_kernel}


class NumericalModel:
    """The linear numerical substructure (:class:`NumericalSubstructure`), discretized once.

    ``kernel`` is chosen by size unless given: ``unrolled`` up to :data:`UNROLLED_MAX_DOF`
    DOFs, ``numpy`` above. ``state`` is the full [x, x'] at the current sample.
    """

    advance: Callable[[float, float, float, float], None]  # the kernel, set per instance

    def __init__(
        self, sub: ChainSubstructure | MCKSubstructure, dt: float, kernel: str | None = None
    ) -> None:
        self.dofs = dof_names(sub)
        n = len(self.dofs)
        self.n_states = 2 * n
        self.kernel = kernel or ("unrolled" if n <= UNROLLED_MAX_DOF else "numpy")
        if self.kernel not in KERNELS:
            raise ValueError(f"kernel {self.kernel!r} is not one of {sorted(KERNELS)}")
        a, b, idx = continuous_state_space(sub)
        self._ix, self._iv = idx, idx + n
        self._acc_row = a[n + idx]  # the interface acceleration of a state, inputs at zero
        self._z: list[float] | np.ndarray
        self.advance, self._z = KERNELS[self.kernel](
            discrete_map(a, b, idx, dt), idx, idx + n, self
        )
        self.x = self.v = self.a = 0.0

    def reset(self, state: list[float] | None = None) -> None:
        """Set the full state [x, x'] (rest when None); ``a`` is then that of zero inputs."""
        state = [0.0] * self.n_states if state is None else [float(s) for s in state]
        if len(state) != self.n_states:
            raise ValueError(f"state needs {self.n_states} values, got {len(state)}")
        self._z[:] = state
        self.x, self.v = state[self._ix], state[self._iv]
        self.a = float(self._acc_row @ np.array(state))

    @property
    def state(self) -> list[float]:
        return [float(s) for s in self._z]

    def displacements(self) -> dict[str, float]:
        return dict(zip(self.dofs, self.state, strict=False))

    def displacement_writer(self, buf: bytearray, offset: int) -> Callable[[], None]:
        """A call that writes every DOF's displacement (float64 little-endian, DOF order) to
        ``buf[offset:]``: the /rtht/model payload, allocation-free on either kernel (a
        generated ``pack_into`` of the state list, or a numpy copy between views)."""
        n = len(self.dofs)
        if isinstance(self._z, np.ndarray):
            src = self._z[:n]
            dst = np.ndarray((n,), "<f8", buffer=buf, offset=offset)

            def write() -> None:
                dst[...] = src

            return write
        from rtht.codegen import define

        zs = ", ".join(f"z[{i}]" for i in range(n))
        lines = ["def write():", f"    pack(buf, {offset}, {zs})"]
        pack = struct.Struct(f"<{n}d").pack_into
        return define("write", lines, "rtht.model", {"pack": pack, "buf": buf, "z": self._z})
