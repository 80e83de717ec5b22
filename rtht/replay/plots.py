"""The paper-style figure. matplotlib is imported here only, and only when a figure is drawn,
so that reading and analysing a log never pays for it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rtht.log.reader import LogData
from rtht.replay.loader import MODEL_PREFIX, Replay

_MAX_POINTS = 20_000  # per line: a denser line draws the same pixels, only slower
_MAX_DOF_LINES = 10  # model DOFs drawn in the gains' place (a legend of more is unreadable)


def _thin(n: int) -> slice:
    return slice(None, None, max(1, n // _MAX_POINTS))


def _plot_state(log: LogData) -> str:
    return "" if log.complete else ", DAMAGED" if log.damaged else ", TRUNCATED"


def plot(rp: Replay, out: str | Path) -> None:
    """Paper-style figure: interface displacement (numerical, emulated, measured) and their
    differences, interface force, the gains K and K_r (for a controller without gains: the
    model's DOF displacements), the synchronization subspace plot and the lateness histogram.
    Six panels, large fonts, SI units scaled to mm and ms."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = rp.window
    t = w("t")
    sl = _thin(t.size)
    ts = t[sl]
    has_emu = rp.emulated_source is not None
    title = rp.test.name if rp.test else rp.path.name
    with plt.rc_context({"font.size": 13, "axes.grid": True, "lines.linewidth": 1.4}):
        fig, ax = plt.subplots(3, 2, figsize=(16, 13), layout="constrained")
        fig.suptitle(f"{title}  ({rp.path.name}{_plot_state(rp.log)})", fontsize=15)
        a = ax[0, 0]
        a.plot(ts, 1e3 * w("x_num")[sl], label="numerical $x_{num}$")
        if has_emu:
            a.plot(ts, 1e3 * w("emu_x1")[sl], "--", label=f"emulated $x_1$ ({rp.emulated_source})")
        a.plot(ts, 1e3 * w("x_meas")[sl], ":", label="measured $x_{meas}$")
        a.set(title="Interface displacement", xlabel="time (s)", ylabel="displacement (mm)")
        a.legend(loc="upper right")
        a = ax[0, 1]
        a.plot(ts, 1e3 * (w("x_num") - w("x_meas"))[sl], label="$x_{num} - x_{meas}$ (tracking)")
        if has_emu:
            a.plot(
                ts, 1e3 * (w("x_num") - w("emu_x1"))[sl], label="$x_{num} - x_1^{emu}$ (fidelity)"
            )
        a.set(title="Differences", xlabel="time (s)", ylabel="error (mm)")
        a.legend(loc="upper right")
        a = ax[1, 0]
        a.plot(ts, w("f_meas")[sl], label="measured $F$")
        if has_emu:
            a.plot(ts, w("emu_f")[sl], "--", label="emulated $F$")
        a.set(title="Interface force", xlabel="time (s)", ylabel="force (N)")
        a.legend(loc="upper right")
        a = ax[1, 1]
        gains = [(n, lab) for n, lab in (("k", "$K$"), ("kr", "$K_r$")) if rp.has(n)]
        if gains or not rp.dofs:
            for name, label in gains:
                a.plot(ts, w(name)[sl], label=label)
            a.set(title="Adaptive gains", xlabel="time (s)", ylabel="gain (-)")
            if gains:
                a.legend(loc="upper right")
            else:
                a.text(
                    0.5, 0.5, "no adaptive gains in this log", transform=a.transAxes, ha="center"
                )
        else:  # a controller without gains: the model's response in their place
            for dof in rp.dofs[:_MAX_DOF_LINES]:
                a.plot(ts, 1e3 * w(MODEL_PREFIX + dof)[sl], label=dof)
            more = len(rp.dofs) - _MAX_DOF_LINES
            a.set(
                title="Model DOF displacements"
                + (f" (first {_MAX_DOF_LINES})" if more > 0 else ""),
                xlabel="time (s)",
                ylabel="displacement (mm)",
            )
            a.legend(loc="upper right")
        a = ax[2, 0]
        a.plot(1e3 * w("x_num")[sl], 1e3 * w("x_meas")[sl], lw=0.8)
        a.set(
            title="Synchronization subspace",
            xlabel="numerical $x_{num}$ (mm)",
            ylabel="measured $x_{meas}$ (mm)",
        )
        a.set_aspect("equal", adjustable="datalim")
        a = ax[2, 1]
        late = 1e3 * w("lateness")
        late = late[np.isfinite(late)]
        if late.size and np.ptp(late) > 0:
            a.hist(late, bins=100, color="tab:purple", log=True)
        else:
            a.hist(late, bins=10, color="tab:purple")
            a.text(
                0.5,
                0.9,
                "no lateness recorded (as-fast-as-possible run?)",
                transform=a.transAxes,
                ha="center",
            )
        a.axvline(
            1e3 * rp.dt, color="tab:red", ls="--", label=f"deadline miss ({rp.dt * 1e3:g} ms)"
        )
        a.set(title="Lateness", xlabel="wake-up lateness (ms)", ylabel="cycles")
        a.legend(loc="center right")
        fig.savefig(out, dpi=100)
        plt.close(fig)
