"""The phase profiler behind bench/loop_profile.py: it times what it says it times."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import hal
from rtht.config import backend_settings, load_scenario
from rtht.cycle import Cycle, rig_layout
from rtht.log.reader import open_log
from rtht.log.writer import LogWriter
from rtht.rt.profile import PHASES, STEP_PHASES, PhaseProfiler
from rtht.runner import LogRecorder

FIG11 = Path(__file__).resolve().parents[1] / "sims/scenarios/fig11-mcsmd-case1-zero-gains.yaml"


def test_every_phase_is_timed_inside_its_step_and_the_run_is_unchanged(tmp_path):
    """Profiled, the cycle logs exactly what it logs unprofiled, and each cycle's phases are
    positive and add up to no more than its whole step."""
    sc = load_scenario(FIG11)
    rig, test = sc.rig, sc.test
    logs = {}
    for name in ("plain", "profiled"):
        backend = hal.create(rig.backend, backend_settings(rig), 1e-3)
        backend.configure()
        out = tmp_path / f"{name}.mcap"
        writer = LogWriter(out, {}, rig_layout(test, rig))
        cycle = Cycle(test, rig, backend, LogRecorder(writer, 0, 1e-3), duration=0.5)
        prof = PhaseProfiler(cycle, cycle.n_cycles) if name == "profiled" else None
        backend.activate()
        for k in range(cycle.n_cycles):
            cycle.step(k, 0.0, time.perf_counter_ns())
        backend.close()
        writer.close()
        logs[name] = open_log(out).cycles
    a, b = logs["plain"], logs["profiled"]
    for f in a.dtype.names:
        if f not in ("_cdr", "compute"):
            assert np.array_equal(a[f], b[f], equal_nan=True), f
    prof.dump(tmp_path / "p.npz")
    t = np.load(tmp_path / "p.npz")
    assert set(t.files) == set(PHASES) and len(t["step"]) == 500
    inner = sum(t[p] for p in STEP_PHASES)
    assert all((t[p] > 0).all() for p in STEP_PHASES)
    assert (inner <= t["step"]).all()
