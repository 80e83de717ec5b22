"""What every backend's settings model is built from: a frozen pydantic model that refuses
unknown keys, and the number types of the rig files (SI units, finite).

A backend declares its model as ``settings_model`` (see :class:`hal.base.HardwareInterface`);
rtht validates the rig file's section for that backend with it, and the backend receives the
validated section as a plain mapping with every default filled in, so a default lives in the
model and nowhere else.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

PositiveFloat = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
FilePath = Annotated[str, Field(min_length=1, pattern=r"^[^\x00]*$")]  # no NUL: open() refuses it


class Settings(BaseModel):
    """Base of every settings model: frozen, unknown keys refused (a typo is an error)."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class NoSettings(Settings):
    """The settings of a backend that has none: an empty section (or none at all)."""
