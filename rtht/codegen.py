"""The one code generator for rtht's kernels: straight-line Python with the constants folded
in as exact float literals, compiled once at configure time.

Every generated function of the controller comes from here: the model's ``advance`` and its
log ``write`` (:mod:`rtht.model`), a law's ``command`` (:mod:`rtht.control`), a discrete
transfer function's and an extrapolator's ``step`` (:mod:`rtht.control.blocks`), the
interlocks' ``check`` (:mod:`rtht.safety`) and the cycle's ``record`` (:mod:`rtht.cycle`). The
hot path then calls plain functions on floats: no loop, no list, no attribute look-up of a
coefficient.

The simulated truth has a generator of its own (:mod:`sims.codegen`): sims imports no rtht, so
the truth a test is judged against shares no code with the controller (docs/design.md).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from types import CodeType
from typing import Any

#: the reprs of non-finite floats: folded into source, they are names no namespace defines
NONFINITE_REPRS = frozenset({"inf", "nan"})


def linear_source(coefficients: Sequence[float], names: Sequence[str]) -> str:
    """Source of ``sum(c * name)``, summed in the given order: exact zeros dropped, a unit
    coefficient written as the bare name, the sign folded into the operator (``x - 0.5*y``),
    ``0.0`` when nothing is left. Each of these is exact in IEEE arithmetic (``1.0*x == x``,
    ``a + (-c)*y == a - c*y``), so the value is that of the plain sum of products, bit for bit;
    the source is just shorter and the call faster."""
    out = ""
    for c, name in zip(coefficients, names, strict=True):
        coef = float(c)  # a numpy scalar's repr is np.float64(...): not a literal
        if coef == 0.0:
            continue
        mag = abs(coef)
        body = name if mag == 1.0 else f"{mag!r}*{name}"
        if coef < 0.0:
            out += f" - {body}" if out else f"-{body}"
        else:
            out += f" + {body}" if out else body
    return out or "0.0"


def define(
    name: str, lines: Sequence[str], origin: str, namespace: dict[str, Any] | None = None
) -> Callable[..., Any]:
    """Compile generated source ``lines`` that define function ``name`` and return it; its
    globals are ``namespace`` (the objects the generated code works on). A non-finite constant
    folded into it is a ValueError naming ``origin.name`` (:func:`check_constants`)."""
    namespace = {} if namespace is None else namespace
    code = compile("\n".join(lines), f"<{origin}.{name}>", "exec")
    check_constants(code, f"{origin}.{name}", namespace)
    exec(code, namespace)  # noqa: S102 - our own generated source
    return namespace[name]


def check_constants(code: CodeType, what: str, namespace: dict[str, Any] | None = None) -> None:
    """Refuse generated code into which a non-finite coefficient was folded (``repr(inf)`` is
    ``inf``: a NameError at the first call, in the hot loop): a ValueError now, at configure
    time, for the caller to name the configuration field."""
    stack, names = [code], set[str]()
    while stack:
        c = stack.pop()
        names.update(c.co_names)
        stack += [k for k in c.co_consts if isinstance(k, CodeType)]
    bad = (names & NONFINITE_REPRS) - set(namespace or ())
    if bad:
        raise ValueError(
            f"a derived coefficient of {what} is not finite ({', '.join(sorted(bad))}): a "
            "parameter far too large or too small for this loop rate?"
        )
