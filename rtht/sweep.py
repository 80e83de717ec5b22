"""Parameter sweeps: ``rtht sweep SWEEP.yaml`` runs one scenario (or several: the cases) many
times over a grid or a Monte Carlo of its fields, in parallel, and writes one row per run.

A sweep file (docs/sweep.md) names its random variables and grid axes (``parameters``),
optional named expressions of them (``derived``), and which scenario fields they set (``set``:
dotted paths, list indices as numbers, each an expression of the parameters and of ``base``,
the field's own value in the scenario). Expressions are evaluated by a small evaluator of
Python's ``ast`` (numbers, names, + - * / **, unary -, sqrt exp log abs min max), never by
``eval``. Every run's scenario is validated as a scenario file is.

Runs are reproducible by seed: draw ``d`` of case ``i`` takes its numbers from
``SeedSequence(seed, spawn_key=(i, d))`` (numpy's spawning tree), so a run's inputs depend on
neither the worker count nor the order the runs finish in. At a grid point the draws are the
same as at every other point of the same case (common random numbers: grid points compare on
the same plants).

A run is :func:`run_task`: the scenario through :func:`rtht.runner.run_fast` to a log (kept
under ``keep_logs`` or deleted), the replay's metrics flattened to dotted names, the peak
actuator force, and whether it ran to the end without a trip (``stable``). It never raises: an
error is the row's ``error`` text. The runs go to a local process pool, or to a Dask
distributed scheduler (``scheduler=ADDRESS``), the same function pickled.
"""

from __future__ import annotations

import ast
import contextlib
import copy
import csv
import io
import itertools
import json
import keyword
import math
import operator
import os
import re
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import Field, model_validator

from hal.settings import Finite, NonNegFloat
from rtht.config import (
    ConfigError,
    Model,
    Scenario,
    check_inputs,
    check_run,
    load_scenario,
    load_yaml,
    resolve_paths,
    resolve_rig,
    validate,
)
from rtht.errors import RthtError

MAX_RUNS = 100_000  # a typo in runs or a grid must not queue a week of simulation
MAX_EXPR_CHARS = 1_000
MAX_DRAW_TRIES = 1_000  # a truncated draw is redrawn; so many misses means a bad bound
SPAN = 10  # sd: a random variable is refused unless mean ± SPAN sd is a finite float
LOG_MAX = math.log(sys.float_info.max)


class SweepError(ConfigError):
    """A sweep that cannot run (bad file, unknown path, unreachable scheduler): one line."""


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
_BINARY = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
}
_UNARY = {ast.USub: operator.neg, ast.UAdd: operator.pos}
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
            return float(node.value)  # floats only: 10 ** 10 ** 10 overflows, never hangs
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


# --- scenario field paths ---------------------------------------------------------------------

PATH_RE = re.compile(r"^(test|rig)(\.[A-Za-z0-9_]+)+$")


def split_path(path: str) -> list[str | int]:
    """``test.substructure.k.0.0`` -> ['test', 'substructure', 'k', 0, 0]."""
    if not PATH_RE.match(path):
        raise ExprError(
            f"{path!r}: a field path is test.… or rig.…, keys and list indices joined by dots"
        )
    return [int(p) if p.isdigit() else p for p in path.split(".")]


def get_path(tree: Any, parts: Sequence[str | int], path: str = "") -> Any:
    """The value at ``parts`` in nested dicts and lists, or an ExprError naming the first
    part that is not there (and what is)."""
    node = tree
    for i, part in enumerate(parts):
        here = ".".join(map(str, parts[:i])) or "(top level)"
        if isinstance(node, dict):
            if part not in node:
                keys = ", ".join(map(str, node)) or "nothing"
                raise ExprError(f"unknown path: {here} has no {part!r} (it has {keys})")
            node = node[part]
        elif isinstance(node, list):
            if not isinstance(part, int) or not 0 <= part < len(node):
                raise ExprError(f"unknown path: {here} is a list of {len(node)}, no index {part!r}")
            node = node[part]
        else:
            raise ExprError(f"unknown path: {here} is {node!r}, not a section or a list")
    return node


def set_path(tree: Any, parts: Sequence[str | int], value: Any, path: str = "") -> None:
    """Set the value at ``parts``, making the mappings on the way that the file leaves out
    (a section with defaults only); a list index must exist."""
    node = tree
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        here = ".".join(map(str, parts[:i])) or "(top level)"
        if isinstance(node, dict):
            if last:
                node[part] = value
                return
            nxt = node.get(part)
            if nxt is None:
                nxt = node[part] = {}
            node = nxt
        elif isinstance(node, list) and isinstance(part, int) and 0 <= part < len(node):
            if last:
                node[part] = value
                return
            node = node[part]
        else:
            raise ExprError(f"cannot set {path}: {here} in the file is {node!r}")


# --- the sweep file ---------------------------------------------------------------------------

RANDOM_KINDS = ("normal", "uniform", "lognormal")
GRID_KINDS = ("values", "linspace")
KINDS = (*RANDOM_KINDS, *GRID_KINDS, "value")
NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
CASE_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")
#: The row's own columns and the evaluator's names: no parameter may take them.
RESERVED = frozenset(
    {"base", "run", "case", "point", "draw", "completed", "stable", "fault", "fault_text",
     "cycles", "planned", "error", "log", "wall_s", "duration_s", *FUNCTIONS}
)  # fmt: skip


class Parameter(Model):
    """One named number of a run: a random variable (``normal: [mean, sd]``, ``uniform: [lo,
    hi]``, ``lognormal: [mu, sigma]`` of the log; ``min``/``max`` truncate by redrawing), a
    grid axis (``values: [...]``, ``linspace: [start, stop, count]``) or a constant
    (``value: x``)."""

    normal: tuple[Finite, NonNegFloat] | None = None
    uniform: tuple[Finite, Finite] | None = None
    lognormal: tuple[Finite, NonNegFloat] | None = None
    values: list[Finite] | None = Field(default=None, min_length=1, max_length=MAX_RUNS)
    linspace: tuple[Finite, Finite, Annotated[int, Field(ge=1, le=MAX_RUNS)]] | None = None
    value: Finite | None = None
    min: Finite | None = None
    max: Finite | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> Parameter:
        given = [k for k in KINDS if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of {', '.join(KINDS)} (got {given or 'none'})")
        kind = given[0]
        if kind not in RANDOM_KINDS and (self.min is not None or self.max is not None):
            raise ValueError("min and max truncate a random variable; a grid or value has none")
        if self.min is not None and self.max is not None and not self.min < self.max:
            raise ValueError(f"min {self.min} must be below max {self.max}")
        if kind == "uniform" and not self.uniform[0] < self.uniform[1]:
            raise ValueError(f"uniform: [lo, hi] needs lo < hi, got {list(self.uniform)}")
        # Every draw and grid value a finite float: numpy's uniform raises OverflowError on an
        # infinite width (hi - lo of [-1e308, 1e308]), linspace gives nan, and normal and
        # lognormal draws overflow to inf.
        if kind in ("uniform", "linspace") and not math.isfinite(
            getattr(self, kind)[1] - getattr(self, kind)[0]
        ):
            raise ValueError(f"{kind}: the width of {list(getattr(self, kind)[:2])} overflows")
        if kind == "normal" and not math.isfinite(abs(self.normal[0]) + SPAN * self.normal[1]):
            raise ValueError(f"normal: {list(self.normal)}: mean ± {SPAN} sd overflows")
        if kind == "lognormal" and not (self.lognormal[0] + SPAN * self.lognormal[1] < LOG_MAX):
            raise ValueError(f"lognormal: {list(self.lognormal)}: exp(mu + {SPAN} sigma) overflows")
        return self

    @property
    def kind(self) -> str:
        return next(k for k in KINDS if getattr(self, k) is not None)

    @property
    def random(self) -> bool:
        return self.kind in RANDOM_KINDS

    @property
    def grid(self) -> list[float] | None:
        if self.values is not None:
            return [float(v) for v in self.values]
        if self.linspace is not None:
            a, b, n = self.linspace
            return [float(v) for v in np.linspace(a, b, int(n))]
        return None

    def draw(self, rng: np.random.Generator) -> float:
        """One draw; a truncated variable is redrawn until it falls within [min, max]."""
        lo = -math.inf if self.min is None else self.min
        hi = math.inf if self.max is None else self.max
        for _ in range(MAX_DRAW_TRIES):
            if self.normal is not None:
                v = rng.normal(*self.normal)
            elif self.uniform is not None:
                v = rng.uniform(*self.uniform)
            else:
                assert self.lognormal is not None
                v = rng.lognormal(*self.lognormal)
            if not math.isfinite(v):  # beyond SPAN sd: practically never
                raise ExprError(f"a draw of {v!r} is not a finite number")
            if lo <= v <= hi:
                return float(v)
        raise ExprError(f"no draw within [{lo:g}, {hi:g}] in {MAX_DRAW_TRIES} tries")


class SweepConfig(Model):
    """The sweep file (docs/sweep.md)."""

    name: str | None = Field(default=None, min_length=1, pattern=CASE_RE.pattern)
    description: str = ""
    scenario: str | None = Field(default=None, min_length=1)
    scenarios: list[str] | dict[str, str] | None = Field(default=None, min_length=1)
    seed: int | None = Field(default=None, ge=0, le=2**63 - 1)
    runs: int | None = Field(default=None, ge=1, le=MAX_RUNS)
    parameters: dict[str, Parameter] = {}
    derived: dict[str, str | float] = {}
    assign: dict[str, str | float] = Field(alias="set", min_length=1)

    @model_validator(mode="before")
    @classmethod
    def _no_bools(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for key in ("derived", "set"):
                section = data.get(key)
                for k, v in section.items() if isinstance(section, dict) else ():
                    if isinstance(v, bool) or v is None:
                        raise ValueError(f"{key}.{k}: {v!r} is not a number or an expression")
                    if isinstance(v, int):
                        try:
                            as_float(v)
                        except ExprError as exc:
                            raise ValueError(f"{key}.{k}: {exc}") from None
        return data

    @model_validator(mode="after")
    def _consistent(self) -> SweepConfig:
        if (self.scenario is None) == (self.scenarios is None):
            raise ValueError("give either scenario (one file) or scenarios (a list or mapping)")
        if isinstance(self.scenarios, dict):
            bad = [k for k in self.scenarios if not CASE_RE.match(k)]
            if bad:
                raise ValueError(f"scenarios: case names are letters, digits, _ . -: {bad}")
        taken: set[str] = set()
        for group, names in (("parameters", self.parameters), ("derived", self.derived)):
            for n in names:
                if not NAME_RE.match(n) or keyword.iskeyword(n):
                    raise ValueError(
                        f"{group}.{n}: a name is letters, digits and _ (an identifier)"
                    )
                if n in RESERVED:
                    raise ValueError(
                        f"{group}.{n}: {n!r} is reserved ({', '.join(sorted(RESERVED))})"
                    )
                if n in taken:
                    raise ValueError(f"{group}.{n}: already a parameter")
                taken.add(n)
        random = [n for n, p in self.parameters.items() if p.random]
        if random and (self.seed is None or self.runs is None):
            raise ValueError(f"random parameters ({', '.join(random)}) need a seed and runs")
        if not random and (self.runs or 1) > 1:
            raise ValueError("runs > 1 repeats the same run: there is no random parameter")
        used: set[str] = set()
        known = set(self.parameters)
        for n, text in self.derived.items():
            try:
                used |= Expr(text, known).names
            except ExprError as exc:
                raise ValueError(f"derived.{n}: {exc}") from None
            known.add(n)
        for path, text in self.assign.items():
            try:
                split_path(path)
                used |= Expr(text, known | {"base"}).names
            except ExprError as exc:
                raise ValueError(f"set.{path}: {exc}") from None
        unused = [n for n in (*self.parameters, *self.derived) if n not in used]
        if unused:
            raise ValueError(f"unused: {', '.join(unused)} (no set or derived expression uses it)")
        total = self.n_points * (self.runs or 1) * len(self.case_paths)
        if total > MAX_RUNS:
            raise ValueError(f"{total} runs: more than {MAX_RUNS}")
        return self

    @property
    def case_paths(self) -> list[tuple[str, str]]:
        """(case name, scenario path as written): a mapping's keys, else the file stems."""
        if self.scenario is not None:
            return [(Path(self.scenario).stem, self.scenario)]
        if isinstance(self.scenarios, dict):
            return list(self.scenarios.items())
        assert self.scenarios is not None
        stems = [Path(p).stem for p in self.scenarios]
        if len(set(stems)) != len(stems):
            return [
                (f"{i}-{s}", p) for i, (s, p) in enumerate(zip(stems, self.scenarios, strict=True))
            ]
        return list(zip(stems, self.scenarios, strict=True))

    @property
    def axes(self) -> list[tuple[str, list[float]]]:
        return [(n, g) for n, p in self.parameters.items() if (g := p.grid) is not None]

    @property
    def n_points(self) -> int:
        return math.prod(len(g) for _, g in self.axes)


@dataclass(frozen=True)
class Sweep:
    """A validated sweep file and where it is (its scenario paths are relative to it)."""

    config: SweepConfig
    origin: Path

    @property
    def name(self) -> str:
        return self.config.name or self.origin.stem

    @property
    def cases(self) -> list[tuple[str, Path]]:
        base = self.origin.parent
        return [(n, (base / p).resolve()) for n, p in self.config.case_paths]


def load_sweep(path: str | Path) -> Sweep:
    return sweep_from_dict(load_yaml(path), path)


def sweep_from_dict(data: dict[str, Any], origin: str | Path) -> Sweep:
    """A sweep given as data (tests, benches); scenario paths are relative to ``origin``'s
    folder, as if the data were the file ``origin``."""
    try:
        return Sweep(validate(SweepConfig, data, origin), Path(origin))
    except ConfigError as exc:  # the file-wide checks name their own field
        text = str(exc).replace(": (top level): Value error, ", ": ", 1)
        raise SweepError(text.replace(": Value error, ", ": ", 1)) from None


# --- planning ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunTask:
    """One run, ready for a worker: its inputs and its validated scenario (or the error that
    stopped it before it ran)."""

    run: int
    case: str
    point: int
    draw: int
    inputs: dict[str, float]
    scenario: Scenario | None
    error: str | None = None
    log: str | None = None  # keep the log here (absolute); None: a temporary file


def build_scenario(data: dict[str, Any], origin: Path) -> Scenario:
    """A scenario from the file's data, as :func:`rtht.config.load_scenario` makes it."""
    sc = resolve_paths(validate(Scenario, data, origin), origin.parent)
    check_inputs(sc.test, origin)
    return sc.model_copy(update={"rig": resolve_rig(sc.rig, origin.parent)})


def plan(
    sweep: Sweep, keep_logs: str | Path | None = None, check: bool = False
) -> list[RunTask]:
    """Every run's inputs and scenario, in run order: case, then grid point, then draw. A
    file-level mistake (a bad scenario, an unknown path, a base that is not a number) raises
    :class:`SweepError`; a draw that makes an invalid scenario becomes that run's error.
    ``check`` also runs each scenario through :func:`rtht.config.check_run` here (the dry
    run); otherwise each worker runs it before its run (8-55 ms a run: in parallel)."""
    cfg = sweep.config
    origin = sweep.origin
    known = set(cfg.parameters)
    derived: dict[str, Expr] = {}
    for n, text in cfg.derived.items():
        derived[n] = Expr(text, known)
        known.add(n)
    sets = {p: (split_path(p), Expr(t, known | {"base"})) for p, t in cfg.assign.items()}
    axes = cfg.axes
    points = list(itertools.product(*(g for _, g in axes)))
    runs = cfg.runs or 1
    keep = Path(keep_logs).resolve() if keep_logs is not None else None
    tasks: list[RunTask] = []
    for ci, (case, path) in enumerate(sweep.cases):
        try:
            nominal = load_scenario(path)
        except ConfigError as exc:
            raise SweepError(f"{origin}: case {case}: {exc}") from None
        data = load_yaml(path)
        dump = nominal.model_dump()
        bases: dict[str, float | None] = {}
        for p, (parts, expr) in sets.items():
            try:
                value = get_path(dump, parts, p)
            except ExprError as exc:
                raise SweepError(f"{origin}: set.{p}: {exc} (in {path})") from None
            if isinstance(value, dict | list | bool | str):
                what = "a section" if isinstance(value, dict | list) else f"{value!r}"
                raise SweepError(f"{origin}: set.{p}: the field is {what}, not a number ({path})")
            if "base" in expr.names and value is None:
                raise SweepError(f"{origin}: set.{p}: base is not set in {path} (null)")
            bases[p] = value
        for pi, point in enumerate(points):
            grid = dict(zip((n for n, _ in axes), point, strict=True))
            for d in range(runs):
                run = len(tasks)
                log = str(keep / f"{sweep.name}-{run:05d}-{case}.mcap") if keep else None
                inputs: dict[str, float] = {}
                error: str | None = None
                scenario: Scenario | None = None
                try:
                    inputs = draw_inputs(cfg, ci, d, grid)
                    for n, expr in derived.items():
                        inputs[n] = _named(f"derived.{n}", expr, inputs)
                    env = dict(inputs)
                    run_data = copy.deepcopy(data)
                    for p, (parts, expr) in sets.items():
                        env["base"] = bases[p]  # type: ignore[assignment]
                        inputs[f"set.{p}"] = v = _named(f"set.{p}", expr, env)
                        set_path(run_data, parts, v, p)
                    scenario = build_scenario(run_data, path)
                    if check:  # what rtht sim would refuse, by its own check
                        check_run(scenario.test, scenario.rig, path)
                except (ExprError, ConfigError) as exc:
                    error = f"{exc}"
                if error is None and log and Path(log).exists():
                    raise SweepError(f"{log}: exists; logs are never overwritten")
                tasks.append(RunTask(run, case, pi, d, inputs, scenario, error, log))
    if tasks and all(t.error for t in tasks):
        raise SweepError(f"{origin}: every run is refused; the first: {tasks[0].error}")
    return tasks


def _named(where: str, expr: Expr, env: Mapping[str, float]) -> float:
    try:
        return expr(env)
    except ExprError as exc:
        raise ExprError(f"{where}: {exc}") from None


def draw_inputs(cfg: SweepConfig, case_index: int, draw: int, grid: Mapping[str, float]) -> dict:
    """The parameters of draw ``draw`` of case ``case_index`` at a grid point: each random one
    from ``SeedSequence(seed, spawn_key=(case_index, draw))``, in the file's order."""
    rng = None
    if cfg.seed is not None:
        rng = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(case_index, draw)))
    out: dict[str, float] = {}
    for n, p in cfg.parameters.items():
        if p.random:
            assert rng is not None
            try:
                out[n] = p.draw(rng)
            except ExprError as exc:
                raise ExprError(f"parameters.{n}: {exc}") from None
        elif n in grid:
            out[n] = float(grid[n])
        else:
            assert p.value is not None
            out[n] = float(p.value)
    return out


# --- one run ----------------------------------------------------------------------------------

#: Replay keys that are bookkeeping, or host timing (which no two runs repeat), not metrics.
SKIP_METRICS = frozenset(
    {"format", "file", "complete", "truncation", "damaged", "checks", "test", "events", "faults",
     "states", "timing", "window_s", "dt_s", "t_start_s", "t_end_s", "cycles"}
)  # fmt: skip


def flatten_metrics(m: Mapping[str, Any], prefix: str = "") -> dict[str, float | None]:
    """The numeric leaves of the replay's metrics (and null ones: a metric the log has no
    channel for), by dotted name; lists of numbers by index."""
    out: dict[str, float | None] = {}
    for k, v in m.items():
        if not prefix and k in SKIP_METRICS:
            continue
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten_metrics(v, name + "."))
        elif isinstance(v, list | tuple) and v and all(_is_num(x) or x is None for x in v):
            out.update({f"{name}.{i}": _num(x) for i, x in enumerate(v)})
        elif v is None or _is_num(v):
            out[name] = _num(v)
    return out


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)


def _num(v: Any) -> float | None:
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _peak(a: np.ndarray | None) -> float | None:
    if a is None:
        return None
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.max(np.abs(a))) if a.size else None


def force_peaks(channels: Mapping[str, np.ndarray]) -> dict[str, float | None]:
    """Peak |f|: the measured force (the cycle's ``f_meas``), the simulated rig's true force
    (/rtht/sim ``f``, when logged), and the larger of the two."""
    meas = _peak(channels.get("f_meas"))
    true = _peak(channels.get("sim.f", channels.get("f")))
    both = [v for v in (meas, true) if v is not None]
    return {
        "peak_force_N": max(both) if both else None,
        "peak_f_meas_N": meas,
        "peak_f_N": true,
    }


def one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    if not isinstance(exc, ConfigError | ExprError):
        text = f"{type(exc).__name__}: {text}"
    return text if len(text) <= 500 else text[:497] + "..."


def task_row(task: RunTask) -> dict[str, Any]:
    """A row's head: the run's identity and inputs, not yet run."""
    row: dict[str, Any] = {"run": task.run, "case": task.case, "point": task.point}
    row["draw"] = task.draw
    row.update(task.inputs)
    row.update(completed=False, stable=False, fault=None, fault_text=None, error=task.error)
    return row


#: The temporary folder of the run in progress in this process: a pool worker told to exit
#: (SIGTERM, or its parent's death through PR_SET_PDEATHSIG) removes it before it goes.
_RUN_TMP: str | None = None


def run_task(task: RunTask, tmp_dir: str | None = None) -> dict[str, Any]:
    """Run one task and return its row; never raises (an error is the row's ``error``). A
    log not kept goes to a folder ``run-N-*`` made in ``tmp_dir`` (default: the system's),
    removed when the run is done."""
    global _RUN_TMP
    from rtht.replay.analysis import analyse
    from rtht.replay.loader import load
    from rtht.runner import run_fast

    row = task_row(task)
    t0 = time.perf_counter()
    if task.scenario is None:  # refused before it ran
        row["wall_s"] = None
        return row
    tmp: str | None = None
    try:
        if task.log is not None:
            out = Path(task.log)
            out.parent.mkdir(parents=True, exist_ok=True)
            if out.exists():
                raise FileExistsError(f"{out}: exists; logs are never overwritten")
        else:
            tmp = _RUN_TMP = tempfile.mkdtemp(prefix=f"run-{task.run}-", dir=tmp_dir)
            out = Path(tmp) / f"run-{task.run}.mcap"
        # what rtht sim would refuse (one line naming the case's file)
        check_run(task.scenario.test, task.scenario.rig, f"run {task.run} ({task.case})")
        res = run_fast(task.scenario, out)
        row.update(
            completed=res.completed,
            stable=bool(res.completed and res.fault is None),
            fault=res.fault,
            fault_text=res.fault_text,
            cycles=res.cycles,
            planned=res.planned,
        )
        rp = load(out)
        row.update(force_peaks(rp.channels))
        row.update(flatten_metrics(analyse(rp)))
        if task.log is not None:
            row["log"] = str(out)
    except Exception as exc:  # a run's failure is its row, never the sweep's
        row["error"] = one_line(exc)
        row["stable"] = False
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
            _RUN_TMP = None
    row["wall_s"] = time.perf_counter() - t0
    return row


def failed_row(task: RunTask, exc: BaseException) -> dict[str, Any]:
    row = task_row(task)
    row.update(error=one_line(exc), wall_s=None)
    return row


# --- executing --------------------------------------------------------------------------------

#: Seconds the runs in progress get to stop cleanly (their logs closed, their rows sent) after
#: a SIGINT or SIGTERM, and a worker told to exit gets to do so, before they are killed.
STOP_GRACE_S = 10.0
EXIT_GRACE_S = 5.0
_WAIT_S = 0.5  # the executors look at the stop flag at least this often
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


class WorkerDied(RuntimeError):
    """The pool process running a run died under it (a signal, the OOM killer, a crash)."""


class RowsNotSaved(OSError):
    """A row could not be written (a full disk): the sweep stops; ``safe`` rows are in
    ``path``."""

    def __init__(self, path: Path, exc: OSError, safe: int) -> None:
        super().__init__(exc.errno, exc.strerror or str(exc))
        self.path, self.safe = path, safe


class StopSignals:
    """SIGINT and SIGTERM during a sweep set a flag that the executors check between waits,
    so no exception lands in the middle of writing a row. With ``forward`` (the runs go in
    this process) a SIGTERM is passed on as a SIGINT, which :func:`rtht.runner.run_fast` takes
    to stop its run cleanly. Outside the main thread it installs nothing."""

    def __init__(self, forward: bool = False) -> None:
        self.forward = forward
        self.signum: int | None = None
        self.count = 0
        self._old: dict[int, Any] = {}

    @property
    def name(self) -> str | None:
        return signal.Signals(self.signum).name if self.signum is not None else None

    def request(self, signum: int) -> None:
        self.count += 1
        if self.signum is None:
            self.signum = signum

    def _handler(self, signum: int, frame: object) -> None:
        self.request(signum)
        if self.forward and signum == signal.SIGTERM:
            os.kill(os.getpid(), signal.SIGINT)

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()


def _pool_context():
    import multiprocessing as mp

    # Not fork: the parent has threads (the progress bar's), and a forked lock may be held.
    # Not forkserver: its workers are the forkserver's children, and each holds the pipe whose
    # closing would end the forkserver, so neither goes when a SIGKILLed parent does. Spawned
    # workers are the parent's own children, and PR_SET_PDEATHSIG ties them to it.
    return mp.get_context("spawn")


def execute(
    tasks: Sequence[RunTask],
    on_row: Callable[[dict[str, Any]], None],
    workers: int | None = None,
    scheduler: str | None = None,
    *,
    stop: StopSignals | None = None,
    tmp_dir: str | None = None,
) -> None:
    """Run every task, calling ``on_row`` with each row as it is done (in the order they
    finish): on a Dask scheduler at ``scheduler``, in this process (``workers`` 1), or on a
    local pool of ``workers`` processes (default: every CPU). It returns early, with the rows
    done, once ``stop`` has a signal; an exception from ``on_row`` stops it and propagates.
    Temporary logs go to ``tmp_dir``."""
    stop = stop or StopSignals()
    if scheduler is not None:
        _execute_dask(tasks, on_row, scheduler, stop)
        return
    workers = workers or os.cpu_count() or 1
    if workers == 1 or len(tasks) <= 1:
        for t in tasks:
            if stop.signum is not None:
                return
            row = run_task(t, tmp_dir)
            if row.get("fault") == "command.stop":  # a SIGINT, which run_fast took for its run
                stop.request(signal.SIGINT)
            on_row(row)
        return
    _execute_pool(tasks, on_row, workers, stop, tmp_dir)


#: One BLAS/OpenMP thread a worker (unless the environment says otherwise), as Dask's nanny
#: sets for its workers: the runs' matrices are tiny, and OpenBLAS's threads spin, so two
#: workers with a thread per core each ran 2.7 times slower than one (measured, 2 cores).
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@contextlib.contextmanager
def _starting_workers():
    """The conditions a worker process is started in, for the block: the
    :data:`WORKER_ENV` threads, and SIGINT ignored. A process started meanwhile inherits SIG_IGN
    and keeps it from its first instruction (Python installs its own handler only over SIG_DFL),
    so a Ctrl-C while a worker is still importing cannot kill it."""
    env = {k: v for k, v in WORKER_ENV.items() if k not in os.environ}
    os.environ.update(env)
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        yield
    finally:
        if main:
            signal.signal(signal.SIGINT, old)
        for k in env:
            os.environ.pop(k, None)


def _exit_now(signum: int, frame: object) -> None:
    """A worker's SIGTERM (its parent's stop, or the parent's death via PR_SET_PDEATHSIG):
    remove the run's temporary log, then go at once."""
    if _RUN_TMP is not None:
        shutil.rmtree(_RUN_TMP, ignore_errors=True)
    os._exit(128 + signum)


def _worker_setup(parent: int) -> None:
    """A pool worker: its own process group (the parent decides what a terminal's Ctrl-C does
    to a run, and kills the group at the end); SIGINT ignored between runs (run_fast's own
    handler stops a run on it, cleanly); SIGTERM exits at once, removing the run's temporary
    log; and the kernel sends that SIGTERM when the process that started this one dies
    (PR_SET_PDEATHSIG), so a SIGKILLed sweep leaves no worker running."""
    import ctypes

    with contextlib.suppress(OSError):
        os.setpgid(0, 0)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _exit_now)
    with contextlib.suppress(OSError, AttributeError):  # Linux only
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    if os.getppid() != parent:  # it died before the prctl: no signal will come
        os._exit(128 + signal.SIGTERM)


def _worker_main(conn: Any, tmp_dir: str | None, parent: int) -> None:
    """A pool worker's loop: a task from the pipe, its row back; it ends on None or when the
    parent's end of the pipe closes (the parent is gone)."""
    _worker_setup(parent)
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            break
        if task is None:
            break
        row = run_task(task, tmp_dir)
        try:
            conn.send(row)
        except OSError:
            break


def death_text(exitcode: int | None) -> str:
    """Why a worker process ended, for its run's error."""
    if exitcode is None:
        return "the worker process running it closed its pipe and did not exit"
    if exitcode < 0:
        name = signal.Signals(-exitcode).name if -exitcode in signal.valid_signals() else ""
        why = " (the OOM killer, or kill -9)" if exitcode == -signal.SIGKILL else ""
        return f"the worker process running it was killed by {name or -exitcode}{why}"
    return f"the worker process running it exited with code {exitcode}"


@dataclass(eq=False)
class _Worker:
    proc: Any
    conn: Any
    task: RunTask | None = None


class _Pool:
    """``rtht sweep``'s local processes: each takes one run at a time over its own pipe, so
    the parent knows which run a dead worker had (concurrent.futures' pool fails every run in
    flight and stops every worker when one dies), can stop or kill any of them, and makes no
    POSIX semaphore (a killed parent leaves none in /dev/shm)."""

    def __init__(self, tmp_dir: str | None) -> None:
        self.ctx = _pool_context()
        self.tmp_dir = tmp_dir
        self.workers: list[_Worker] = []

    def start(self) -> _Worker:
        parent, child = self.ctx.Pipe(duplex=True)
        with _starting_workers():
            proc = self.ctx.Process(
                target=_worker_main,
                args=(child, self.tmp_dir, os.getpid()),
                name="rtht-sweep-worker",
            )
            proc.daemon = True
            proc.start()
        child.close()
        w = _Worker(proc, parent)
        self.workers.append(w)
        return w

    def busy(self) -> list[_Worker]:
        return [w for w in self.workers if w.task is not None]

    def give(self, w: _Worker, task: RunTask) -> bool:
        try:
            w.conn.send(task)
        except OSError:  # died before taking it: the run stays queued, the sentinel tells
            return False
        w.task = task
        return True

    def events(self, timeout: float) -> list[tuple[_Worker, dict[str, Any] | None]]:
        """(worker, its row) for each worker that sent a row, (worker, None) for each that
        died, within ``timeout`` s. A dead worker is removed from the pool (its run's
        temporary folder too)."""
        from multiprocessing.connection import wait

        handles = [h for w in self.workers for h in (w.conn, w.proc.sentinel)]
        ready = set(wait(handles, timeout)) if handles else set()
        out: list[tuple[_Worker, dict[str, Any] | None]] = []
        for w in list(self.workers):
            if w.conn not in ready and w.proc.sentinel not in ready:
                continue
            row = None
            with contextlib.suppress(EOFError, OSError):
                if w.conn.poll():
                    row = w.conn.recv()
            if row is not None:
                out.append((w, row))
                continue
            self._bury(w)
            out.append((w, None))
        return out

    def _bury(self, w: _Worker) -> None:
        w.proc.join(EXIT_GRACE_S)
        if w.proc.exitcode is None:
            self._kill(w)
        w.conn.close()
        self.workers.remove(w)
        if w.task is not None and w.task.log is None:
            self.remove_tmp(w.task)

    def remove_tmp(self, task: RunTask) -> None:
        root = Path(self.tmp_dir or tempfile.gettempdir())
        for d in root.glob(f"run-{task.run}-*"):
            shutil.rmtree(d, ignore_errors=True)

    @staticmethod
    def _kill(w: _Worker) -> None:
        for kill in (os.killpg, os.kill):  # its group: anything it started goes with it
            with contextlib.suppress(OSError):
                kill(w.proc.pid, signal.SIGKILL)
        w.proc.join(EXIT_GRACE_S)

    def interrupt(self) -> None:
        """Ask each run in progress to stop cleanly (run_fast's SIGINT handler)."""
        for w in self.busy():
            with contextlib.suppress(OSError):
                os.kill(w.proc.pid, signal.SIGINT)

    def close(self) -> None:
        """Every worker gone: SIGTERM (it removes its run's temporary log), then SIGKILL to
        its process group after :data:`EXIT_GRACE_S`."""
        for w in self.workers:
            with contextlib.suppress(OSError):
                os.kill(w.proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + EXIT_GRACE_S
        for w in self.workers:
            w.proc.join(max(0.0, deadline - time.monotonic()))
            if w.proc.exitcode is None:
                self._kill(w)
            with contextlib.suppress(OSError):  # a grandchild left in its group
                os.killpg(w.proc.pid, signal.SIGKILL)
            w.conn.close()
            if w.task is not None and w.task.log is None:
                self.remove_tmp(w.task)
        self.workers.clear()


def _execute_pool(
    tasks: Sequence[RunTask],
    on_row: Callable,
    workers: int,
    stop: StopSignals,
    tmp_dir: str | None,
) -> None:
    """The runs on a :class:`_Pool`. A worker that dies loses only its own run, which is an
    error row naming the cause; a new worker takes its place and the sweep goes on. A signal
    stops the runs in progress cleanly (their rows are written), within
    :data:`STOP_GRACE_S`; a second signal, or an error, kills them at once."""
    queue = deque(tasks)
    pool = _Pool(tmp_dir)
    idle_deaths = 0
    try:
        for _ in range(min(workers, len(tasks))):
            pool.start()
        while stop.signum is None and (queue or pool.busy()):
            for w in pool.workers:
                if w.task is None and queue and pool.give(w, queue[0]):
                    queue.popleft()
            for w, row in pool.events(_WAIT_S):
                task, w.task = w.task, None
                if row is None:  # the worker died
                    if task is None:
                        idle_deaths += 1
                        if idle_deaths > 2 * workers + 2:
                            raise SweepError(
                                f"the sweep's worker processes keep dying before a run "
                                f"({death_text(w.proc.exitcode)})"
                            )
                    else:
                        row = failed_row(task, WorkerDied(death_text(w.proc.exitcode)))
                    if queue:
                        pool.start()
                if row is not None:
                    on_row(row)
        if stop.signum is not None and pool.busy():
            pool.interrupt()
            deadline = time.monotonic() + STOP_GRACE_S
            while pool.busy() and stop.count < 2 and time.monotonic() < deadline:
                for w, row in pool.events(_WAIT_S):
                    w.task = None
                    if row is not None:
                        on_row(row)
    finally:
        pool.close()


def _execute_dask(
    tasks: Sequence[RunTask], on_row: Callable, scheduler: str, stop: StopSignals
) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:  # pragma: no cover - a dependency
        raise SweepError("--scheduler needs the distributed package") from None
    try:
        client = Client(scheduler, timeout="10s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise SweepError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
    with client:
        futures = client.map(
            run_task, list(tasks), pure=False, key=[f"rtht-run-{t.run}-{id(t)}" for t in tasks]
        )
        by_key = {f.key: t for f, t in zip(futures, tasks, strict=True)}
        done = as_completed(futures)
        try:
            while not done.is_empty() and stop.signum is None:
                if not done.has_ready():
                    time.sleep(0.05)
                    continue
                for fut in done.next_batch(block=False):
                    try:
                        row = fut.result()
                    except Exception as exc:  # KilledWorker, a worker without rtht, ...
                        row = failed_row(by_key[fut.key], exc)
                    on_row(row)
                    fut.release()
        finally:
            client.cancel(futures)


# --- outputs ----------------------------------------------------------------------------------


def columns_of(rows: Sequence[Mapping[str, Any]], tasks: Sequence[RunTask] = ()) -> list[str]:
    """The table's columns: identity, inputs, outcome, then every metric in the order the
    rows give them, then the run's wall time, log and error."""
    head = ["run", "case", "point", "draw"]
    inputs = list(dict.fromkeys(k for t in tasks for k in t.inputs))
    outcome = ["completed", "stable", "fault", "fault_text", "cycles", "planned",
               "peak_force_N", "peak_f_meas_N", "peak_f_N"]  # fmt: skip
    tail = ["wall_s", "log", "error"]
    seen = dict.fromkeys([*head, *inputs, *outcome])
    for r in rows:
        for k in r:
            if k not in seen and k not in tail:
                seen[k] = None
    if not any(t.log for t in tasks) and not any("log" in r for r in rows):
        tail.remove("log")
    return [*seen, *tail]


def csv_bytes(rows: Iterable[Mapping[str, Any]], columns: Sequence[str]) -> bytes:
    """Rows as CSV lines (floats in full: repr), None as an empty field."""
    buf = io.StringIO()
    w = csv.writer(buf)
    for r in rows:
        w.writerow(["" if r.get(c) is None else r.get(c) for c in columns])
    return buf.getvalue().encode()


class RowTable:
    """The sweep's CSV, written as the runs finish: each row appended and fsynced as it
    comes, so a full disk, a signal or a crash loses no finished run. A row that brings new
    columns (the first run's metrics) rewrites the file with the wider header through a
    temporary file renamed over it, so the file is one valid table at every moment; a write
    that fails is cut back to the rows before it. The file is created exclusively (never
    overwritten)."""

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.path = path
        self.columns = list(columns)
        self._known = set(self.columns)
        self.rows: list[Mapping[str, Any]] = []  # the rows in the file, in its order
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        self._size = 0
        try:
            self._append(csv_bytes([dict(zip(columns, columns, strict=True))], columns))
        except BaseException:
            self.close()
            path.unlink()
            raise

    def _append(self, data: bytes) -> None:
        try:
            _write_all(self._fd, data)
        except BaseException:
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, self._size)
                os.lseek(self._fd, self._size, os.SEEK_SET)
            raise
        self._size += len(data)

    def add(self, row: Mapping[str, Any], columns: Callable[[], list[str]]) -> None:
        """Append ``row``; ``columns()`` gives the table's columns with it when it has a
        column the file has not."""
        if any(k not in self._known for k in row):
            self.rewrite([*self.rows, row], columns())
        else:
            self._append(csv_bytes([row], self.columns))
            self.rows.append(row)

    def rewrite(self, rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> None:
        """The file replaced, atomically, by ``rows`` under ``columns``."""
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        try:
            data = csv_bytes([dict(zip(columns, columns, strict=True)), *rows], columns)
            _write_all(fd, data)
            os.replace(tmp, self.path)
        except BaseException:
            os.close(fd)
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise
        os.close(self._fd)
        self._fd = fd  # the same file, now at self.path
        self._size = len(data)
        with contextlib.suppress(OSError):  # the rename itself durable
            dfd = os.open(self.path.parent, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        self.columns, self._known, self.rows = list(columns), set(columns), list(rows)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]
    os.fsync(fd)


def write_parquet(
    path: Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str], meta: dict[str, str]
) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrays = {}
    for c in columns:
        vals = [r.get(c) for r in rows]
        present = [v for v in vals if v is not None]
        if present and all(isinstance(v, bool) for v in present):
            typ = pa.bool_()
        elif present and all(_is_num(v) for v in present):
            ints = all(isinstance(v, int | np.integer) for v in present)
            typ = (
                pa.int64()
                if ints and c in ("run", "point", "draw", "cycles", "planned")
                else pa.float64()
            )
        elif present:
            typ, vals = pa.string(), [None if v is None else str(v) for v in vals]
        else:
            typ = pa.float64()
        arrays[c] = pa.array(vals, type=typ)
    table = pa.table(arrays).replace_schema_metadata(meta)
    try:
        with open(path, "xb") as fh:  # never overwrite
            pq.write_table(table, fh)
            fh.flush()
            os.fsync(fh.fileno())
    except FileExistsError:
        raise
    except BaseException:  # a full disk: no half-written file left
        path.unlink(missing_ok=True)
        raise


NO_SUMMARY = frozenset({"run", "point", "draw", "cycles", "planned"})


def numeric_columns(rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> list[str]:
    out = []
    for c in columns:
        vals = [r.get(c) for r in rows if r.get(c) is not None]
        if c not in NO_SUMMARY and vals and all(_is_num(v) for v in vals):
            out.append(c)
    return out


def summary(rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> list[dict[str, Any]]:
    """Per numeric column: the count of finite values, their mean, σ (ddof 1) and max."""
    out = []
    for c in numeric_columns(rows, columns):
        a = np.array([r[c] for r in rows if r.get(c) is not None], dtype=float)
        a = a[np.isfinite(a)]
        out.append(
            {
                "metric": c,
                "n": int(a.size),
                "mean": float(a.mean()) if a.size else math.nan,
                "std": float(a.std(ddof=1)) if a.size > 1 else math.nan,
                "max": float(a.max()) if a.size else math.nan,
            }
        )
    return out


def outcome_line(rows: Sequence[Mapping[str, Any]]) -> str:
    stable = sum(bool(r.get("stable")) for r in rows)
    errors = [r for r in rows if r.get("error")]
    trips = Counter(r["fault"] for r in rows if r.get("fault") and not r.get("error"))
    text = f"stable: {stable}/{len(rows)} runs"
    if trips:
        text += (
            f"; tripped: {sum(trips.values())} ("
            + ", ".join(f"{k} {v}" for k, v in sorted(trips.items()))
            + ")"
        )
    if errors:
        text += f"; errors: {len(errors)} (first, run {errors[0]['run']}: {errors[0]['error']})"
    return text


def redundant_inputs(cfg: SweepConfig) -> set[str]:
    """The ``set.<path>`` columns that repeat a parameter or a constant (``beta1: beta1``,
    ``test.duration: 3.0``): in the table, left out of the summary."""
    out = set()
    for path, text in cfg.assign.items():
        body = ast.parse(str(text).strip(), mode="eval").body
        if isinstance(body, ast.Name | ast.Constant):
            out.add(f"set.{path}")
    return out


def format_summary(
    rows: Sequence[Mapping[str, Any]], columns: Sequence[str], title: str = ""
) -> str:
    table = summary(rows, columns)
    width = max([len("metric"), *(len(s["metric"]) for s in table)])
    lines = [title] if title else []
    lines.append(f"{'metric':<{width}}  {'n':>5}  {'mean':>12}  {'σ':>12}  {'max':>12}")
    for s in table:
        lines.append(
            f"{s['metric']:<{width}}  {s['n']:>5}  {s['mean']:>12.5g}  {s['std']:>12.5g}  "
            f"{s['max']:>12.5g}"
        )
    lines.append(outcome_line(rows))
    return "\n".join(lines)


# --- the whole sweep --------------------------------------------------------------------------


@dataclass
class SweepResult:
    rows: list[dict[str, Any]]
    columns: list[str]
    csv: Path | None = None
    parquet: Path | None = None
    wall_s: float = 0.0
    planned: int = 0
    interrupted: bool = False
    signal: str | None = None  # SIGINT or SIGTERM: what stopped the sweep
    disk_error: str | None = None  # one line: a row or output that could not be written
    safe: int = 0  # rows in the CSV
    notes: list[str] = field(default_factory=list)
    tasks: list[RunTask] = field(default_factory=list, repr=False)

    @property
    def all_stable(self) -> bool:
        return len(self.rows) == self.planned and all(r.get("stable") for r in self.rows)


def default_prefix(name: str) -> Path:
    return Path(f"{name}-{time.strftime('%Y%m%d-%H%M%S')}")


def output_paths(prefix: str | Path) -> tuple[Path, Path]:
    p = Path(prefix)
    if p.suffix in (".csv", ".parquet"):
        p = p.with_suffix("")
    return Path(f"{p}.csv"), Path(f"{p}.parquet")


#: What a row may take on disk: 300-600 B of CSV for the benchmark's 60-odd columns
#: (floats in full), doubled for metrics a case adds. The table is written up to three
#: times over (the CSV, its run-order rewrite beside it, the Parquet), plus a margin.
ROW_BYTES = 1024
TABLE_COPIES = 3
TABLE_MARGIN = 64 << 10


def _size(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} TB"  # pragma: no cover


def _log_bounds(tasks: Sequence[RunTask]) -> tuple[list[int], int]:
    """Each run's log records' bytes (uncompressed, as the daemon bounds a log) and the fixed
    part of one log (schemas, metadata, summary)."""
    from rtht.cycle import cycle_count, rig_layout
    from rtht.log.writer import log_bytes_bound

    layouts: dict[str, Any] = {}
    per: list[int] = []
    fixed = 0
    for t in tasks:
        if t.scenario is None:
            continue
        test, rig = t.scenario.test, t.scenario.rig
        if t.case not in layouts:
            try:
                layouts[t.case] = rig_layout(test, rig)
            except ConfigError:
                layouts[t.case] = None  # the run fails with its own message
        layout = layouts[t.case]
        if layout is None:
            continue
        fixed = max(fixed, log_bytes_bound(0, layout))
        n = cycle_count(test.duration, 1.0 / rig.loop.rate_hz)
        per.append(log_bytes_bound(n, layout) - log_bytes_bound(0, layout))
    return per, fixed


def space_needed(
    tasks: Sequence[RunTask],
    out_dir: Path,
    keep_logs: Path | None,
    parallel: int,
    local: bool = True,
) -> dict[Path, list[tuple[str, int]]]:
    """What the sweep will write, by folder: the rows (in ``out_dir``), the kept logs, or,
    on the local pool, the temporary logs of the ``parallel`` runs in progress."""
    need: dict[Path, list[tuple[str, int]]] = {
        out_dir: [("rows", len(tasks) * ROW_BYTES * TABLE_COPIES + TABLE_MARGIN)]
    }
    if not local:  # the logs are on the cluster's workers
        return need
    per, fixed = _log_bounds(tasks)
    if not per:
        return need
    if keep_logs is not None:
        need.setdefault(keep_logs, []).append(("kept logs", sum(per) + fixed))
    else:
        temp = Path(tempfile.gettempdir())
        top = sorted(per, reverse=True)[: max(1, parallel)]
        need.setdefault(temp, []).append(("temporary logs", sum(top) + fixed * len(top)))
    return need


def check_space(need: Mapping[Path, list[tuple[str, int]]]) -> None:
    """A :class:`SweepError` unless each file system has the free space (os.statvfs: the
    blocks an unprivileged writer may use) for what goes on it."""
    by_fs: dict[int, tuple[Path, list[tuple[str, int]]]] = {}
    for where, parts in need.items():
        try:
            dev = os.stat(where).st_dev
        except OSError as exc:
            raise SweepError(f"{where}: {exc.strerror or exc}") from None
        by_fs.setdefault(dev, (where, []))[1].extend(parts)
    for where, parts in by_fs.values():
        st = os.statvfs(where)
        free = st.f_bavail * st.f_frsize
        total = sum(n for _, n in parts)
        if free < total:
            what = ", ".join(f"{name} {_size(n)}" for name, n in parts)
            raise SweepError(
                f"{where}: {_size(free)} free, the sweep needs about {_size(total)} there "
                f"({what}): not started"
            )


def run_sweep(
    sweep: Sweep | str | Path,
    out: str | Path | None = None,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    keep_logs: str | Path | None = None,
    progress: bool = False,
) -> SweepResult:
    """Plan, run and write a sweep: ``out`` is the prefix of ``out.csv`` and ``out.parquet``
    (None: nothing written). The CSV takes each row as its run finishes; the Parquet is
    written at the end from the same rows. SIGINT or SIGTERM stops the sweep with the rows
    done written (``interrupted``); a row that cannot be written (a full disk) stops it with
    the rows before it safe in the CSV (``disk_error``)."""
    if not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep)
    paths = output_paths(out) if out is not None else None
    for p in paths or ():
        if p.exists():
            raise SweepError(f"{p}: exists; give another --out")
    if workers is not None and workers < 1:
        raise SweepError(f"--workers {workers}: must be at least 1")
    tasks = plan(sweep, keep_logs)
    n_workers = 1 if scheduler is None and len(tasks) <= 1 else (workers or os.cpu_count() or 1)
    table: RowTable | None = None
    if paths is not None:
        try:
            paths[0].parent.mkdir(parents=True, exist_ok=True)
            keep = Path(keep_logs).resolve() if keep_logs is not None else None
            if keep is not None:
                keep.mkdir(parents=True, exist_ok=True)
            check_space(
                space_needed(tasks, paths[0].parent, keep, n_workers, local=scheduler is None)
            )
            table = RowTable(paths[0], columns_of([], tasks))
        except FileExistsError:
            raise SweepError(f"{paths[0]}: exists; give another --out") from None
        except OSError as exc:
            raise SweepError(f"{paths[0]}: cannot be written ({exc.strerror or exc})") from None
    result = SweepResult([], [], planned=len(tasks), tasks=tasks)
    rows = result.rows
    tmp_dir = tempfile.mkdtemp(prefix="rtht-sweep-") if scheduler is None else None
    stop = StopSignals(forward=scheduler is None and n_workers == 1)
    t0 = time.perf_counter()
    with stop, contextlib.ExitStack() as cleanup:  # a signal while finishing only sets the flag
        if table is not None:
            cleanup.callback(table.close)
        if tmp_dir is not None:
            cleanup.callback(shutil.rmtree, tmp_dir, ignore_errors=True)
        with _progress_bar(progress, len(tasks), sweep.name) as advance:

            def on_row(row: dict[str, Any]) -> None:
                rows.append(row)
                if table is not None:
                    try:
                        table.add(row, lambda: columns_of(rows, tasks))
                    except OSError as exc:
                        raise RowsNotSaved(table.path, exc, len(table.rows)) from None
                advance(row)

            try:
                execute(tasks, on_row, workers, scheduler, stop=stop, tmp_dir=tmp_dir)
            except RowsNotSaved as exc:
                result.disk_error = (
                    f"{exc.path}: {exc.strerror}: the sweep stopped; {exc.safe} of "
                    f"{len(tasks)} runs are safe in {exc.path}"
                )
        result.wall_s = time.perf_counter() - t0
        result.interrupted, result.signal = stop.signum is not None, stop.name
        rows.sort(key=lambda r: r["run"])
        result.columns = columns_of(rows, tasks)
        rows[:] = [{c: r.get(c) for c in result.columns} for r in rows]  # every column
        if table is not None and paths is not None:
            result.csv = paths[0]
            if result.disk_error is None:
                _finish_outputs(sweep, result, table, paths[1])
            result.safe = len(table.rows)
    return result
    try:
        result.csv = paths[0]
        if result.disk_error is None:
            _finish_outputs(sweep, result, table, paths[1])
        result.safe = len(table.rows)
    finally:
        table.close()
    return result


def _finish_outputs(sweep: Sweep, result: SweepResult, table: RowTable, parquet: Path) -> None:
    """The CSV rewritten in run order, then the Parquet: either may fail on a full disk,
    and then the CSV still holds every row (in the order the runs finished)."""
    if [r["run"] for r in table.rows] != [r["run"] for r in result.rows] or (
        table.columns != result.columns
    ):
        try:
            table.rewrite(result.rows, result.columns)
        except OSError as exc:
            result.notes.append(
                f"{table.path}: left in the order the runs finished ({exc.strerror or exc})"
            )
    meta = {
        "rtht.sweep": json.dumps(sweep.config.model_dump(mode="json", by_alias=True)),
        "rtht.sweep_file": str(sweep.origin.resolve()),
    }
    try:
        write_parquet(parquet, result.rows, result.columns, meta)
    except OSError as exc:
        result.disk_error = (
            f"{parquet}: not written ({exc.strerror or exc}); all {len(table.rows)} rows are "
            f"in {table.path}"
        )
    else:
        result.parquet = parquet


class _progress_bar:
    """A rich progress bar of runs done out of the total, on stderr (nothing when off)."""

    def __init__(self, on: bool, total: int, name: str) -> None:
        self._on, self._total, self._name = on, total, name
        self._bar = None

    def __enter__(self) -> Callable[[dict[str, Any]], None]:
        if not self._on:
            return lambda row: None
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self._bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("runs"),
            TimeElapsedColumn(),
            TextColumn("eta"),
            TimeRemainingColumn(),
            TextColumn("{task.fields[note]}"),
            console=Console(stderr=True),
        )
        self._bar.start()
        task = self._bar.add_task(self._name, total=self._total, note="")
        bad = [0]

        def advance(row: dict[str, Any]) -> None:
            bad[0] += not row.get("stable")
            note = f"[red]{bad[0]} not stable" if bad[0] else ""
            self._bar.update(task, advance=1, note=note)

        return advance

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()


# --- command line -----------------------------------------------------------------------------


def cli(args: Any) -> int:
    """``rtht sweep``: 0 every run stable, 1 a run tripped or failed, 2 bad input."""
    sweep = load_sweep(args.sweep)
    cfg = sweep.config
    n_cases = len(cfg.case_paths)
    shape = " × ".join(
        [f"{n_cases} cases"] * (n_cases > 1)
        + [f"{cfg.n_points} grid points"] * bool(cfg.axes)
        + [f"{cfg.runs} draws"] * bool(cfg.runs and cfg.runs > 1)
    )
    total = n_cases * cfg.n_points * (cfg.runs or 1)
    if args.workers is not None and (args.workers < 1 or args.scheduler):
        raise SweepError("--workers: at least 1, and not with --scheduler (the cluster's own)")
    if args.dry_run:
        tasks = plan(sweep, args.keep_logs, check=True)
        rows = [task_row(t) for t in tasks]
        print(f"rtht sweep --dry-run: {sweep.name}: {total} runs ({shape or '1 run'})")
        shown = [c for c in columns_of(rows, tasks) if c not in redundant_inputs(cfg)]
        print(format_summary(rows, shown).rsplit("\n", 1)[0])
        refused = [t for t in tasks if t.error]
        print(f"refused: {len(refused)}" + (f" (first: {refused[0].error})" if refused else ""))
        return 0 if not refused else 1
    where = (
        f"the Dask scheduler at {args.scheduler}"
        if args.scheduler
        else f"{args.workers or os.cpu_count()} local worker(s)"
    )
    out = Path(args.out) if args.out else default_prefix(sweep.name)
    for path in output_paths(out):
        if path.exists():
            raise SweepError(f"{path}: exists; give another --out")
    print(f"rtht sweep: {sweep.name}: {total} runs ({shape or '1 run'}) on {where}", flush=True)
    res = run_sweep(
        sweep,
        out,
        workers=args.workers,
        scheduler=args.scheduler,
        keep_logs=args.keep_logs,
        progress=not args.quiet and sys.stderr.isatty(),
    )
    rate = len(res.rows) / res.wall_s if res.wall_s > 0 else math.nan
    print(f"ran {len(res.rows)}/{res.planned} runs in {res.wall_s:.1f} s ({rate:.2f} runs/s)")
    wrote = f"wrote {res.csv} ({res.safe} rows)" + (f" and {res.parquet}" if res.parquet else "")
    print(wrote)
    shown = [c for c in res.columns if c not in redundant_inputs(cfg)]
    print(format_summary(res.rows, shown))
    if args.by_case and n_cases > 1:
        for case, _ in cfg.case_paths:
            sub = [r for r in res.rows if r["case"] == case]
            print()
            print(format_summary(sub, shown, title=f"case {case}"))
    for note in res.notes:
        print(f"rtht sweep: {note}", file=sys.stderr)
    if res.disk_error:
        print(f"rtht sweep: {res.disk_error}", file=sys.stderr)
        return 1
    if res.interrupted:
        print(
            f"rtht sweep: interrupted ({res.signal}): {res.safe}/{res.planned} runs written "
            f"to {res.csv}",
            file=sys.stderr,
        )
        return 1
    return 0 if res.all_stable else 1
