"""The kernel generators (issue 23, item 5): rtht.codegen is the only place rtht compiles
source, sims.codegen the only place sims does, and neither side imports the other's generator
or discretization. What the generated kernels compute is pinned elsewhere (tests/test_pinned.py,
tests/test_compensator_blocks.py, tests/test_physics.py); here, the generators themselves.
"""

from __future__ import annotations

import ast
import math
import random
from pathlib import Path

import pytest

from rtht import codegen
from sims import codegen as sims_codegen

REPO = Path(__file__).resolve().parents[1]


def plain_sum(coefficients: list[float], xs: list[float]) -> float:
    """The sum of products in order, exact zeros skipped: what a kernel line must compute."""
    acc = None
    for c, x in zip(coefficients, xs, strict=True):
        if c != 0.0:
            acc = c * x if acc is None else acc + c * x
    return 0.0 if acc is None else acc


def evaluate(source: str, names: list[str], xs: list[float]) -> float:
    return eval(source, {"__builtins__": {}}, dict(zip(names, xs, strict=True)))  # noqa: S307


def coefficient(rng: random.Random) -> float:
    """Any float a kernel meets, and the special ones the generator shortens."""
    return rng.choice([0.0, -0.0, 1.0, -1.0, rng.uniform(-2, 2), rng.gauss(0, 1e6), 1e-300])


def test_linear_source_is_the_plain_sum_bit_for_bit_and_the_same_as_the_truths():
    """Dropping zeros and unit multiplies and folding signs is exact: the value equals the
    plain sum of products bit for bit, and equals sims' generator's (``c * x + ...``), so the
    model's kernel moving from one to the other changed no result."""
    rng = random.Random(23)
    for _ in range(2000):
        n = rng.randint(1, 8)
        cs = [coefficient(rng) for _ in range(n)]
        xs = [rng.choice([rng.uniform(-1e3, 1e3), 0.0, -0.0, 1e-310]) for _ in range(n)]
        names = [f"v{i}" for i in range(n)]
        src = codegen.linear_source(cs, names)
        got, want = evaluate(src, names, xs), plain_sum(cs, xs)
        truth = evaluate(sims_codegen.affine_source(cs, names), names, xs)
        assert got.hex() == want.hex() == truth.hex(), (src, xs)
        assert "0.0*" not in src and "1.0*" not in src and "+ -" not in src


def test_linear_source_spells_floats_as_literals():
    import numpy as np

    src = codegen.linear_source(np.array([0.5, -2.0, 0.0]), ["a", "b", "c"])
    assert src == "0.5*a - 2.0*b"
    assert codegen.linear_source([0.0, -0.0], ["a", "b"]) == "0.0"


def test_define_compiles_with_its_namespace():
    out: list[float] = []
    lines = ["def push(x):", f"    out.append({codegen.linear_source([3.0, 1.0], ['x', 'k'])})"]
    push = codegen.define("push", lines, "test", {"out": out, "k": 0.25})
    push(2.0)
    assert out == [6.25] and push.__code__.co_filename == "<test.push>"


@pytest.mark.parametrize("bad", [math.inf, -math.inf, math.nan])
@pytest.mark.parametrize("gen", [codegen, sims_codegen], ids=["rtht", "sims"])
def test_a_non_finite_constant_is_refused_when_compiled_never_at_the_first_call(gen, bad):
    term = gen.linear_source([bad], ["x"]) if gen is codegen else gen.affine_source([bad], ["x"])
    with pytest.raises(ValueError, match=r"a derived coefficient of origin\.f is not finite"):
        gen.define("f", ["def f(x):", f"    return {term}"], "origin")


def test_a_non_finite_name_the_namespace_defines_is_not_a_constant():
    f = codegen.define("f", ["def f():", "    return inf"], "origin", {"inf": 2.0})
    assert f() == 2.0


def calls_and_imports(root: str) -> tuple[list[str], list[str]]:
    """Every compile()/exec() call and every imported module name under ``root``."""
    calls, imports = [], []
    for path in sorted((REPO / root).rglob("*.py")):
        rel = str(path.relative_to(REPO))
        for node in ast.walk(ast.parse(path.read_text(), rel)):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
                if node.func.id in ("compile", "exec", "eval"):
                    calls.append(f"{rel}:{node.lineno} {node.func.id}")
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                imports += [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
            elif isinstance(node, ast.Import):
                imports += [a.name for a in node.names]
    return calls, imports


def test_one_generator_a_side_and_the_sides_share_none():
    """rtht compiles source only in rtht/codegen.py and sims only in sims/codegen.py; sims
    imports no rtht and no hal, and rtht imports neither sims' generator nor its
    discretization: the truth and the controller share no kernel code."""
    rtht_calls, rtht_imports = calls_and_imports("rtht")
    sims_calls, sims_imports = calls_and_imports("sims")
    assert rtht_calls and all(c.startswith("rtht/codegen.py:") for c in rtht_calls), rtht_calls
    assert sims_calls and all(c.startswith("sims/codegen.py:") for c in sims_calls), sims_calls
    assert [m for m in sims_imports if m.split(".")[0] in ("rtht", "hal")] == []
    shared = [m for m in rtht_imports if m.startswith(("sims.linear", "sims.codegen"))]
    assert shared == []
