"""Shared by the HAL tests: a backend configured and activated for the length of a block."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from hal import HardwareInterface


@contextmanager
def activated(backend: HardwareInterface) -> Iterator[HardwareInterface]:
    """Configure and activate ``backend``; close it (its bus released) after, whatever happens."""
    try:
        backend.configure()
        backend.activate()
        yield backend
    finally:
        backend.close()
