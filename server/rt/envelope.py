"""What the real-time worker sends the server over its pipe: one typed message per kind.

The loop and the worker emit these (``emit(TickOut(snapshot))``); the supervisor's pump
receives them and dispatches by type (``match``), not on a kind string. Each is small and
pickled whole (a message up to the pipe's atomic size is written at once or dropped and
counted, ``worker.PipeEmitter``).

================  ===========================================================================
message           what
================  ===========================================================================
:class:`TickOut`  a tick's snapshot (every tick up to ``SNAPSHOT_HZ_MAX``, above every n-th)
:class:`StatsOut` every tick's :class:`~server.rt.protocol.StatsRow`, in batches, at any rate
:class:`FbgOut`   the interrogator's samples as received (for the recording's ``/fbg/raw``)
:class:`Reply`    the loop's answer to a command (``server.rt.protocol.Reply``)
:class:`EventOut` an event (:class:`Event`: its kind an ``EventKind`` or a state's name)
:class:`DevicesOut`  what the devices said of themselves after a reopen
:class:`ReadyOut` the worker is up: the loop's rate, the devices' information
:class:`FatalOut` the worker could not start (why)
:class:`ExitOut`  the worker ends: its pipe's drops, the ticks it ran
================  ===========================================================================
"""

from dataclasses import dataclass
from enum import StrEnum
from typing import Any, ClassVar, NotRequired

from typing_extensions import TypedDict

from server.rt.protocol import JsonObject, Reply, Snapshot, StatsRow

__all__ = [
    "DevicesOut",
    "Event",
    "EventOut",
    "ExitOut",
    "FatalOut",
    "FbgOut",
    "LoopMessage",
    "OutKind",
    "ReadyOut",
    "StatsOut",
    "TickOut",
    "kind_of",
    "payload_of",
]


class OutKind(StrEnum):
    """A message's kind, for logs and tests (the pump dispatches on the type)."""

    TICK = "tick"
    STATS = "stats"
    FBG = "fbg"
    REPLY = "reply"
    EVENT = "event"
    DEVICES = "devices"
    READY = "ready"
    FATAL = "fatal"
    EXIT = "exit"


class Event(TypedDict):
    """An event as the loop sends it (and ``server.messages.EventMessage`` records it)."""

    kind: str  # an EventKind, or a LoopState's name for a state change
    message: str
    severity: str  # info | warning | error
    stamp_ns: int
    cause: NotRequired[str]  # a stop's or fault's InterlockCause
    utc: NotRequired[str]  # the console's wall-clock stamp (ISO 8601, ms, Z), added on receipt
    operator: NotRequired[str]  # who held control when it came (name and id), added on receipt


@dataclass(frozen=True, slots=True)
class TickOut:
    kind: ClassVar[OutKind] = OutKind.TICK
    snapshot: Snapshot


@dataclass(frozen=True, slots=True)
class StatsOut:
    kind: ClassVar[OutKind] = OutKind.STATS
    rows: list[StatsRow]


@dataclass(frozen=True, slots=True)
class FbgOut:
    """Raw samples: ``sequence``, ``sample_stamp_ns`` (u64) and ``wavelengths_nm`` (nm), one
    entry per sample, as lists or (more than 10 samples) numpy arrays."""

    kind: ClassVar[OutKind] = OutKind.FBG
    tick: int
    stamp_ns: int
    sequence: Any
    sample_stamp_ns: Any
    wavelengths_nm: Any


@dataclass(frozen=True, slots=True)
class EventOut:
    kind: ClassVar[OutKind] = OutKind.EVENT
    event: Event


@dataclass(frozen=True, slots=True)
class DevicesOut:
    kind: ClassVar[OutKind] = OutKind.DEVICES
    info: JsonObject


@dataclass(frozen=True, slots=True)
class ReadyOut:
    kind: ClassVar[OutKind] = OutKind.READY
    rate_hz: float
    devices: JsonObject


@dataclass(frozen=True, slots=True)
class FatalOut:
    kind: ClassVar[OutKind] = OutKind.FATAL
    error: str


@dataclass(frozen=True, slots=True)
class ExitOut:
    kind: ClassVar[OutKind] = OutKind.EXIT
    drops: int
    ticks: int


LoopMessage = (
    TickOut | StatsOut | FbgOut | Reply | EventOut | DevicesOut | ReadyOut | FatalOut | ExitOut
)


def kind_of(msg: LoopMessage) -> OutKind:
    """A message's kind (a :class:`Reply` is ``reply``)."""
    return OutKind.REPLY if isinstance(msg, Reply) else msg.kind


def payload_of(msg: LoopMessage) -> Any:
    """What a message carries, as plain data: the snapshot, the event, the reply, … (for
    tests and logs that look at the stream as (kind, payload) pairs)."""
    match msg:
        case TickOut(snapshot=s):
            return s
        case StatsOut(rows=rows):
            return {"rows": rows}
        case EventOut(event=ev):
            return ev
        case DevicesOut(info=info):
            return info
        case Reply():
            return msg
        case FbgOut():
            return {
                "tick": msg.tick,
                "stamp_ns": msg.stamp_ns,
                "sequence": msg.sequence,
                "sample_stamp_ns": msg.sample_stamp_ns,
                "wavelengths_nm": msg.wavelengths_nm,
            }
        case ReadyOut():
            return {"rate_hz": msg.rate_hz, "devices": msg.devices}
        case FatalOut(error=e):
            return {"error": e}
        case ExitOut():
            return {"drops": msg.drops, "ticks": msg.ticks}
