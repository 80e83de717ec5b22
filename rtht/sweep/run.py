"""The whole sweep (:func:`run_sweep`: plan, space check, execute, outputs) and
``rtht sweep``'s command line (:func:`cli`).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rtht.config import (
    ConfigError,
)
from rtht.sweep.pool import RowsNotSaved, StopSignals, execute
from rtht.sweep.rows import (
    RowTable,
    columns_of,
    format_summary,
    redundant_inputs,
    write_parquet,
)
from rtht.sweep.spec import RunTask, SweepError, SweepFile, load_sweep, plan
from rtht.sweep.task import task_row

if TYPE_CHECKING:  # rich is loaded only when the bar is on
    from rich.progress import Progress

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
    sweep: SweepFile | str | Path,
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
    if not isinstance(sweep, SweepFile):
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


def _finish_outputs(sweep: SweepFile, result: SweepResult, table: RowTable, parquet: Path) -> None:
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
        self._bar: Progress | None = None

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

        self._bar = bar = Progress(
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
        bar.start()
        task = bar.add_task(self._name, total=self._total, note="")
        bad = [0]

        def advance(row: dict[str, Any]) -> None:
            bad[0] += not row.get("stable")
            note = f"[red]{bad[0]} not stable" if bad[0] else ""
            bar.update(task, advance=1, note=note)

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
