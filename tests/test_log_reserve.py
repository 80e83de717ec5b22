"""The log's reserve (issue 21, item 7): on a disk that fills mid-test, the fault ramp, the hold
and the closing summary are in the log. Real tmpfs filesystems (mounted here; root needed),
a real writer, a real ``rtht serve`` whose disk another writer fills."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import numpy as np
import pytest
from daemon_util import SINE_TEST, Served, assert_safe, log_of
from disk_util import fill, small_disk
from test_log import CYCLE, LAYOUT, METADATA, MODEL, SIM, cycle_values, model_values, sim_values

from rtht.log.reader import open_log
from rtht.log.schema import CDR_HEADER
from rtht.log.writer import LogWriter, reserve_bytes
from rtht.safety import State


@pytest.fixture
def disk(tmp_path: Path):
    with small_disk(tmp_path / "disk") as mnt:
        yield mnt


def allocated(path: Path) -> int:
    return os.stat(path).st_blocks * 512


def test_a_writer_on_a_full_disk_writes_the_rest_into_its_reserve(disk: Path) -> None:
    row = cycle_values(1)[0][1:]
    mod = MODEL.struct.pack(CDR_HEADER, *model_values(1)[0])
    sim = SIM.struct.pack(CDR_HEADER, *sim_values(1)[0])

    def cyc(i: int) -> bytes:
        return CYCLE.struct.pack(CDR_HEADER, i, *row)
    reserve = reserve_bytes(LAYOUT, 1000.0, seconds=5.0)
    w = LogWriter(disk / "t.mcap", METADATA, LAYOUT, reserve=reserve)
    assert w.reserved and allocated(disk / "t.mcap") >= reserve
    for i in range(2000):
        w.write_record(i, cyc(i), mod, sim)
    w.flush()
    fill(disk / "filler")
    assert not w.disk_full
    for i in range(2000, 2500):  # half a second into the reserve: it can no longer be renewed
        w.write_record(i, cyc(i), mod, sim)
    w.flush()  # the disk is full, and the writer says so
    assert w.disk_full
    for i in range(2500, 6000):  # 3.5 s more at 1 kHz: the ramp, the hold
        w.write_record(i, cyc(i), mod, sim)
        if i % 500 == 0:
            w.flush()
    w.event(6000, 4, "fault.log_disk", "log disk full")
    w.close()  # the summary too
    log = open_log(disk / "t.mcap")
    assert log.complete and log.cycles.size == 6000, log.error
    np.testing.assert_array_equal(log.cycles["seq"], np.arange(6000))
    # What is left of the reserve went back to the disk.
    assert allocated(disk / "t.mcap") < os.path.getsize(disk / "t.mcap") + (1 << 20)


def test_no_room_for_the_reserve_is_no_log(disk: Path) -> None:
    fill(disk / "filler")
    with pytest.raises(OSError) as exc:
        LogWriter(disk / "t.mcap", METADATA, LAYOUT, reserve=8 << 20)
    assert exc.value.errno == errno.ENOSPC
    assert not (disk / "t.mcap").exists()


@pytest.mark.slow
def test_a_disk_that_fills_mid_test_keeps_the_fault_ramp_in_the_log(tmp_path, disk) -> None:
    """The issue: free space was checked at start but not reserved, so the ramp to hold
    after a full disk was not in the log (it ended at the last flush before the disk
    filled). Now the log is complete and ends on the ramp to hold, the cause in it."""
    d = Served(tmp_path, log_dir=disk / "logs")
    try:
        d.start({**SINE_TEST, "duration": 20.0})
        d.wait_cycles(1500)
        fill(disk / "filler")
        st = d.wait_ended()
        assert st["state"] == "fault-stop", st
        assert st["fault"].startswith("fault.log_disk") and "disk full" in st["fault"], st
        assert st["recovery_log"] is None
        log = log_of(st)
        assert log.complete, log.error  # footer, summary and every CRC: it fit the reserve
        names = [e["name"] for e in log.events]
        assert "fault.log_disk" in names, names
        abort = next(e for e in log.events if e["name"] == "command.abort")
        assert "log disk full" in abort["details"]["cause"], abort
        # The records after the abort: the fault ramp, then hold at the hold command.
        assert_safe(log, "fault-stop", "command.abort")
        t_abort = (abort["t_ns"] - log.t0_ns) * 1e-9
        after = log.cycles[log.cycles["t"] > t_abort + 0.01]
        assert after.size > 0 and (after["state"] == State.FAULT_STOP).all()
        assert st["counters"]["cycles"] < 20_000  # ramped to hold, not run to the end
    finally:
        assert d.close() == 0, d.stderr()
