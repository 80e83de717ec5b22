"""``direct``: no compensation, the command is the model's next displacement (the baseline
the compensators are compared against)."""

from __future__ import annotations

from typing import Literal

from rtht.control.base import Controller, LawSettings, Stage


class DirectControl(LawSettings):
    """``direct``: no compensation, the command is the model's next displacement."""

    kind: Literal["direct"]
    stages: list[Stage] = []


class DirectController(Controller):
    """No compensation: the command is the numerical model displacement."""

    settings_model = DirectControl

    def command(self, x_num, x_meas, r1, r1_next, x_next, v_next, a_next=0.0):  # noqa: D102
        return x_next
