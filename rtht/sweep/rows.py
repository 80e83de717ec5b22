"""The sweep's outputs: one row per run, appended to the CSV as runs end and written to
Parquet at the end, the disk checked first; and the summary printed after the sweep.
"""

from __future__ import annotations

import ast
import contextlib
import csv
import io
import math
import os
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rtht.sweep.spec import RunTask, SweepConfig
from rtht.sweep.task import is_num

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
        elif present and all(is_num(v) for v in present):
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
        if c not in NO_SUMMARY and vals and all(is_num(v) for v in vals):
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
