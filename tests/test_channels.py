"""Channels by role, and the general test they make expressible.

The paper's rig keeps its channels and log field names; a one-actuator rig (interface actuator,
its displacement and force, no excitation actuator) is declared by its backend, and a 3-DOF
numerical model under a ground acceleration runs on it in ``rtht sim`` and ``--realtime``
with the same topics. Logs are read with mcap's own reader, decoded from the file's schemas.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hal_util import virtual_can_rig
from mcap.reader import make_reader
from scenario_util import wide_deadlines
from scipy.signal import cont2discrete

import hal
from hal import Channel, Channels, HalError
from hal.sim import EmulatedConfig
from rtht import config
from rtht.config import ConfigError, load_scenario
from rtht.cycle import rig_layout
from rtht.log.schema import CYCLE_CORE_FIELDS, MessageLayout
from rtht.runner import run_fast
from rtht.safety import State

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "sims" / "scenarios"
FRAME3 = REPO / "sims" / "examples" / "frame3-one-actuator-ground-motion.yaml"

PAPER_TRUTH = ("seq", "x1", "x2", "f", "x_r2", "emu_x1", "emu_x2", "emu_f")


def read_topics(path: Path) -> dict[str, tuple[MessageLayout, np.ndarray]]:
    """Every fixed-size rtht topic of a log: its layout from the file's schema, its rows."""
    layouts: dict[str, MessageLayout] = {}
    rows: dict[str, list[bytes]] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if schema.name.startswith("rtht_msgs/"):
                if channel.topic not in layouts:
                    layouts[channel.topic] = MessageLayout.from_schema(
                        schema.name, schema.data.decode()
                    )
                rows.setdefault(channel.topic, []).append(message.data)
    return {t: (lay, np.frombuffer(b"".join(rows[t]), lay.dtype)) for t, lay in layouts.items()}


def topics_of(path: Path) -> set[str]:
    with open(path, "rb") as f:
        return {c.topic for c in make_reader(f).get_summary().channels.values()}


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("fig*.yaml")), ids=lambda p: p.stem[:5])
def test_the_paper_scenarios_keep_their_field_names(path):
    """Version 2 reorders /rtht/cycle (core first) but every paper scenario's field is a
    version-1 name, plus the excitation rod's measured position x_r2_meas, a channel the
    paper's rig declares; the controller logs only what it declares."""
    sc = load_scenario(path)
    lay = rig_layout(sc.test, sc.rig)
    ctrl = {"direct": (), "mcs": ("k", "kr", "y_e"), "mcsmd": ("k", "kr", "y_e", "r_prime")}
    expected = (
        *CYCLE_CORE_FIELDS, "r1", "r2", "x2_meas", "x_r2_meas", "u_r2",
        *ctrl[sc.test.controller.kind],
    )  # fmt: skip
    assert lay.cycle.fields == expected
    assert lay.model.fields == ("seq", "b")  # DOF B, in lower case (a ROS 2 field name)
    assert lay.sim.fields == PAPER_TRUTH


def test_a_one_actuator_sim_rig_declares_no_excitation_channel():
    settings = {"excitation_actuator": None, "emulated": None}
    ch = hal.backend_class("sim").channels(settings)
    assert [c.name for c in ch.commands] == ["u"]
    assert [(c.name, c.role) for c in ch.sensors] == [
        ("x1", "interface_displacement"), ("f", "interface_force"), ("x2", "monitor"),
    ]  # fmt: skip
    assert ch.excitation == ch.excitation_rod == 0
    assert hal.backend_class("sim").truth_fields(settings) == (
        ("x1", "m, true interface displacement"),
        ("x2", "m, true displacement of mass A"),
        ("f", "N, true interface force on the numerical substructure"),
    )
    sc = load_scenario(FRAME3)
    lay = rig_layout(sc.test, sc.rig)
    assert lay.cycle.fields[len(CYCLE_CORE_FIELDS) :] == (
        "xg_ddot", "x2_meas", "k", "kr", "y_e", "r_prime",
    )  # fmt: skip
    assert lay.model.fields == ("seq", "floor1", "floor2", "floor3")
    assert lay.sim.fields == ("seq", "x1", "x2", "f")


@pytest.mark.parametrize(
    "sensors, commands, why",
    [
        (("f", "x1"), ("u",), "must begin with one each of"),
        (("x1", "f", "x1"), ("u",), "unique lower-case identifiers"),
        (("x1", "f"), ("u_r2", "u"), "must begin with one each of"),
        (("x1", "f", "rod"), ("u",), "only with an excitation actuator"),
    ],
)
def test_channel_declarations_that_the_cycle_cannot_use_are_refused(sensors, commands, why):
    roles = {
        "x1": "interface_displacement", "f": "interface_force",
        "rod": "excitation_displacement", "u": "interface", "u_r2": "excitation",
    }  # fmt: skip
    with pytest.raises(HalError, match=why):
        Channels(
            tuple(Channel(n, roles[n], "m") for n in sensors),
            tuple(Channel(n, roles[n], "m") for n in commands),
        )


def _frame3(**test_changes) -> object:
    sc = load_scenario(FRAME3)
    data = {**sc.test.model_dump(), **test_changes}
    return sc.model_copy(update={"test": config.TestConfig.model_validate(data)})


@pytest.mark.parametrize(
    "changes, message",
    [
        (
            {"excitation": {"r2": {"kind": "sine", "amplitude": 0.01, "frequency_hz": 1.0}}},
            "test.excitation.r2: the rig declares no excitation actuator",
        ),
        (
            {"excitation": {"r1": {"kind": "sine", "amplitude": 0.01, "frequency_hz": 1.0}}},
            "test.excitation.r1: the substructure has no base",
        ),
        ({"controller": {"kind": "mcs"}}, "mcs's demand is the base motion r1"),
    ],
)
def test_a_test_its_rig_or_model_cannot_run_is_one_clear_error_and_no_log(
    tmp_path, rtht_main, changes, message
):
    sc = _frame3(**changes)
    with pytest.raises(ConfigError, match=message):
        rig_layout(sc.test, sc.rig)
    out = tmp_path / "x.mcap"
    with pytest.raises(ConfigError, match=message):
        run_fast(sc, out)
    assert not out.exists()
    path = tmp_path / "bad.yaml"
    path.write_text(json.dumps({"test": sc.test.model_dump(), "rig": sc.rig.model_dump()}))
    for cmd in (("check", path), ("sim", path, "--out", out)):
        proc = rtht_main(*cmd)
        assert proc.returncode == 2, proc.stdout
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and str(path) in lines[0] and message in lines[0], proc.stderr
    assert not out.exists()


def test_the_one_actuator_rig_anchors_its_specimen_to_the_floor():
    """Spring/damper a goes to the floor: at rest with the rod at x1, the load cell reads the
    two springs in series, -k_c k_a / (k_c + k_a) x1, and mass A sits between."""
    sc = load_scenario(FRAME3)
    from rtht.config import backend_settings

    be = hal.create("sim", backend_settings(sc.rig), 1e-3)
    be.configure()
    cmd = be.new_commands()
    assert cmd.names == ("u",)
    cmd["u"] = 0.01
    for _ in range(100_000):  # 100 s: the rod and the lightly damped mass A settle
        be.read()
        be.write(cmd)
    sp = sc.rig.sim.specimen
    s = be.read()
    assert s["x1"] == pytest.approx(0.01, rel=1e-9)
    assert s["x2"] == pytest.approx(sp.k_c * 0.01 / (sp.k_c + sp.k_a), rel=1e-5)
    assert s["f"] == pytest.approx(-sp.k_c * sp.k_a / (sp.k_c + sp.k_a) * 0.01, rel=1e-5)
    be.close()


def _independent_floors(test: config.TestConfig, xg: np.ndarray, force: np.ndarray, dt: float):
    """The 3-DOF model integrated here from its M, C, K (scipy's ZOH, not rtht's kernel),
    driven by the logged ground acceleration and measured force, from rest."""
    sub = test.substructure
    m, c, k = (np.array(a) for a in (sub.m, sub.c, sub.k))
    n = len(m)
    minv = np.linalg.inv(m)
    a = np.block([[np.zeros((n, n)), np.eye(n)], [-minv @ k, -minv @ c]])
    iota, e = np.ones(n), np.eye(n)[sub.dofs.index(sub.interface)]
    b = np.vstack([np.zeros((n, 2)), np.column_stack([-iota, minv @ e])])
    ad, bd, *_ = cont2discrete((a, b, np.eye(2 * n), np.zeros((2 * n, 2))), dt, "zoh")
    z = np.zeros(2 * n)
    out = np.empty((len(xg), n))
    for i in range(len(xg)):
        out[i] = z[:n]
        z = ad @ z + bd @ np.array([xg[i], force[i]])
    return out


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["sim", "realtime"])
def test_a_3dof_frame_under_ground_motion_runs_on_one_actuator(
    tmp_path, rtht_cli, rtht_main, mode
):
    """The done-criterion of the seams issue: the test runs in both modes, its log holds
    /rtht/model with three named floors that an independent integration of the model under
    the logged ground acceleration and force reproduces, and rtht replay reads it."""
    out = tmp_path / f"frame3-{mode}.mcap"
    path = wide_deadlines(FRAME3, tmp_path) if mode == "realtime" else FRAME3
    args = ["sim", path, "--out", out, "--duration", "3"]
    # the real-time loop is a process of the CLI's: that mode runs the console script
    proc = rtht_cli(*args, "--realtime") if mode == "realtime" else rtht_main(*args)
    assert proc.returncode == 0, proc.stderr
    assert out.exists()
    assert topics_of(out) == {"/rtht/cycle", "/rtht/model", "/rtht/sim", "/rtht/events"}
    topics = read_topics(out)
    _, cyc = topics["/rtht/cycle"]
    lay, model = topics["/rtht/model"]
    assert lay.fields == ("seq", "floor1", "floor2", "floor3")
    assert len(cyc) == len(model) >= 100
    assert (model["seq"] == cyc["seq"]).all()
    test = load_scenario(FRAME3).test
    running = cyc["state"] == State.RUNNING  # a fault ramp freezes the model
    n = int(np.argmin(running)) if not running.all() else len(cyc)
    xg, f = cyc["xg_ddot"][:n], cyc["f_meas"][:n]
    expect = _independent_floors(test, xg, f, 1e-3)
    floors = np.column_stack([model[d][:n] for d in ("floor1", "floor2", "floor3")])
    scale = np.abs(expect).max()
    assert scale > 1e-3  # the frame moved
    assert np.abs(floors - expect).max() <= 1e-9 * scale
    assert np.array_equal(cyc["x_num"][:n], model["floor1"][:n])  # the interface is floor1
    assert np.abs(cyc["xg_ddot"][:n]).max() > 0.1  # the ramped sine is on
    proc = rtht_main("replay", out, "--json")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["cycles"] == len(cyc)


# --- what a rig cannot be -------------------------------------------------------------------


def test_the_anchor_of_a_one_actuator_rig_never_moves_whatever_is_commanded():
    from sims.actuators import FirstOrder
    from sims.two_mass import TwoMassRig, TwoMassSpecimen

    rig = TwoMassRig(TwoMassSpecimen(), FirstOrder(), None, None, 1e-3)
    for _ in range(2000):
        rig.step(0.0, 0.02, 0.0, 0.0)  # a u_r2 no actuator plays (a CAN emulator's EX frame)
    assert rig.x_r2 == 0.0 and abs(rig.x2) < 1e-15


def test_a_can_map_that_disagrees_with_the_emulated_rig_is_refused(tmp_path, rtht_main):
    """The emulated rig has one actuator: a map with the excitation actuator would command
    its anchor (the CAN emulator plays EX_Command)."""
    data = virtual_can_rig({"excitation_actuator": None, "emulated": None})
    path = tmp_path / "rig.yaml"
    path.write_text(json.dumps(data))
    proc = rtht_main("sim", FRAME3, "--rig", path, "--out", tmp_path / "x.mcap")
    assert proc.returncode == 2, proc.stdout
    assert "the CAN map must not name u_r2 or x_r2" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "x.mcap").exists()


def test_a_one_actuator_can_map_needs_sync(tmp_path, rtht_main):
    """Without SYNC the devices sample on EX_Command, which a one-actuator rig never sends."""
    from rtht.config import RigConfig, validate

    sensors = {"x1": {"signal": "IF_Feedback.Position"},
               "f": {"signal": "LC_Force.Force", "sign": -1}}  # fmt: skip
    commands = {"u": {"signal": "IF_Command.Position"}}
    sim = {"excitation_actuator": None, "emulated": None}
    data = virtual_can_rig(sim, sensors=sensors, commands=commands, sync=False)
    with pytest.raises(ConfigError, match="needs sync: true"):
        validate(RigConfig, data, "rig.yaml")
    data = virtual_can_rig(sim, sensors=sensors, commands=commands, sync=True)
    path = tmp_path / "rig.yaml"
    path.write_text(json.dumps(data))
    out = tmp_path / "frame3-can.mcap"
    proc = rtht_main("sim", FRAME3, "--rig", path, "--out", out, "--duration", "2")
    assert proc.returncode == 0, proc.stderr
    topics = read_topics(out)
    cyc = topics["/rtht/cycle"][1]
    assert len(cyc) == 2000 and "u_r2" not in cyc.dtype.names
    assert topics["/rtht/sim"][0].fields == ("seq", "x1", "x2", "f")


def test_a_ground_motion_is_refused_on_a_rig_whose_reference_ignores_it():
    """The simulated rig's emulated system is driven by r1 alone: beside a ground-motion test
    it would be a reference of another test, so the test is refused, not judged against it."""
    sc = load_scenario(FRAME3)
    rig = sc.rig.model_copy(
        update={"sim": sc.rig.sim.model_copy(update={"emulated": EmulatedConfig()})}
    )
    with pytest.raises(ConfigError, match="test.excitation: the paper rig's emulated system is"):
        rig_layout(sc.test, rig)


def test_a_backend_that_declares_truth_it_does_not_give_is_refused(tmp_path):
    from hal.sim import SimBackend
    from rtht.cycle import Cycle
    from rtht.log.writer import LogWriter
    from rtht.runner import LogRecorder

    class Truthless(SimBackend):
        def truth(self):
            return (0.0, 0.0)

    sc = load_scenario(FRAME3)
    from rtht.config import backend_settings

    be = Truthless(backend_settings(sc.rig), 1e-3)
    be.configure()
    try:
        w = LogWriter(tmp_path / "t.mcap", {}, rig_layout(sc.test, sc.rig))
        with w, pytest.raises(HalError, match="does not give the 3 values of its truth_fields"):
            Cycle(sc.test, sc.rig, be, LogRecorder(w, 0, 1e-3))
    finally:
        be.close()


def test_a_declared_excitation_rod_that_reads_nan_is_no_hold_position():
    """The daemon holds the excitation actuator where its rod is; a rod it cannot read is a
    refused START, never a command to 0 from an unknown place."""
    from types import SimpleNamespace

    from rtht.config import RigConfig, backend_settings
    from rtht.rt.loop import RealtimeLoop

    rig = RigConfig()
    be = hal.create("sim", backend_settings(rig), 1e-3)
    be.configure()
    try:
        loop = SimpleNamespace(backend=be, rig=rig)
        assert RealtimeLoop._hold_position(loop) == (0.0, 0.0)
        be.sensors.values[be.declared.excitation_rod] = float("nan")
        be.read = lambda: be.sensors  # the frame as it stands (the read would refresh it)
        with pytest.raises(ConfigError, match="cannot hold: excitation actuator at nan"):
            RealtimeLoop._hold_position(loop)
    finally:
        be.close()
