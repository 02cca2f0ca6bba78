"""The console's facade between the web side and the real-time loop: the loop, the plan
(:mod:`server.plan`), who holds control (:mod:`server.lease`), the sessions
(:mod:`server.sessions`), the newest telemetry and the event log. No HTTP here."""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from typing_extensions import TypedDict

from core.controller import Mode
from core.errors import ParameterError
from core.params import Manipulator
from core.preview import TestbedOracle
from core.scenario import Scenario
from drivers.config import DeviceSettings
from server.calibration import store_calibration, with_stored_calibration
from server.errors import Forbidden, Refused
from server.lease import Caller, ControlLease
from server.plan import (
    apply_answer,
    check_key,
    checked_scenario,
    controller_table,
    empty_plan,
    joint_plan,
    model_key,
    named_scenario,
    obstacle_tables,
    preview_answer,
    previews_to_apply,
    scenario_file,
    scenario_of,
    testbed_check,
    trajectory_of,
    trajectory_table,
    uploaded_scenario,
    workspace_answer,
)
from server.plan_tables import ObstacleTable, Plan
from server.rt.envelope import Event, FbgOut
from server.rt.protocol import (
    OP_STATES,
    RATE_RANGE_HZ,
    EventKind,
    Heartbeat,
    InterlockCause,
    JsonObject,
    LoopLimits,
    LoopState,
    Refusal,
    SetPlan,
    Snapshot,
    StatsRow,
    Stop,
    TrustCounters,
    command_for,
)
from server.rt.supervisor import LoopProcess
from server.run_summary import RunSummary, RunTally, summary_line
from server.sessions import SessionStore, interlock_limits, session_start

__all__ = [
    "Caller",
    "Console",
    "ConsoleSettings",
    "Forbidden",
    "Refused",
    "ReplayFrame",
    "check_runnable",
]

log = logging.getLogger(__name__)


def check_runnable(manip: Manipulator, devices: DeviceSettings) -> None:
    """What start-up and every configuration change check before a loop is started with
    ``manip`` and ``devices``: a manipulator the loop steers (planar:
    :meth:`~core.params.Manipulator.check_steerable`), the loop's rate within
    :data:`RATE_RANGE_HZ`, the drives' cyclic traffic within the bus budget;
    ``ParameterError`` naming the field otherwise."""
    from drivers.devices import check_bus_budget

    manip.check_steerable()
    lo, hi = RATE_RANGE_HZ
    rate = manip.control.rate_hz
    if not lo <= rate <= hi:
        raise ParameterError("control.rate_hz", f"must be within {lo:g} … {hi:g} Hz, got {rate:g}")
    check_bus_budget(manip, devices)


class ReplayFrame(TypedDict):
    """A recorded tick shown in the 3-D view instead of the live one (``PUT /api/replay/frame``)."""

    frame: Snapshot  # as recorded on /loop/tick (the replay's keys, backbones as [x, z])
    session_t_s: float  # the session's time, as the page's replay bar shows it
    obstacles: dict[str, ObstacleTable]  # the session's own, as recorded in its plan


@dataclass
class TestbedCheck:
    """A testbed preview under way (Apply's, or Arm's after a change): the path's run time
    it has simulated so far and the whole (s), since when (monotonic s), and whether the
    operator cancelled it."""

    what: str  # apply | arm
    of_s: float
    done_s: float = 0.0
    started_s: float = field(default_factory=time.monotonic)
    cancel: bool = False

    def at(self, done_s: float, of_s: float) -> None:
        self.done_s, self.of_s = done_s, of_s

    def view(self) -> JsonObject:
        return {
            "active": True,
            "what": self.what,
            "done_s": round(self.done_s, 2),
            "of_s": round(self.of_s, 2),
            "elapsed_s": round(time.monotonic() - self.started_s, 2),
            "cancelling": self.cancel,
        }


@dataclass(frozen=True)
class ConsoleSettings:
    data_dir: Path
    operator: str = "operator"
    scene_hz: float = 30.0
    limits: LoopLimits = field(default_factory=LoopLimits)
    config_text: str = ""
    #: runs a path on the testbed's physics at Apply and Arm (None: the model's preview alone)
    testbed: TestbedOracle | None = None


class Console:
    """The console's facade: the loop (started, restarted, commanded), the plan, who holds
    control (:attr:`lease`), the sessions (:attr:`store`), the newest telemetry and the event
    log."""

    def __init__(
        self, manip: Manipulator, devices: DeviceSettings, settings: ConsoleSettings
    ) -> None:
        self.manip = manip
        self.devices = devices
        self.settings = settings
        self.store = SessionStore(
            Path(settings.data_dir) / "sessions", self._event, settings.scene_hz
        )
        self.lease = ControlLease(self._event)
        self.latest: Snapshot | None = None
        #: the receivers' drops (FBG, CAN), as the loop last reported them
        self.trust: TrustCounters | None = None
        self.events: deque[Event] = deque(maxlen=500)
        self.listeners: list[Callable[[Event], None]] = []
        self.plan: Plan = empty_plan(manip)
        self._next_obstacle = 1
        self._path: Any = None  # the applied TimedPath
        self._checked: str | None = None  # what the last testbed preview passed (check_key)
        #: why no continuous (collision-free) joint motion follows the applied path from the
        #: start with the present obstacles; arm is refused while it is set
        self.plan_error: Refused | None = None
        #: Apply's answer for the applied path (its predictions), and the run being tallied
        #: from arm to done or stopped (server.run_summary), with the last run's summary
        self._prediction: JsonObject | None = None
        #: the testbed preview under way (one at a time: a second Apply is refused meanwhile)
        self.checking: TestbedCheck | None = None
        self._check_lock = threading.Lock()
        self._tally: RunTally | None = None
        self.last_summary: RunSummary | None = None
        self._workspace: tuple[Manipulator, JsonObject] | None = None
        #: each replaying page's frame (by its client id), shown in that page's own 3-D view
        #: while set and refreshed (a page that went away leaves it), and when it was set
        self.replay_frames: dict[str, tuple[ReplayFrame, float]] = {}
        self._lock = threading.RLock()
        self.calibration_file = Path(settings.data_dir) / "calibration.json"
        self.manip = with_stored_calibration(self.manip, self.calibration_file)
        self.store.recover_unfinished()
        #: why no loop runs, when one failed to start (the state then reads fault with it)
        self.loop_error: str | None = None
        #: counts the stops, losses of control and faults: a command in flight when it
        #: changes (an Arm's preview, an Apply, a Home, a configuration) applies nothing
        self._stops = 0
        self.loop = self._start_loop()

    @property
    def controller(self) -> str | None:
        """The client holding control (its public id), or None."""
        return self.lease.controller

    def state(self) -> LoopState:
        """The loop's state as its newest snapshot says (idle before the first)."""
        return self.latest["state"] if self.latest else LoopState.IDLE

    @property
    def session_uid(self) -> str | None:
        """The session being recorded, or None."""
        return self.store.uid

    # --- configuration and calibration -----------------------------------------------------------

    def apply_config(self, client: Caller | None, patch: JsonObject) -> JsonObject:
        """Validate a partial manipulator configuration against the current one, whole, as
        start-up does (:func:`check_runnable`: 422 naming the field), and, only when idle,
        restart the loop with it (devices reopened). A configuration whose loop still fails to
        start is rolled back: the last good one runs again, and the answer (409) says so."""
        from core.params import manipulator_from_dict

        self.lease.require(client)
        epoch = self._epoch()
        if self.state() != LoopState.IDLE:
            raise Refused("the configuration can change only when idle", refusal="wrong_state")
        try:
            new = manipulator_from_dict(patch, self.manip)
            check_runnable(new, self.devices)
        except ParameterError as e:
            raise Refused(str(e), 422, kind=e.code) from e
        with self._lock:
            self._still_wanted("config", epoch, client)
            old = self.manip
            self.loop.close()
            self.latest = None
            try:
                self.manip = new
                self.loop = self._start_loop()
            except RuntimeError as e:
                self.manip = old
                why = f"the real-time loop did not start with the new configuration: {e}"
                try:
                    self.loop = self._start_loop()
                except RuntimeError as e2:
                    self.loop_error = f"{why}; nor with the last good one: {e2}"
                    self._event(EventKind.FAULT, self.loop_error, "error")
                    raise Refused(f"configuration refused: {self.loop_error}; reset") from e2
                self.loop_error = None
                self._event(EventKind.CONFIG, f"{why}; rolled back to the last good one", "warning")
                raise Refused(
                    f"configuration refused: {why}; the last good configuration runs again"
                ) from e
            self.loop_error = None
            self.plan = empty_plan(new)
            self._path, self.plan_error, self._checked = None, None, None
        self._event(EventKind.CONFIG, "configuration applied; loop restarted; plan cleared")
        return {"manipulator": new.to_dict()}

    # --- the loop --------------------------------------------------------------------------------

    def _restart_loop(self) -> JsonObject:
        """Reset with the worker gone: a new worker (devices opened anew), state idle; the
        plan is cleared (the new loop has none of it: load or draw it again)."""
        with self._lock:
            with contextlib.suppress(Exception):
                self.loop.close(timeout_s=2.0)
            try:
                self.loop = self._start_loop()
            except RuntimeError as e:
                self.loop_error = f"the real-time loop did not start: {e}"
                raise Refused(f"reset: a new real-time loop did not start: {e}") from e
            self.loop_error = None
            self.latest = None
            self.plan = empty_plan(self.manip)
            self._path, self.plan_error = None, None
        self.store.finish("fault", "the real-time loop process ended")
        self._event(EventKind.RESET, "a new real-time loop started; plan cleared (load it again)")
        return {"state": "idle"}

    def limits(self) -> LoopLimits:
        """The loop's interlock bounds: the console's, with the FBG staleness bound of the
        devices' configuration (``[devices.interrogator] stale_ms``)."""
        return replace(self.settings.limits, stale_ms=float(self.devices.interrogator.stale_ms))

    def _start_loop(self) -> LoopProcess:
        return LoopProcess(
            self.manip,
            self.devices,
            self.limits(),
            self._on_tick,
            self._on_event,
            on_fbg=self._on_fbg,
            on_stats=self._on_stats,
        )

    def _on_fbg(self, raw: FbgOut) -> None:
        self.store.record("/fbg/raw", raw.stamp_ns, raw)

    def _on_stats(self, rows: list[StatsRow]) -> None:
        """Every tick's StatsRow, above 100 Hz (the snapshots come decimated)."""
        self.store.record_stats(rows)

    def _on_tick(self, snap: Snapshot) -> None:
        self.latest = snap
        if "trust" in snap:
            self.trust = snap["trust"]
        self.store.record_tick(snap, self.plan["obstacles"])
        if (tally := self._tally) is not None and tally.closed is None:
            self._tally_tick(tally, snap)

    def _tally_tick(self, tally: RunTally, snap: Snapshot) -> None:
        """The run's summary (server.run_summary): tallied while running; at done, stopped or
        a fault, closed, kept in the recording's metadata and said as an event."""
        state = snap["state"]
        if state == LoopState.RUNNING:
            tally.add(snap, self.plan["obstacles"])
        elif state in (LoopState.DONE, LoopState.STOPPED, LoopState.FAULT):
            self._close_tally(str(state))

    def _close_tally(self, end: str) -> None:
        """The run ended (``end``: done, stopped, fault): its summary closed (once), into the
        open session before it finishes, and said as an event. A run that never ran (armed,
        then stopped) has none."""
        tally = self._tally
        if tally is None or tally.closed is not None or tally.n == 0:
            return
        t_run = self.latest.get("t_run_s") if self.latest else None
        summary = tally.close(end, t_run)
        self.last_summary = summary
        self.store.set_run_summary(summary)
        self._event(EventKind.SUMMARY, f"run summary: {summary_line(summary)}")

    def _on_event(self, ev: Event) -> None:
        ev.setdefault("stamp_ns", time.monotonic_ns())
        # wall-clock time in UTC, the one convention of the page and the session ids
        ev.setdefault("utc", datetime.now(UTC).isoformat(timespec="milliseconds")[:23] + "Z")
        # who held control then (their name, as the others see it): every event says it
        if (holder := self.lease.controller) is not None and "operator" not in ev:
            ev["operator"] = self.lease.display_name(holder)
        # recorded first: an event that closes the session (completed, the loop gone) is
        # still in it (the closing thread below raced it and won, seen in a replay)
        self.events.append(ev)
        self.store.record_event(ev)
        kind = ev.get("kind")
        tally = self._tally
        if tally is not None and tally.n > 0 and ev.get("severity") in ("warning", "error"):
            tally.alarm(f"{kind}: {ev.get('message', '')}")
        # the run's end: its summary before its session closes (the threads below)
        if kind == EventKind.COMPLETED:
            self._close_tally(str(LoopState.DONE))
        elif kind in (LoopState.STOPPED, LoopState.FAULT):
            self._close_tally(str(kind))
        elif ev.get("cause") == InterlockCause.LOOP_EXIT:
            self._close_tally(str(LoopState.FAULT))
        if (
            kind in (LoopState.STOPPED, LoopState.FAULT)
            or ev.get("cause") == InterlockCause.LOOP_EXIT
        ):
            self._stops += 1  # motion stopped: whatever was in flight applies nothing
        if kind == EventKind.COMPLETED:
            # the run is done (the pose held): its session closes as completed
            threading.Thread(
                target=self.store.finish, args=("completed", ev["message"]), daemon=True
            ).start()
        if ev.get("cause") == InterlockCause.LOOP_EXIT:
            # the loop is gone: motion has stopped with it; the state says so (not the last
            # tick's "running"), with this cause (not an older one), the session closes as a
            # fault, reset starts a new loop
            self.loop_error = str(ev["message"])
            if self.latest is not None:
                latest = self.latest.copy()
                latest["state"], latest["reason"] = LoopState.FAULT, ev["message"]
                latest["cause"] = InterlockCause.LOOP_EXIT
                self.latest = latest
            threading.Thread(
                target=self.store.finish, args=("fault", ev["message"]), daemon=True
            ).start()
        for fn in list(self.listeners):
            fn(ev)

    def _event(self, kind: EventKind, message: str, severity: str = "info") -> None:
        self._on_event(
            Event(kind=str(kind), message=message, severity=severity, stamp_ns=time.monotonic_ns())
        )

    # --- control (server.lease) ------------------------------------------------------------------

    def take_control(self, client: Caller, force: bool = False, name: str = "") -> Caller:
        """``client`` takes control (:meth:`ControlLease.take`); the loop's heartbeat starts
        from now."""
        taken = self.lease.take(client, force, name)
        self.loop.send(Heartbeat(time.monotonic_ns()))
        return taken

    def heartbeat(self, client: Caller) -> None:
        if client.id == self.lease.controller and self.lease.authentic(client):
            self.loop.send(Heartbeat(time.monotonic_ns()))

    def has_path(self) -> bool:
        """Whether the loop has a path the plan accepted (arm needs one)."""
        return self._path is not None

    # --- commands --------------------------------------------------------------------------------

    def _epoch(self) -> int:
        """A mark for a command about to take time: :meth:`_still_wanted` refuses it once a
        stop, a loss of control or a fault came after the mark."""
        return self._stops

    def _still_wanted(self, op: str, epoch: int, client: Caller | None) -> None:
        """Refuse ``op`` (409 ``cancelled``) when a stop or a fault came after ``epoch``, or
        ``client`` no longer holds control: a stop wins over anything in flight."""
        if self._stops != epoch:
            raise Refused(
                f"{op}: cancelled (a stop or a fault came while it was in flight)",
                refusal=Refusal.CANCELLED,
            )
        self.lease.require(client)

    def command(
        self, client: Caller | None, op: str, epoch: int | None = None, **args: Any
    ) -> JsonObject:
        """A lifecycle command from ``client``. Stop is accepted from anyone (a safety command)
        and cancels every command in flight; ``epoch``: the outer operation's mark (a scenario
        load's), else taken now. Arm's refusal is also a warning event (``refused``): the
        operator finds why in the event log and the alarms, not only in the answer."""
        try:
            return self._command(client, op, epoch, **args)
        except Refused as e:
            if op == "arm":
                self._event(EventKind.REFUSED, str(e), "warning")
            raise

    def _command(
        self, client: Caller | None, op: str, epoch: int | None, **args: Any
    ) -> JsonObject:
        if op == "stop":
            self._stops += 1
        else:
            self.lease.require(client)
        epoch = self._stops if epoch is None else epoch
        self.store.record_command(op, client.id if client is not None else "", args)
        if op == "stop" and "reason" not in args:
            args = {**args, "reason": self.lease.stop_reason(client)}
        if op == "arm" and (why := self.plan_error) is not None:
            raise Refused(f"arm: {why}", kind=why.kind)
        if op == "arm":
            self._testbed_check(epoch)
        if op != "stop":
            self._still_wanted(op, epoch, client)
        if op == "reset" and not self.loop.alive:
            return self._restart_loop()
        if op == "stop" and not self.loop.alive:
            # no loop, no motion (its drives were disabled as it ended): a stop is never refused
            return {"state": "fault", "stopped": "the real-time loop is not running"}
        before = self.state()
        reason_before = self._last_reason()
        try:
            command = command_for(op, **args)
        except ValueError as e:
            raise Refused(str(e), refusal=Refusal.UNKNOWN_COMMAND) from e
        deadline = time.monotonic() + 30.0
        while True:
            try:
                answer = self.loop.command(command)
                break
            except Refused as e:
                # armed, the drives first ramp to the start pose: start waits for it
                moving = e.refusal == Refusal.STILL_MOVING
                if op == "start" and moving and time.monotonic() < deadline:
                    time.sleep(0.05)
                    continue
                raise
        data = {**answer.data, "state": str(answer.state)}
        if op == "tare":
            store_calibration(self.calibration_file, answer.data)
            # the console's manipulator takes the tare too: a later configuration change
            # (the loop restarted with self.manip) and every session's metadata keep it
            self.manip = with_stored_calibration(self.manip, self.calibration_file)
            self._event(EventKind.CALIBRATION, "FBG reference wavelengths tared and stored")
        elif op == "home":
            self._event(EventKind.CALIBRATION, "drives homed: positions zeroed")
        if op == "insertion":
            self.plan["insertion_mm"] = float(args["insertion_mm"])
        if op in ("insertion", "mode"):
            self._replan(client)
        if op == "arm":
            self._start_session()
            data["session"] = self.store.uid
            self._tally = RunTally(self._mode(), self._prediction)
        elif op == "reset":
            self.store.finish("completed" if before == "done" else before, reason_before)
        return data

    def set_controller(self, client: Caller | None, body: Mapping[str, Any]) -> JsonObject:
        """New gain K, v_m and ε for the loop's controller (idle or stopped only)."""
        self.lease.require(client)
        try:
            control = replace(self.manip.control, **body)
        except ParameterError as e:
            raise Refused(str(e), 422, kind=e.code) from e
        data = self.command(client, "control", control=control)
        self.manip = replace(self.manip, control=control)
        return data

    def controller_settings(self) -> JsonObject:
        """K, v_m and ε (``GET /api/controller``), as a scenario file gives them."""
        return controller_table(self.manip.control)

    def _last_reason(self) -> str:
        return str(self.latest.get("reason", "")) if self.latest else ""

    # --- the plan (server.plan) ------------------------------------------------------------------

    def set_trajectory(self, client: Caller | None, body: Mapping[str, Any]) -> JsonObject:
        """Apply a path: checked (a continuous joint motion within the limits, clear of the
        obstacles) and previewed on the model; refused when the predicted max tracking error
        exceeds ``control.preview_max_error_mm``. A refusal is also a warning event
        (``refused``), as Arm's are: the operator finds it in the event log."""
        try:
            return self._set_trajectory(client, body)
        except Refused as e:
            if e.refusal != Refusal.CANCELLED:
                self._event(EventKind.REFUSED, f"apply: {e}", "warning")
            raise

    def _set_trajectory(self, client: Caller | None, body: Mapping[str, Any]) -> JsonObject:
        self.lease.require(client)
        epoch = self._epoch()
        traj = trajectory_table(body)
        obstacles, q1 = self.plan["obstacles"], self.plan["insertion_mm"]
        sc, made = checked_scenario(self.manip, traj, obstacles, q1)
        mode = self._mode()
        assert sc.path is not None  # a trajectory was given
        with self._testbed_checking("apply", sc.path.duration_s) as chk:
            pvs = previews_to_apply(
                self.manip,
                sc,
                mode,
                made,
                lambda: self._stops != epoch or chk.cancel,
                self.settings.testbed,
                progress=chk.at,
                key=model_key(traj, obstacles, q1, mode),
            )
        self.command(client, "trajectory", epoch, path=sc.path, plan=pvs.model.plan)
        self.plan["trajectory"] = traj
        self._checked = None if pvs.testbed is None else check_key(self.plan, mode)
        path = sc.path
        assert path is not None  # a trajectory was given
        self._path, self.plan_error = path, None
        self._prediction = apply_answer(path, pvs)
        return self._prediction

    def _testbed_check(self, epoch: int) -> None:
        """Arm after a change since Apply's testbed preview (obstacles, start insertion, mode,
        a loaded scenario) previews the run on the testbed again, and refuses what it finds;
        a stop meanwhile cancels it (and the arm)."""
        key, path = check_key(self.plan, self._mode()), self._path
        if path is not None and self.manip.control.preview_on_testbed and key != self._checked:
            with self._testbed_checking("arm", path.duration_s) as chk:
                why = testbed_check(
                    self.manip,
                    path,
                    self.plan,
                    self._mode(),
                    lambda: self._stops != epoch or chk.cancel,
                    self.settings.testbed,
                    progress=chk.at,
                )
            if why:
                raise Refused(f"arm: {why}", kind=why.kind)
            self._checked = key

    @contextlib.contextmanager
    def _testbed_checking(self, what: str, of_s: float) -> Iterator[TestbedCheck]:
        """A testbed preview under way, seen by :meth:`check_progress` and cancelled by
        :meth:`cancel_check`; one at a time (a second is refused: 409 ``busy``)."""
        if not self._check_lock.acquire(blocking=False):
            busy = self.checking.what if self.checking else "a check"
            raise Refused(
                f"{what}: {busy}'s testbed preview is under way (Cancel it, or wait for it)",
                refusal=Refusal.BUSY,
            )
        try:
            self.checking = chk = TestbedCheck(what, of_s)
            yield chk
        finally:
            self.checking = None
            self._check_lock.release()

    def check_progress(self) -> JsonObject:
        """The testbed preview under way (``GET /api/trajectory/check``), or none."""
        chk = self.checking
        return chk.view() if chk is not None else {"active": False}

    def cancel_check(self, client: Caller | None) -> JsonObject:
        """Cancel the testbed preview under way (the controller only): its Apply or Arm
        answers 409 ``cancelled`` and applies nothing."""
        self.lease.require(client)
        chk = self.checking
        if chk is None:
            raise Refused("no testbed preview is under way", refusal=Refusal.WRONG_STATE)
        chk.cancel = True
        return {"cancelling": chk.what}

    def _mode(self) -> Mode:
        return self.latest["mode"] if self.latest else "cl"

    def _replan(self, client: Caller | None) -> None:
        """Plan the applied path again for the present obstacles, start insertion and mode,
        and hand the plan to the loop (not while running: the run keeps the plan it started
        with). A path no continuous motion follows any more is flagged, and arm refused."""
        if self._path is None or self.state() == LoopState.RUNNING:
            return
        try:
            obstacles = () if self._mode() == "cl-noa" else self._obstacles()
        except Refused as e:  # e.g. a new start insertion puts an obstacle over the shaft
            self.plan_error = e
            return
        plan, error = joint_plan(self.manip, self._path, self.plan["insertion_mm"], obstacles)
        if error is not None and str(error) != str(self.plan_error):
            self._event(EventKind.PLAN, f"the applied path cannot be run: {error}", "warning")
        self.plan_error = error
        with contextlib.suppress(Refused):
            self.loop.command(SetPlan(plan))

    def _obstacles(self) -> tuple[Any, ...]:
        return tuple(
            scenario_of(
                self.manip, None, self.plan["obstacles"], self.plan["insertion_mm"]
            ).obstacles
        )

    def _send_obstacles(
        self, client: Caller | None, obstacles: dict[str, ObstacleTable], epoch: int | None = None
    ) -> None:
        sc = scenario_of(self.manip, None, obstacles, self.plan["insertion_mm"])
        self.command(client, "obstacles", epoch, obstacles=list(sc.obstacles))
        self.plan["obstacles"] = obstacles
        self._replan(client)

    def add_obstacle(self, client: Caller | None, body: ObstacleTable) -> str:
        self.lease.require(client)
        with self._lock:
            oid = f"ob{self._next_obstacle}"
            new = {**self.plan["obstacles"], oid: body.copy()}
            self._send_obstacles(client, new)
            self._next_obstacle += 1
        return oid

    def move_obstacle(self, client: Caller | None, oid: str, body: ObstacleTable) -> None:
        self.lease.require(client)
        with self._lock:
            if oid not in self.plan["obstacles"]:
                raise Refused(f"no obstacle {oid[:64]!r}", 404)
            self._send_obstacles(client, {**self.plan["obstacles"], oid: body.copy()})

    def delete_obstacle(self, client: Caller | None, oid: str) -> None:
        self.lease.require(client)
        with self._lock:
            if oid not in self.plan["obstacles"]:
                raise Refused(f"no obstacle {oid[:64]!r}", 404)
            rest = {k: v for k, v in self.plan["obstacles"].items() if k != oid}
            self._send_obstacles(client, rest)

    def load_scenario(self, client: Caller | None, name: str) -> JsonObject:
        """A shipped scenario by name (``case1``, ``case2``, …), or the data dir's."""
        self.lease.require(client)
        return self._load(
            client, named_scenario(name, Path(self.settings.data_dir), self.manip), name
        )

    def load_scenario_data(self, client: Caller | None, data: object) -> JsonObject:
        """A scenario file's content (parsed JSON, as a browser uploads it)."""
        self.lease.require(client)
        sc = uploaded_scenario(data, self.manip)
        return self._load(client, sc, sc.name)

    def scenario_data(self) -> JsonObject:
        """The plan as a scenario file (the format :meth:`load_scenario_data` reads)."""
        return scenario_file(self.plan, self.manip.control)

    def preview_trajectory(self, body: Mapping[str, Any]) -> JsonObject:
        """What applying a trajectory body would give, applying nothing (any client may ask):
        :func:`server.plan.preview_answer`."""
        return preview_answer(self.manip, self.plan, body, self._mode())

    def _load(self, client: Caller | None, sc: Scenario, name: str) -> JsonObject:
        if sc.kind != "tracking" or sc.path is None or sc.waypoints_mm is None:
            raise Refused(
                f"{name} is a {sc.kind} scenario; the console runs tracking scenarios", 422
            )
        # a scenario sets the controller and the start insertion: checked against the loop's
        # table before either is sent, so a refusal leaves nothing half-applied
        state = self.state()
        needs = [s for s in OP_STATES["control"] if s in OP_STATES["insertion"]]
        if state not in needs:
            raise Refused(
                f"loading a scenario needs state {' or '.join(needs)} (now {state})",
                refusal="wrong_state",
            )
        epoch = self._epoch()
        control = replace(sc.control, rate_hz=self.manip.control.rate_hz)
        self.command(client, "control", epoch, control=control)
        self.manip = replace(self.manip, control=control)
        self.command(client, "insertion", epoch, insertion_mm=sc.insertion_mm)
        self.plan["insertion_mm"] = sc.insertion_mm
        obstacles = obstacle_tables(sc, self._next_obstacle)
        self._next_obstacle += len(obstacles)
        self._send_obstacles(client, obstacles, epoch)
        self.command(client, "trajectory", epoch, path=sc.path)
        self.plan["trajectory"] = trajectory_of(sc)
        self._path = sc.path
        # what the simulated shaft can touch (none: free space again); on hardware, nothing
        self.command(client, "environment", epoch, loads=sc.loads)
        self.plan["environment"] = sc.loads.to_dict()
        self._replan(client)
        return {
            "scenario": sc.name,
            "description": sc.description,
            "gain_per_s": control.gain_per_s,
            "duration_s": sc.path.duration_s,
            "length_mm": sc.path.length_mm,
        }

    # --- sessions (server.sessions) --------------------------------------------------------------

    def interlock_limits(self) -> JsonObject:
        """Every bound the loop stops motion at (recorded with each session)."""
        return interlock_limits(self.manip, self.limits())

    def _start_session(self) -> None:
        """Open the session of the run being armed (:func:`server.sessions.session_start`)."""
        meta, attachments = session_start(
            self.manip,
            self.devices,
            self.limits(),
            self.plan,
            self.settings.operator,
            self.settings.config_text,
            getattr(self.loop, "device_info", {}),
        )
        self.store.start(meta, attachments)

    def delete_session(self, client: Caller | None, uid: str) -> None:
        self.lease.require(client)
        self.store.delete(uid)

    # --- the 3-D view ----------------------------------------------------------------------------

    def show_replay_frame(self, page: str, frame: ReplayFrame | None) -> None:
        """Show ``frame`` in page ``page``'s own 3-D view (None: back to live; the other pages
        stay live); a page refreshes it to keep it."""
        if frame is None:
            self.replay_frames.pop(page, None)
        else:
            if page not in self.replay_frames and len(self.replay_frames) >= 64:
                self._drop_stale_replays()
                while len(self.replay_frames) >= 64:  # bounded: the oldest goes
                    oldest = min(self.replay_frames, key=lambda k: self.replay_frames[k][1])
                    self.replay_frames.pop(oldest)
            self.replay_frames[page] = (frame, time.monotonic())

    def shown_replay_frame(self, page: str, max_age_s: float = 30.0) -> ReplayFrame | None:
        """Page ``page``'s replay frame, if it set it in the last ``max_age_s``."""
        got = self.replay_frames.get(page)
        if got is None or time.monotonic() - got[1] > max_age_s:
            return None
        return got[0]

    def _drop_stale_replays(self, max_age_s: float = 30.0) -> None:
        now = time.monotonic()
        for page, (_, at) in list(self.replay_frames.items()):
            if now - at > max_age_s:
                self.replay_frames.pop(page, None)

    def workspace(self) -> JsonObject:
        """The tip's reachable x–z points and the figures the canvas needs (cached)."""
        if self._workspace is None or self._workspace[0] is not self.manip:
            self._workspace = (self.manip, workspace_answer(self.manip))
        return self._workspace[1]

    # --- shutdown --------------------------------------------------------------------------------

    def close(self) -> None:
        state = self.state()
        if self.loop.alive and state in ("armed", "running"):
            with contextlib.suppress(Refused):
                self.loop.command(Stop("server shutdown"))
        self.loop.close()
        self.store.finish("shutdown", f"server shut down while {state}")
