"""The drive roles' neutral vocabulary, apart from any backend: a drive's power state (the
CiA 402 state machine's names, which every backend reports in) and one axis's feedback in
Tendril's units."""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Annotated, Any

from pydantic import Field
from typing_extensions import TypedDict

__all__ = ["AxisFeedback", "State", "TrustCounters"]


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


def _d(text: str) -> Any:
    return Field(description=text)


class TrustCounters(TypedDict):
    """What the receivers dropped as not to be trusted, since the devices opened (once a
    second in the telemetry; ``GET /api/stats``)."""

    fbg_foreign: Annotated[int, _d("FBG datagrams from another sender than the set one")]
    fbg_implausible: Annotated[
        int, _d("samples with a grating outside its window (that station dropped)")
    ]
    fbg_unused: Annotated[
        int, _d("of them, samples not used (no station left, or a bad temperature grating)")
    ]
    fbg_resyncs: Annotated[int, _d("sequence jumps taken up after consistent samples")]
    fbg_malformed: Annotated[int, _d("datagrams that did not parse")]
    fbg_peaks_missing: Annotated[
        int, _d("gratings with no interrogator peak in their window (a dropout)")
    ]
    fbg_peaks_extra: Annotated[int, _d("interrogator peaks in no grating's window")]
    fbg_peaks_ambiguous: Annotated[
        int, _d("gratings with two or more peaks in their window (dropped)")
    ]
    fbg_reconnects: Annotated[int, _d("the interrogator's stream opened again after a drop")]
    can_foreign: Annotated[int, _d("CAN frames from another sender than the bus peer")]
