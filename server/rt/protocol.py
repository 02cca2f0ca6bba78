"""The loop's contract with the server, in one module: its states and their transitions, the
commands it takes and the states it takes each in, its replies with their codes, its
interlocks, and the snapshot of one tick (docs/architecture.md, "Lifecycle").

Everything here crosses the worker's pipe (pickled) and is decided on by code, never by the
text of a message: a refusal carries a :class:`Refusal` code, an interlock an
:class:`InterlockCause`, a state is a :class:`LoopState`.

:class:`Snapshot` is the one definition of a tick snapshot's fields. The loop builds it (mypy
checks every key it writes against it); the telemetry message's model
(:data:`server.messages.Telemetry`), the recording's ``/loop/tick`` schema, the replay's keys
and the page's JSDoc typedef (``web/js/telemetry.js``, ``python -m server.typedefs``) are all
made from it, and ``tests/test_typedefs.py`` fails when one of them drifts.
"""

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Annotated, Any, ClassVar, Literal, NotRequired

from pydantic import Field
from typing_extensions import TypedDict

from core.contact import ExternalLoads
from core.controller import Mode
from core.obstacles import Obstacle
from core.params import ControlSettings
from core.planner import JointPlan
from core.trajectory import TimedPath
from drivers.types import TrustCounters

#: a JSON object whose fields its producer documents (a command's answer, a request body
#: before its model checks it, a device's self-description): values are ``object``, so a
#: reader narrows what it reads; the structured data after the pipe are TypedDicts
#: (:class:`Snapshot`, :class:`StatsRow`, ``envelope.Event``), never this
JsonObject = dict[str, object]

__all__ = [
    "COMMANDS",
    "OP_STATES",
    "RATE_RANGE_HZ",
    "SNAPSHOT_HZ_MAX",
    "TRANSITIONS",
    "Arm",
    "Command",
    "EventKind",
    "Home",
    "Interlock",
    "InterlockCause",
    "JsonObject",
    "LoopLimits",
    "LoopState",
    "PhaseTimes",
    "Refusal",
    "Reply",
    "Snapshot",
    "StatsRow",
    "Straighten",
    "TrustCounters",
    "command_for",
]


class LoopState(StrEnum):
    """The loop's lifecycle (as ros2_control's): see :data:`TRANSITIONS`."""

    IDLE = "idle"
    ARMED = "armed"
    RUNNING = "running"
    DONE = "done"
    STOPPED = "stopped"
    FAULT = "fault"


S = LoopState
#: every state the loop may go to from each (the loop checks each change against this)::
#:
#:     idle ──arm──► armed ──start──► running ──pause──► armed (trajectory time kept)
#:     idle ──straighten──► armed (phase straighten) ──the FBG straight──► idle
#:     idle ──relax or jog──► armed (phase relax, jog) ──there──► idle
#:     running ──the path and its last dwell done──► done (the final pose held)
#:     armed / running / done ──stop or a heartbeat/contact interlock──► stopped
#:     any ──an interlock or a device fault──► fault (drives disabled)
#:     stopped / fault / done ──reset──► idle
TRANSITIONS: dict[LoopState, frozenset[LoopState]] = {
    S.IDLE: frozenset({S.ARMED, S.FAULT}),
    S.ARMED: frozenset({S.IDLE, S.RUNNING, S.STOPPED, S.FAULT}),
    S.RUNNING: frozenset({S.ARMED, S.DONE, S.STOPPED, S.FAULT}),
    S.DONE: frozenset({S.IDLE, S.STOPPED, S.FAULT}),
    S.STOPPED: frozenset({S.IDLE, S.FAULT}),
    S.FAULT: frozenset({S.IDLE}),
}


class Refusal(StrEnum):
    """Why a command was not applied (a reply's ``code``; REST/WS error bodies' ``refusal``)."""

    WRONG_STATE = "wrong_state"  # not taken in this state (OP_STATES)
    STILL_MOVING = "still_moving"  # start while the arm ramp is on its way
    SETTLING = "settling"  # a tare over drifting samples
    UNSTEADY = "unsteady"  # a tare over scattered samples (the shaft moving)
    FAR_FROM_REFERENCE = "far_from_reference"  # a tare's samples far from λ₀, or held back
    NO_FBG = "no_fbg"  # no FBG shape, too few samples, or the data stale
    NOT_STRAIGHT = "not_straight"  # home (a zero) on a shaft the FBG reads bent
    ZERO_MISMATCH = "zero_mismatch"  # arm: the drives' positions and the FBG's bends disagree
    COLLISION = "collision"  # arm: the ramp to the start pose would sweep through an obstacle
    NO_TRAJECTORY = "no_trajectory"  # arm before a path was sent
    OUT_OF_RANGE = "out_of_range"  # a value outside the manipulator's range (insertion)
    INVALID = "invalid"  # a command's value the loop does not take (a mode, the rate)
    REFUSED = "refused"  # any other reason the loop gives
    UNKNOWN_COMMAND = "unknown_command"
    NO_LOOP = "no_loop"  # the loop process is not running (the server's own)
    NO_ANSWER = "no_answer"  # the loop did not answer in time (the server's own)
    NOT_FOUND = "not_found"  # no such session, scenario or obstacle (the console's, 404)
    CANCELLED = "cancelled"  # a stop, a fault or Cancel came while it was in flight (the console's)
    BUSY = "busy"  # a testbed preview is under way (the console's: one at a time)


class EventKind(StrEnum):
    """What an event is about (its ``kind``, decided on by software; the message is for
    people). A state change's event has the state's name instead (``stopped``, ``fault``)."""

    COMMAND = "command"  # a command applied
    COMPLETED = "completed"  # the run's path and dwell are done: the pose is held
    CONTACT = "contact"  # the tip-force estimate says contact (and, info, released)
    PROXIMITY = "proximity"  # the backbone within ε of an obstacle
    OVERLAP = "overlap"  # idle: an obstacle lies over the shaft (move it before arming)
    SENSING = "sensing"  # FBG stations dropped (and back)
    TENSION = "tension"  # a tendon over its limit with the pose held or the drives off
    STRAIGHTENED = "straightened"  # Straighten reached straight on the FBG
    MANUAL = "manual"  # a Relax or a jog done (the tendons at pretension; the stage moved)
    FORCE = "force"  # the tip-force estimate failed and was reset
    DEVICES = "devices"  # the devices reopened after a fault
    SHUTDOWN = "shutdown"  # closing the devices failed at shutdown
    FAULT = "fault"  # the console's: the loop is gone or would not start
    CONFIG = "config"  # a configuration applied or rolled back
    RESET = "reset"  # a new loop started
    CALIBRATION = "calibration"  # a tare or a home stored
    PLAN = "plan"  # the applied path cannot be run any more
    REFUSED = "refused"  # the console's: Apply or Arm refused (why), kept in the log
    SUMMARY = "summary"  # the console's: a run's summary at done or stopped (server.run_summary)
    SESSION = "session"  # a recording started or finished
    CONTROL = "control"  # who holds control


class InterlockCause(StrEnum):
    """Why the loop stopped motion (the stop event's ``cause``)."""

    OPERATOR = "operator"  # a stop command (→ stopped)
    TRACKING_ERROR = "tracking_error"
    TENSION = "tension"  # a tendon *measured* over control.max_tension_N + tension_margin_N
    BEND_RANGE = "bend_range"
    INSERTION_RANGE = "insertion_range"
    CONTACT = "contact"
    TIP_FORCE = "tip_force"  # the tip-force estimate above control.max_tip_force_N
    HEARTBEAT = "heartbeat"
    STALE_FBG = "stale_fbg"
    DEVICE = "device"  # a drive, the bus or the interrogator in fault
    INTERNAL = "internal"  # a tick that failed (a bug, not input)
    LOOP_EXIT = "loop_exit"  # the loop's process ended (the supervisor's event)


#: the causes that leave the drives on with the set-points held (the operator's stop, a lost
#: operator, a contact to back out of); every other one disables them
_HOLDING = frozenset(
    {
        InterlockCause.OPERATOR,
        InterlockCause.HEARTBEAT,
        InterlockCause.CONTACT,
        InterlockCause.TIP_FORCE,
        # held, so that the over-tensioned tendon can be relaxed (drives off would keep it)
        InterlockCause.TENSION,
    }
)


@dataclass(frozen=True)
class Interlock:
    """Why a run was stopped by the loop itself: ``cause`` (decided on), ``message`` (for
    people) and, from the cause, the state it leaves (its severity): ``stopped`` (set-points
    held, drives on) or ``fault`` (drives off)."""

    cause: InterlockCause
    message: str

    @property
    def state(self) -> LoopState:
        return LoopState.STOPPED if self.cause in _HOLDING else LoopState.FAULT


#: the loop rates the worker runs (Hz): below, the interlocks' bounds are coarser than a
#: tick; above, a tick's work does not fit its period on this machine class
RATE_RANGE_HZ = (10.0, 2000.0)


@dataclass(frozen=True)
class LoopLimits:
    """The loop's interlock bounds (the manipulator's own limits come from its config)."""

    max_error_mm: float = 15.0
    stale_ms: float = 50.0
    heartbeat_timeout_s: float = 2.0
    bend_margin_deg: float = 0.5  # at max_bend_deg − margin a bend counts as at its range
    approach_mm_per_s: float = 5.0  # armed: tendon and stage set-points to the start pose
    straighten_timeout_s: float = 30.0  # straighten: stopped when not straight by then


# --- commands --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Command:
    """A command to the loop, applied at the next tick boundary. ``op`` names it on the wire
    (REST path, WebSocket ``op``, the recording's ``/commands``)."""

    op: ClassVar[str] = ""


@dataclass(frozen=True)
class Heartbeat(Command):
    """The operator is there. ``stamp_ns``: when the server took it (``time.monotonic_ns``,
    one clock for every process of the machine), so that the time the command spent queued
    does not lengthen the 2 s timeout; 0: when the loop applies it."""

    op: ClassVar[str] = "heartbeat"
    stamp_ns: int = 0


@dataclass(frozen=True)
class SetMode(Command):
    op: ClassVar[str] = "mode"
    mode: Mode


@dataclass(frozen=True)
class SetTrajectory(Command):
    op: ClassVar[str] = "trajectory"
    path: TimedPath
    plan: JointPlan | None = None


@dataclass(frozen=True)
class SetPlan(Command):
    """The planned joints for the present path, obstacles and start (None: no plan)."""

    op: ClassVar[str] = "plan"
    plan: JointPlan | None = None


@dataclass(frozen=True)
class SetObstacles(Command):
    op: ClassVar[str] = "obstacles"
    obstacles: tuple[Obstacle, ...] = ()


@dataclass(frozen=True)
class SetControl(Command):
    """New controller settings (a scenario's gain, avoidance, limits); not the rate."""

    op: ClassVar[str] = "control"
    control: ControlSettings


@dataclass(frozen=True)
class SetInsertion(Command):
    op: ClassVar[str] = "insertion"
    insertion_mm: float


@dataclass(frozen=True)
class Arm(Command):
    op: ClassVar[str] = "arm"


@dataclass(frozen=True)
class Start(Command):
    op: ClassVar[str] = "start"


@dataclass(frozen=True)
class Pause(Command):
    op: ClassVar[str] = "pause"


@dataclass(frozen=True)
class Stop(Command):
    op: ClassVar[str] = "stop"
    reason: str = ""


@dataclass(frozen=True)
class Reset(Command):
    op: ClassVar[str] = "reset"


@dataclass(frozen=True)
class Home(Command):
    op: ClassVar[str] = "home"


@dataclass(frozen=True)
class Straighten(Command):
    """Idle: bring the shaft straight on the FBG (drives enabled, the bends read off the FBG
    shape driven to zero, insertion held), then back to idle with the drives off: what Home
    needs first."""

    op: ClassVar[str] = "straighten"


@dataclass(frozen=True)
class Relax(Command):
    """Every tendon's set-point to its pretension (the straight pose's pull-in) at
    ``approach_mm_per_s``, the insertion held: the shaft springs back as far as its friction
    lets it. Idle: the drives enabled for it (armed, phase ``relax``), then idle again with
    them off; stopped or done: in that state, the drives holding the tendons at pretension.
    Refused when the way back to straight would sweep the backbone through an obstacle."""

    op: ClassVar[str] = "relax"


@dataclass(frozen=True)
class Jog(Command):
    """Idle: the insertion stage to ``insertion_mm`` at ``approach_mm_per_s`` (armed, phase
    ``jog``; the tendons held where they are), then idle again with the drives off. Refused
    out of the stage's range, or when the move would push the backbone into an obstacle."""

    op: ClassVar[str] = "jog"
    insertion_mm: float


@dataclass(frozen=True)
class Tare(Command):
    op: ClassVar[str] = "tare"


@dataclass(frozen=True)
class SetEnvironment(Command):
    """What the simulated testbed's shaft can touch (any state: the world is not the loop's);
    on hardware it changes nothing and says so."""

    op: ClassVar[str] = "environment"
    loads: ExternalLoads


@dataclass(frozen=True)
class Shutdown(Command):
    """The worker's own: stop the loop, disable the drives, end the process."""

    op: ClassVar[str] = "shutdown"


#: every command the loop takes, by its ``op`` (every class above but the worker's own)
COMMANDS: dict[str, type[Command]] = {
    c.op: c for c in Command.__subclasses__() if c is not Shutdown
}


def command_for(op: str, **args: Any) -> Command:
    """The command ``op`` with ``args``; ``ValueError`` naming what is wrong otherwise."""
    kind = COMMANDS.get(op)
    if kind is None:
        raise ValueError(f"unknown command {op!r}")
    try:
        return kind(**args)
    except TypeError as e:
        raise ValueError(f"{op}: {e}") from None


_EDIT = (S.IDLE, S.ARMED, S.STOPPED, S.DONE)
#: the states each command is taken in (a command not listed is taken in every state: stop,
#: heartbeat, obstacles). The one copy of these rules: the loop enforces it, and ``GET
#: /api/ui`` gives it to the page (``op_states``), which enables its buttons by it.
OP_STATES: dict[str, tuple[LoopState, ...]] = {
    "mode": _EDIT,
    "trajectory": _EDIT,
    "plan": _EDIT,
    "control": (S.IDLE, S.STOPPED),
    "insertion": (S.IDLE,),
    "arm": (S.IDLE,),
    "start": (S.ARMED,),
    "pause": (S.RUNNING,),
    "reset": (S.STOPPED, S.FAULT, S.DONE),
    "home": (S.IDLE,),
    "straighten": (S.IDLE,),
    "relax": (S.IDLE, S.STOPPED, S.DONE),
    "jog": (S.IDLE,),
    "tare": (S.IDLE,),
}
assert set(OP_STATES) <= set(COMMANDS), set(OP_STATES) - set(COMMANDS)


@dataclass(frozen=True)
class Reply:
    """The loop's answer to command ``id``: applied (``ok``, with ``data``), or refused with a
    ``code`` and a ``message`` for people; ``state`` is the loop's after it."""

    id: int
    ok: bool
    state: LoopState
    code: Refusal | None = None
    message: str = ""
    data: JsonObject = field(default_factory=dict)


# --- the snapshot of one tick ------------------------------------------------------------------
class PhaseTimes(TypedDict):
    """A tick's execution time per phase (read, sense, control, write), ms."""

    read: float
    sense: float
    control: float
    write: float


def _d(text: str) -> Any:
    return Field(description=text)


Phase = Literal["ramp", "ready", "paused", "dwell", "path", "done", "straighten", "relax", "jog"]


class Snapshot(TypedDict):
    """The loop's snapshot of one tick (channel ``/loop/tick``; WebSocket ``telemetry``)."""

    tick: int
    stamp_ns: int
    state: LoopState
    reason: str
    mode: Mode
    t_run_s: float
    period_ms: float
    exec_ms: PhaseTimes
    overruns: int
    fbg_age_ms: float
    pull_in_mm: list[float]
    insertion_mm: float
    feedback_mm: list[float]
    tension_feedback_N: list[float]
    measured_xz: NotRequired[list[list[float]]]
    model_xz: NotRequired[list[list[float]]]
    bend_deg: NotRequired[list[float]]
    bend_measured_deg: NotRequired[
        Annotated[list[float], _d("the bends read off the FBG backbone (closed loop), deg")]
    ]
    duration_s: NotRequired[Annotated[float, _d("the run's whole duration (path + dwells)")]]
    ramp_mm_to_go: NotRequired[
        Annotated[
            float, _d("armed, before the run: the set-points' largest distance to the start pose")
        ]
    ]
    paused: NotRequired[Annotated[bool, _d("armed after a pause (the run resumes at t_run_s)")]]
    phase: NotRequired[
        Annotated[
            Phase,
            _d(
                "armed: ramping to the start pose, at it, or paused; running: in a dwell or on "
                "the path; done"
            ),
        ]
    ]
    reference_mm: NotRequired[list[float]]
    tip_mm: NotRequired[list[float]]
    error_mm: NotRequired[list[float]]
    tension_N: NotRequired[list[float]]
    avoidance: NotRequired[bool]
    obstacle_distance_mm: NotRequired[float]
    fbg_stamp_ns: NotRequired[int]
    busy_ms: NotRequired[float]
    axial_force_N: NotRequired[
        Annotated[float | None, _d("the paper's E·A·ε₀ at the distal station, uncorrected, N")]
    ]
    tip_force_N: NotRequired[
        Annotated[
            list[float],
            _d(
                "the tip-force estimate (core/force.py, Kalman-filtered): (f_x, f_z), base frame, N"
            ),
        ]
    ]
    tip_force_cov_N2: NotRequired[
        Annotated[list[float], _d("its covariance (xx, xz, zz), N², the bias part included")]
    ]
    tip_force_axial_N: NotRequired[
        Annotated[float, _d("its compressive component along the tip's tangent, N")]
    ]
    tip_force_axial_sigma_N: NotRequired[float]
    tip_force_lateral_N: NotRequired[
        Annotated[float, _d("its component along the tip's in-plane normal (toward +x), N")]
    ]
    tip_force_lateral_sigma_N: NotRequired[float]
    tendon_compression_N: NotRequired[
        Annotated[float, _d("the tendons' compression at the distal station, taken out, N")]
    ]
    contact: NotRequired[Annotated[bool, _d("the estimate says the manipulator touches")]]
    contact_s_mm: NotRequired[
        Annotated[float, _d("arc length of the estimated load's point (the tip, or a side)")]
    ]
    cause: NotRequired[
        Annotated[
            InterlockCause,
            _d("stopped or fault: why the loop stopped motion, for software (reason: for people)"),
        ]
    ]
    strain_ue: NotRequired[list[float | None]]
    wavelengths_nm: NotRequired[
        Annotated[list[float | None], _d("this sample's, per grating; null: held back")]
    ]
    critical_mm: NotRequired[list[float]]
    d0_mm: NotRequired[list[float]]
    trust: NotRequired[TrustCounters]
    decimation: NotRequired[
        Annotated[
            int,
            _d(
                "above 100 Hz the whole snapshot is sent (and recorded on /loop/tick) every "
                "N-th tick and at every change of state; every tick is on /loop/stats"
            ),
        ]
    ]


class StatsRow(TypedDict):
    """One tick's record on ``/loop/stats`` (every tick, whatever the rate): its timing, its
    state, and what Table II is computed from."""

    tick: int
    stamp_ns: int
    period_ms: float
    exec_ms: PhaseTimes
    overruns: int
    fbg_age_ms: float
    state: LoopState
    mode: Mode
    t_run_s: float
    busy_ms: NotRequired[float]
    reference_mm: NotRequired[list[float]]
    measured_tip_mm: NotRequired[list[float]]
    obstacle_distance_mm: NotRequired[float]
    #: messages to the server the loop dropped so far (its pipe full)
    dropped_messages: NotRequired[int]


#: the snapshot sent whole at most this often (a tick's snapshot pickles to 2–4 kB: at 1 kHz
#: that took the server's CPU and its pipe overflowed); every tick's StatsRow goes regardless
SNAPSHOT_HZ_MAX = 100.0
