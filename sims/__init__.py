"""Physics of simulated rigs, independent of rtht and hal.

The "truth" that tests compare the controller against is computed here, with no import of the
controller's own code: actuators, the physical specimen, the emulated (whole) system and sensor
noise.

The names below are loaded on first use, so that ``sims.reference`` (the reference rig's
parameters, which rtht's config reads for its defaults) costs no numpy/scipy import.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sims.rig import Actuator, EmulatedPart, Noise, SimulatedRig, Specimen, build_rig

__all__ = ["Actuator", "EmulatedPart", "Noise", "SimulatedRig", "Specimen", "build_rig"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from sims import rig

        return getattr(rig, name)
    raise AttributeError(f"module 'sims' has no attribute {name!r}")
