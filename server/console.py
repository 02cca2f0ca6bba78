"""The console's state between the web side and the real-time loop: the plan (trajectory,
obstacles, start insertion) checked against the manipulator, who holds control, the session
recording, the newest telemetry and the event log. No HTTP here (``app.py`` has the routes)."""

from __future__ import annotations

import contextlib
import hmac
import json
import logging
import platform
import re
import secrets
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from core.errors import ParameterError
from core.params import Manipulator
from core.planner import PlanError, planner_for
from core.preview import Preview, preview_run
from core.scenario import check_feasible, list_scenarios, load_scenario, scenario_from_dict
from core.workspace import workspace_xz
from drivers.config import DeviceSettings, config_toml
from recordings.foxglove import Scene
from recordings.recover import RecoverError, is_finished, recover, snapshot
from recordings.replay import Replay, replay_frames
from recordings.writer import SessionRecorder
from server.channels import CHANNELS
from server.messages import SessionInfo
from server.rt.protocol import (
    OP_STATES,
    Heartbeat,
    LoopLimits,
    Refusal,
    SetPlan,
    Stop,
    command_for,
)
from server.rt.supervisor import LOOP_EXIT, CommandError, LoopProcess
from server.software import software_metadata

__all__ = ["Caller", "Console", "ConsoleSettings", "Forbidden", "Refused"]

log = logging.getLogger(__name__)


#: ids and names at the edge (sessions, scenarios, obstacles): letters, digits, _ and -
ID_PATTERN = re.compile(r"[\w-]{1,64}", re.ASCII)
#: waypoints of one trajectory (as the API's TrajectoryBody)
MAX_WAYPOINTS = 200


def _scenario_obstacle(oid: str, o: dict[str, Any]) -> dict[str, Any]:
    """A plan's obstacle (x–z, by id) as a scenario file's obstacle entry."""
    return {
        "shape": "circle",
        "center_mm": o["center_mm"],
        "radius_mm": o["radius_mm"],
        "velocity_mm_per_s": o.get("velocity_mm_per_s", [0.0, 0.0]),
        "name": o.get("name") or oid,
    }


class Refused(Exception):  # noqa: N818 - maps to HTTP 409 / 422
    """A command the console or the loop refused; ``status`` 409 (state) or 422 (input)."""

    def __init__(
        self,
        message: str,
        status: int = 409,
        fail_s_mm: float | None = None,
        refusal: str | None = None,
    ) -> None:
        super().__init__(message)
        self.status = status
        #: a path's refusal: how far along it the plan broke (the page draws it red from there)
        self.fail_s_mm = fail_s_mm
        #: what kind of refusal, for software (the loop's codes: wrong_state, still_moving,
        #: settling, unknown_command, refused; no_loop, no_answer), in the answer's ``refusal``
        self.refusal = refusal


class Forbidden(Exception):  # noqa: N818 - maps to HTTP 403
    pass


@dataclass(frozen=True)
class Caller:
    """Who sends a command: the client's public id (shown to everyone) and the secret issued
    to it (never shown). A command needs both, and control."""

    id: str
    secret: str | None = None


@dataclass(frozen=True)
class ConsoleSettings:
    data_dir: Path
    operator: str = "operator"
    scene_hz: float = 30.0
    limits: LoopLimits = field(default_factory=LoopLimits)
    config_text: str = ""


class Console:
    def __init__(
        self, manip: Manipulator, devices: DeviceSettings, settings: ConsoleSettings
    ) -> None:
        self.manip = manip
        self.devices = devices
        self.settings = settings
        self.sessions_dir = Path(settings.data_dir) / "sessions"
        self.sessions_dir.mkdir(parents=True, exist_ok=True)
        self.latest: dict[str, Any] | None = None
        #: the receivers' drops (FBG, CAN), as the loop last reported them
        self.trust: dict[str, int] = {}
        self.events: deque[dict[str, Any]] = deque(maxlen=500)
        self.listeners: list[Callable[[str, dict[str, Any]], None]] = []
        self.controller: str | None = None
        #: every known client's secret (issued at hello or first control), and given names
        self._secrets: dict[str, str] = {}
        self.names: dict[str, str] = {}
        #: clients whose socket dropped, kept (with control, if they held it) until this
        #: monotonic deadline for a reconnect to resume them (:meth:`resume_client`)
        self._away: dict[str, float] = {}
        self.recorder: SessionRecorder | None = None
        self.session_uid: str | None = None
        self.plan: dict[str, Any] = _empty_plan(manip)
        self._next_obstacle = 1
        self._path: Any = None  # the applied TimedPath
        #: why no continuous (collision-free) joint motion follows the applied path from the
        #: start with the present obstacles; arm is refused while it is set
        self.plan_error: str | None = None
        self._replay_cache: tuple[Any, Replay] | None = None
        self._workspace: tuple[Manipulator, list[list[float]]] | None = None
        # shown in the 3-D view while set and refreshed (a page that went away leaves it)
        self.replay_frame: dict[str, Any] | None = None
        self.replay_frame_at = 0.0
        self._scene_period_ns = int(1e9 / settings.scene_hz)
        self._last_scene_ns = 0
        self._lock = threading.RLock()
        self.calibration_file = Path(settings.data_dir) / "calibration.json"
        self._apply_stored_calibration()
        self.recover_unfinished()
        #: why no loop runs, when one failed to start (the state then reads fault with it)
        self.loop_error: str | None = None
        self.loop = self._start_loop()

    # --- configuration and calibration ---------------------------------------------------------
    def _apply_stored_calibration(self) -> None:
        """λ₀ from the last tare (``<data-dir>/calibration.json``), if it fits this layout."""
        try:
            cal = json.loads(self.calibration_file.read_text())
        except (OSError, json.JSONDecodeError):
            return
        lam = cal.get("reference_wavelengths_nm", [])
        if len(lam) == self.manip.fbg.grating_count:
            fbg = replace(self.manip.fbg, reference_wavelengths_nm=tuple(float(x) for x in lam))
            if cal.get("temperature_reference_nm") is not None:
                fbg = replace(fbg, temperature_reference_nm=float(cal["temperature_reference_nm"]))
            self.manip = replace(self.manip, fbg=fbg)

    def apply_config(self, client: Caller | None, patch: dict[str, Any]) -> dict[str, Any]:
        """Validate a partial manipulator configuration against the current one and, only when
        idle, restart the loop with it (devices reopened)."""
        from core.params import manipulator_from_dict

        self.require_control(client)
        if (self.latest or {}).get("state", "idle") != "idle":
            raise Refused("the configuration can change only when idle", refusal="wrong_state")
        try:
            new = manipulator_from_dict(patch, self.manip)
        except ParameterError as e:
            raise Refused(str(e), 422) from e
        with self._lock:
            self.loop.close()
            self.manip = new
            self.latest = None
            self.plan = _empty_plan(new)
            try:
                self.loop = self._start_loop()
            except RuntimeError as e:
                # the configuration stands; the loop is not running (state: fault, with
                # this reason), and reset tries to start it again
                self.loop_error = f"the real-time loop did not start: {e}"
                self._event("fault", self.loop_error, "error")
                raise Refused(f"configuration applied, but {self.loop_error}; reset") from e
        self._event("config", "configuration applied; loop restarted; plan cleared")
        return {"manipulator": new.to_dict()}

    # --- the loop ------------------------------------------------------------------------------
    def _restart_loop(self) -> dict[str, Any]:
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
            self.plan = _empty_plan(self.manip)
            self._path, self.plan_error = None, None
        self._finish_session("fault", "the real-time loop process ended")
        self._event("reset", "a new real-time loop started; plan cleared (load it again)")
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
        )

    def _on_fbg(self, raw: dict[str, Any]) -> None:
        rec = self.recorder
        if rec is not None:
            rec.put("/fbg/raw", raw["stamp_ns"], raw)

    def _on_tick(self, snap: dict[str, Any]) -> None:
        self.latest = snap
        if "trust" in snap:
            self.trust = snap["trust"]
        rec = self.recorder
        if rec is None:
            return
        t = snap["stamp_ns"]
        rec.put("/loop/tick", t, snap)
        rec.put("/loop/stats", t, snap)
        if t - self._last_scene_ns >= self._scene_period_ns:
            self._last_scene_ns = t
            obs = [(o["center_mm"], o["radius_mm"]) for o in self.plan["obstacles"].values()]
            scene = Scene(
                snap.get("measured_xz"), snap.get("model_xz"), obs, snap.get("reference_mm")
            )
            rec.put("/scene", t, scene)
            for topic, pts in (
                ("/backbone/measured", scene.measured_xz),
                ("/backbone/model", scene.model_xz),
            ):
                if pts:
                    rec.put(topic, t, pts)
            tip = snap.get("tip_mm") or (
                snap["measured_xz"][-1] if snap.get("measured_xz") else None
            )
            if tip is not None:
                rec.put("/tip", t, tip)

    def _on_event(self, ev: dict[str, Any]) -> None:
        ev.setdefault("stamp_ns", time.monotonic_ns())
        # wall-clock time in UTC, the one convention of the page and the session ids
        ev.setdefault("utc", datetime.now(UTC).isoformat(timespec="milliseconds")[:23] + "Z")
        # recorded first: an event that closes the session (completed, the loop gone) is
        # still in it (the closing thread below raced it and won, seen in a replay)
        self.events.append(ev)
        rec = self.recorder  # once: a closing thread may let go of it meanwhile
        if rec is not None:
            rec.put("/events", ev["stamp_ns"], ev)
            rec.put("/log", ev["stamp_ns"], ev)
        if ev.get("kind") == "completed":
            # the run is done (the pose held): its session closes as completed
            threading.Thread(
                target=self._finish_session, args=("completed", ev["message"]), daemon=True
            ).start()
        if ev.get("cause") == LOOP_EXIT:
            # the loop is gone: motion has stopped with it; the state says so (not the last
            # tick's "running"), the session closes as a fault, reset starts a new loop
            if self.latest is not None:
                self.latest = {**self.latest, "state": "fault", "reason": ev["message"]}
            threading.Thread(
                target=self._finish_session, args=("fault", ev["message"]), daemon=True
            ).start()
        for fn in list(self.listeners):
            fn("event", ev)

    def _event(self, kind: str, message: str, severity: str = "info") -> None:
        self._on_event({"kind": kind, "message": message, "severity": severity})

    # --- control ownership ---------------------------------------------------------------------
    def register_client(self, client_id: str, name: str = "") -> Caller:
        """A new client (a WebSocket at its ``hello``, a REST client at its first ``POST
        /api/control``): its public id and an unguessable secret issued to it; ``name``, the
        operator's name if given, is what the others see."""
        with self._lock:
            if client_id in self._secrets:
                raise Forbidden(f"client id {client_id!r} is taken; use its secret")
            secret = secrets.token_urlsafe(24)
            self._secrets[client_id] = secret
            if name:
                self.names[client_id] = name
        return Caller(client_id, secret)

    def forget_client(self, client_id: str) -> None:
        with self._lock:
            self._secrets.pop(client_id, None)
            self.names.pop(client_id, None)

    def authentic(self, client: Caller | None) -> bool:
        """Whether ``client`` is a registered id with its own secret."""
        if client is None or client.secret is None:
            return False
        known = self._secrets.get(client.id)
        return known is not None and hmac.compare_digest(known, client.secret)

    def display_name(self, client_id: str | None) -> str:
        if client_id is None:
            return "nobody"
        name = self.names.get(client_id)
        return f"{name} ({client_id})" if name else client_id

    def holder(self) -> Caller | None:
        """The controlling client with its secret, for the server's own edits on its behalf
        (the 3-D view's gizmos when enabled); never sent to anyone."""
        with self._lock:
            cid = self.controller
            return None if cid is None else Caller(cid, self._secrets.get(cid))

    def require_control(self, client: Caller | None) -> None:
        if self.controller is None or client is None or client.id != self.controller:
            holder = self.display_name(self.controller)
            raise Forbidden(
                f"this client does not hold control ({holder} does); observers cannot command"
            )
        if not self.authentic(client):
            raise Forbidden(f"wrong or missing secret for client {client.id!r}")

    def take_control(self, client: Caller, force: bool = False, name: str = "") -> Caller:
        """``client`` takes control (``force``: from whoever holds it). A client id seen for
        the first time without a secret is registered and its secret returned; a known id
        needs its secret."""
        with self._lock:
            known = client.id in self._secrets
            if known and not self.authentic(client):
                raise Forbidden(f"wrong or missing secret for client {client.id!r}")
            if not known and client.secret is not None:
                raise Forbidden(f"client {client.id!r} is not known here; send no secret")
            if self.controller not in (None, client.id) and not force:
                raise Refused(
                    f"control is held by {self.display_name(self.controller)}; it must be "
                    "released or handed over"
                )
            if not known:
                client = self.register_client(client.id, name)
            elif name:
                self.names[client.id] = name
            before = self.controller
            self.controller = client.id
        taken = (
            f" (taken from {self.display_name(before)})" if before not in (None, client.id) else ""
        )
        self._event("control", f"{self.display_name(client.id)} holds control{taken}")
        self.loop.send(Heartbeat())
        return client

    def release_control(self, client: Caller) -> None:
        with self._lock:
            if self.controller == client.id and self.authentic(client):
                self.controller = None
                self._event("control", f"{self.display_name(client.id)} released control")

    def drop_client(self, client: Caller, grace_s: float) -> None:
        """A client went away (its socket closed): it is kept ``grace_s`` for a reconnect to
        resume it (control too: the loop's heartbeat interlock still stops motion after 2 s
        without the operator); then :meth:`expire_client` releases and forgets it."""
        with self._lock:
            if not self.authentic(client):
                return
            self._away[client.id] = time.monotonic() + grace_s
            held = self.controller == client.id
        if held:
            self._event(
                "control",
                f"{self.display_name(client.id)}'s connection dropped: control kept for "
                f"{grace_s:g} s for it to reconnect",
                "warning",
            )

    def expire_client(self, client: Caller) -> None:
        """The grace of a dropped client ran out without a reconnect: control released (an
        alarm: the operator's page lost it), the client forgotten."""
        with self._lock:
            due = self._away.get(client.id)
            if due is None or time.monotonic() < due:
                return  # resumed meanwhile (or a newer drop with its own deadline)
            del self._away[client.id]
            held = self.controller == client.id and self.authentic(client)
            if held:
                self.controller = None
        if held:
            self._event(
                "control",
                f"{self.display_name(client.id)} did not reconnect in time: control released",
                "warning",
            )
        self.forget_client(client.id)

    def resume_client(self, fresh: Caller, old: Caller) -> Caller:
        """A reconnected socket (``fresh``, its new identity) takes up ``old`` (id and secret
        from before the drop) while its grace lasts; ``fresh`` is forgotten."""
        with self._lock:
            if not self.authentic(old) or old.id not in self._away:
                raise Forbidden(
                    f"client {old.id!r} cannot be resumed (its grace ran out, it is still "
                    "connected, or the secret is wrong)"
                )
            del self._away[old.id]
            held = self.controller == old.id
        self.forget_client(fresh.id)
        if held:
            self._event("control", f"{self.display_name(old.id)} reconnected: control kept")
        return old

    def heartbeat(self, client: Caller) -> None:
        if client.id == self.controller and self.authentic(client):
            self.loop.send(Heartbeat())

    def has_path(self) -> bool:
        """Whether the loop has a path the plan accepted (arm needs one)."""
        return self._path is not None

    # --- commands ------------------------------------------------------------------------------
    def command(self, client: Caller | None, op: str, **args: Any) -> dict[str, Any]:
        """A lifecycle command from ``client``. Stop is accepted from anyone (a safety command)."""
        if op != "stop":
            self.require_control(client)
        if self.recorder is not None:
            who = client.id if client is not None and client.id else ""
            self.recorder.put("/commands", time.monotonic_ns(), (op, who, _plain(args)))
        if op == "stop" and "reason" not in args:
            # who pressed it, in the stop's reason (the event, the session, the page's alarm)
            if client is not None and self.authentic(client):
                who = self.display_name(client.id)
            elif client is not None:
                who = f"unverified client {client.id!r}"  # stop needs no identity: not proven
            else:
                who = "a client without identity"
            args = {**args, "reason": f"operator stop by {who}"}
        if op == "arm" and self.plan_error is not None:
            raise Refused(f"arm: {self.plan_error}")
        if op == "reset" and not self.loop.alive:
            return self._restart_loop()
        before = self.latest["state"] if self.latest else "idle"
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
            except CommandError as e:
                # armed, the drives first ramp to the start pose: start waits for it
                moving = e.code == Refusal.STILL_MOVING
                if op == "start" and moving and time.monotonic() < deadline:
                    time.sleep(0.05)
                    continue
                raise Refused(str(e), refusal=e.code) from e
        data = {**answer.data, "state": str(answer.state)}
        if op == "tare":
            self.calibration_file.write_text(
                json.dumps({**data, "stamp": datetime.now(UTC).isoformat()})
            )
            # the console's manipulator takes the tare too: a later configuration change
            # (the loop restarted with self.manip) and every session's metadata keep it
            self._apply_stored_calibration()
            self._event("calibration", "FBG reference wavelengths tared and stored")
        elif op == "home":
            self._event("calibration", "drives homed: positions zeroed")
        if op == "insertion":
            self.plan["insertion_mm"] = float(args["insertion_mm"])
        if op in ("insertion", "mode"):
            self._replan(client)
        if op == "arm":
            self._start_session()
            data["session"] = self.session_uid
        elif op == "reset":
            self._finish_session("completed" if before == "done" else before, reason_before)
        return data

    def set_controller(self, client: Caller | None, body: dict[str, Any]) -> dict[str, Any]:
        """New gain K, v_m and ε for the loop's controller (idle or stopped only)."""
        self.require_control(client)
        try:
            control = replace(self.manip.control, **body)
        except ParameterError as e:
            raise Refused(str(e), 422) from e
        data = self.command(client, "control", control=control)
        self.manip = replace(self.manip, control=control)
        return data

    def controller_settings(self) -> dict[str, Any]:
        c = self.manip.control
        return {
            "gain_per_s": c.gain_per_s,
            "avoidance_speed_mm_per_s": c.avoidance_speed_mm_per_s,
            "avoidance_distance_mm": c.avoidance_distance_mm,
        }

    def _last_reason(self) -> str:
        return str(self.latest.get("reason", "")) if self.latest else ""

    def _scenario(
        self, trajectory: dict[str, Any] | None, obstacles: dict[str, Any], insertion_mm: float
    ) -> Any:
        data: dict[str, Any] = {
            "name": "console",
            "kind": "tracking",
            "start": {"insertion_mm": insertion_mm},
            "obstacles": [_scenario_obstacle(oid, o) for oid, o in obstacles.items()],
            "trajectory": trajectory or {"type": "polyline", "waypoints_mm": [[0, 1], [0, 2]]},
        }
        try:
            sc = scenario_from_dict(data, self.manip)
            if trajectory is None:
                sc = replace(sc, path=None, waypoints_mm=None)
            check_feasible(sc, self.manip)
        except PlanError as e:
            raise Refused(str(e), 422, fail_s_mm=e.s_mm) from e
        except ParameterError as e:
            raise Refused(str(e), 422) from e
        return sc

    def set_trajectory(self, client: Caller | None, body: dict[str, Any]) -> dict[str, Any]:
        """Apply a path: checked (a continuous joint motion within the limits, clear of the
        obstacles) and previewed on the model; refused when the predicted max tracking error
        exceeds ``control.preview_max_error_mm``."""
        self.require_control(client)
        traj = _trajectory_table(body)
        sc = self._scenario(traj, self.plan["obstacles"], self.plan["insertion_mm"])
        pv = self._preview(sc)
        if not pv.ok:
            raise Refused(pv.error or "trajectory: the preview failed", 422)
        self.command(client, "trajectory", path=sc.path, plan=pv.plan)
        self.plan["trajectory"] = traj
        self._path, self.plan_error = sc.path, None
        return {
            "duration_s": sc.path.duration_s,
            "length_mm": sc.path.length_mm,
            "predicted_max_error_mm": pv.max_error_mm,
        }

    def _mode(self) -> str:
        return str((self.latest or {}).get("mode", "cl"))

    def _preview(self, sc: Any) -> Preview:
        """The run of ``sc``'s path previewed on the model (plan + controller)."""
        return preview_run(self.manip, sc.path, sc.insertion_mm, sc.obstacles, self._mode())

    def _replan(self, client: Caller | None) -> None:
        """Plan the applied path again for the present obstacles, start insertion and mode,
        and hand the plan to the loop (not while running: the run keeps the plan it started
        with). A path no continuous motion follows any more is flagged, and arm refused."""
        if self._path is None or (self.latest or {}).get("state") == "running":
            return
        try:
            obstacles = () if self._mode() == "cl-noa" else self._obstacles()
        except Refused as e:  # e.g. a new start insertion puts an obstacle over the shaft
            self.plan_error = str(e)
            return
        q0 = [self.plan["insertion_mm"]] + [0.0] * len(self.manip.segments)
        plan = None
        planner = planner_for(self.manip)
        if planner.supported:
            try:
                plan = planner.plan(
                    self._path, q0, obstacles, clearance_mm=self.manip.control.min_clearance_mm
                )
                self.plan_error = None
            except ParameterError as e:
                if self.plan_error != str(e):
                    self._event("plan", f"the applied path cannot be run: {e}", "warning")
                self.plan_error = str(e)
        with contextlib.suppress(CommandError):
            self.loop.command(SetPlan(plan))

    def _obstacles(self) -> tuple[Any, ...]:
        return tuple(
            self._scenario(None, self.plan["obstacles"], self.plan["insertion_mm"]).obstacles
        )

    def _send_obstacles(self, client: Caller | None, obstacles: dict[str, Any]) -> None:
        sc = self._scenario(None, obstacles, self.plan["insertion_mm"])
        self.command(client, "obstacles", obstacles=list(sc.obstacles))
        self.plan["obstacles"] = obstacles
        self._replan(client)

    def add_obstacle(self, client: Caller | None, body: dict[str, Any]) -> str:
        self.require_control(client)
        with self._lock:
            oid = f"ob{self._next_obstacle}"
            new = {**self.plan["obstacles"], oid: dict(body)}
            self._send_obstacles(client, new)
            self._next_obstacle += 1
        return oid

    def move_obstacle(self, client: Caller | None, oid: str, body: dict[str, Any]) -> None:
        self.require_control(client)
        with self._lock:
            if oid not in self.plan["obstacles"]:
                raise Refused(f"no obstacle {oid[:64]!r}", 404)
            self._send_obstacles(client, {**self.plan["obstacles"], oid: dict(body)})

    def delete_obstacle(self, client: Caller | None, oid: str) -> None:
        self.require_control(client)
        with self._lock:
            if oid not in self.plan["obstacles"]:
                raise Refused(f"no obstacle {oid[:64]!r}", 404)
            rest = {k: v for k, v in self.plan["obstacles"].items() if k != oid}
            self._send_obstacles(client, rest)

    def load_scenario(self, client: Caller | None, name: str) -> dict[str, Any]:
        """A shipped scenario by name (``case1``, ``case2``, …)."""
        self.require_control(client)
        if not ID_PATTERN.fullmatch(name):
            raise Refused(f"no scenario {name[:64]!r}", 404)
        own = Path(self.settings.data_dir) / "scenarios" / f"{name}.json"
        if name not in list_scenarios() and not own.is_file():
            known = ", ".join(list_scenarios())
            raise Refused(
                f"no scenario {name!r} (shipped: {known}; or <data-dir>/scenarios/{name}.json)",
                404,
            )
        try:
            # by name only: a shipped one, or one of the data dir's (never a path)
            sc = load_scenario(name if name in list_scenarios() else str(own), self.manip)
        except ParameterError as e:
            raise Refused(str(e), 422) from e
        return self._load(client, sc, name)

    def load_scenario_data(self, client: Caller | None, data: Any) -> dict[str, Any]:
        """A scenario file's content (parsed JSON, as a browser uploads it)."""
        self.require_control(client)
        traj = data.get("trajectory") if isinstance(data, dict) else None
        wp = traj.get("waypoints_mm") if isinstance(traj, dict) else None
        if isinstance(wp, list) and len(wp) > MAX_WAYPOINTS:
            raise Refused(
                f"trajectory.waypoints_mm: {len(wp)} waypoints, at most {MAX_WAYPOINTS}", 422
            )
        try:
            sc = scenario_from_dict(data, self.manip)
            check_feasible(sc, self.manip)
        except ParameterError as e:
            raise Refused(str(e), 422) from e
        return self._load(client, sc, sc.name)

    def scenario_data(self) -> dict[str, Any]:
        """The plan as a scenario file (the format :meth:`load_scenario_data` reads)."""
        ctl = self.manip.control
        traj = self.plan["trajectory"]
        return {
            "name": "console-plan",
            "description": f"saved from the console on {datetime.now(UTC).isoformat()[:19]}",
            "kind": "tracking",
            "controller": {
                "gain_per_s": ctl.gain_per_s,
                "avoidance_speed_mm_per_s": ctl.avoidance_speed_mm_per_s,
                "avoidance_distance_mm": ctl.avoidance_distance_mm,
            },
            "start": {"insertion_mm": self.plan["insertion_mm"]},
            **({"trajectory": traj} if traj is not None else {}),
            "obstacles": [_scenario_obstacle(oid, o) for oid, o in self.plan["obstacles"].items()],
        }

    def preview_trajectory(self, body: dict[str, Any]) -> dict[str, Any]:
        """What applying a trajectory body would give, applying nothing (any client may ask):
        the sampled path (≤ 400 points), whether a continuous joint motion follows it within
        the limits and clear of the present obstacles (and where it breaks), and the run
        simulated on the model (core/preview.py): the predicted tip path, each joint's margin,
        where avoidance acts and the predicted max tracking error."""
        traj = _trajectory_table(body)
        error: str | None = None
        fail_s: float | None = None
        try:
            sc = self._scenario(traj, self.plan["obstacles"], self.plan["insertion_mm"])
        except Refused as e:
            sc, error, fail_s = None, str(e), e.fail_s_mm
        if sc is None:
            try:  # draw the path even when it is not feasible
                sc = scenario_from_dict(
                    {"name": "preview", "trajectory": traj, "start": {}}, self.manip
                )
            except ParameterError as e:
                return {"ok": False, "error": str(e), "points_mm": []}
        P, S = sc.path.points_mm, sc.path.s_mm
        idx = np.unique(np.linspace(0, len(P) - 1, min(len(P), 400)).astype(int))
        out: dict[str, Any] = {
            "ok": error is None,
            "error": error,
            "points_mm": [[float(P[i][0]), float(P[i][2])] for i in idx],
            "s_mm": [round(float(S[i]), 2) for i in idx],
            "length_mm": sc.path.length_mm,
            "duration_s": sc.path.duration_s,
        }
        if error is None:
            pv = self._preview(sc)
            out.update(pv.to_dict())
        else:
            out["fail_s_mm"] = fail_s
        return out

    def _load(self, client: Caller | None, sc: Any, name: str) -> dict[str, Any]:
        if sc.kind != "tracking" or sc.path is None or sc.waypoints_mm is None:
            raise Refused(
                f"{name} is a {sc.kind} scenario; the console runs tracking scenarios", 422
            )
        # a scenario sets the controller and the start insertion: checked against the loop's
        # table before either is sent, so a refusal leaves nothing half-applied
        state = self.latest["state"] if self.latest else "idle"
        needs = [s for s in OP_STATES["control"] if s in OP_STATES["insertion"]]
        if state not in needs:
            raise Refused(
                f"loading a scenario needs state {' or '.join(needs)} (now {state})",
                refusal="wrong_state",
            )
        control = replace(sc.control, rate_hz=self.manip.control.rate_hz)
        self.command(client, "control", control=control)
        self.manip = replace(self.manip, control=control)
        self.command(client, "insertion", insertion_mm=sc.insertion_mm)
        self.plan["insertion_mm"] = sc.insertion_mm
        obstacles = {}
        for ob in sc.obstacles:
            oid = f"ob{self._next_obstacle}"
            self._next_obstacle += 1
            obstacles[oid] = {
                "shape": "circle",
                "center_mm": [ob.center_mm[0], ob.center_mm[2]],
                "radius_mm": ob.radius_mm,
                "velocity_mm_per_s": [ob.velocity_mm_per_s[0], ob.velocity_mm_per_s[2]],
                "name": ob.name,
            }
        self._send_obstacles(client, obstacles)
        wp = [[float(p[0]), float(p[2])] for p in sc.waypoints_mm]
        body: dict[str, Any] = {
            # as the file gives it (an arc: a spline through its three points, as the page
            # draws it; the run follows the arc itself)
            "kind": "polyline" if sc.trajectory_type == "polyline" else "spline",
            "waypoints_mm": wp,
            "speed_mm_per_s": sc.path.speed_mm_per_s,
            "dwell_s": (sc.path.dwell_start_s, sc.path.dwell_end_s),
        }
        self.command(client, "trajectory", path=sc.path)
        self.plan["trajectory"] = _trajectory_table(body)
        self._path = sc.path
        self._replan(client)
        return {
            "scenario": sc.name,
            "description": sc.description,
            "gain_per_s": control.gain_per_s,
            "duration_s": sc.path.duration_s,
            "length_mm": sc.path.length_mm,
        }

    # --- sessions ------------------------------------------------------------------------------
    def recover_unfinished(self) -> list[str]:
        """Finish every session a crash left open (its side file still ``active``, or its file
        without a summary): rewritten as a complete indexed file with exit status
        ``crashed``, the side file made to agree. Returns the uids recovered."""
        done = []
        for meta_path in sorted(self.sessions_dir.glob("*.json")):
            try:
                meta = json.loads(meta_path.read_text())
            except (OSError, json.JSONDecodeError):
                continue
            f = meta_path.with_suffix(".mcap")
            if not f.exists():
                continue
            finished = is_finished(f)
            if finished and not meta.get("active"):
                continue
            uid = meta.get("uid", meta_path.stem)
            try:
                res = None if finished else recover(f)
            except RecoverError as e:
                log.error("session %s could not be recovered: %s", uid, e)
                continue
            closing = dict(res.metadata) if res is not None else {}
            closing.pop("config", None)
            meta.update(
                {k: closing[k] for k in ("stop_time", "exit_status", "reason") if k in closing}
            )
            meta.setdefault("exit_status", "crashed")
            meta["active"] = False
            meta_path.write_text(json.dumps(meta))
            log.warning("session %s was left open by a crash: recovered", uid)
            done.append(uid)
        return done

    def download_file(self, uid: str) -> tuple[Path, bool]:
        """The file to send for ``uid``: the session file itself, or, for the session still
        recording, a finished snapshot of it (``True``: a temporary file, the caller deletes
        it). Either way an indexed file every viewer opens."""
        f = self.session_file(uid)
        if uid == self.session_uid:
            try:
                return snapshot(f), True
            except RecoverError as e:
                raise Refused(f"session {uid} is recording and cannot be copied now: {e}") from e
        return f, False

    def interlock_limits(self) -> dict[str, Any]:
        """Every bound the loop stops motion at (recorded with each session)."""
        c, ins = self.manip.control, self.manip.insertion
        return {
            **asdict(self.limits()),
            "max_tension_N": c.max_tension_N,
            "max_bend_deg": c.max_bend_deg,
            "min_clearance_mm": c.min_clearance_mm,
            "insertion_mm": [ins.min_mm, ins.max_mm],
        }

    def _start_session(self) -> None:
        with self._lock:
            if self.recorder is not None:
                return
            uid = datetime.now(UTC).strftime("%Y%m%dT%H%M%S") + "-" + uuid.uuid4().hex[:6]
            meta = {
                "uid": uid,
                "operator": self.settings.operator,
                "start_time": datetime.now(UTC).isoformat(timespec="milliseconds"),
                **software_metadata(),
                "host": platform.node(),
                "rate_hz": str(self.manip.control.rate_hz),
                "config": json.dumps(
                    {"manipulator": self.manip.to_dict(), "devices": asdict(self.devices)}
                ),
                "interlock_limits": json.dumps(self.interlock_limits()),
                "plan": json.dumps(self.plan),
            }
            attachments = [
                (
                    "config.toml",
                    "application/toml",
                    config_toml(
                        self.manip,
                        self.devices,
                        f"Tendril session {uid}: the whole configuration (manipulator and\n"
                        "devices); `tendril serve --config config.toml` runs with it again.\n"
                        "The loop's interlock limits are in the metadata (interlock_limits).",
                    ).encode(),
                )
            ]
            if self.settings.config_text:
                attachments.append(
                    ("config-given.toml", "application/toml", self.settings.config_text.encode())
                )
            self.recorder = SessionRecorder(
                self.sessions_dir / f"{uid}.mcap", CHANNELS, meta, attachments
            )
            self.session_uid = uid
            (self.sessions_dir / f"{uid}.json").write_text(json.dumps({**meta, "active": True}))
        self._event("session", f"recording session {uid}")

    def _finish_session(self, exit_status: str, reason: str) -> None:
        with self._lock:
            rec, uid = self.recorder, self.session_uid
            if rec is None or uid is None:
                return
            self.recorder, self.session_uid = None, None
        meta = rec.finish(exit_status, reason)
        meta.pop("config", None)
        (self.sessions_dir / f"{uid}.json").write_text(json.dumps({**meta, "active": False}))
        self._event("session", f"session {uid} finished ({exit_status})")

    def sessions(self) -> list[SessionInfo]:
        out = []
        for meta_path in sorted(self.sessions_dir.glob("*.json"), reverse=True):
            try:
                meta = json.loads(meta_path.read_text())
            except (OSError, json.JSONDecodeError):
                continue
            f = meta_path.with_suffix(".mcap")
            uid = meta.get("uid", meta_path.stem)
            out.append(
                SessionInfo(
                    uid=uid,
                    file=f.name,
                    operator=meta.get("operator", ""),
                    start_time=meta.get("start_time", ""),
                    stop_time=meta.get("stop_time"),
                    exit_status=meta.get("exit_status")
                    or (None if uid == self.session_uid else "unfinished"),
                    reason=meta.get("reason"),
                    size_bytes=f.stat().st_size if f.exists() else 0,
                    active=uid == self.session_uid,
                )
            )
        return out

    def session_file(self, uid: str) -> Path:
        if not ID_PATTERN.fullmatch(uid):
            raise Refused(f"no session {uid[:64]!r}", 404)
        f = self.sessions_dir / f"{uid}.mcap"
        if not f.exists():
            raise Refused(f"no session {uid!r}", 404)
        return f

    def delete_session(self, client: Caller | None, uid: str) -> None:
        self.require_control(client)
        f = self.session_file(uid)
        if uid == self.session_uid:
            raise Refused("the session being recorded cannot be deleted")
        f.unlink()
        f.with_suffix(".json").unlink(missing_ok=True)

    def replay(self, uid: str, hz: float = 30.0) -> Replay:
        """A recorded session at display rate (the last one asked for is cached)."""
        f = self.session_file(uid)
        key = (uid, hz, f.stat().st_mtime_ns)
        with self._lock:
            if self._replay_cache is not None and self._replay_cache[0] == key:
                return self._replay_cache[1]
        rep = replay_frames(f, hz)
        with self._lock:
            self._replay_cache = (key, rep)
        return rep

    def show_replay_frame(self, frame: dict[str, Any] | None) -> None:
        """Show ``frame`` in the 3-D view (None: back to live); a page refreshes it to keep it."""
        self.replay_frame, self.replay_frame_at = frame, time.monotonic()

    def shown_replay_frame(self, max_age_s: float = 30.0) -> dict[str, Any] | None:
        """The replay frame for the 3-D view, if a page set it in the last ``max_age_s``."""
        if self.replay_frame is None or time.monotonic() - self.replay_frame_at > max_age_s:
            return None
        return self.replay_frame

    def workspace(self) -> dict[str, Any]:
        """The tip's reachable x–z points under the controller's joint limits (cached)."""
        if self._workspace is None or self._workspace[0] is not self.manip:
            pts = workspace_xz(self.manip)
            self._workspace = (self.manip, [[round(x, 2), round(z, 2)] for x, z in pts])
        return {
            "points_mm": self._workspace[1],
            "length_mm": self.manip.segment_ends_mm[-1],
            "insertion_mm": [self.manip.insertion.min_mm, self.manip.insertion.max_mm],
            "avoidance_distance_mm": self.manip.control.avoidance_distance_mm,
            "max_bend_deg": self.manip.control.max_bend_deg,
            "max_tension_N": self.manip.control.max_tension_N,
            "segments": len(self.manip.segments),
            # each tendon's segment (1-based), in the order of the tensions in the telemetry
            "tendon_segments": [
                i + 1 for i, seg in enumerate(self.manip.segments) for _ in seg.tendons
            ],
            "gratings": self.manip.fbg.grating_count,
            "strain_order": list(self.manip.fbg.strain_order),
        }

    # --- shutdown ------------------------------------------------------------------------------
    def close(self) -> None:
        state = self.latest["state"] if self.latest else "idle"
        try:
            if self.loop.alive and state in ("armed", "running"):
                self.loop.command(Stop("server shutdown"))
        except CommandError:
            pass
        self.loop.close()
        self._finish_session("shutdown", f"server shut down while {state}")


def _empty_plan(manip: Manipulator) -> dict[str, Any]:
    """No trajectory, no obstacles, the stage at its start (a new console, a new loop)."""
    return {"trajectory": None, "obstacles": {}, "insertion_mm": manip.insertion.min_mm}


def _trajectory_table(body: dict[str, Any]) -> dict[str, Any]:
    """A trajectory body (the API's ``TrajectoryBody``) as a scenario file's table."""
    return {
        "type": body["kind"],
        "waypoints_mm": body["waypoints_mm"],
        "speed_mm_per_s": body["speed_mm_per_s"],
        "dwell_s": list(body["dwell_s"]),
    }


def _plain(args: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in args.items() if isinstance(v, str | int | float | bool | list | dict)}
