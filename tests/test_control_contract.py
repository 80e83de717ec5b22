"""The control-law contract, run over every registered law (tests/test_hal_contract.py is the
model): the built-ins of ``rtht.control.LAWS``, any law another installed distribution
registers in the entry-point group ``rtht.controllers``, and ``toy``, an out-of-tree law
(tests/fixtures/toy_law: one module, its settings model beside its class) installed into a
temporary site with a real .dist-info whose entry_points.txt is its one registry line.

Each law: declares what the rest of rtht works from (settings model, fields, adaptive
parameters); is configured from its settings through the config as a test file gives them, and
dumps to settings that validate back (a log's config replays); steps on Python floats without
retaining memory; returns to its initial state on ``reset``; has its adaptive parameters bound
by the interlocks by its declaration; refuses bad settings in one line; runs a test whose log
carries the fields it declares.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tracemalloc
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest

import rtht.control as control
from rtht import config
from rtht.config import ConfigError, LimitsConfig, Scenario, validate
from rtht.control.base import Controller, LawSettings
from rtht.log.reader import open_log
from rtht.log.schema import CYCLE_CORE_FIELDS, FIELD_NAME
from rtht.runner import run_fast
from rtht.safety import Flag, Interlocks

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "toy_law" / "rtht_toy_law.py"
DT = 1e-3
TEST = {
    "name": "contract",
    "duration": 0.5,
    "substructure": {"kind": "chain", "masses": [1.0], "springs": [400.0], "dampers": [2.0]},
    "excitation": {"r1": {"kind": "sine", "amplitude": 0.002, "frequency_hz": 2.0}},
}


def install_law(site: Path, entry_points: str) -> Path:
    """The toy law's module and its distribution's metadata in ``site``, as pip installs one
    (``entry_points``: the entry_points.txt, the law's registry line)."""
    site.mkdir(parents=True, exist_ok=True)
    (site / FIXTURE.name).write_text(FIXTURE.read_text())
    info = site / "rtht_toy_law-0.1.0.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: rtht-toy-law\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text(entry_points)
    return site


def _registry_cleared() -> None:
    control._plugins.cache_clear()
    control.law_class.cache_clear()


@pytest.fixture(scope="module")
def toy_site(tmp_path_factory) -> Path:
    """The toy law installed into a temporary site, on this process's path too."""
    site = install_law(
        tmp_path_factory.mktemp("toy-law-site"), "[rtht.controllers]\ntoy = rtht_toy_law:ToyLaw\n"
    )
    sys.path.insert(0, str(site))
    _registry_cleared()
    yield site
    sys.path.remove(str(site))
    sys.modules.pop("rtht_toy_law", None)
    _registry_cleared()


@pytest.fixture(params=[*control.names(), "toy"])
def name(request) -> str:
    if request.param == "toy":
        request.getfixturevalue("toy_site")
    return request.param


def settings(name: str, **changes) -> dict:
    return {"kind": name, **control.law_class(name).example, **changes}


def configured(name: str, **changes) -> LawSettings:
    """The law's settings as the config validates them from a test file."""
    data = {**TEST, "controller": settings(name, **changes)}
    return validate(config.TestConfig, data, "t.yaml").controller


def trajectory(n: int) -> list[tuple[float, ...]]:
    """Inputs a law meets in a test: a 2 Hz target, measured 10 ms late and 2 % short, the
    base motion, and the target's derivatives (precomputed: the run itself allocates none)."""
    w, out = 2.0 * math.pi * 2.0, []
    for k in range(n):
        t = k * DT
        x, x_next = 0.01 * math.sin(w * t), 0.01 * math.sin(w * (t + DT))
        x_meas = 0.0098 * math.sin(w * (t - 0.01))
        r1, r1_next = 0.002 * math.sin(w * t), 0.002 * math.sin(w * (t + DT))
        v, a = 0.01 * w * math.cos(w * (t + DT)), -0.01 * w * w * math.sin(w * (t + DT))
        out.append((x, x_meas, r1, r1_next, x_next, v, a))
    return out


def drive(command, inputs) -> tuple[int, float]:
    """Step the law over the inputs: how many commands were not Python floats, the last one."""
    nonfloat, u = 0, 0.0
    for x_num, x_meas, r1, r1_next, x_next, v_next, a_next in inputs:
        u = command(x_num, x_meas, r1, r1_next, x_next, v_next, a_next)
        if type(u) is not float:
            nonfloat += 1
    return nonfloat, u


def state(law: Controller) -> list[str]:
    """What a law's state is, for equality with NaN and -0.0 told apart: its logged fields and
    every float it keeps."""
    return [repr(getattr(law, f)) for f in type(law).fields] + [
        f"{k}={v!r}" for k, v in sorted(vars(law).items()) if isinstance(v, float)
    ]


# --- declarations -----------------------------------------------------------------------------


def test_the_toy_law_is_registered_through_the_entry_point_group(toy_site):
    assert "toy" in control.names() and "toy" not in control.LAWS
    assert control.law_class("toy").__module__ == "rtht_toy_law"


def test_declarations(name):
    cls = control.law_class(name)
    assert issubclass(cls, Controller) and issubclass(cls.settings_model, LawSettings)
    fields = cls.settings_model.model_fields
    assert list(fields)[0] == "kind" and fields["stages"].default == []
    assert set(cls.fields) <= set(cls.field_docs), "every logged field documented"
    assert set(cls.adaptive) <= set(cls.fields), "every adaptive parameter is logged"
    for f in cls.fields:  # a field of the log's /rtht/cycle, beside the core ones
        assert FIELD_NAME.match(f) and f not in CYCLE_CORE_FIELDS, f


# --- configure, step, reset -------------------------------------------------------------------


def test_it_configures_from_its_settings_and_they_replay(name):
    cfg = configured(name)
    assert isinstance(cfg, control.law_class(name).settings_model)
    again = validate(config.TestConfig, {**TEST, "controller": cfg.model_dump(mode="json")}, "log")
    assert again.controller == cfg  # a log's config record validates back to the same law
    law = control.make_compensator(cfg, DT).law
    assert type(law) is control.law_class(name)
    for f in law.adaptive:
        assert type(getattr(law, f)) is float and math.isfinite(getattr(law, f)), f


def test_the_step_is_plain_python_and_retains_nothing(name):
    """Every command a Python float, every logged field too, and 5000 cycles after a warm-up
    (3 s: past ATS's 1 s window, whose slots fill with new floats once) leave the traced
    memory where it was: a list grown or an object kept per cycle shows at once (5000 of
    anything is kilobytes). A temporary freed within the cycle is not seen by this (nor by a
    peak, which tracemalloc's first traced frame dominates); the laws' code is reviewed for
    those, and a numpy scalar would fail the float checks."""
    law = control.make_controller(configured(name), DT)
    inputs = trajectory(8000)
    warm, run = inputs[:3000], inputs[3000:]
    drive(law.command, warm)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        nonfloat, u = drive(law.command, run)
        after = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    assert nonfloat == 0 and math.isfinite(u)
    assert [f for f in law.fields if type(getattr(law, f)) is not float] == []
    assert after - before < 1024, after - before


def test_reset_returns_to_the_initial_state(name):
    cfg = configured(name)
    fresh, used = control.make_controller(cfg, DT), control.make_controller(cfg, DT)
    initial = state(fresh)
    drive(used.command, trajectory(800))
    used.reset()
    assert state(used) == initial
    for step in trajectory(800):  # and from there it does what a new one does, bit for bit
        assert repr(used.command(*step)) == repr(fresh.command(*step))
        assert state(used) == state(fresh)


# --- interlocks, errors -----------------------------------------------------------------------


def test_the_interlocks_bound_exactly_what_the_law_declares_adaptive(name):
    """A gain trips because the law declares it adaptive, never by its name: every declared
    parameter past the bound trips (and is named in the event), NaN is non-finite, and a law
    that declares none never trips on a gain whatever attributes it has."""
    law = control.make_controller(configured(name), DT)
    locks = Interlocks(LimitsConfig(gain_bound=2.0), DT, law)
    assert locks.check(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0) == 0
    for attr in ("k", "kr", "g", "a0"):  # names some law uses: undeclared, never read
        if attr not in law.adaptive:
            setattr(law, attr, 1e3)
    assert not locks.check(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0) & Flag.GAIN
    for p in law.adaptive:
        setattr(law, p, 3.0)
        assert locks.check(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0) & Flag.GAIN, p
        values = {"u": 0.0, "u_r2": 0.0, "x_meas": 0.0, "f_meas": 0.0, "x_num": 0.0,
                  **locks.trip_values(law)}  # fmt: skip
        code, text, details = locks.describe(Flag.GAIN, values)
        assert code == "fault.gain" and f"{p}=3" in text and details[p] == 3.0
        setattr(law, p, float("nan"))
        assert locks.check(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0) & Flag.NONFINITE, p
        setattr(law, p, 0.0)


@pytest.mark.parametrize(
    "change, where",
    [
        ({"no_such_key": 1.0}, "controller.no_such_key: Extra inputs are not permitted"),
        ({"stages": 5}, "controller.stages: Input should be a valid list"),
        ({"stages": [{"kind": "gainx"}]}, "controller.stages.0.kind: Input tag 'gainx'"),
    ],
)
def test_bad_settings_are_one_line_naming_the_field(name, change, where):
    with pytest.raises(ConfigError) as err:
        configured(name, **change)
    line = str(err.value)
    assert "\n" not in line and line.startswith(f"t.yaml: {where}"), line


def test_an_unknown_law_is_one_line_listing_every_registered_one(toy_site):
    with pytest.raises(ConfigError) as err:
        validate(config.TestConfig, {**TEST, "controller": {"kind": "pid"}}, "t.yaml")
    line = str(err.value)
    assert line.startswith("t.yaml: controller.kind: Input tag 'pid' found using 'kind'")
    assert line.endswith(", ".join(repr(n) for n in control.names())) and "'toy'" in line


@pytest.mark.parametrize(
    "target, message",
    [
        ("no_such_module_xyz:Law", "controller 'broken' is not available: No module named"),
        ("rtht.control.base:LawSettings", "controller 'broken' is not an rtht.control.base"),
        ("rtht.control.mcs:MCSController", "controller 'broken': its settings' kind is not"),
    ],
)
def test_a_broken_plug_in_is_one_line(monkeypatch, target, message):
    plugins = {"broken": EntryPoint("broken", target, control.ENTRY_POINT_GROUP)}
    monkeypatch.setattr(control, "_plugins", lambda: plugins)
    control.law_class.cache_clear()
    try:
        with pytest.raises(ConfigError) as err:
            validate(config.TestConfig, {**TEST, "controller": {"kind": "broken"}}, "t.yaml")
    finally:
        control.law_class.cache_clear()
    line = str(err.value)
    assert "\n" not in line and line.startswith(f"t.yaml: controller: {message}"), line


def test_an_entry_point_cannot_replace_a_built_in_law(tmp_path):
    site = install_law(tmp_path / "site", "[rtht.controllers]\nmcs = rtht_toy_law:ToyLaw\n")
    sys.path.insert(0, str(site))
    _registry_cleared()
    try:
        assert "mcs" not in control._plugins()
        assert control.law_class("mcs").__module__ == "rtht.control.mcs"
    finally:
        sys.path.remove(str(site))
        _registry_cleared()


# --- a whole test -----------------------------------------------------------------------------


def test_it_runs_a_test_and_logs_what_it_declares(name, tmp_path):
    scenario = validate(Scenario, {"test": {**TEST, "controller": settings(name)}}, "s.yaml")
    res = run_fast(scenario, tmp_path / "run.mcap")
    assert res.completed and res.fault is None, res.fault_text
    cycles = open_log(tmp_path / "run.mcap").cycles
    cls = control.law_class(name)
    assert cycles.size == 500
    for f in cls.fields:
        assert math.isfinite(float(cycles[f][-1])), f
    assert float(abs(cycles["u"]).max()) > 0.0


@pytest.mark.slow
def test_the_toy_law_runs_in_rtht_sim_and_trips_on_its_declared_gain(toy_site, tmp_path):
    """The real console script, the law found through the entry point (PYTHONPATH: the site):
    a run logs its gain g; a tight gain bound trips fault.gain naming g; a bad setting is one
    line naming it; without the plug-in the log still replays. Nothing in rtht names the
    law."""
    import yaml

    exe = Path(sys.executable).with_name("rtht")
    env = {**os.environ, "PYTHONPATH": str(toy_site)}

    def rtht(*args) -> subprocess.CompletedProcess:
        return subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True,
                              env=env, timeout=600)  # fmt: skip

    def scenario(file: str, controller: dict, **limits) -> Path:
        path = tmp_path / file
        rig = {"limits": limits} if limits else {}
        path.write_text(yaml.safe_dump({"test": {**TEST, "controller": controller}, "rig": rig}))
        return path

    ok = rtht("sim", scenario("toy.yaml", settings("toy")), "--out", tmp_path / "toy.mcap")
    assert ok.returncode == 0, ok.stderr
    log = open_log(tmp_path / "toy.mcap")
    g = log.cycles["g"]
    assert g[0] == 1.0 and g[-1] != 1.0  # it adapted
    tight = rtht("sim", scenario("tight.yaml", settings("toy", g0=1.5), gain_bound=1.0),
                 "--out", tmp_path / "tight.mcap")  # fmt: skip
    assert tight.returncode == 1, tight.stderr
    events = open_log(tmp_path / "tight.mcap").events
    gain = [e for e in events if e["name"] == "fault.gain"]
    assert gain and "g=1.5" in gain[0]["text"] and gain[0]["details"]["g"] == 1.5, events
    bad = rtht("check", scenario("bad.yaml", settings("toy", g0="high")))
    assert bad.returncode == 2
    assert bad.stderr.strip().count("\n") == 0 and "test.controller.g0" in bad.stderr
    # without the plug-in its log replays on the cycles alone, the test config said unused
    env.pop("PYTHONPATH")
    alone = rtht("replay", tmp_path / "toy.mcap")
    assert alone.returncode == 0, alone.stderr
    assert "metadata 'test' is not a valid TestConfig: not used" in alone.stdout + alone.stderr
