"""Shared by the HAL tests: a backend configured and activated for the length of a block."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import yaml

from hal import HardwareInterface

REPO = Path(__file__).resolve().parents[1]


@contextmanager
def activated(backend: HardwareInterface) -> Iterator[HardwareInterface]:
    """Configure and activate ``backend``; close it (its bus released) after, whatever happens."""
    try:
        backend.configure()
        backend.activate()
        yield backend
    finally:
        backend.close()


def virtual_can_rig(sim: dict, **can: object) -> dict:
    """The shipped virtual CAN rig (can-emulated) playing this ``sim`` section, with the CAN
    section's keys updated."""
    data = yaml.safe_load((REPO / "deploy" / "rig-can-virtual.yaml").read_text())
    data["can"]["dbc"] = str(REPO / "deploy" / "can" / "rtht-rig.dbc")
    data["can"].update(can)
    return {**data, "sim": sim}
