"""Every wire message, defined once as a pydantic model: the OpenAPI schema, the JSON schemas
of the MCAP channels and the browser's expectations all come from these (a test checks the
recorded schemas are these models' schemas).

Units at this edge: mm, mm/s, s, N; angles in degrees. Planar points are ``[x, z]`` in the
base frame (the testbed's bending plane).
"""

from __future__ import annotations

from typing import (
    Annotated,
    Any,
    Literal,
    NotRequired,
    Required,
    get_args,
    get_origin,
    get_type_hints,
)

from pydantic import BaseModel, ConfigDict, Field, create_model
from pydantic.fields import FieldInfo

from server.rt.protocol import PhaseTimes, Snapshot, TrustCounters
from server.run_summary import RunSummary

__all__ = [
    "REPLAY_HZ_MIN",
    "CommandRecord",
    "CommandReply",
    "ControllerBody",
    "EventMessage",
    "FbgRaw",
    "FbgSample",
    "InsertionBody",
    "LoopStats",
    "ModeBody",
    "ObstacleBody",
    "PhaseTimes",
    "ReplayFrameBody",
    "SessionInfo",
    "StateResponse",
    "Telemetry",
    "TrajectoryBody",
    "TrustCounters",
]

# strict: a JSON number only (false is not 0.0, "3" is not 3.0; an integer is a number)
Finite = Annotated[float, Field(allow_inf_nan=False, strict=True)]
#: the slowest replay asked for (frames a second): a frame every 100 s (a rate of 5e-324 Hz
#: overflowed the frame step, a 500)
REPLAY_HZ_MIN = 0.01
Dwell = Annotated[
    float, Field(allow_inf_nan=False, strict=True, ge=0, le=60, description="s, 0 … 60")
]
Coordinate = Annotated[float, Field(allow_inf_nan=False, strict=True, ge=-10_000.0, le=10_000.0)]
PointXZ = Annotated[
    list[Coordinate], Field(min_length=2, max_length=2, description="[x, z] in mm, |·| ≤ 10 m")
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ModeBody(_Strict):
    mode: Literal["ol", "cl", "cl-noa"] = Field(
        description="open loop, closed loop, or closed loop without obstacle avoidance"
    )


class TrajectoryBody(_Strict):
    waypoints_mm: list[PointXZ] = Field(min_length=2, max_length=200)
    kind: Literal["spline", "polyline"] = "spline"
    speed_mm_per_s: Finite = Field(gt=0, le=100, default=5.0)
    dwell_s: tuple[Dwell, Dwell] = (1.0, 1.0)


class ObstacleBody(_Strict):
    shape: Literal["circle"] = "circle"
    center_mm: PointXZ
    radius_mm: Finite = Field(gt=0, le=500)
    velocity_mm_per_s: PointXZ = Field(default_factory=lambda: [0.0, 0.0])
    name: str = Field(default="", max_length=64)


class ControllerBody(_Strict):
    """The steering controller's tunables (eqs. 16, 41); the rest of the settings stay."""

    gain_per_s: Finite = Field(gt=0, le=200, description="tracking gain K of eq. (16), 1/s")
    avoidance_speed_mm_per_s: Finite = Field(
        gt=0, le=5000, default=500.0, description="v_m of eq. (41), mm/s"
    )
    avoidance_distance_mm: Finite = Field(
        gt=0, le=100, default=5.0, description="threshold distance ε of eq. (41), mm"
    )


class InsertionBody(_Strict):
    insertion_mm: Finite


class ReplayFrameBody(_Strict):
    uid: str = Field(min_length=1, max_length=64)
    index: int | None = Field(default=None, ge=0)
    hz: Finite = Field(default=30.0, ge=REPLAY_HZ_MIN, le=100)


class CommandReply(BaseModel):
    ok: bool
    state: str
    data: dict[str, object] = Field(default_factory=dict)
    allowed_ops: list[str] = Field(
        default_factory=list, description="the operator commands taken after this one"
    )


class LoopStats(BaseModel):
    """One per tick (channel ``/loop/stats``), at any rate (``/loop/tick``'s snapshots are
    decimated above 100 Hz): the timing, the state, and what Table II is computed from."""

    tick: int
    stamp_ns: int
    period_ms: float
    exec_ms: PhaseTimes
    overruns: int
    fbg_age_ms: float
    state: str | None = None
    mode: str | None = None
    t_run_s: float | None = None
    busy_ms: float | None = None
    reference_mm: list[float] | None = Field(None, description="the path's point (x, z), mm")
    measured_tip_mm: list[float] | None = Field(None, description="the FBG-measured tip (x, z), mm")
    obstacle_distance_mm: float | None = None
    dropped_messages: int | None = Field(
        None, description="messages to the server the loop dropped so far (its pipe full)"
    )


class FbgSample(BaseModel):
    """One interrogator sample as received."""

    sequence: int = Field(description="the interrogator's sample sequence number")
    stamp_ns: int = Field(description="the interrogator's stamp (ns)")
    wavelengths_nm: list[float | None] = Field(
        description="every grating's Bragg wavelength (nm), then the temperature reference"
        " grating's if there is one; null: an interrogator's peaks gave the grating none"
        " (no peak in its window, or two)"
    )


class FbgRaw(BaseModel):
    """Every interrogator sample the loop took since its previous message, as received
    (channel ``/fbg/raw``, full rate: the interrogator's, not the loop's), oldest first; a
    tick's samples may span several messages (25 each for 13 gratings, see
    ``server.rt.loop.FBG_RAW_BYTES``). The loop sends them in columns; the recording stores
    one object per sample (viewers read no arrays of arrays)."""

    tick: int = Field(description="the loop tick that drained them")
    stamp_ns: int = Field(description="that tick's start (monotonic ns)")
    samples: list[FbgSample]


class CommandRecord(BaseModel):
    """An operator command as the console received it (channel ``/commands``)."""

    op: str
    client: str = Field(description="the client that sent it (empty: none given)")
    args: str = Field(description="its arguments, as JSON text")


def _model_of(td: Any, name: str) -> type[BaseModel]:
    """A pydantic model with the fields of TypedDict ``td`` (its not-required ones optional,
    ``None`` when absent), for the OpenAPI, the recording's schema and validation."""
    fields: dict[str, Any] = {}
    for key, hint in get_type_hints(td, include_extras=True).items():
        if get_origin(hint) in (NotRequired, Required):
            hint = get_args(hint)[0]
        base, desc = hint, None
        if get_origin(hint) is Annotated:
            base, *meta = get_args(hint)
            desc = next((m.description for m in meta if isinstance(m, FieldInfo)), None)
        if key in td.__required_keys__:
            fields[key] = (base, Field(description=desc))
        else:
            fields[key] = (base | None, Field(None, description=desc))
    model: type[BaseModel] = create_model(name, __doc__=td.__doc__, **fields)
    return model


#: the telemetry message: the loop's :class:`~server.rt.protocol.Snapshot`, as a model
Telemetry = _model_of(Snapshot, "Telemetry")


class EventMessage(BaseModel):
    """Lifecycle changes, commands, faults (channel ``/events``)."""

    kind: str
    message: str
    severity: Literal["info", "warning", "error"] = "info"
    stamp_ns: int = 0
    utc: str = Field("", description="when, UTC (ISO 8601, ms)")
    operator: str = Field(
        "", description="who held control when it came: the operator's name and client id"
    )
    cause: str = Field(
        "",
        description="a stop's or fault's cause, for software (server.rt.protocol.InterlockCause;"
        " loop_exit: the loop process ended)",
    )


class SessionInfo(BaseModel):
    uid: str
    file: str
    operator: str
    start_time: str
    stop_time: str | None = None
    exit_status: str | None = None
    reason: str | None = None
    size_bytes: int = 0
    active: bool = False
    run_summary: RunSummary | None = Field(
        None, description="the run's summary at done or stopped (server.run_summary)"
    )


class StateResponse(BaseModel):
    state: str
    reason: str
    cause: str | None = Field(
        None,
        description="stopped or fault: why, for software (server.rt.protocol.InterlockCause; "
        "loop_exit: the loop process is gone)",
    )
    mode: str
    loop_alive: bool
    controller: str | None
    controller_name: str | None = Field(
        None, description="the controlling client's operator name with its id, if it gave one"
    )
    session: str | None
    rate_hz: float
    allowed_ops: list[str] = Field(
        default_factory=list,
        description="the operator commands taken now (by their WebSocket op); the page enables "
        "its controls by it",
    )
    telemetry: Snapshot | None = None
