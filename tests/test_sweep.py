"""``rtht sweep``: the expression evaluator, field paths, reproducible draws, the shipped
perturbed-plant sweep, and a tiny real sweep on the local process pool and on a Dask
``LocalCluster`` (the same rows), written to CSV and Parquet."""

from __future__ import annotations

import contextlib
import csv
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pyarrow.parquet as pq
import pytest
import yaml
from disk_util import fill, small_disk

from rtht.cli import main
from rtht.config import load_scenario
from rtht.cycle import cycle_count, rig_layout
from rtht.log.writer import log_bytes_bound
from rtht.sweep.expr import Expr, ExprError
from rtht.sweep.run import ROW_BYTES, TABLE_COPIES, TABLE_MARGIN, run_sweep
from rtht.sweep.spec import (
    SweepError,
    draw_inputs,
    get_path,
    load_sweep,
    plan,
    set_path,
    sweep_from_dict,
)

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "sims" / "scenarios"
CASE1 = SCENARIOS / "rths-benchmark-case1.yaml"
PERTURBED = REPO / "sims" / "sweeps" / "rths-benchmark-perturbed.yaml"
ORIGIN = SCENARIOS / "the-sweep.yaml"  # scenario paths in the dicts below are relative to it


# --- expressions ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "env", "want"),
    [
        ("2 * 0.0097 * sqrt(k_e * 29.13)", {"k_e": 1.19e6}, 2 * 0.0097 * math.sqrt(1.19e6 * 29.13)),
        ("base + 1.19e6 - k_e", {"base": 24864883.8796, "k_e": 1.2e6}, 24854883.8796),
        ("-x ** 2", {"x": 3.0}, -9.0),
        ("(a - b) / 4", {"a": 10.0, "b": 2.0}, 2.0),
        ("+a", {"a": 1.5}, 1.5),
        ("min(a, b, 3)", {"a": 5.0, "b": 4.0}, 3.0),
        ("max(a, -b)", {"a": -5.0, "b": 4.0}, -4.0),
        ("abs(-a)", {"a": 2.0}, 2.0),
        ("exp(log(3))", {}, 3.0),
        ("2 ** 0.5", {}, math.sqrt(2.0)),
        ("7", {}, 7.0),
        (3.5, {}, 3.5),
    ],
)
def test_expressions_evaluate_arithmetic_of_named_numbers(text, env, want):
    assert Expr(text, env)(env) == pytest.approx(want, rel=1e-15)


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("__import__('os').system('true')", "not allowed"),
        ("x.real", "Attribute is not allowed"),
        ("a[0]", "Subscript is not allowed"),
        ("'text'", "not allowed"),
        ("True", "not allowed"),
        ("None", "not allowed"),
        ("lambda: 1", "Lambda is not allowed"),
        ("a if a else 1", "IfExp is not allowed"),
        ("a < 1", "Compare is not allowed"),
        ("a // 2", "FloorDiv is not allowed"),
        ("a % 2", "Mod is not allowed"),
        ("~a", "Invert is not allowed"),
        ("open(a)", "calling 'open' is not allowed"),
        ("sqrt", "sqrt is a function"),
        ("sqrt(1, 2)", "sqrt() takes 1 argument"),
        ("min(a)", "min() takes at least 2"),
        ("sqrt(x=1)", "keywords"),
        ("sqrt(*a)", "not allowed"),
        ("[a]", "List is not allowed"),
        ("1e999", "not a finite number"),
        ("b + 1", "unknown name 'b'"),
        ("", "cannot parse"),
        ("a +", "cannot parse"),
        ("1" + "+1" * 600, "longer than"),
        ("(" * 400 + "1" + ")" * 400, "too many nested parentheses"),
    ],
)
def test_expressions_refuse_anything_else_in_one_line(text, why):
    with pytest.raises(ExprError) as exc:
        Expr(text, {"a"})
    assert why in str(exc.value)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("sqrt(a)", "math domain error in sqrt"),
        ("log(a + 1)", "math domain error in log"),
        ("1 / (a + 1)", "division by zero"),
        ("10 ** 10 ** 10", "overflow"),
        ("a ** 0.5", "fractional power"),
        ("exp(1000)", "overflow"),
    ],
)
def test_an_expression_that_cannot_be_evaluated_says_why(text, why):
    with pytest.raises(ExprError) as exc:
        Expr(text, {"a"})({"a": -1.0})
    assert why in str(exc.value)


# --- paths ------------------------------------------------------------------------------------


def test_paths_reach_nested_mappings_and_lists():
    tree = {"test": {"substructure": {"k": [[1.0, 2.0], [3.0, 4.0]]}}, "rig": {"sim": {}}}
    assert get_path(tree, ["test", "substructure", "k", 1, 0]) == 3.0
    set_path(tree, ["test", "substructure", "k", 0, 1], 9.0)
    assert tree["test"]["substructure"]["k"] == [[1.0, 9.0], [3.0, 4.0]]
    set_path(tree, ["rig", "sim", "interface_actuator", "beta1"], 430.0)  # sections made
    assert tree["rig"]["sim"] == {"interface_actuator": {"beta1": 430.0}}
    with pytest.raises(ExprError, match="test.substructure has no 'kk'"):
        get_path(tree, ["test", "substructure", "kk"])
    with pytest.raises(ExprError, match="is a list of 2, no index 2"):
        get_path(tree, ["test", "substructure", "k", 2])
    with pytest.raises(ExprError, match="not a section or a list"):
        get_path(tree, ["test", "substructure", "k", 0, 0, "x"])


def sweep(**kw) -> dict:
    return {"scenario": "rths-benchmark-case1.yaml", "set": {"test.duration": 3.0}, **kw}


@pytest.mark.parametrize(
    ("data", "why"),
    [
        (sweep(set={"rig.sim.specimen.kk": 1.0}), "set.rig.sim.specimen.kk: unknown path: "
         "rig.sim.specimen has no 'kk' (it has kind, m, c, k)"),
        (sweep(set={"test.substructure.k.3.0": "base"}), "is a list of 3, no index 3"),
        (sweep(set={"test.name": 1.0}), "set.test.name: the field is 'rths-benchmark-case1', "
         "not a number"),
        (sweep(set={"rig.sim": 1.0}), "set.rig.sim: the field is a section"),
        (sweep(set={"rig.limits.tracking_error": "base * 2"}), "base is not set"),
        (sweep(set={"rig.sim.specimen.k": "-1"}), "every run is refused; the first: "),
        (sweep(set={"foo.bar": 1.0}), "a field path is test.… or rig.…"),
        (sweep(set={"test.duration": "d"}), "unknown name 'd' (known: base)"),
        (sweep(set={"test.duration": True}), "True is not a number or an expression"),
        (sweep(parameters={"d": {"normal": [1, 2]}}, set={"test.duration": "d"}),
         "random parameters (d) need a seed and runs"),
        (sweep(runs=3), "runs > 1 repeats the same run"),
        (sweep(parameters={"u": {"value": 1.0}}), "unused: u"),
        (sweep(parameters={"base": {"value": 1.0}}, set={"test.duration": "base"}),
         "'base' is reserved"),
        (sweep(parameters={"d": {"normal": [1, 2], "values": [1]}}, set={"test.duration": "d"}),
         "give exactly one of"),
        (sweep(parameters={"d": {"values": [1], "min": 0}}, set={"test.duration": "d"}),
         "min and max truncate a random variable"),
        (sweep(scenarios=["a.yaml"]), "either scenario"),
        (sweep(scenario="nowhere.yaml"), "case nowhere"),
        (sweep(bogus=1), "bogus"),
        # numbers no float holds: tracebacks on af4ecec (OverflowError), one line here
        (sweep(set={"test.duration": "1" * 400}), "set.test.duration: '111"),
        (sweep(set={"test.duration": "2 * " + "1" * 400}), "an integer of 400 digits"),
        (sweep(set={"test.duration": 10**400}), "set.test.duration: an integer of 401 digits"),
        (sweep(derived={"d": "1" * 400}, set={"test.duration": "d"}), "derived.d: "),
        (sweep(seed=1, runs=2, parameters={"d": {"uniform": [-1e308, 1e308]}},
               set={"test.duration": "d"}), "parameters.d: uniform: the width of "
         "[-1e+308, 1e+308] overflows"),
        (sweep(parameters={"d": {"linspace": [-1e308, 1e308, 3]}}, set={"test.duration": "d"}),
         "parameters.d: linspace: the width"),
        (sweep(seed=1, runs=2, parameters={"d": {"normal": [0.0, 1e308]}},
               set={"test.duration": "d"}), "parameters.d: normal: [0.0, 1e+308]: mean ± 10 sd"),
        (sweep(seed=1, runs=2, parameters={"d": {"lognormal": [800.0, 1.0]}},
               set={"test.duration": "d"}), "parameters.d: lognormal: [800.0, 1.0]: exp(mu"),
    ],
)  # fmt: skip
def test_a_bad_sweep_file_is_one_line_naming_its_field(data, why):
    with pytest.raises(SweepError) as exc:
        plan(sweep_from_dict(data, ORIGIN))
    assert why in str(exc.value)
    assert str(exc.value).startswith(str(ORIGIN))
    assert "\n" not in str(exc.value)


def test_rtht_sweep_on_an_infinite_range_is_one_line_and_no_warning(tmp_path, capsys):
    """``uniform: [-1e308, 1e308]`` was an OverflowError traceback from numpy; a linspace of
    it printed numpy's RuntimeWarnings before its error."""
    for param in ({"uniform": [-1e308, 1e308]}, {"linspace": [-1e308, 1e308, 3]}):
        path = tmp_path / "inf.yaml"
        data = {**sweep(seed=1, runs=2, parameters={"d": param}, set={"test.duration": "d"}),
                "scenario": str(CASE1)}  # fmt: skip
        path.write_text(yaml.safe_dump(data))
        assert main(["sweep", str(path), "--dry-run"]) == 2
        err = capsys.readouterr().err
        assert len(err.splitlines()) == 1 and "Warning" not in err, err
        assert err.startswith(f"rtht: error: {path}: parameters.d: ") and "overflows" in err


def test_a_value_the_scenario_refuses_is_that_runs_error_not_the_sweeps():
    data = sweep(parameters={"f": {"values": [8900.0, -1.0]}}, set={"rig.limits.force": "f"})
    tasks = plan(sweep_from_dict(data, ORIGIN))
    assert [t.inputs["f"] for t in tasks] == [8900.0, -1.0]
    assert tasks[0].error is None and tasks[0].scenario is not None
    assert tasks[0].scenario.rig.limits.force == 8900.0
    assert tasks[1].scenario is None
    assert "rig.limits.force" in tasks[1].error and "greater than 0" in tasks[1].error


# --- reproducible draws -----------------------------------------------------------------------


def test_draws_are_reproducible_by_seed_and_independent_of_order():
    data = sweep(
        seed=11,
        runs=5,
        parameters={"k": {"normal": [1.19e6, 5e4]}, "a3": {"normal": [3.3, 1.3], "min": 0.0}},
        set={"rig.sim.specimen.k": "k", "rig.sim.interface_actuator.a3": "a3"},
    )
    one = [t.inputs for t in plan(sweep_from_dict(data, ORIGIN))]
    assert one == [t.inputs for t in plan(sweep_from_dict(data, ORIGIN))]
    cfg = sweep_from_dict(data, ORIGIN).config
    assert [draw_inputs(cfg, 0, d, {}) for d in reversed(range(5))][::-1] == [
        {k: v for k, v in i.items() if not k.startswith("set.")} for i in one
    ]
    # numpy's spawning tree: draw d of case i is SeedSequence(seed).spawn(...)[i].spawn(...)[d]
    child = np.random.SeedSequence(11).spawn(1)[0].spawn(5)[3]
    assert one[3]["k"] == np.random.default_rng(child).normal(1.19e6, 5e4)
    other = [t.inputs for t in plan(sweep_from_dict({**data, "seed": 12}, ORIGIN))]
    assert all(a["k"] != b["k"] for a, b in zip(one, other, strict=True))
    # a second case draws its own numbers and leaves the first case's alone
    two = plan(sweep_from_dict({**data, "scenario": None, "scenarios": [
        "rths-benchmark-case1.yaml", "rths-benchmark-case2.yaml"]}, ORIGIN))  # fmt: skip
    assert [t.inputs for t in two[:5]] == one
    assert [t.case for t in two] == ["rths-benchmark-case1"] * 5 + ["rths-benchmark-case2"] * 5
    assert two[5].inputs["k"] != one[0]["k"]


def test_a_grid_times_draws_shares_the_draws_across_grid_points():
    data = sweep(
        seed=3,
        runs=2,
        parameters={"k": {"uniform": [1e6, 1.4e6]}, "z": {"linspace": [0.01, 0.03, 3]}},
        set={"rig.sim.specimen.k": "k", "rig.sim.specimen.c": "2 * z * sqrt(k * 29.13)"},
    )
    tasks = plan(sweep_from_dict(data, ORIGIN))
    assert [(t.point, t.draw) for t in tasks] == [(p, d) for p in range(3) for d in range(2)]
    assert [t.inputs["z"] for t in tasks] == pytest.approx([0.01, 0.01, 0.02, 0.02, 0.03, 0.03])
    assert {t.inputs["k"] for t in tasks if t.draw == 0} == {tasks[0].inputs["k"]}
    assert tasks[0].inputs["k"] != tasks[1].inputs["k"]


@pytest.mark.slow
def test_the_shipped_perturbed_sweep_keeps_every_cases_reference():
    """80 runs, four cases; each run's plant is the notes' draw and the numerical part is
    re-partitioned so that numerical + physical is the case file's own frame."""
    sw = load_sweep(PERTURBED)
    tasks = plan(sw)
    assert len(tasks) == 80 and not any(t.error for t in tasks)
    assert [t.case for t in tasks[::20]] == ["case1", "case2", "case3", "case4"]
    for t in tasks:
        nominal = load_scenario(SCENARIOS / f"rths-benchmark-{t.case}.yaml")
        sc, i = t.scenario, t.inputs
        act, spec, sub = sc.rig.sim.interface_actuator, sc.rig.sim.specimen, sc.test.substructure
        assert (act.beta1, act.beta2, act.a3, spec.k) == (i["beta1"], i["beta2"], i["a3"], i["k_e"])
        assert act.a3 >= 0.0
        assert spec.c == pytest.approx(2 * 0.0097 * math.sqrt(spec.k * 29.13), rel=1e-12)
        n_spec, n_sub = nominal.rig.sim.specimen, nominal.test.substructure
        assert sub.k[0][0] + spec.k == pytest.approx(n_sub.k[0][0] + n_spec.k, rel=1e-14)
        assert sub.c[0][0] + spec.c == pytest.approx(n_sub.c[0][0] + n_spec.c, rel=1e-12)
        assert sub.k[1:] == n_sub.k[1:] and sub.m == n_sub.m
    draws = np.array([[t.inputs[n] for n in ("beta1", "beta2", "a3", "k_e")] for t in tasks])
    assert draws.mean(axis=0) == pytest.approx([425.0, 9.9976e4, 3.3, 1.19e6], rel=0.05)


# --- real sweeps ------------------------------------------------------------------------------

#: 3 grid points x 2 draws of a 3 s test from the record's start: the force limit 8900 N runs
#: to the end, 300 N trips within the first second, -1 N is refused by the rig's validation.
TINY = {
    "name": "tiny",
    "scenario": "rths-benchmark-case1.yaml",
    "seed": 5,
    "runs": 2,
    "parameters": {
        "k_e": {"normal": [1.19e6, 5.0e4]},
        "force": {"values": [8900.0, 300.0, -1.0]},
    },
    "derived": {"c_e": "2 * 0.0097 * sqrt(k_e * 29.13)"},
    "set": {
        "test.duration": 3.0,
        "test.excitation.ground_acceleration.pad_before": 0.0,
        "rig.limits.force": "force",
        "rig.sim.specimen.k": "k_e",
        "rig.sim.specimen.c": "c_e",
        "test.substructure.k.0.0": "base + 1.19e6 - k_e",
    },
}


def comparable(rows):
    """Rows without the host's wall time; NaN-free (nulls stay None)."""
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "tiny"
    return run_sweep(sweep_from_dict(TINY, ORIGIN), out, workers=2)


@pytest.mark.slow
def test_a_tiny_sweep_on_the_local_pool_writes_csv_and_parquet(local):
    assert len(local.rows) == 6 and [r["run"] for r in local.rows] == list(range(6))
    by_force = {f: [r for r in local.rows if r["force"] == f] for f in (8900.0, 300.0, -1.0)}
    assert all(r["stable"] and r["completed"] and r["fault"] is None for r in by_force[8900.0])
    assert all(not r["stable"] and r["fault"] == "fault.force" for r in by_force[300.0])
    assert all(r["error"] and "rig.limits.force" in r["error"] for r in by_force[-1.0])
    for r in by_force[8900.0]:
        assert r["cycles"] == r["planned"] == 3 * 4096
        assert 1000.0 < r["peak_force_N"] < 8900.0
        assert r["peak_force_N"] == max(r["peak_f_meas_N"], r["peak_f_N"])
        assert 0.0 < r["tracking.nrms_pct"] < 50.0
        assert r["set.test.substructure.k.0.0"] == pytest.approx(
            24864883.8796 + 1.19e6 - r["k_e"], rel=1e-15
        )
    for r in by_force[300.0]:
        assert r["cycles"] < 4096 and r["peak_f_meas_N"] > 300.0

    sets = [f"set.{p}" for p in TINY["set"]]
    outcome = ["completed", "stable", "fault", "fault_text", "cycles", "planned",
               "peak_force_N", "peak_f_meas_N", "peak_f_N"]  # fmt: skip
    want = ["run", "case", "point", "draw", "k_e", "force", "c_e", *sets, *outcome]
    assert local.columns[: len(want)] == want
    assert local.columns[-2:] == ["wall_s", "error"]
    assert {"tracking.nrms_pct", "tracking.delay_s", "fidelity.nrms_pct"} <= set(local.columns)
    assert not [c for c in local.columns if c.startswith(("timing.", "events", "file"))]

    table = pq.read_table(local.parquet)
    assert table.column_names == local.columns
    assert b"rtht.sweep" in table.schema.metadata
    assert comparable(table.to_pylist()) == comparable(local.rows)
    with open(local.csv, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == local.columns and len(rows) == 6
    for got, want_row in zip(rows, local.rows, strict=True):
        for c in ("k_e", "peak_force_N", "tracking.nrms_pct"):
            v = want_row[c]
            assert (got[c] == "") if v is None else float(got[c]) == v  # floats round-trip
        assert got["stable"] == str(want_row["stable"])


@pytest.mark.slow
def test_the_same_sweep_in_this_process_gives_the_same_rows(local):
    serial = run_sweep(sweep_from_dict(TINY, ORIGIN), workers=1)
    assert comparable(serial.rows) == comparable(local.rows)


@pytest.mark.slow
def test_the_same_sweep_on_a_dask_local_cluster_gives_the_same_rows(local):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None
    ) as cluster:
        res = run_sweep(sweep_from_dict(TINY, ORIGIN), scheduler=cluster.scheduler_address)
    assert comparable(res.rows) == comparable(local.rows)


@pytest.mark.slow
def test_the_command_line_writes_the_table_prints_the_summary_and_exits_1_on_a_trip(
    tmp_path, capsys
):
    path = tmp_path / "tiny.yaml"
    scenario = str(CASE1)
    small = {**TINY, "scenario": scenario, "runs": 1}
    path.write_text(yaml.safe_dump(small))
    out = tmp_path / "res" / "tiny"
    logs = tmp_path / "logs"
    code = main(["sweep", str(path), "--out", str(out), "--workers", "1", "--quiet",
                 "--keep-logs", str(logs)])  # fmt: skip
    text = capsys.readouterr().out
    assert code == 1  # one grid point trips, one is refused
    assert "tiny: 3 runs (3 grid points) on 1 local worker(s)" in text
    assert "stable: 1/3 runs; tripped: 1 (fault.force 1); errors: 1" in text
    assert "tracking.nrms_pct" in text and "set.rig.limits.force" not in text  # = force
    assert (tmp_path / "res" / "tiny.csv").is_file()
    rows = pq.read_table(tmp_path / "res" / "tiny.parquet").to_pylist()
    names = [f"tiny-0000{i}-rths-benchmark-case1.mcap" for i in (0, 1)]
    assert [Path(r["log"]).name if r["log"] else None for r in rows] == [*names, None]
    assert all(Path(r["log"]).is_file() for r in rows[:2])
    # outputs and logs are never overwritten
    assert main(["sweep", str(path), "--out", str(out), "--quiet"]) == 2
    assert "tiny.csv: exists" in capsys.readouterr().err
    assert main(["sweep", str(path), "--dry-run", "--keep-logs", str(logs)]) == 2
    assert "exists; logs are never overwritten" in capsys.readouterr().err
    assert main(["sweep", str(path), "--dry-run"]) == 1  # one run refused
    dry = capsys.readouterr().out
    assert "3 runs" in dry and "refused: 1" in dry


# --- real processes, real signals, a real full disk -------------------------------------------

RTHT = Path(sys.executable).with_name("rtht")


def sem_entries() -> set[str]:
    """POSIX semaphores in /dev/shm (multiprocessing's are sem.mp-*)."""
    return {p.name for p in Path("/dev/shm").glob("sem.*")}


def leaked_sems(before: set[str]) -> set[str]:
    """The semaphores that appeared since ``before`` and that no live process maps: leaked.
    One in use is mapped by its owner, so another test's (another xdist worker's daemon's,
    say) is not counted against this sweep. By inode: sem_open maps a temporary file that it
    then links under the name, so a mapping shows the temporary name."""
    inodes: dict[int, str] = {}
    for name in sem_entries() - before:
        with contextlib.suppress(OSError):
            inodes[os.stat(Path("/dev/shm", name)).st_ino] = name
    for pid in os.listdir("/proc") if inodes else ():
        if pid.isdigit():
            with contextlib.suppress(OSError), open(f"/proc/{pid}/maps") as maps:
                for line in maps:
                    if "/dev/shm/" in line:
                        inodes.pop(int(line.split()[4]), None)
    return set(inodes.values())


def long_sweep(tmp_path: Path, runs: int, duration: float, name: str = "long") -> Path:
    """A Monte Carlo of ``runs`` runs of case 1, ``duration`` s simulated each."""
    path = tmp_path / f"{name}.yaml"
    data = {"name": name, "scenario": str(CASE1), "seed": 5, "runs": runs,
            "parameters": {"k_e": {"normal": [1.19e6, 5.0e4]}},
            "set": {"test.duration": duration, "rig.sim.specimen.k": "k_e"}}  # fmt: skip
    path.write_text(yaml.safe_dump(data))
    return path


class Sweeper:
    """``rtht sweep`` as a real process in a session of its own, with TMPDIR a folder of the
    test's; every descendant it has is noted while it runs (psutil), so that once it has gone
    the test can check that none is left, wherever it was reparented. Its output goes to
    files, not pipes: a descendant left running must not hold the test up."""

    def __init__(self, tmp_path: Path, *args: str) -> None:
        self.tmp = tmp_path / "tmp"
        self.tmp.mkdir(exist_ok=True)
        env = {**os.environ, "TMPDIR": str(self.tmp)}
        self.texts = (tmp_path / "sweep.out", tmp_path / "sweep.err")
        with open(self.texts[0], "w") as out, open(self.texts[1], "w") as err:
            self.proc = subprocess.Popen(
                [str(RTHT), "sweep", *args, "--quiet"], stdout=out, stderr=err, env=env,
                start_new_session=True,
            )  # fmt: skip
        self.ps = psutil.Process(self.proc.pid)
        self.seen: dict[int, psutil.Process] = {}

    def track(self) -> None:
        with contextlib.suppress(psutil.Error):
            for c in self.ps.children(recursive=True):
                self.seen.setdefault(c.pid, c)

    def until(self, cond, timeout: float = 180.0) -> bool:
        """Track until ``cond()`` holds (True), or the sweep ends or the time is up (False)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self.proc.poll() is None:
            self.track()
            if cond():
                return True
            time.sleep(0.05)
        return False

    def temp_logs(self) -> list[Path]:
        return sorted(self.tmp.rglob("*.mcap"))

    def finish(self, timeout: float = 240.0) -> tuple[str, str]:
        """Wait for the sweep to end: its stdout and stderr."""
        self.proc.wait(timeout=timeout)
        return self.texts[0].read_text(), self.texts[1].read_text()

    def survivors(self, timeout: float = 30.0) -> list[str]:
        """The descendants still running once they have had ``timeout`` s to go."""

        def alive(p: psutil.Process) -> bool:
            try:
                return p.is_running() and p.status() != psutil.STATUS_ZOMBIE
            except psutil.Error:
                return False

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            left = [p for p in self.seen.values() if alive(p)]
            if not left:
                return []
            time.sleep(0.1)
        return [f"{p.pid} {' '.join(p.cmdline())[:80]}" for p in left if alive(p)]

    def kill(self) -> None:
        for p in [self.ps, *self.seen.values()]:
            with contextlib.suppress(psutil.Error):
                p.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=30)


@pytest.fixture
def sweeper(tmp_path):
    made: list[Sweeper] = []

    def start(*args: str) -> Sweeper:
        made.append(Sweeper(tmp_path, *args))
        return made[-1]

    yield start
    for s in made:
        s.kill()


def csv_rows(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = list(reader)
    assert all(len(r) == len(header) for r in rows), "a row cut short"
    return header, [dict(zip(header, r, strict=True)) for r in rows]


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "workers"), [
    ("SIGINT", "2"), ("SIGINT", "1"), ("SIGTERM", "2"), ("SIGTERM", "1")])  # fmt: skip
def test_a_signal_stops_the_sweep_its_workers_and_temp_logs_and_writes_the_rows_done(
    tmp_path, sweeper, sig, workers
):
    """SIGINT to the process group, as a terminal's Ctrl-C, or SIGTERM to the parent alone,
    as a batch system's stop (on af4ecec SIGTERM killed the parent alone: the forkserver and
    the workers ran on, the rows and the temporary logs were lost, semaphores stayed in
    /dev/shm). --workers 1: the runs go in the rtht process itself. The runs in progress stop,
    the rows done are in the CSV and the Parquet, exit 1, no process and no temporary log
    left."""
    sems = sem_entries()
    out = tmp_path / "out"
    sw = sweeper(str(long_sweep(tmp_path, 40, 8.0)), "--out", str(out), "--workers", workers)
    names: set[str] = set()

    def third_run_started() -> bool:  # one or two are done
        names.update(p.name for p in sw.temp_logs())
        return len(names) >= 3

    assert sw.until(third_run_started), sw.finish()
    if sig == "SIGINT":
        os.killpg(sw.proc.pid, signal.SIGINT)
    else:
        sw.proc.send_signal(signal.SIGTERM)
    stdout, stderr = sw.finish()
    assert sw.proc.returncode == 1, stderr
    assert "Traceback" not in stderr
    last = stderr.splitlines()[-1]
    assert last.startswith(f"rtht sweep: interrupted ({sig}): ") and str(out) in last, stderr
    written = int(last.split(": ")[2].split("/")[0])
    assert 1 <= written < 40
    header, rows = csv_rows(out.with_suffix(".csv"))
    assert len(rows) == written and [int(r["run"]) for r in rows] == sorted(
        int(r["run"]) for r in rows
    )
    assert any(r["stable"] == "True" for r in rows)
    assert pq.read_table(out.with_suffix(".parquet")).num_rows == written
    assert sw.survivors() == []
    assert leaked_sems(sems) == set()
    assert sw.temp_logs() == [] and not list(sw.tmp.glob("rtht-sweep-*"))


@pytest.mark.slow
def test_a_sigkilled_sweep_leaves_no_worker_and_no_temporary_log(tmp_path, sweeper):
    """SIGKILL to the parent: nothing can run in it, so the workers go by themselves (the
    parent's death sends each worker the SIGTERM of PR_SET_PDEATHSIG; a worker removes its
    run's temporary log and exits). On af4ecec the forkserver's workers ran their runs on after
    the parent had gone."""
    sems = sem_entries()
    sw = sweeper(str(long_sweep(tmp_path, 4, 60.0)), "--out", str(tmp_path / "out"),
                 "--workers", "2")  # fmt: skip
    assert sw.until(lambda: len(sw.temp_logs()) >= 2), sw.finish()  # both workers in a run
    sw.track()
    assert len(sw.seen) >= 3  # two workers and the resource tracker
    sw.proc.kill()
    sw.finish()
    assert sw.survivors(timeout=15.0) == []
    assert sw.temp_logs() == []
    assert leaked_sems(sems) == set()


@pytest.mark.slow
def test_a_worker_killed_mid_run_is_that_runs_error_row_and_its_log_is_removed(tmp_path, sweeper):
    """A worker SIGKILLed (as by the OOM killer) during a run: that run is an error row naming
    the signal, its temporary log is removed at once, a new worker takes the rest and every
    other run is done. On af4ecec the broken pool re-ran it (and the other run in flight),
    recorded no error, and left the dead run's temporary log behind."""
    sems = sem_entries()
    out = tmp_path / "out"
    sw = sweeper(str(long_sweep(tmp_path, 6, 6.0)), "--out", str(out), "--workers", "2")
    victim: list[tuple[psutil.Process, Path]] = []

    def a_worker_writing_a_log() -> bool:
        for p in list(sw.seen.values()):
            with contextlib.suppress(psutil.Error):
                for f in p.open_files():
                    if f.path.endswith(".mcap") and Path(f.path).is_relative_to(sw.tmp):
                        victim.append((p, Path(f.path)))
                        return True
        return False

    assert sw.until(a_worker_writing_a_log), sw.finish()
    proc, log = victim[0]
    run = int(log.stem.split("-")[1])
    proc.send_signal(signal.SIGKILL)
    assert sw.until(lambda: not log.exists(), timeout=60) or not log.exists()
    stdout, stderr = sw.finish()
    assert sw.proc.returncode == 1 and "Traceback" not in stderr, stderr
    header, rows = csv_rows(out.with_suffix(".csv"))
    assert [int(r["run"]) for r in rows] == list(range(6))
    dead = rows[run]
    assert "WorkerDied" in dead["error"] and "killed by SIGKILL" in dead["error"], dead
    assert dead["stable"] == "False"
    assert all(r["stable"] == "True" and r["error"] == "" for i, r in enumerate(rows) if i != run)
    assert f"errors: 1 (first, run {run}: WorkerDied" in stdout
    assert sw.survivors() == [] and sw.temp_logs() == []
    assert leaked_sems(sems) == set()


@pytest.mark.slow
def test_a_disk_that_fills_mid_sweep_loses_no_finished_row(tmp_path, sweeper):
    """The rows are in the CSV as the runs finish: a disk that fills under the sweep stops it
    with one line saying how many rows are safe, and the CSV holds exactly those, whole. On
    af4ecec the CSV was written only at the end, and a full disk lost every row."""
    sems = sem_entries()
    with small_disk(tmp_path / "disk", "1m") as disk:
        out = disk / "out"
        sw = sweeper(str(long_sweep(tmp_path, 30, 1.0)), "--out", str(out), "--workers", "2")
        path = out.with_suffix(".csv")

        def rows_written() -> bool:
            with contextlib.suppress(OSError):
                return len(path.read_text().splitlines()) >= 3
            return False

        assert sw.until(rows_written, timeout=240), "no row in the CSV while the sweep runs"
        fill(disk / "filler")
        stdout, stderr = sw.finish()
        assert sw.proc.returncode == 1 and "Traceback" not in stderr, stderr
        lines = stderr.splitlines()
        assert len(lines) == 1, stderr
        want = re.compile(
            rf"rtht sweep: {re.escape(str(path))}: No space left on device: the "
            rf"sweep stopped; (\d+) of 30 runs are safe in {re.escape(str(path))}"
        )
        m = want.fullmatch(lines[0])
        assert m, lines[0]
        header, rows = csv_rows(path)
        assert len(rows) == int(m.group(1)) >= 2
        assert len({r["run"] for r in rows}) == len(rows) and int(m.group(1)) < 30
        assert all(r["stable"] == "True" and r["tracking.nrms_pct"] for r in rows)
        assert not out.with_suffix(".parquet").exists()
        assert sorted(p.name for p in disk.iterdir()) == ["filler", "out.csv"]  # no temp file
        assert sw.survivors() == [] and sw.temp_logs() == []
    assert leaked_sems(sems) == set()


@pytest.mark.slow
def test_the_free_space_check_counts_what_the_sweep_will_write(tmp_path, sweeper, capsys):
    """Before any run: the free bytes (statvfs) against the rows and the logs the sweep will
    write. On af4ecec the check only created a file, which a full tmpfs still allows; the
    rows were then lost at the end."""
    with small_disk(tmp_path / "disk", "200k") as disk:
        fill(disk / "filler")
        out = disk / "out"
        one = long_sweep(tmp_path, 1, 1.0, "one")
        assert main(["sweep", str(one), "--out", str(out), "--workers", "1", "--quiet"]) == 2
        err = capsys.readouterr().err
        assert re.fullmatch(
            rf"rtht: error: {re.escape(str(disk))}: 0 B free, the sweep needs "
            r"about \S+ kB there \(rows \S+ kB\): not started\n",
            err,
        ), err
        assert not out.with_suffix(".csv").exists()
        (disk / "filler").unlink()
        # 100 rows: 100 x 3 x 1 kB and the margin, over the 200 kB disk
        many = long_sweep(tmp_path, 100, 1.0, "many")
        assert main(["sweep", str(many), "--out", str(out), "--dry-run"]) == 0
        capsys.readouterr()
        assert main(["sweep", str(many), "--out", str(out), "--quiet"]) == 2
        rows = 100 * ROW_BYTES * TABLE_COPIES + TABLE_MARGIN  # 373 kB
        err = capsys.readouterr().err
        assert f"the sweep needs about {rows / 1e3:.3g} kB there (rows {rows / 1e3:.3g} kB)" in err
        # kept logs: one 41.2 s run at 4096 Hz, its records uncompressed and the fixed part
        full_run = tmp_path / "full.yaml"
        full_run.write_text(
            yaml.safe_dump({"scenario": str(CASE1), "set": {"test.duration": 41.2}})
        )
        logs = disk / "logs"
        argv = ["sweep", str(full_run), "--out", str(tmp_path / "o"), "--keep-logs", str(logs)]
        assert main([*argv, "--quiet"]) == 2
        err = capsys.readouterr().err
        sc = load_scenario(CASE1)
        bound = log_bytes_bound(cycle_count(41.2, 1 / 4096), rig_layout(sc.test, sc.rig))
        assert bound > 50e6  # 55.5 MB of records and 16.8 MB
        assert f"rtht: error: {logs}: " in err and f"(kept logs {bound / 1e6:.3g} MB)" in err, err
        assert not (tmp_path / "o.csv").exists()


def stiff_sweep(tmp_path: Path) -> Path:
    """Two runs, the second with an actuator too stiff for the rig's RK4 step: it validates
    as a scenario, and only building the rig (check_run) refuses it."""
    path = tmp_path / "stiff.yaml"
    path.write_text(yaml.safe_dump({
        "name": "stiff",
        "scenario": str(SCENARIOS / "sdof-boucwen-elcentro.yaml"),
        "parameters": {"bw": {"values": [20.0, 1.0e5]}},
        "set": {"test.duration": 0.1, "rig.sim.interface_actuator.bandwidth": "bw"},
    }))  # fmt: skip
    return path


def test_a_run_rtht_sim_would_refuse_is_refused_by_the_dry_run(tmp_path, capsys):
    """The plan runs check_run, the one validation path: an actuator too stiff for the rig's
    RK4 step validates as a scenario, and only building the rig refuses it (at af4ecec the
    dry run counted it as a run to do, and the run itself then failed)."""
    path = stiff_sweep(tmp_path)
    assert main(["sweep", str(path), "--dry-run"]) == 1  # one run refused
    dry = capsys.readouterr().out
    assert "2 runs" in dry and "refused: 1" in dry, dry
    assert "too stiff" in dry, dry


def test_a_run_rtht_sim_would_refuse_is_that_runs_error_row(tmp_path, capsys):
    """Without --dry-run the check runs in the worker, before its run: the refused run is an
    error row naming the cause, the other runs."""
    path = stiff_sweep(tmp_path)
    out = tmp_path / "res" / "stiff"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--quiet"]) == 1
    with open(tmp_path / "res" / "stiff.csv") as f:
        rows = list(csv.DictReader(f))
    assert [bool(r["error"]) for r in rows] == [False, True], rows
    assert "too stiff" in rows[1]["error"]
