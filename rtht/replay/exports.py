"""The replay's channels written out: CSV or NPZ."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rtht.replay.loader import CHANNELS, Replay, ReplayError

DEFAULT_EXPORT = ("t", "r1", "r2", "x_num", "x_meas", "f_meas", "u", "u_r2", "k", "kr")


def parse_channels(text: str | None) -> tuple[str, ...]:
    if not text:
        return DEFAULT_EXPORT
    names = tuple(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))
    bad = [n for n in names if n not in CHANNELS]
    if bad or not names:
        raise ReplayError(f"unknown channels {bad}; known: {', '.join(CHANNELS)}")
    return names


def export(rp: Replay, out: str | Path, names: tuple[str, ...]) -> None:
    """Write the chosen channels over the window: ``.csv`` (header row) or ``.npz``."""
    missing = [n for n in names if n not in rp.channels]
    if missing:
        raise ReplayError(f"channels {missing} are not in this log (and cannot be recomputed)")
    out = Path(out)
    cols = {n: rp.window(n) for n in names}
    if out.suffix == ".npz":
        np.savez(out, **cols)
        return
    ints = {"seq", "state", "flags"}
    table = np.column_stack([cols[n].astype(float) for n in names])  # exact below 2**53
    fmt = ["%d" if n in ints else "%.17g" for n in names]
    np.savetxt(out, table, fmt=fmt, delimiter=",", header=",".join(names), comments="")
