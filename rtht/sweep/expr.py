"""The sweep file's expressions: a checked evaluator of Python's ``ast`` (numbers, names,
+ - * / **, unary -, sqrt exp log abs min max), never ``eval``.
"""

from __future__ import annotations

import ast
import math
import operator
from collections.abc import Callable, Iterable, Mapping
from typing import cast

from rtht.errors import RthtError

MAX_EXPR_CHARS = 1_000


class ExprError(RthtError, ValueError):
    """An expression the evaluator refuses or cannot evaluate: one line."""


# --- expressions ------------------------------------------------------------------------------

FUNCTIONS: dict[str, Callable[..., float]] = {
    "sqrt": math.sqrt,
    "exp": math.exp,
    "log": math.log,
    "abs": abs,
    "min": min,
    "max": max,
}
_ARITY = {
    "sqrt": (1, 1),
    "exp": (1, 1),
    "log": (1, 1),
    "abs": (1, 1),
    "min": (2, 64),
    "max": (2, 64),
}
_BINARY: dict[type[ast.operator], Callable[[float, float], float | complex]] = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
}
_UNARY: dict[type[ast.unaryop], Callable[[float], float]] = {
    ast.USub: operator.neg,
    ast.UAdd: operator.pos,
}
_SYMBOL = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
ALLOWED = "numbers, names, + - * / **, unary -, and sqrt exp log abs min max"


class Expr:
    """A checked arithmetic expression of named numbers. ``Expr("2 * sqrt(k * m)", {"k",
    "m"})`` refuses anything but :data:`ALLOWED` and any name not given; calling it with the
    names' values returns a finite float or raises :class:`ExprError`."""

    def __init__(self, text: str | float | int, names: Iterable[str]) -> None:
        if isinstance(text, bool) or not isinstance(text, str | int | float):
            raise ExprError(f"{text!r}: not a number or an expression")
        self.text = text if isinstance(text, str) else repr(as_float(text))
        if len(self.text) > MAX_EXPR_CHARS:
            raise ExprError(f"expression longer than {MAX_EXPR_CHARS} characters")
        try:
            tree = ast.parse(self.text.strip(), mode="eval")
        except SyntaxError as exc:
            raise ExprError(f"{self.text!r}: cannot parse: {exc.msg}") from None
        except (RecursionError, MemoryError, ValueError):
            raise ExprError(f"{self.text!r}: cannot parse (too deeply nested)") from None
        self._known = frozenset(names)
        self.names: set[str] = set()
        try:
            self._check(tree.body)
        except RecursionError:
            raise ExprError(f"{self.text!r}: too deeply nested") from None
        self._tree = tree.body

    def __repr__(self) -> str:
        return f"Expr({self.text!r})"

    def _refuse(self, what: str) -> ExprError:
        return ExprError(f"{self.text!r}: {what} is not allowed (only {ALLOWED})")

    def _check(self, node: ast.AST) -> None:
        if isinstance(node, ast.Constant):
            v = node.value
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise self._refuse(f"the constant {v!r}")
            try:
                as_float(v)
            except ExprError as exc:
                raise ExprError(f"{_clip(self.text)}: {exc}") from None
        elif isinstance(node, ast.Name):
            if node.id in FUNCTIONS:
                raise ExprError(f"{self.text!r}: {node.id} is a function: call it, {node.id}(x)")
            if node.id not in self._known:
                known = ", ".join(sorted(self._known)) or "none"
                raise ExprError(f"{self.text!r}: unknown name {node.id!r} (known: {known})")
            self.names.add(node.id)
        elif isinstance(node, ast.BinOp):
            if type(node.op) not in _BINARY:
                raise self._refuse(f"the operator {type(node.op).__name__}")
            self._check(node.left)
            self._check(node.right)
        elif isinstance(node, ast.UnaryOp):
            if type(node.op) not in _UNARY:
                raise self._refuse(f"the operator {type(node.op).__name__}")
            self._check(node.operand)
        elif isinstance(node, ast.Call):
            fn = node.func.id if isinstance(node.func, ast.Name) else None
            if fn not in FUNCTIONS:
                raise self._refuse(f"calling {ast.unparse(node.func)!r}")
            if node.keywords or any(isinstance(a, ast.Starred) for a in node.args):
                raise self._refuse(f"{fn}() with keywords or *args")
            lo, hi = _ARITY[fn]
            if not lo <= len(node.args) <= hi:
                want = f"{lo}" if lo == hi else f"at least {lo}"
                raise ExprError(f"{self.text!r}: {fn}() takes {want} argument(s)")
            for a in node.args:
                self._check(a)
        else:
            raise self._refuse(type(node).__name__)

    def __call__(self, env: Mapping[str, float]) -> float:
        try:
            value = self._eval(self._tree, env)
        except ZeroDivisionError:
            raise ExprError(f"{self.text!r}: division by zero") from None
        except OverflowError:
            raise ExprError(f"{self.text!r}: overflow") from None
        except ValueError as exc:  # math domain: sqrt or log of a negative number
            raise ExprError(f"{self.text!r}: {exc}") from None
        if isinstance(value, complex) or not math.isfinite(value):
            raise ExprError(
                f"{self.text!r}: not a finite real number ({value!r}) for {env_text(env)}"
            )
        return float(value)

    def _eval(self, node: ast.AST, env: Mapping[str, float]) -> float:
        if isinstance(node, ast.Constant):
            # an int or float, as _check made sure (the type system cannot follow it there)
            value = cast("int | float", node.value)
            return float(value)  # floats only: 10 ** 10 ** 10 overflows, never hangs
        if isinstance(node, ast.Name):
            return float(env[node.id])
        if isinstance(node, ast.BinOp):
            a, b = self._eval(node.left, env), self._eval(node.right, env)
            r = _BINARY[type(node.op)](a, b)
            if isinstance(r, complex):
                raise ValueError(f"a negative number to a fractional power ({a!r} ** {b!r})")
            return r
        if isinstance(node, ast.UnaryOp):
            return _UNARY[type(node.op)](self._eval(node.operand, env))
        assert isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
        args = [self._eval(a, env) for a in node.args]
        try:
            return float(FUNCTIONS[node.func.id](*args))
        except ValueError:
            raise ValueError(f"math domain error in {node.func.id}{tuple(args)}") from None


def as_float(v: int | float) -> float:
    """A literal as the evaluator's float, or an ExprError saying why not: a 400-digit integer
    does not fit one (float() raises OverflowError), 1e999 is inf."""
    try:
        x = float(v)
    except OverflowError:
        x = math.inf
    if not math.isfinite(x):
        if isinstance(v, float):
            raise ExprError(f"{v!r} is not a finite number")
        digits = int(v.bit_length() * math.log10(2)) + 1  # str() refuses over 4300 digits
        raise ExprError(f"an integer of {digits} digits is too large a number")
    return x


def _clip(text: str, width: int = 60) -> str:
    """An expression for a message: quoted, on one line, at most ``width`` characters."""
    r = repr(text)
    return r if len(r) <= width else r[: width - 4] + "'..."


def env_text(env: Mapping[str, float]) -> str:
    return ", ".join(f"{k}={v:.6g}" for k, v in env.items()) or "no parameters"
