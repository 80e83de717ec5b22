"""The sweep file and its expansion: the model (parameters, derived, set, cases), the
scenario field paths, and :func:`plan`, which turns a sweep into its runs' validated scenarios
with inputs drawn by seed.
"""

from __future__ import annotations

import copy
import itertools
import keyword
import math
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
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
from rtht.sweep.expr import FUNCTIONS, Expr, ExprError, as_float

MAX_RUNS = 100_000  # a typo in runs or a grid must not queue a week of simulation
MAX_DRAW_TRIES = 1_000  # a truncated draw is redrawn; so many misses means a bad bound
SPAN = 10  # sd: a random variable is refused unless mean ± SPAN sd is a finite float
LOG_MAX = math.log(sys.float_info.max)


class SweepError(ConfigError):
    """A sweep that cannot run (bad file, unknown path, unreachable scheduler): one line."""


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
        # kind names the one field given: the "is not None" below only tells the type checker
        if kind == "uniform" and self.uniform is not None and not self.uniform[0] < self.uniform[1]:
            raise ValueError(f"uniform: [lo, hi] needs lo < hi, got {list(self.uniform)}")
        # Every draw and grid value a finite float: numpy's uniform raises OverflowError on an
        # infinite width (hi - lo of [-1e308, 1e308]), linspace gives nan, and normal and
        # lognormal draws overflow to inf.
        if kind in ("uniform", "linspace") and not math.isfinite(
            getattr(self, kind)[1] - getattr(self, kind)[0]
        ):
            raise ValueError(f"{kind}: the width of {list(getattr(self, kind)[:2])} overflows")
        if (
            kind == "normal"
            and self.normal is not None
            and not math.isfinite(abs(self.normal[0]) + SPAN * self.normal[1])
        ):
            raise ValueError(f"normal: {list(self.normal)}: mean ± {SPAN} sd overflows")
        if (
            kind == "lognormal"
            and self.lognormal is not None
            and not (self.lognormal[0] + SPAN * self.lognormal[1] < LOG_MAX)
        ):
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
class SweepFile:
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


def load_sweep(path: str | Path) -> SweepFile:
    return sweep_from_dict(load_yaml(path), path)


def sweep_from_dict(data: dict[str, Any], origin: str | Path) -> SweepFile:
    """A sweep given as data (tests, benches); scenario paths are relative to ``origin``'s
    folder, as if the data were the file ``origin``."""
    try:
        return SweepFile(validate(SweepConfig, data, origin), Path(origin))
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
    sweep: SweepFile, keep_logs: str | Path | None = None, check: bool = False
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
