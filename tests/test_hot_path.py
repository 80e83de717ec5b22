"""The hot path works on Python floats: a numpy scalar that leaks into it (one matrix entry
kept as ``np.float64``) makes every value downstream a numpy scalar, each operation several
times slower. It happened once (the paper rig's rod velocity: the cycle cost 30 % more, ATS
twice its own cost); this keeps it from coming back, on every rig family."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

import hal
from rtht.config import backend_settings, load_scenario
from rtht.cycle import Cycle, rig_layout
from rtht.log.writer import LogWriter
from rtht.runner import LogRecorder

SCENARIOS = Path(__file__).resolve().parents[1] / "sims" / "scenarios"


@pytest.mark.slow
@pytest.mark.parametrize(
    "name",
    [
        "fig12-mcsmd-case1-initial-gains-noise",
        "fig03-ideal-transfer-sweep",
        "rths-benchmark-case1",
        "sdof-boucwen-elcentro",
        "frame3-mrdamper-elcentro",
    ],
)
def test_every_value_the_cycle_carries_is_a_python_float(tmp_path, name):
    sc = load_scenario(SCENARIOS / f"{name}.yaml")
    rig, test = sc.rig, sc.test
    dt = 1.0 / rig.loop.rate_hz
    be = hal.create(rig.backend, backend_settings(rig), dt)
    be.configure()
    writer = LogWriter(tmp_path / "x.mcap", {}, rig_layout(test, rig))
    try:
        cycle = Cycle(test, rig, be, LogRecorder(writer, 0, dt))
        be.activate()
        for k in range(int(6.0 / dt)):  # into the record's motion (the benchmark's 5 s pad)
            cycle.step(k, 0.0, time.perf_counter_ns())
        m, ctrl = cycle.model, cycle.controller
        values = {"model.x": m.x, "model.v": m.v, "model.a": m.a}
        values.update(
            {f"sensor {n}": v for n, v in zip(be.sensors.names, be.sensors.values, strict=True)}
        )
        values.update(
            {
                f"command {n}": v
                for n, v in zip(cycle.commands.names, cycle.commands.values, strict=True)
            }
        )
        values.update({f"truth {i}": v for i, v in enumerate(be.truth())})
        values.update({f"controller {f}": getattr(ctrl, f) for f in type(ctrl).fields})
        assert abs(values["model.x"]) > 0.0  # the test is moving
        leaked = {k: type(v).__name__ for k, v in values.items() if type(v) is not float}
        assert not leaked
    finally:
        be.close()
        writer.close()
