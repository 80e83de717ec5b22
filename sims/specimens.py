"""Physical substructures: models with an attachment DOF that the interface actuator drives.

Every specimen is a linear part (M, C, K over its DOFs, DOF 0 the attachment, the others
internal) and optionally a nonlinear element between the attachment and the floor. A
displacement-driven actuator imposes the attachment's motion (its mass must then be zero: a mass
there would need the rod's acceleration); a force-driven one (the servo-hydraulic actuator)
pushes on it (every DOF then needs mass). The force a specimen exerts back on whatever drives
it is its *restoring force* R at DOF 0 (inertia included); the numerical substructure receives
-R.

- :class:`Linear`: M, C, K, or an SDOF (m, c, k). The paper's c-A-a chain is
  ``Linear(m=[[0, 0], [0, m_a]], c=..., k=...)`` with the r2 end anchored; the RTHS benchmark's
  first story is ``Linear(29.13, 114.22, 1.19e6)`` (Silva et al. 2020).
- :class:`BoucWen`: a hysteretic spring with viscous damping (Bouc 1967, Wen 1976):
  R = m ẍ + c ẋ + α k x + (1 - α) k z, ż = A ẋ - β |ẋ| |z|^(n-1) z - γ ẋ |z|^n.
- :class:`MRDamper`: the phenomenological model of Spencer, Dyke, Sain and Carlson (1997),
  "Phenomenological model for magnetorheological dampers", J. Eng. Mech. 123(3), 230-238, at a
  fixed input voltage; the defaults are the parameters identified there (their Table 1, SI).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sims.system import Builder, Lin, lin_add


def _matrix(value: float | tuple | list) -> np.ndarray:
    arr = np.atleast_2d(np.asarray(value, dtype=float))
    if arr.shape[0] != arr.shape[1]:
        raise ValueError(f"a specimen matrix must be square, got shape {arr.shape}")
    return arr


@dataclass(frozen=True)
class Linear:
    """M, C, K over the specimen's DOFs (DOF 0 the attachment), each DOF anchored to the
    floor through K and C as their rows say. Scalars make an SDOF."""

    m: float | tuple = 0.0
    c: float | tuple = 0.0
    k: float | tuple = 0.0

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        mats = tuple(_matrix(x) for x in (self.m, self.c, self.k))
        if len({x.shape for x in mats}) != 1:
            raise ValueError("the specimen's m, c and k must have the same size")
        m, c, k = mats
        for name, x in (("m", m), ("c", c), ("k", k)):
            if not np.allclose(x, x.T):
                raise ValueError(f"the specimen's {name} must be symmetric")
        if len(m) > 1 and np.any(np.linalg.eigvalsh(m[1:, 1:]) <= 0.0):
            raise ValueError("the specimen's internal DOFs (1 on) need positive definite mass")
        return m, c, k

    def element(self, b: Builder, x: Lin, v: Lin) -> Lin:
        """The nonlinear part of the restoring force at the attachment (none)."""
        return {}

    @property
    def nonlinear(self) -> bool:
        return False


def _abs_pow(z: str, p: float) -> str:
    """Source of |z|^p, plain multiplications for the small integer powers."""
    if p == 0.0:
        return "1.0"
    if p == 1.0:
        return f"abs({z})"
    if p == 2.0:
        return f"({z} * {z})"
    return f"abs({z}) ** {p!r}"


def _hysteretic(
    b: Builder, z: str, rel: str, a: float, beta: float, gamma: float, n: float
) -> None:
    """The Bouc-Wen evolution ż = A r - β |r| |z|^(n-1) z - γ r |z|^n, r the rate driving z
    (ẋ for Bouc-Wen, ẋ - ẏ inside the MR damper model)."""
    src = (
        f"{a!r} * {rel} - {beta!r} * abs({rel}) * {_abs_pow(z, n - 1.0)} * {z} - "
        f"{gamma!r} * {rel} * {_abs_pow(z, n)}"
    )
    b.deriv(z, {b.term(f"{z}_rate", src): 1.0})


@dataclass(frozen=True)
class BoucWen:
    """Bouc-Wen hysteretic spring with viscous damping, an SDOF at the attachment.

    ``k`` the elastic stiffness, ``alpha`` the post- to pre-yield ratio, ``A``, ``beta``,
    ``gamma``, ``n`` the loop's shape (β + γ > 0 bounds z by (A / (β + γ))^(1/n)), ``c`` the
    viscous damping, ``m`` a mass at the attachment (0 on a displacement-driven actuator)."""

    k: float
    alpha: float
    beta: float
    gamma: float
    A: float = 1.0  # noqa: N815 - the model's own name
    n: float = 1.0
    c: float = 0.0
    m: float = 0.0

    def __post_init__(self) -> None:
        if not (self.k > 0.0 and 0.0 <= self.alpha <= 1.0 and self.A > 0.0 and self.n >= 1.0):
            raise ValueError("Bouc-Wen needs k > 0, 0 <= alpha <= 1, A > 0 and n >= 1")
        if self.beta + self.gamma <= 0.0:
            raise ValueError("Bouc-Wen needs beta + gamma > 0 (else z grows without bound)")

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.array([[self.m]]), np.array([[self.c]]), np.array([[self.alpha * self.k]])

    def element(self, b: Builder, x: Lin, v: Lin) -> Lin:
        z = b.state("bw_z")
        _hysteretic(b, z, b.symbol("bw_v", v), self.A, self.beta, self.gamma, self.n)
        return {z: (1.0 - self.alpha) * self.k}

    @property
    def nonlinear(self) -> bool:
        return self.alpha < 1.0


@dataclass(frozen=True)
class MRDamper:
    """Spencer et al. (1997)'s MR damper at a fixed voltage (the voltage filter at its steady
    state, u = v): R = c1 ẏ + k1 x with

        ẏ = (α z + c0 ẋ + k0 (x - y)) / (c0 + c1),
        ż = -γ |ẋ - ẏ| z |z|^(n-1) - β (ẋ - ẏ) |z|^n + A (ẋ - ẏ),
        α = αa + αb v, c1 = c1a + c1b v, c0 = c0a + c0b v.

    The accumulator's preload -k1 x0 is constant: the load cell is zeroed on it before a
    test, as in the lab, so x0 is not a parameter here. ``m`` is the moving mass at the
    attachment (0 on a displacement-driven actuator)."""

    voltage: float = 0.0
    c0a: float = 2100.0  # N s/m (21.0 N s/cm)
    c0b: float = 350.0  # N s/(m V)
    k0: float = 4690.0  # N/m
    c1a: float = 28300.0  # N s/m
    c1b: float = 295.0  # N s/(m V)
    k1: float = 500.0  # N/m
    alpha_a: float = 14000.0  # N/m
    alpha_b: float = 69500.0  # N/(m V)
    gamma: float = 3.63e6  # 1/m^2 (363 cm^-2)
    beta: float = 3.63e6  # 1/m^2
    A: float = 301.0  # noqa: N815 - the model's own name
    n: float = 2.0
    m: float = 0.0

    def __post_init__(self) -> None:
        if self.voltage < 0.0 or self.n < 1.0 or self.beta + self.gamma <= 0.0:
            raise ValueError("MR damper needs voltage >= 0, n >= 1 and beta + gamma > 0")

    @property
    def coefficients(self) -> tuple[float, float, float]:
        """(α, c0, c1) at this voltage."""
        v = self.voltage
        return self.alpha_a + self.alpha_b * v, self.c0a + self.c0b * v, self.c1a + self.c1b * v

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.array([[self.m]]), np.zeros((1, 1)), np.zeros((1, 1))

    def element(self, b: Builder, x: Lin, v: Lin) -> Lin:
        alpha, c0, c1 = self.coefficients
        y, z = b.state("mr_y"), b.state("mr_z")
        g = 1.0 / (c0 + c1)
        ydot = lin_add((c0 * g, v), (self.k0 * g, x), (1.0, {y: -self.k0 * g, z: alpha * g}))
        b.deriv(y, ydot)
        rel = b.symbol("mr_rel", lin_add((1.0, v), (-1.0, ydot)))
        _hysteretic(b, z, rel, self.A, self.beta, self.gamma, self.n)
        return lin_add((c1, ydot), (self.k1, x))

    @property
    def nonlinear(self) -> bool:
        return True


Specimen = Linear | BoucWen | MRDamper
