"""The generator of the simulated truth's kernels: straight-line Python with the constants
folded in, compiled once at build time.

sims' own, deliberately: rtht's kernels come from :mod:`rtht.codegen`, and sims imports no rtht
(docs/design.md, "Packages and imports"), so the truth a test is judged against shares no code
with the controller it judges, not even the generator. What is generated here: the linear rig's
update (:func:`compile_update`), the assembled system's cycle (:mod:`sims.system`) and a
sensor's reading (:mod:`sims.sensors`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: the reprs of non-finite floats: folded into source, they are names no namespace defines
NONFINITE_REPRS = frozenset({"inf", "nan"})


def affine_source(coefficients, names) -> str:
    """``c0 * n0 + c1 * n1 + ...``: one output of an unrolled linear map, the coefficients
    folded in as exact float literals and summed in the given order, exact zeros skipped
    (``0.0`` when every coefficient is zero)."""
    terms = [f"{float(c)!r} * {x}" for c, x in zip(coefficients, names, strict=True) if c != 0.0]
    return " + ".join(terms) if terms else "0.0"


def define(name: str, lines: Sequence[str], origin: str, namespace: dict | None = None):
    """Compile generated source ``lines`` that define function ``name``; its globals are
    ``namespace`` (the objects the generated code works on)."""
    namespace = {} if namespace is None else namespace
    code = compile("\n".join(lines), f"<{origin}.{name}>", "exec")
    check_constants(code, f"{origin}.{name}", namespace)
    exec(code, namespace)  # noqa: S102 - our own generated source
    return namespace[name]


def check_constants(code, what: str, namespace: dict | None = None) -> None:
    """Refuse generated code into which a non-finite coefficient was folded (``repr(inf)`` is
    ``inf``: a NameError at the first call, in the hot loop): a ValueError now, at build
    time, for the caller to name the configuration field."""
    stack, names = [code], set[str]()
    while stack:
        c = stack.pop()
        names.update(c.co_names)
        stack += [k for k in c.co_consts if hasattr(k, "co_names")]
    bad = (names & NONFINITE_REPRS) - set(namespace or ())
    if bad:
        raise ValueError(
            f"a derived coefficient of {what} is not finite ({', '.join(sorted(bad))}): a "
            "parameter far too large or too small for this loop rate?"
        )


def check_expression(source: str, what: str) -> None:
    """:func:`check_constants` for one expression of generated source (a rig's term)."""
    check_constants(compile(source, f"<{what}>", "eval"), what)


def compile_update(phi: np.ndarray, gamma: np.ndarray, name: str = "update"):
    """Build ``update(s, w)`` that does ``s[:] = Phi s + Gamma w`` in place, unrolled.

    The coefficients are folded into generated source as constants and exact zeros are skipped,
    so one update is a few dozen float multiply-adds with no loop, list or array allocation:
    this is what lets the simulated rig keep up with a loop that runs far faster than real time.
    """
    n, m = gamma.shape
    s_names, w_names = [f"s{i}" for i in range(n)], [f"w{j}" for j in range(m)]
    lines = [f"def {name}(s, w):"]
    lines.append("    " + ", ".join(s_names) + " = s")
    if m:
        lines.append("    " + ", ".join(w_names) + (", = w" if m == 1 else " = w"))
    for i in range(n):
        lines.append(f"    s[{i}] = " + affine_source([*phi[i], *gamma[i]], [*s_names, *w_names]))
    return define(name, lines, "sims.codegen")
