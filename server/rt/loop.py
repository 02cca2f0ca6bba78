"""The real-time loop: read → sense → control → write at a fixed rate, with its lifecycle and
interlocks (docs/architecture.md "Lifecycle"). Pure logic over the device roles; the worker
process runs it.

The lifecycle (``protocol.LoopState`` and its ``TRANSITIONS``), the commands and the states
each is taken in (``protocol.OP_STATES``) are the loop's contract in :mod:`server.rt.protocol`.
Armed, the set-points ramp from where the drives stand to the start pose (straight, at the
plan's insertion) at ``approach_mm_per_s``; start is refused until they are there, and arm when
that ramp would sweep the backbone through an obstacle. The interlocks, checked every tick in
the order of :func:`server.rt.checks.interlock`: a device fault; stale FBG data (no new sample
for ``stale_ms``, not counting time the loop itself was away: the samples sent meanwhile are
still unread) while armed or running; then, running, tracking error, tendon tension, a bend at
its range (the *measured* bends in closed loop), insertion range, contact, the operator's
heartbeat. Each stops motion and says why (an ``event`` and the snapshot's ``reason``).

Commands are queued and applied at the next tick boundary; a bad command is answered with an
error, never raised into the loop.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np

from core.controller import MODES, Controller, ControlStep, Mode
from core.errors import TendrilError
from core.fbg import LoopSensor
from core.force import CONTACT_SAMPLES, Z_CONTACT, ForceEstimate, TipForceEstimator
from core.obstacles import Obstacle
from core.params import Manipulator
from core.planner import JointPlan
from core.reduced import ReducedModel
from core.tendons import TendonModel
from core.trajectory import TimedPath
from drivers.devices import Devices
from drivers.errors import DeviceFaultError
from drivers.interrogator.datagram import Sample
from server.errors import Refused
from server.rt.checks import (
    interlock,
    refuse_disagreeing_drives,
    refuse_pushing_jog,
    refuse_sweeping_ramp,
    refuse_unless_straight,
    tared_layout,
)
from server.rt.envelope import DevicesOut, Event, EventOut, LoopMessage
from server.rt.protocol import (
    COMMANDS,
    OP_STATES,
    TRANSITIONS,
    Arm,
    Command,
    EventKind,
    Heartbeat,
    Home,
    Interlock,
    InterlockCause,
    Jog,
    JsonObject,
    LoopLimits,
    LoopState,
    Pause,
    Refusal,
    Relax,
    Reply,
    Reset,
    SetControl,
    SetEnvironment,
    SetInsertion,
    SetMode,
    SetObstacles,
    SetPlan,
    SetTrajectory,
    Start,
    Stop,
    Straighten,
    Tare,
)
from server.rt.telemetry import AT_START_MM, FBG_RAW_BYTES, LoopTelemetry

log = logging.getLogger(__name__)

__all__ = ["FBG_RAW_BYTES", "PHASES", "RealtimeLoop"]

PHASES = ("read", "sense", "control", "write")


#: straighten's gain: the commanded bends move toward straight at this × the measured bend, 1/s
_STRAIGHTEN_GAIN_PER_S = 2.0


@dataclass
class _Manual:
    """A Relax or a jog in progress: the set-points' targets (tendon pull-ins, mm; the
    insertion, mm), and whether the loop goes back to idle with the drives off once there
    (from idle: yes; a Relax from stopped or done stays in that state, holding)."""

    kind: str  # relax | jog
    pull_mm: np.ndarray
    insertion_mm: float
    back_to_idle: bool


@dataclass
class _Straightening:
    """Straighten in progress: the commanded bends (rad), when it began, straight ticks."""

    q_cmd: np.ndarray
    started_ns: int
    straight_ticks: int = 0


@dataclass
class _Inputs:
    """What a tick read (:meth:`RealtimeLoop.read`): the drives' positions (tendons, then the
    stage; mm) and tensions (N), the newest strains (µε, per grating) and the sample they came
    from when it is new this tick, how old the newest sample is and how much of that the loop
    was away (ms)."""

    feedback_mm: list[float] = field(default_factory=list)
    tension_fb: list[float] = field(default_factory=list)
    strain: np.ndarray | None = None
    new_sample: Sample | None = None
    stale_ms: float = 0.0
    away_ms: float = 0.0


#: a command handler: the loop, the command → its reply's data
_Handler = Callable[["RealtimeLoop", Any], JsonObject | None]


class RealtimeLoop:
    """One loop over ``devices``. ``emit(kind, payload)`` sends a snapshot (``"tick"``), an
    ``"event"`` or a command ``"reply"`` to the server side; it must not block."""

    def __init__(
        self,
        manip: Manipulator,
        devices: Devices,
        emit: Callable[[LoopMessage], None],
        limits: LoopLimits | None = None,
        reopen: Callable[[], Devices] | None = None,
    ) -> None:
        self.manip = manip
        self.dev = devices
        #: opens the devices anew (the worker's): a reset after a device died uses it
        self._reopen = reopen
        self.emit = emit
        self.limits = limits or LoopLimits()
        self.rate_hz = manip.control.rate_hz
        self.period_ns = int(1e9 / self.rate_hz)
        self.sensor = LoopSensor(manip, planar=True)
        # the tip-force estimate (core/force.py): every tick up to 100 Hz, every n-th above,
        # after the write phase
        self._force_every = max(1, round(self.rate_hz / 100.0))
        self.force_estimator = TipForceEstimator(manip, self.rate_hz / self._force_every)
        self.force: ForceEstimate | None = None
        #: estimates in a row whose force exceeds control.max_tip_force_N by Z_CONTACT σ
        self._force_over = 0
        self._n_tendons = TendonModel(manip).arm.shape[0]
        self.state = LoopState.IDLE
        self.reason = ""
        #: stopped or fault: why (the interlock's cause, for software; reason is for people)
        self.cause: InterlockCause | None = None
        self.mode: Mode = "cl"
        self.path: TimedPath | None = None
        self.obstacles: tuple[Obstacle, ...] = ()
        self.ctl: Controller | None = None
        self.plan: JointPlan | None = None  # planned joints (the console plans, off the loop)
        self.t_run_s = 0.0
        self._meas: Any = None  # the newest measured backbone (x + i z)
        self.insertion_mm = self._start_insertion_mm = manip.insertion.min_mm
        self._tendon_model = TendonModel(manip)
        self._start_pull: tuple[TendonModel, np.ndarray] | None = None
        self.tick_count = 0
        self.overruns = 0
        #: the loop's clock: the time the running tick was given (``tick(now_ns)``); each
        #: decision of a tick, and of the commands it applies, reads this, not the wall clock
        self.now_ns = time.monotonic_ns()
        self.last_heartbeat_ns = self.now_ns
        self.pull_in_mm = np.zeros(sum(len(s.tendons) for s in manip.segments))
        self.commands: deque[tuple[int, Command]] = deque()
        self.recent_wavelengths: deque[tuple[float, ...]] = deque(maxlen=200)
        self._last_sample_seq = -1
        self._last_sample_ns = self.now_ns
        self._last_start_ns = 0
        self.away_ns = 0  # total: each gap between ticks beyond 2 periods, less one period
        self._away_at_sample_ns = 0  # away_ns when the last new FBG sample was taken
        self.phase_ns = dict.fromkeys(PHASES, 0)
        self._busy_ns = 0
        self._model: ReducedModel | None = None
        #: tendons being relaxed toward pretension (measured over the limit, pose held)
        self._relaxing: set[int] = set()
        self._tension_said = False  # drives off: the over-tension alarm raised once
        #: straighten in progress: the commanded bends (rad), when it began, straight ticks
        self._straight: _Straightening | None = None
        #: a Relax or a jog in progress (server.rt.protocol.Relax, Jog)
        self._manual: _Manual | None = None
        #: what the loop reports (snapshots, raw samples, warnings): a part, reading this loop
        self.telemetry = LoopTelemetry(self, emit)

    # --- commands (applied at tick boundaries) -------------------------------------------------
    @property
    def straightening(self) -> bool:
        """Straighten is in progress (armed, bends driven toward straight on the FBG)."""
        return self._straight is not None

    @property
    def manual_kind(self) -> str | None:
        """``relax`` or ``jog`` while one is in progress, else None."""
        return None if self._manual is None else self._manual.kind

    def emit_state(self, now_ns: int) -> None:
        """A snapshot of the lifecycle alone, counted as a tick (:meth:`LoopTelemetry.emit_state`):
        what the worker sends when a tick itself failed."""
        self.tick_count += 1
        self.telemetry.emit_state(now_ns)

    def submit(self, cmd: Command, cid: int = 0) -> None:
        """Queue ``cmd``; the loop answers with a :class:`Reply` for ``cid``."""
        self.commands.append((cid, cmd))

    def event(
        self, kind: EventKind | LoopState, message: str, severity: str = "info", cause: str = ""
    ) -> None:
        """An event to the server: ``kind`` what it is about (a state's event has the state's
        name), ``message`` for people, ``cause`` a stop's code."""
        ev: Event = {
            "kind": str(kind),
            "message": message,
            "severity": severity,
            "stamp_ns": time.monotonic_ns(),
        }
        if cause:
            ev["cause"] = str(cause)
        self.emit(EventOut(ev))

    def _go(self, state: LoopState, reason: str = "") -> None:
        """The lifecycle's one way to change state (checked against ``TRANSITIONS``)."""
        if state != self.state and state not in TRANSITIONS[self.state]:
            raise RuntimeError(f"no transition {self.state} → {state}")
        self.state, self.reason = state, reason
        self.cause = None  # _stop sets the interlock's

    def _apply(self, cid: int, cmd: Command) -> None:
        op = cmd.op
        try:
            handler = self._HANDLERS.get(type(cmd))
            if handler is None:
                raise Refused(f"unknown command {op!r}", refusal=Refusal.UNKNOWN_COMMAND)
            if op in OP_STATES and self.state not in OP_STATES[op]:
                need = " or ".join(OP_STATES[op])
                raise Refused(f"needs state {need} (now {self.state})", refusal=Refusal.WRONG_STATE)
            data = handler(self, cmd) or {}
        except (Refused, TendrilError, ValueError) as e:
            code = (e.refusal or Refusal.REFUSED) if isinstance(e, Refused) else Refusal.REFUSED
            self.emit(Reply(cid, False, self.state, code, str(e)))
            return
        self.emit(Reply(cid, True, self.state, data=data))
        if op != "heartbeat":
            self.event(EventKind.COMMAND, f"{op} applied")

    def _cmd_heartbeat(self, cmd: Heartbeat) -> None:
        stamp = cmd.stamp_ns if 0 < cmd.stamp_ns <= self.now_ns else self.now_ns
        self.last_heartbeat_ns = max(self.last_heartbeat_ns, stamp)

    def _cmd_mode(self, cmd: SetMode) -> None:
        if cmd.mode not in MODES:
            raise Refused(f"mode must be one of {', '.join(MODES)}", refusal=Refusal.INVALID)
        self.mode = cmd.mode
        self.ctl = None

    def _cmd_trajectory(self, cmd: SetTrajectory) -> None:
        self.path = cmd.path
        self.plan = cmd.plan
        self.t_run_s = 0.0
        self.ctl = None

    def _cmd_plan(self, cmd: SetPlan) -> None:
        self.plan = cmd.plan
        if self.ctl is not None:
            self.ctl.plan = self.plan

    def _cmd_obstacles(self, cmd: SetObstacles) -> None:
        self.obstacles = tuple(cmd.obstacles)
        if self.ctl is not None:
            self.ctl.obstacles = self.obstacles

    def _cmd_control(self, cmd: SetControl) -> None:
        new = cmd.control
        if new.rate_hz != self.manip.control.rate_hz:
            raise Refused(
                "the loop rate is fixed while the loop runs (edit the configuration)",
                refusal=Refusal.INVALID,
            )
        self.manip = replace(self.manip, control=new)
        self._tendon_model = TendonModel(self.manip)
        self._model = None  # the links may have changed
        self.ctl = None

    def _cmd_insertion(self, cmd: SetInsertion) -> None:
        ins = self.manip.insertion
        q1 = float(cmd.insertion_mm)
        if not ins.min_mm <= q1 <= ins.max_mm:
            raise Refused(
                f"insertion_mm must be within {ins.min_mm} … {ins.max_mm}",
                refusal=Refusal.OUT_OF_RANGE,
            )
        self.insertion_mm = self._start_insertion_mm = q1

    def _cmd_arm(self, cmd: Arm) -> None:
        if self.path is None:
            raise Refused("no trajectory: send one before arming", refusal=Refusal.NO_TRAJECTORY)
        self._fresh_or_refuse()
        if self._meas is not None:
            refuse_disagreeing_drives(
                self._tendon_model.planar_bends_for_pull_in(self.dev.tendons.positions_mm()),
                self._measured_bends(),
                self.manip.control,
            )
        if self.obstacles and self._meas is not None:
            refuse_sweeping_ramp(
                self._check_model(),
                self._meas,
                self.sensor.s_nodes_mm,
                self._start_insertion_mm,
                self.obstacles,
                self.manip.control.min_clearance_mm,
            )
        self._hold_where_they_stand()  # the ramp to the start pose starts there
        self.last_heartbeat_ns = self.now_ns
        self.ctl = None
        self._go(LoopState.ARMED)

    def _hold_where_they_stand(self) -> None:
        """The drives enabled, their set-points where they stand (no jump at enable): the start
        of Arm's ramp, a straightening, a Relax from idle and a jog."""
        self.dev.tendons.enable()
        self.dev.stage.enable()
        self.pull_in_mm = self.dev.tendons.positions_mm()
        self.insertion_mm = float(self.dev.stage.positions_mm()[0])

    def _start_pose(self) -> tuple[np.ndarray, float]:
        """The straight start pose's tendon pull-ins (computed once per tendon model: the arm
        ramp and the armed snapshot ask every tick, ~13 µs each) and insertion."""
        cached = self._start_pull
        if cached is None or cached[0] is not self._tendon_model:
            n_seg = len(self.manip.segments)
            pull = self._tendon_model.for_planar_bends([0.0] * n_seg).pull_in_mm
            cached = self._start_pull = (self._tendon_model, np.asarray(pull, dtype=float))
        return cached[1], self._start_insertion_mm

    def ramp_gap_mm(self) -> float:
        """The set-points' largest distance (mm) to the start pose (the arm ramp's to-go)."""
        pull, q1 = self._start_pose()
        return max(float(np.max(np.abs(self.pull_in_mm - pull))), abs(self.insertion_mm - q1))

    def _cmd_start(self, cmd: Start) -> None:
        if self._straight is not None:
            raise Refused("straightening: the loop returns to idle when straight")
        if self._manual is not None:
            raise Refused(
                f"{self._manual.kind}: the loop returns to idle when it is done",
                refusal=Refusal.STILL_MOVING,
            )
        if self.ctl is None:
            gap = self.ramp_gap_mm()
            if gap > AT_START_MM:
                raise Refused(
                    f"still moving to the start pose ({gap:.2f} mm to go)",
                    refusal=Refusal.STILL_MOVING,
                )
            assert self.path is not None
            self.ctl = Controller(self.manip, self.mode, self.obstacles, plan=self.plan)
            q0 = np.zeros(self.ctl.model.n_q)
            q0[0] = self._start_insertion_mm
            self.ctl.reset(q0)
            self.t_run_s = 0.0
        self.last_heartbeat_ns = self.now_ns
        self._go(LoopState.RUNNING)

    def _cmd_pause(self, cmd: Pause) -> None:
        self._go(LoopState.ARMED)

    def _cmd_stop(self, cmd: Stop) -> None:
        if self.state in (LoopState.ARMED, LoopState.RUNNING, LoopState.DONE):
            self._stop(Interlock(InterlockCause.OPERATOR, cmd.reason or "operator stop"))

    def _cmd_reset(self, cmd: Reset) -> None:
        try:
            for role in (self.dev.tendons, self.dev.stage):
                role.disable()
                role.reset_faults()
            self.dev.strain.check()
        except DeviceFaultError as e:
            if self._reopen is None:
                raise
            # a device is gone (its process died, a bus broke): close them all and open them
            # anew (the simulated testbed restarts with them); motion is stopped meanwhile
            log.warning("reset: %s; opening the devices anew", e)
            with contextlib.suppress(Exception):
                self.dev.close()
            self.dev = self._reopen()
            self.dev.strain.layout = self.manip.fbg  # the tare's λ₀ stays
            # the new drives' positions start again from their own zero, the testbed from
            # rest: the estimate's friction state and filter belong to the old ones (kept, they
            # read the jump in position as tendon travel: a phantom 1.9–6.5 N at rest)
            self.force_estimator.reset()
            self.force, self._force_over = None, 0
            self._last_sample_ns = self.now_ns
            self.event(EventKind.DEVICES, f"devices reopened after: {e}", "warning")
            self.emit(DevicesOut(self.dev.info()))
        self.ctl = None
        self._straight = None
        self._manual = None
        self.t_run_s = 0.0
        self._go(LoopState.IDLE)

    def _cmd_environment(self, cmd: SetEnvironment) -> JsonObject:
        """The simulated world's environments and probe loads (core/contact.py)."""
        try:
            simulated = self.dev.set_sim_loads(cmd.loads)
        except DeviceFaultError as e:
            raise Refused(f"environment: {e}") from e
        return {"simulated": simulated, "environments": len(cmd.loads.environments)}

    def _cmd_home(self, cmd: Home) -> JsonObject:
        """Zero the drives where they stand: only with the shaft straight on the FBG (its zero
        is the straight pose's), else refused with the measured bends."""
        self._fresh_or_refuse()
        if self._meas is None:
            raise Refused(
                "no FBG shape yet (home needs the shaft straight on it)", refusal=Refusal.NO_FBG
            )
        refuse_unless_straight("home", self._measured_bends(), self.manip.control)
        self.dev.tendons.home()
        self.dev.stage.home()
        self.force_estimator.rehome()  # the positions jump to 0: no travel of the motors
        return {"positions_mm": self.dev.tendons.positions_mm().tolist()}

    def _cmd_tare(self, cmd: Tare) -> JsonObject:
        """Reference wavelengths λ₀ := the mean of the last samples (manipulator straight)."""
        if len(self.recent_wavelengths) < 10:
            raise Refused("tare needs at least 10 recent FBG samples", refusal=Refusal.NO_FBG)
        self._fresh_or_refuse()
        new = tared_layout(self.recent_wavelengths, self.manip.fbg)
        self.manip = replace(self.manip, fbg=new)
        self.dev.strain.layout = new
        self.sensor = LoopSensor(self.manip, planar=True)
        # ε₀ := 0 now: the tendons' compression at this moment becomes the axial zero
        zero = self.force_estimator.tare()
        self.manip = replace(
            self.manip, sensing=replace(self.manip.sensing, force_axial_zero_N=zero)
        )
        return {
            "force_axial_zero_N": list(zero),
            "reference_wavelengths_nm": list(new.reference_wavelengths_nm),
            "temperature_reference_nm": (
                new.temperature_reference_nm
                if len(self.recent_wavelengths[-1]) > new.grating_count
                else None
            ),
        }

    def _cmd_straighten(self, cmd: Straighten) -> None:
        """Drives enabled; the bends read off the FBG driven to straight (see
        :meth:`_straighten_step`), the insertion held; back to idle once straight."""
        self._fresh_or_refuse()
        if self._meas is None:
            raise Refused(
                "no FBG shape yet (straighten drives the bends it reads)", refusal=Refusal.NO_FBG
            )
        self._hold_where_they_stand()
        q_cmd = self._tendon_model.planar_bends_for_pull_in(self.pull_in_mm)
        self._straight = _Straightening(q_cmd, self.now_ns)
        self.ctl = None
        self._go(LoopState.ARMED)

    def _cmd_relax(self, cmd: Relax) -> None:
        """Every tendon toward its pretension (:class:`~server.rt.protocol.Relax`): the way back
        to straight checked against the obstacles first (on the measured backbone)."""
        self._fresh_or_refuse()
        if self.obstacles and self._meas is not None:
            refuse_sweeping_ramp(
                self._check_model(),
                self._meas,
                self.sensor.s_nodes_mm,
                float(self._meas[0].imag),
                self.obstacles,
                self.manip.control.min_clearance_mm,
                what="relaxing the tendons",
            )
        pull, _ = self._start_pose()
        if self.state == LoopState.IDLE:
            self._hold_where_they_stand()
            self._manual = _Manual("relax", pull.copy(), self.insertion_mm, True)
            self.ctl = None
            self._go(LoopState.ARMED)
        else:  # stopped or done: the drives hold the pose; they hold pretension after
            self._manual = _Manual("relax", pull.copy(), self.insertion_mm, False)

    def _cmd_jog(self, cmd: Jog) -> None:
        """The insertion stage to ``cmd.insertion_mm`` (:class:`~server.rt.protocol.Jog`),
        the tendons held; refused out of range or into an obstacle."""
        ins = self.manip.insertion
        q1 = float(cmd.insertion_mm)
        if not (math.isfinite(q1) and ins.min_mm <= q1 <= ins.max_mm):
            raise Refused(
                f"jog: insertion_mm must be within {ins.min_mm:g} … {ins.max_mm:g} mm, got {q1:g}",
                refusal=Refusal.OUT_OF_RANGE,
            )
        self._fresh_or_refuse()
        if self.obstacles and self._meas is not None:
            refuse_pushing_jog(
                self._meas,
                self.sensor.s_nodes_mm,
                q1,
                self.obstacles,
                self.manip.control.min_clearance_mm,
            )
        self._hold_where_they_stand()
        self._manual = _Manual("jog", self.pull_in_mm.copy(), q1, True)
        self.ctl = None
        self._go(LoopState.ARMED)

    def _manual_step(self) -> None:
        """One tick of a Relax or a jog: the set-points toward their targets at
        ``approach_mm_per_s``; there, the event, and from idle back to idle, drives off."""
        mv = self._manual
        assert mv is not None
        step = self.limits.approach_mm_per_s / self.rate_hz
        self.pull_in_mm = self.pull_in_mm + np.clip(mv.pull_mm - self.pull_in_mm, -step, step)
        self.insertion_mm += float(np.clip(mv.insertion_mm - self.insertion_mm, -step, step))
        gap = max(
            float(np.max(np.abs(self.pull_in_mm - mv.pull_mm))),
            abs(self.insertion_mm - mv.insertion_mm),
        )
        if gap > 1e-9:
            return
        self._manual = None
        if mv.back_to_idle:
            for role in (self.dev.tendons, self.dev.stage):
                role.disable()
            self._go(LoopState.IDLE)
        if mv.kind == "jog":
            self.event(EventKind.MANUAL, f"jogged: insertion at {mv.insertion_mm:.1f} mm")
        else:
            bends = ""
            if self._meas is not None:
                read = np.degrees(self._measured_bends())
                bends = " (the FBG reads " + ", ".join(f"{b:.1f}°" for b in read) + ")"
            self.event(EventKind.MANUAL, f"relaxed: every tendon at pretension{bends}")

    def _straighten_step(self) -> None:
        """One tick of straighten: the commanded bends move toward straight by the measured
        ones (q_cmd ← q_cmd − k q_m Δt, at most the bend rate limit, within the command offset of
        q_m, as the controller's law), their tendon set-points sent; idle once every measured
        bend has been within half of ``straight_bound_deg`` for 0.5 s; stopped after
        ``straighten_timeout_s``."""
        st, ctl = self._straight, self.manip.control
        assert st is not None
        q_m = self._measured_bends()
        dt = 1.0 / self.rate_hz
        rate = np.radians(ctl.max_bend_rate_deg_per_s) * dt
        step = np.clip(-_STRAIGHTEN_GAIN_PER_S * q_m * dt, -rate, rate)
        off = np.radians(ctl.max_command_offset_deg)
        st.q_cmd = np.clip(st.q_cmd + step, q_m - off, q_m + off)
        self.pull_in_mm = np.asarray(
            self._tendon_model.for_planar_bends(st.q_cmd.tolist()).pull_in_mm, dtype=float
        )
        worst = float(np.degrees(np.max(np.abs(q_m))))
        st.straight_ticks = st.straight_ticks + 1 if worst <= ctl.straight_bound_deg / 2 else 0
        if st.straight_ticks >= max(1, round(0.5 * self.rate_hz)):
            self._straight = None
            for role in (self.dev.tendons, self.dev.stage):
                role.disable()
            self._go(LoopState.IDLE)
            bends = ", ".join(f"{b:.2f}°" for b in np.degrees(q_m))
            self.event(
                EventKind.STRAIGHTENED, f"straight on the FBG (bends {bends}): home may be taken"
            )
        elif (self.now_ns - st.started_ns) / 1e9 > self.limits.straighten_timeout_s:
            self._straight = None
            self._stop(
                Interlock(
                    InterlockCause.OPERATOR,
                    f"straighten: the FBG still reads {worst:.1f}° after "
                    f"{self.limits.straighten_timeout_s:g} s (set-points held; reset)",
                )
            )

    def _measured_bends(self) -> np.ndarray:
        """Each segment's bend (rad) read off the newest FBG backbone."""
        return np.asarray(
            self._check_model().bends_from_xz(self._meas, self.sensor.s_nodes_mm), dtype=float
        )

    def _tension_invariant(self, tension_fb: list[float]) -> None:
        """The measured tensions against ``control.max_tension_N``, every tick in every state:
        running, above it by ``tension_margin_N`` stops the run (held, so that it can be
        relaxed); with the drives enabled and the pose held (armed, stopped, done, paused,
        straighten), each tendon above it by the margin has its set-point moved toward its
        straight-pose pull-in (pretension) at ``approach_mm_per_s`` until it reads the limit
        again: the least motion that releases it, the others held; with the drives off (idle,
        fault) an alarm, once per excursion. One invariant in every state: no tendon measured
        above ``max_tension_N + tension_margin_N`` for longer than the release takes."""
        ctl = self.manip.control
        limit, margin = ctl.max_tension_N, ctl.tension_margin_N
        k = int(np.argmax(tension_fb))
        t = tension_fb[k]
        if self.state == LoopState.RUNNING:
            if t > limit + margin:
                self._stop(
                    Interlock(
                        InterlockCause.TENSION,
                        f"tendon T{k + 1} measured {t:.1f} N above {limit:g} N "
                        f"(control.max_tension_N + {margin:g} N): stopped, relaxing it",
                    )
                )
            else:
                return
        if self.state in (LoopState.IDLE, LoopState.FAULT):
            self._relaxing.clear()
            if t > limit + margin and not self._tension_said:
                self._tension_said = True
                self.event(
                    EventKind.TENSION,
                    f"tendon T{k + 1} reads {t:.1f} N above {limit:g} N with the drives off: "
                    "straighten relaxes it",
                    "warning",
                )
            elif t <= limit:
                self._tension_said = False
            return
        if (
            self.state == LoopState.ARMED
            and self.ctl is None
            and self._straight is None
            and (self._manual is None or self._manual.kind == "relax")
        ):
            return  # the arm ramp (or Relax) is taking every tendon to pretension already
        over = {
            i
            for i, x in enumerate(tension_fb)
            if x > limit + margin or (i in self._relaxing and x > limit)
        }
        if over:
            pull, _ = self._start_pose()
            step = self.limits.approach_mm_per_s / self.rate_hz
            u = np.array(self.pull_in_mm, dtype=float)
            for i in over:
                u[i] += float(np.clip(pull[i] - u[i], -step, step))
            self.pull_in_mm = u
        if over - self._relaxing:
            names = ", ".join(f"T{i + 1} {tension_fb[i]:.1f} N" for i in sorted(over))
            self.event(
                EventKind.TENSION,
                f"{names} above {limit:g} N with the pose held ({self.state}): relaxing toward "
                "pretension",
                "warning",
            )
        elif self._relaxing and not over:
            names = ", ".join(f"T{i + 1} {tension_fb[i]:.1f} N" for i in sorted(self._relaxing))
            self.event(EventKind.TENSION, f"tendons relaxed: {names} (limit {limit:g} N)")
        self._relaxing = over

    def _check_model(self) -> ReducedModel:
        """The controller's rigid-link model for checks outside a run (built when first asked)."""
        if self._model is None:
            self._model = ReducedModel(self.manip, self.manip.control.links)
        return self._model

    def _fresh_or_refuse(self) -> None:
        age_ms = (self.now_ns - self._last_sample_ns) / 1e6
        if age_ms > self.limits.stale_ms:
            raise Refused(f"FBG data stale ({age_ms:.0f} ms old)", refusal=Refusal.NO_FBG)

    # --- lifecycle -----------------------------------------------------------------------------
    def _stop(self, why: Interlock) -> None:
        """Stop motion: ``stopped`` holds the last set-points; ``fault`` disables the drives.
        The event carries the interlock's ``cause`` (for software) beside its message."""
        state, reason = why.state, why.message
        self._straight = None
        self._manual = None
        self._go(state, reason)
        self.cause = why.cause
        severity = "warning" if state == LoopState.STOPPED else "error"
        self.event(state, reason, severity, cause=why.cause)
        if state == LoopState.FAULT:
            for role in (self.dev.tendons, self.dev.stage):
                with contextlib.suppress(DeviceFaultError):  # already off; the fault is reported
                    role.disable()

    def fault(self, reason: str) -> None:
        """Stop motion with the drives disabled (the worker's, when a tick itself failed)."""
        if self.state != LoopState.FAULT:
            self._stop(Interlock(InterlockCause.INTERNAL, reason))

    def _approach(self) -> None:
        """Armed: one tick's step of the set-points toward the start pose."""
        pull, q1 = self._start_pose()
        step = self.limits.approach_mm_per_s / self.rate_hz
        self.pull_in_mm = self.pull_in_mm + np.clip(pull - self.pull_in_mm, -step, step)
        self.insertion_mm += float(np.clip(q1 - self.insertion_mm, -step, step))

    # --- one tick (read → sense → update → write, as ros2_control's controller manager) -----------
    def tick(self, now_ns: int) -> None:
        """One tick: the commands queued since the last (at the boundary), then :meth:`read`
        (the devices in), :meth:`sense` (strains → shape), :meth:`update` (interlocks, the
        controller), :meth:`write` (the set-points out), each timed (``exec_ms``: read, sense,
        control, write); after them the tip-force estimate (off the read → write path) and the
        snapshot (:meth:`_publish_tick`)."""
        self.now_ns = now_ns
        while self.commands:
            self._apply(*self.commands.popleft())
        t0 = time.monotonic_ns()
        if self._last_start_ns and now_ns - self._last_start_ns > 2 * self.period_ns:
            self.away_ns += now_ns - self._last_start_ns - self.period_ns
        inputs = self.read(now_ns)
        t1 = time.monotonic_ns()
        meas = self.sense(inputs)
        t2 = time.monotonic_ns()
        step = self.update(inputs, meas)
        t3 = time.monotonic_ns()
        self.write()
        t4 = time.monotonic_ns()
        self.phase_ns = {"read": t1 - t0, "sense": t2 - t1, "control": t3 - t2, "write": t4 - t3}
        self._estimate_force(inputs, meas)
        self._publish_tick(now_ns, inputs, meas, step)

    def read(self, now_ns: int) -> _Inputs:
        """The devices in: the drives' positions and tensions, the interrogator's samples since
        the last tick (to the recording) and its newest as strains; a device's fault stops
        motion. Never blocks: the receivers' threads hold the newest."""
        inputs = _Inputs()
        try:
            fb = self.dev.tendons.feedback() + self.dev.stage.feedback()
            inputs.feedback_mm = [f.position_mm for f in fb]
            inputs.tension_fb = [f.tension_N for f in fb[:-1]]
            self.telemetry.emit_raw(now_ns)
            got = self.dev.strain.latest_strain_ue()
            if got is not None:
                sample, inputs.strain = got
                if sample.sequence != self._last_sample_seq:
                    self._last_sample_seq = sample.sequence
                    self._last_sample_ns = now_ns
                    self._away_at_sample_ns = self.away_ns
                    inputs.new_sample = sample
                self.recent_wavelengths.append(sample.wavelengths_nm)
        except DeviceFaultError as e:
            if self.state != LoopState.FAULT:
                self._stop(Interlock(InterlockCause.DEVICE, str(e)))
        inputs.stale_ms = (now_ns - self._last_sample_ns) / 1e6
        inputs.away_ms = (self.away_ns - self._away_at_sample_ns) / 1e6  # of it, the loop away
        return inputs

    def sense(self, inputs: _Inputs) -> Any:
        """Strains → the measured backbone (eqs. 37–40; x + i z, mm), or None without a sample;
        once a second, the stations dropped said."""
        meas = None
        if inputs.strain is not None:
            meas = self.sensor.points_xz(
                inputs.strain, self.insertion_mm if self.ctl is None else float(self.ctl.q[0])
            )
            self._meas = meas
            sensor = self.sensor
            if sensor.last_dropped:
                self.telemetry.dropped.update(
                    zip(sensor.last_dropped, sensor.last_reasons, strict=True)
                )
        if self.tick_count % max(1, round(self.rate_hz)) == 0:
            self.telemetry.say_dropped()
        return meas

    def update(self, inputs: _Inputs, meas: Any) -> ControlStep | None:
        """The interlocks on what was read (stale FBG data while moving, the tensions in every
        state), then the state's motion: running, one controller step along the path (and its
        interlocks); armed, a step of straighten or of the ramp to the start pose."""
        moving = self.state in (LoopState.ARMED, LoopState.RUNNING)
        if moving and inputs.stale_ms - inputs.away_ms > self.limits.stale_ms:
            stale = f"FBG data stale ({inputs.stale_ms:.0f} ms without a new sample"
            stale += f", {inputs.away_ms:.0f} ms of it the loop away)" if inputs.away_ms else ")"
            self._stop(Interlock(InterlockCause.STALE_FBG, stale))
        if len(inputs.tension_fb) == self._n_tendons:
            self._tension_invariant(inputs.tension_fb)
        step = None
        if self.state == LoopState.RUNNING and self.ctl is not None and self.path is not None:
            step = self._run_step(self.ctl, self.path, meas, inputs.tension_fb)
        manual_states = (LoopState.ARMED, LoopState.STOPPED, LoopState.DONE)
        if self._manual is not None and self.state in manual_states:
            self._manual_step()
        elif self.state == LoopState.ARMED and self._straight is not None:
            if meas is not None:
                self._straighten_step()
        elif self.state == LoopState.ARMED and self.ctl is None:
            self._approach()
        return step

    def _run_step(
        self, ctl: Controller, path: TimedPath, meas: Any, tension_fb: list[float]
    ) -> ControlStep:
        """Running: the controller's step at the path's point of now (eqs. 15–36; the measured
        backbone fed back but in open loop), its interlocks, the set-points taken, the run
        done at the path's end (the pose held)."""
        x, v = path.at(self.t_run_s)
        feed = None if self.mode == "ol" else meas
        ctl.measured_tension_N = tension_fb or None
        step = ctl.step_xz(self.t_run_s, x, v, feed, self.sensor.s_nodes_mm)
        hb_s = (self.now_ns - self.last_heartbeat_ns) / 1e9
        # the tip-force interlock on a force the estimate is sure exceeds the bound (by
        # Z_CONTACT σ along its own direction, the σ with the tensions' lag in it, for
        # CONTACT_SAMPLES estimates in a row), not on a bare estimate over it
        fe = self.force
        confirmed = fe is not None and self._force_over >= CONTACT_SAMPLES
        f_tip = fe.magnitude_N if confirmed and fe is not None else None
        why = interlock(step, self.limits, self.manip, self.obstacles, hb_s, f_tip)
        if why is not None:
            self._stop(why)
            return step
        self.pull_in_mm = step.tendons.pull_in_mm
        self.insertion_mm = float(step.q[0])
        if self.t_run_s + 0.5 / self.rate_hz >= path.duration_s:
            # the path and its last dwell are done: hold the pose (t, and with it the
            # obstacles' timed motion, stops here)
            self._go(LoopState.DONE)
            self.event(
                EventKind.COMPLETED,
                f"run completed: {path.length_mm:.0f} mm in {self.t_run_s:.1f} s",
            )
        else:
            self.t_run_s += 1.0 / self.rate_hz
        return step

    def write(self) -> None:
        """The set-points out to the drives, on the drives' cycle (``can.cycle_divider``:
        every ``cycle_every`` ticks), in every state with the drives enabled; a fault stops
        motion."""
        if (
            self.state not in (LoopState.IDLE, LoopState.FAULT)
            and self.tick_count % self.dev.cycle_every == 0
        ):
            try:
                self.dev.command(self.pull_in_mm.tolist(), self.insertion_mm)
            except DeviceFaultError as e:
                self._stop(Interlock(InterlockCause.DEVICE, str(e)))

    def _estimate_force(self, inputs: _Inputs, meas: Any) -> None:
        """The tip-force estimate (core/force.py), after the set-points went out: off the
        read → write path (the interlock reads the last estimate, ≤ one estimate period old),
        in the tick's busy time; every tick up to 100 Hz, every n-th above. Only on a new FBG
        sample: a held one (the receiver behind) says nothing new, and against moving tensions
        it would read their change as a force."""
        if (
            meas is None
            or inputs.new_sample is None
            or self.tick_count % self._force_every != 0
            or len(inputs.tension_fb) != self._n_tendons
        ):
            return
        sensor = self.sensor
        try:
            self.force = fe = self.force_estimator.update(
                sensor.last_kappa_y,
                sensor.last_station_axial_ue,
                sensor.last_valid,
                meas,
                sensor.s_nodes_mm,
                np.asarray(inputs.tension_fb),
                np.asarray(inputs.feedback_mm[:-1]),
            )
        except (ArithmeticError, ValueError) as e:
            # the estimate is a monitor: its failure loses the estimate, not the loop
            if self.force is not None:
                self.event(EventKind.FORCE, f"tip-force estimate failed: {e!r}; reset", "warning")
            self.force_estimator.reset()
            self.force, self._force_over = None, 0
            return
        mag = fe.magnitude_N
        sigma = mag / fe.z_score if fe.z_score > 0.0 else math.inf
        over = mag - Z_CONTACT * sigma > self.manip.control.max_tip_force_N
        self._force_over = self._force_over + 1 if over else 0

    def _publish_tick(
        self, now_ns: int, inputs: _Inputs, meas: Any, step: ControlStep | None
    ) -> None:
        """The tick's period and overrun counted, its snapshot to the server."""
        period = now_ns - self._last_start_ns if self._last_start_ns else self.period_ns
        self._last_start_ns = now_ns
        if period > 1.5 * self.period_ns:
            self.overruns += 1
        snap = self.telemetry.snapshot(
            now_ns, meas, step, inputs.feedback_mm, inputs.tension_fb, period, inputs.stale_ms
        )
        if inputs.new_sample is not None:
            snap["fbg_stamp_ns"] = inputs.new_sample.stamp_ns
            snap["wavelengths_nm"] = list(inputs.new_sample.wavelengths_nm)  # raw, this sample
        if inputs.strain is not None:
            snap["strain_ue"] = inputs.strain.tolist()  # per grating, µε (tared λ₀)
        snap["busy_ms"] = self._busy_ns / 1e6  # the previous tick, start to after its emit
        self.tick_count += 1
        self.telemetry.publish(snap)
        self._busy_ns = time.monotonic_ns() - now_ns

    #: each command's handler (the loop's one dispatch: by the command's type)
    _HANDLERS: ClassVar[dict[type[Command], _Handler]] = {
        Heartbeat: _cmd_heartbeat,
        SetMode: _cmd_mode,
        SetTrajectory: _cmd_trajectory,
        SetPlan: _cmd_plan,
        SetObstacles: _cmd_obstacles,
        SetControl: _cmd_control,
        SetInsertion: _cmd_insertion,
        Arm: _cmd_arm,
        Start: _cmd_start,
        Pause: _cmd_pause,
        Stop: _cmd_stop,
        Reset: _cmd_reset,
        Home: _cmd_home,
        Straighten: _cmd_straighten,
        Relax: _cmd_relax,
        Jog: _cmd_jog,
        SetEnvironment: _cmd_environment,
        Tare: _cmd_tare,
    }


assert set(RealtimeLoop._HANDLERS) == set(COMMANDS.values()), "a command without a handler"
