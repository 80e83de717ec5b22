"""One run of a sweep: :func:`run_task`, a scenario through the fast path to a log, its
replay metrics flattened into one row. It never raises: an error is the row's ``error`` text.
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from rtht.config import (
    ConfigError,
    check_run,
)
from rtht.sweep.expr import ExprError
from rtht.sweep.spec import RunTask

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
        elif isinstance(v, list | tuple) and v and all(is_num(x) or x is None for x in v):
            out.update({f"{name}.{i}": _num(x) for i, x in enumerate(v)})
        elif v is None or is_num(v):
            out[name] = _num(v)
    return out


def is_num(v: Any) -> bool:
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


def remove_run_tmp() -> None:
    """Remove the temporary folder of the run in progress in this process, if any."""
    if _RUN_TMP is not None:
        shutil.rmtree(_RUN_TMP, ignore_errors=True)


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
