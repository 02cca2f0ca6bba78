"""The drive roles' neutral vocabulary, apart from any backend: a drive's power state (the
CiA 402 state machine's names, which every backend reports in) and one axis's feedback in
Tendril's units."""

from __future__ import annotations

import enum
from dataclasses import dataclass

__all__ = ["AxisFeedback", "State"]


class State(enum.Enum):
    NOT_READY = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP = "quick stop active"
    FAULT_REACTION = "fault reaction active"
    FAULT = "fault"


@dataclass(frozen=True)
class AxisFeedback:
    """The newest TPDO1 of one drive, in Tendril's units."""

    name: str
    state: State
    statusword: int
    position_mm: float
    tension_N: float  # tendon axes: from torque actual; insertion: force-free estimate 0
    stamp_ns: int  # when the TPDO arrived (monotonic)
