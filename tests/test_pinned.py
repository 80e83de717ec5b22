"""Today's results, pinned before the seams redesign moves code (issue 9): every paper
scenario's metrics, and a log written by the version-1 code, which must keep replaying to the
same metrics. The pins are written by tests/fixtures/make_pins.py, by hand, only for a change
of result that its commit explains."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

FIXTURES = Path(__file__).resolve().parent / "fixtures"
SCENARIOS = Path(__file__).resolve().parents[1] / "sims" / "scenarios"
PINNED = json.loads((FIXTURES / "scenario-metrics.json").read_text())
REL = 1e-9  # the runs are deterministic (seeded noise): equal but for summation order


def assert_same(got, want, where: str = "") -> None:
    if isinstance(want, dict):
        assert isinstance(got, dict) and set(got) == set(want), (where, got, want)
        for key in want:
            assert_same(got[key], want[key], f"{where}.{key}")
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), (where, got, want)
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            assert_same(g, w, f"{where}[{i}]")
    elif isinstance(want, float) and not isinstance(want, bool):
        if math.isnan(want):
            assert math.isnan(got), where
        else:
            assert got == pytest.approx(want, rel=REL, abs=1e-15), where
    else:
        assert got == want, where


def test_the_pins_cover_every_scenario():
    assert sorted(PINNED) == sorted(p.stem for p in SCENARIOS.glob("fig*.yaml"))


@pytest.mark.slow
@pytest.mark.parametrize("stem", sorted(PINNED))
def test_every_scenario_gives_its_pinned_metrics(tmp_path, stem):
    from rtht.config import load_scenario
    from rtht.replay.loader import load
    from rtht.replay.report import run_metrics
    from rtht.runner import run_fast

    out = tmp_path / f"{stem}.mcap"
    run_fast(load_scenario(SCENARIOS / f"{stem}.yaml"), out)
    got = json.loads(json.dumps(run_metrics(load(out))))
    assert_same(got, PINNED[stem], stem)


def test_a_version_1_log_replays_to_its_pinned_metrics():
    import sys

    sys.path.insert(0, str(FIXTURES))
    from make_pins import V1_LOG, replay_metrics

    want = json.loads((FIXTURES / "v1-replay-metrics.json").read_text())
    got = replay_metrics(V1_LOG)
    assert got["cycles"] == 2000 and got["complete"]
    assert_same(got, want, "v1")
