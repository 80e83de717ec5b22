"""``rtht watch``: a terminal dashboard of the daemon's status, and the text ``rtht status``
prints.

The dashboard asks the daemon for ``status`` every ``--interval`` seconds over its socket
(a request it serves without waiting on anything, docs/daemon.md) and redraws: the state and
test, a progress bar (test time / duration), the last second's metrics, the rt privileges and
the recent events. It sends nothing but status requests, so it can never disturb a test;
Ctrl-C ends it with exit code 0. A daemon that stops answering mid-watch is shown as such and
asked again at the next refresh (a restart by systemd is picked up); one that does not answer
the first request is the client's one-line error, exit code 2, as for ``rtht status``.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import Any

DEFAULT_INTERVAL = 0.5
MIN_INTERVAL, MAX_INTERVAL = 0.05, 60.0
SHOWN_EVENTS = 8
_BAD_STATES = ("fault-stop", "estop")
_STATE_STYLE = {
    "running": "bold green",
    "ramp-in": "bold cyan",
    "ramp-out": "bold cyan",
    "hold": "bold",
    "idle": "dim",
    "fault-stop": "bold red",
    "estop": "bold white on red",
}
_LEVEL_STYLE = {"warning": "yellow", "error": "red", "fatal": "bold red", "debug": "dim"}


# --- numbers as an operator reads them -------------------------------------------------------


def _num(v: Any, scale: float = 1.0, fmt: str = ".3f", unit: str = "") -> str:
    if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
        return "-"
    return f"{v * scale:{fmt}}{unit}"


def progress_text(reply: dict[str, Any]) -> str:
    """``12.3 / 20.0 s (61.5 %)``, or ``-`` without a test."""
    t, d = reply.get("test_time"), reply.get("duration")
    if not isinstance(t, int | float) or not isinstance(d, int | float) or d <= 0:
        return "-"
    return f"{t:.1f} / {d:.1f} s ({100.0 * t / d:.1f} %)"


def tracking_text(live: dict[str, Any] | None) -> str:
    if not live:
        return "-"
    head = f"last {_num(live.get('window'), fmt='.1f')} s: "
    if live.get("tracking_rms") is None:
        track = "tracking - (no running cycle)"
    else:
        track = (
            f"tracking rms {_num(live['tracking_rms'], 1e3, unit=' mm')}, "
            f"peak {_num(live.get('tracking_peak'), 1e3, unit=' mm')}"
        )
    return f"{head}{track}; force peak {_num(live.get('force_peak'), fmt='.2f', unit=' N')}"


def lateness_text(live: dict[str, Any] | None, reply: dict[str, Any]) -> str:
    total = (reply.get("counters") or {}).get("misses")
    in_test = f"; {total} missed in the test" if total is not None else ""
    if not live:
        return f"-{in_test}"
    return (
        f"last {_num(live.get('window'), fmt='.1f')} s: "
        f"p99 {_num(live.get('lateness_p99'), 1e6, '.0f', ' us')}, "
        f"max {_num(live.get('lateness_max'), 1e6, '.0f', ' us')}, "
        f"{live.get('misses', 0)} missed{in_test}"
    )


def controller_text(live: dict[str, Any] | None) -> str:
    fields = (live or {}).get("controller") or {}
    if not fields:
        return "-" if not live else "(no declared fields)"
    return ", ".join(f"{k} {_num(v, fmt='.6g')}" for k, v in fields.items())


def rt_text(rt: Any) -> str:
    """``SCHED_FIFO 80, mlock, pinned to CPU 1`` (each privilege the loop was granted or not)."""
    if not isinstance(rt, dict):
        return "-"
    parts = [
        f"SCHED_FIFO {rt.get('priority')}" if rt.get("fifo") else "no SCHED_FIFO",
        "mlock" if rt.get("mlock") else "no mlock",
        f"pinned to CPU {rt['pinned']}" if rt.get("pinned") is not None else "not pinned",
    ]
    return ", ".join(parts)


def event_text(e: dict[str, Any]) -> str:
    t = e.get("t")
    when = time.strftime("%H:%M:%S", time.localtime(t)) if isinstance(t, int | float) else "--"
    return f"{when} {e.get('level', '?')} {e.get('name', '?')}: {e.get('text', '')}"


def status_lines(reply: dict[str, Any], events: int = 3) -> list[str]:
    """What ``rtht status`` prints (its first line is ``state    <state>``)."""
    live = reply.get("live")
    age = reply.get("heartbeat_age")
    beat = f"heartbeat {age:.3f} s ago" if age is not None else "not running"
    c = reply.get("counters", {})
    lines = [
        f"state    {reply.get('state')}",
        f"test     {reply.get('test') or '-'}",
        f"progress {progress_text(reply)}",
        f"log      {reply.get('log') or '-'}",
        f"fault    {reply.get('fault') or '-'}",
        f"live     {tracking_text(live)}",
        f"lateness {lateness_text(live, reply)}",
        f"control  {controller_text(live)}",
        f"rt       {rt_text(reply.get('rt'))}",
        f"loop     pid {reply.get('loop_pid') or '-'}, {beat}",
        "counters " + ", ".join(f"{k} {v}" for k, v in c.items()),
    ]
    recent = (reply.get("events") or [])[-events:] if events else []
    lines += [f"event    {event_text(e)}" for e in recent]
    return lines


# --- the dashboard ---------------------------------------------------------------------------


def render(reply: dict[str, Any] | None, socket: str, error: str | None = None):
    """One frame of the dashboard (a rich renderable) for a status reply; ``error`` says why
    the last request got no reply (the previous reply, if any, is shown below it)."""
    from rich.console import Group
    from rich.panel import Panel
    from rich.progress_bar import ProgressBar
    from rich.table import Table
    from rich.text import Text

    reply = reply or {}
    state = str(reply.get("state") or "unknown")
    head = Text.assemble(
        ("state ", "dim"), (state, _STATE_STYLE.get(state, "bold")),
        ("   test ", "dim"), (str(reply.get("test") or "-"), "bold"),
    )  # fmt: skip
    parts: list[Any] = [head]
    if error:
        parts.append(Text(f"daemon not answering: {error}", style="bold red"))
    t, d = reply.get("test_time"), reply.get("duration")
    bar = Table.grid(padding=(0, 1))
    bar.add_column(width=9)
    bar.add_column(ratio=1)
    bar.add_column(no_wrap=True)
    timed = isinstance(t, int | float) and isinstance(d, int | float) and d > 0
    bar.add_row(
        Text("progress", style="dim"),
        ProgressBar(total=d if timed else 1.0, completed=min(t, d) if timed else 0.0),
        Text(progress_text(reply)),
    )
    parts.append(bar)
    live = reply.get("live")
    grid = Table.grid(padding=(0, 1))
    grid.add_column(width=9, style="dim")
    grid.add_column()
    fault = reply.get("fault")
    grid.add_row("fault", Text(str(fault or "-"), style="bold red" if fault else ""))
    grid.add_row("live", tracking_text(live))
    grid.add_row("lateness", lateness_text(live, reply))
    grid.add_row("control", controller_text(live))
    grid.add_row("rt", rt_text(reply.get("rt")))
    age = reply.get("heartbeat_age")
    beat = f"heartbeat {age:.3f} s ago" if isinstance(age, int | float) else "not running"
    grid.add_row("loop", f"pid {reply.get('loop_pid') or '-'}, {beat}")
    grid.add_row("log", str(reply.get("log") or "-"))
    parts.append(grid)
    events = Table(box=None, show_header=True, header_style="dim", pad_edge=False, expand=True)
    events.add_column("time", no_wrap=True)
    events.add_column("level", no_wrap=True)
    events.add_column("event", no_wrap=True)
    events.add_column("text", ratio=1, overflow="ellipsis", no_wrap=True)
    recent = (reply.get("events") or [])[-SHOWN_EVENTS:]
    for e in recent:
        ts = e.get("t")
        when = time.strftime("%H:%M:%S", time.localtime(ts)) if isinstance(ts, int | float) else ""
        level = str(e.get("level", ""))
        events.add_row(
            when, Text(level, style=_LEVEL_STYLE.get(level, "")), str(e.get("name", "")),
            str(e.get("text", "")),
        )  # fmt: skip
    if not recent:
        events.add_row("", "", "", Text("no events yet", style="dim"))
    parts += [Text("recent events", style="dim"), events]
    title = f"rtht watch  {socket}"
    subtitle = "Ctrl-C exits (the test is not affected)"
    style = "red" if state in _BAD_STATES or error else "blue"
    return Panel(Group(*parts), title=title, subtitle=subtitle, border_style=style)


def watch(
    socket: str,
    interval: float = DEFAULT_INTERVAL,
    *,
    ask: Callable[[], dict[str, Any]] | None = None,
    console=None,
    frames: int | None = None,
) -> int:
    """Refresh the dashboard until Ctrl-C (exit code 0; ``frames``: stop after that many, for
    tests). The first status request raises the client's error if no daemon answers."""
    from rich.live import Live

    from rtht.daemon.client import ClientError, request

    if not (math.isfinite(interval) and MIN_INTERVAL <= interval <= MAX_INTERVAL):
        raise ValueError(f"--interval {interval:g}: must be in [{MIN_INTERVAL}, {MAX_INTERVAL}] s")
    timeout = max(2.0, 4 * interval)
    ask = ask or (lambda: request(socket, {"cmd": "status"}, timeout=timeout))
    try:
        reply = ask()  # ClientError: no daemon (the caller's one-line error, exit 2)
        if not reply.get("ok"):  # refused (permission denied, say): as rtht status, exit 1
            print(f"rtht watch: refused: {reply.get('error')}", file=sys.stderr)
            return 1
        error = None
        with Live(
            render(reply, socket, error), console=console, auto_refresh=False,
            redirect_stdout=False, redirect_stderr=False,
        ) as live:  # fmt: skip
            live.refresh()
            shown = 1
            while frames is None or shown < frames:
                time.sleep(interval)
                try:
                    new = ask()
                    if new.get("ok"):
                        reply, error = new, None
                    else:
                        error = str(new.get("error"))
                except ClientError as exc:
                    error = str(exc)
                try:
                    screen = render(reply, socket, error)
                except (TypeError, ValueError, AttributeError, KeyError, OverflowError) as exc:
                    # a reply this watch cannot draw (another daemon version): say so, go on
                    reply, error = {}, f"cannot show the daemon's reply: {type(exc).__name__}"
                    screen = render(reply, socket, error)
                live.update(screen, refresh=True)
                shown += 1
    except KeyboardInterrupt:
        pass  # Ctrl-C: the dashboard ends, the test goes on
    return 0
