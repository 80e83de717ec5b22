"""One validation path (issue 21): ``rtht check`` refuses what ``rtht sim`` and a daemon START
refuse, with the same one line, because all three call rtht.config.check_run. Non-finite
derived parameters are refused there (generated code never sees ``inf``), the loop rate has
bounds, and numpy's RuntimeWarnings never precede the line. Run through the real CLI,
in-process (``rtht_main``: what it prints and returns, warnings included, is the process's)."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from rtht.config import ConfigError, load_scenario, load_test

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "sims" / "scenarios"
MOTION = REPO / "sims" / "motions" / "elcentro_ns_chopra.csv"


def boucwen() -> dict:
    """The shipped Bouc-Wen scenario, its record path made absolute."""
    data = yaml.safe_load((SCENARIOS / "sdof-boucwen-elcentro.yaml").read_text())
    data["test"]["excitation"]["ground_acceleration"]["path"] = str(MOTION)
    return data


def paper() -> dict:
    return yaml.safe_load((SCENARIOS / "fig13-mcs-case2.yaml").read_text())


def edited(data: dict, path: str, value) -> dict:
    """``data`` with the dotted ``path`` set to ``value``."""
    data = copy.deepcopy(data)
    *parents, last = path.split(".")
    node = data
    for p in parents:
        node = node.setdefault(p, {})
    node[last] = value
    return data


def write(tmp_path: Path, name: str, data: dict) -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def one_line_error(proc, path: Path, field: str) -> str:
    """The single stderr line of a refusal (exit 2) that names the file and the field, with
    no traceback and no numpy warning before it."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr and "Warning" not in proc.stderr, proc.stderr
    assert lines[0].startswith(f"rtht: error: {path}: {field}"), lines[0]
    return lines[0]


# (name, scenario, field path named in the error, a word of the cause)
NON_FINITE = [
    # the issue's two: a NameError on 'inf' at the first cycle of the generated step code
    ("bouc_wen_c", edited(boucwen(), "rig.sim.specimen.c", 1.0e308), "rig.sim", "not finite"),
    (
        "tf_actuator",
        edited(
            boucwen(),
            "rig.sim.interface_actuator",
            {"kind": "transfer_function", "num": [1.0e308], "den": [1.0, 1.0e-308]},
        ),
        "rig.sim",
        "not finite",
    ),
    # the paper rig's unrolled update: 'nan' folded in
    ("paper_k_c", edited(paper(), "rig.sim.specimen.k_c", 1.0e308), "rig.sim", "not finite"),
    # a reference assembled from a 1e-308 kg numerical mass
    ("tiny_mass", edited(boucwen(), "test.substructure.m", [[1.0e-308]]), "rig.sim", "finite"),
    # an actuator too fast for the rig's RK4 step (its state overflowed within cycles)
    (
        "stiff_actuator",
        edited(boucwen(), "rig.sim.interface_actuator.bandwidth", 1.0e5),
        "rig.sim",
        "too stiff",
    ),
    # the controller's stages: two gains whose product overflows, a z-domain tf over 1e-308
    (
        "gain_stages",
        edited(
            boucwen(),
            "test.controller.stages",
            [{"kind": "gain", "gain": 1.0e308}, {"kind": "gain", "gain": 1.0e308}],
        ),
        "test.controller.stages",
        "not finite",
    ),
    (
        "tf_stage_z",
        edited(
            boucwen(),
            "test.controller.stages",
            [{"kind": "tf", "domain": "z", "num": [1.0e308], "den": [1.0e-308, 1.0]}],
        ),
        "test.controller.stages",
        "not finite",
    ),
    # laws' derived parameters: 1 / b_m, c2 / b0
    ("mcsmd_b_m", edited(boucwen(), "test.controller.b_m", 1.0e-320), "test.controller", "b_m"),
    (
        "feedforward",
        edited(
            boucwen(),
            "test.controller",
            {"kind": "feedforward", "plant": {"num": [1.0e-308], "den": [1.0e308, 1.0, 1.0]}},
        ),
        "test.controller",
        "not finite",
    ),
    # a sensor's noise span (2 peak) overflows: every reading would be inf
    (
        "sensor_peak",
        edited(boucwen(), "rig.sim.sensors.f", {"noise": "uniform", "peak": 1.0e308}),
        "rig.sim.sensors.f",
        "overflows",
    ),
    # an excitation whose derivative (r1', the model's input) overflows
    (
        "sine_rate",
        edited(
            boucwen(),
            "test.excitation.ground_acceleration",
            {"kind": "sine", "amplitude": 1.0e308, "frequency_hz": 1.0e3},
        ),
        "test.excitation.ground_acceleration",
        "overflows",
    ),
]


@pytest.mark.parametrize(
    ("name", "data", "field", "cause"), NON_FINITE, ids=[c[0] for c in NON_FINITE]
)
def test_non_finite_derived_parameters_are_refused_by_check_and_sim_alike(
    rtht_main, tmp_path, name, data, field, cause
):
    path = write(tmp_path, name, data)
    check = one_line_error(rtht_main("check", path), path, field)
    assert cause in check
    out = tmp_path / "run.mcap"
    sim = rtht_main("sim", path, "--out", out, "--duration", "0.05")
    assert one_line_error(sim, path, field) == check  # the one validation path
    assert not out.exists()  # refused before anything ran or was written


@pytest.mark.parametrize("rate", [1e-300, 0.001, 0.05, 9.99, 20_001.0])
def test_a_loop_rate_out_of_bounds_is_one_line(rtht_main, tmp_path, rate):
    path = write(tmp_path, "rate", edited(boucwen(), "rig.loop", {"rate_hz": rate}))
    line = one_line_error(rtht_main("check", path), path, "rig.loop.rate_hz")
    assert str(rate) in line or f"{rate:g}" in line


@pytest.mark.parametrize("rate", [10.0, 4096.0, 20_000.0])  # docs/user-guide.md
def test_the_loop_rate_bounds_are_inclusive_and_take_the_benchmark(rtht_main, tmp_path, rate):
    path = write(tmp_path, "rate", edited(boucwen(), "rig.loop", {"rate_hz": rate}))
    proc = rtht_main("check", path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"{path}: ok (scenario)")


def test_a_period_the_heartbeat_timeout_cannot_cover_is_refused(rtht_main, tmp_path):
    """The loop beats its heartbeat once a cycle: a period longer than half the daemon's
    heartbeat_timeout would make every late cycle look like a hung loop."""
    data = edited(boucwen(), "rig.loop", {"rate_hz": 100.0})
    path = write(tmp_path, "beat", edited(data, "rig.daemon", {"heartbeat_timeout": 0.01}))
    line = one_line_error(rtht_main("check", path), path, "rig.loop.rate_hz")
    assert "heartbeat_timeout" in line


def test_check_of_a_rig_file_builds_its_backend_as_serve_would(rtht_main, tmp_path):
    """A rig file alone: its sim model is built at the loop rate (``rtht serve`` configures
    it at start and would refuse it), so check refuses it too."""
    rig = boucwen()["rig"]
    rig["sim"]["specimen"]["c"] = 1.0e308
    path = write(tmp_path, "rig", rig)
    line = one_line_error(rtht_main("check", path), path, "sim")
    assert "output 'f'" in line


WARNED = [  # at af4ecec, `rtht sim` printed numpy RuntimeWarnings before its one line
    (
        "pi_lead",
        edited(
            boucwen(),
            "test.controller",
            {"kind": "pi_lead", "lead": {"num": [1.0e308, 1.0], "den": [1.0e-308, 1.0]}},
        ),
        "test.controller (pi_lead)",
    ),
    ("tiny_mass", edited(boucwen(), "test.substructure.m", [[1.0e-308]]), "rig.sim"),
    (
        "record_scale",
        edited(boucwen(), "test.excitation.ground_acceleration.scale", 1.0e308),
        "test.excitation.ground_acceleration",
    ),
]


@pytest.mark.parametrize(("name", "data", "field"), WARNED, ids=[c[0] for c in WARNED])
def test_a_numpy_overflow_on_an_error_path_prints_no_warning(
    rtht_main, tmp_path, name, data, field
):
    """An overflow while the test is built: the one line, no RuntimeWarning before it."""
    path = write(tmp_path, name, data)
    out = tmp_path / "run.mcap"
    one_line_error(rtht_main("sim", path, "--out", out, "--duration", "0.05"), path, field)
    one_line_error(rtht_main("check", path), path, field)


def test_start_refuses_what_check_refuses(tmp_path):
    """The daemon's START loads a test file and lays it out on the daemon's rig: check_run is
    the call that does all of it, and it refuses the bare test file that names a law whose
    derived parameter overflows on the daemon's rig."""
    from rtht.config import check_run

    data = edited(boucwen(), "test.controller.b_m", 1.0e-320)
    test_path = write(tmp_path, "test", data["test"])
    rig = load_scenario(write(tmp_path, "ok", boucwen())).rig
    with pytest.raises(ConfigError, match=rf"^{test_path}: test\.controller \(mcsmd\)"):
        check_run(load_test(test_path), rig, test_path)


@pytest.mark.slow
def test_every_shipped_scenario_passes_the_one_path():
    """No shipped scenario is refused by the stricter path."""
    from rtht.config import check_run

    for path in sorted(SCENARIOS.rglob("*.yaml")):
        sc = load_scenario(path)
        check_run(sc.test, sc.rig, path)


@pytest.mark.slow
def test_a_daemon_start_refuses_a_non_finite_law_and_runs_nothing(tmp_path):
    """A real daemon (rtht serve, its loop and logger, a real socket): START of a test whose
    law's derived parameter overflows (1 / b_m) is refused with the one line, and nothing is
    commanded (at af4ecec it ran, commanding inf, until the non-finite interlock)."""
    from daemon_util import SINE_TEST, Served

    bad = {**SINE_TEST, "name": "bad-b-m", "controller": {"kind": "mcsmd", "b_m": 1.0e-320}}
    d = Served(tmp_path)
    try:
        reply = d.req({"cmd": "start", "test": bad})
        assert not reply["ok"], reply
        assert "test.controller (mcsmd): a derived parameter is not finite" in reply["error"]
        st = d.status()
        assert st["state"] == "hold" and st["counters"]["tests"] == 0, st
        # refused by the daemon's own check (check_run), before a logger opened a log for it
        assert not list((tmp_path / "logs").glob("*.mcap"))
    finally:
        assert d.close() == 0, d.stderr()
