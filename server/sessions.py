"""The recorded sessions (docs/protocols.md, "Recording"): one MCAP file and a JSON side file
each under ``<data-dir>/sessions``, the one being recorded, their listing, download (a finished
snapshot of the open one), deletion, replay at display rate, and the recovery of those a crash
left open."""

from __future__ import annotations

import itertools
import json
import logging
import math
import platform
import re
import threading
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from pydantic import TypeAdapter, ValidationError

from core.params import Manipulator
from drivers.config import DeviceSettings, config_toml
from recordings.foxglove import Scene
from recordings.recover import RecoverError, is_finished, recover, snapshot
from recordings.replay import Replay, replay_frames
from recordings.software import software_metadata
from recordings.writer import SessionRecorder
from server.channels import CHANNELS
from server.errors import Refused
from server.messages import SessionInfo
from server.plan_tables import ObstacleTable, Plan
from server.rt.envelope import Event
from server.rt.protocol import EventKind, JsonObject, LoopLimits, Snapshot, StatsRow
from server.run_summary import RunSummary

__all__ = ["ID_PATTERN", "SessionStore", "interlock_limits", "session_start"]

log = logging.getLogger(__name__)
#: a session file's attachments: (name, media type, bytes)
_Attachments = list[tuple[str, str, bytes]]

#: ids and names at the edge (sessions, scenarios, obstacles): letters, digits, _ and -
ID_PATTERN = re.compile(r"[\w-]{1,64}", re.ASCII)


class SessionStore:
    """The sessions under ``directory``; ``say(kind, message)`` logs an event."""

    def __init__(self, directory: Path, say: Callable[..., None], scene_hz: float = 30.0) -> None:
        self.dir = directory
        self.dir.mkdir(parents=True, exist_ok=True)
        self._say = say
        self._lock = threading.RLock()
        self.recorder: SessionRecorder | None = None
        self.uid: str | None = None  # the session being recorded
        self._replay_cache: tuple[Any, Replay] | None = None
        self._scene_period_ns = int(1e9 / scene_hz)
        self._last_scene_ns = 0
        self._reset_counts()
        self._open_summary: RunSummary | None = None  # the open session's run, once ended

    def recover_unfinished(self) -> list[str]:
        """Finish every session a crash left open (its side file still ``active``, or its file
        without a summary): rewritten as a complete indexed file with exit status
        ``crashed``, the side file made to agree. Returns the uids recovered."""
        done = []
        for meta_path in sorted(self.dir.glob("*.json")):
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

    def start(
        self, meta: Mapping[str, str], attachments: Callable[[str], list[tuple[str, str, bytes]]]
    ) -> str:
        """Open a session (none open yet) with its metadata; returns its uid (new, or the
        open one's)."""
        with self._lock:
            if self.recorder is not None:
                assert self.uid is not None
                return self.uid
            uid = datetime.now(UTC).strftime("%Y%m%dT%H%M%S") + "-" + uuid.uuid4().hex[:6]
            meta = {"uid": uid, **meta}
            self._open_summary = None
            self.recorder = SessionRecorder(
                self.dir / f"{uid}.mcap", CHANNELS, meta, attachments(uid)
            )
            self.uid = uid
            self._reset_counts()
            (self.dir / f"{uid}.json").write_text(json.dumps({**meta, "active": True}))
        self._say(EventKind.SESSION, f"recording session {uid}")
        return uid

    def set_run_summary(self, summary: RunSummary) -> None:
        """The open session's run summary, into its metadata (``run_summary``, JSON) and its
        index (the sessions table) now, before it closes."""
        with self._lock:
            rec, uid = self.recorder, self.uid
        if rec is None or uid is None:
            return
        rec.metadata["run_summary"] = json.dumps(summary)
        self._open_summary = summary

    def finish(self, exit_status: str, reason: str) -> None:
        with self._lock:
            rec, uid = self.recorder, self.uid
            if rec is None or uid is None:
                return
            self.recorder, self.uid = None, None
        rec.metadata.update(
            ticks_recorded=str(self.ticks_recorded),
            ticks_missing=str(self.ticks_missing),
            loop_messages_dropped=str(self._dropped_last - (self._dropped_first or 0)),
        )
        meta = rec.finish(exit_status, reason)
        meta.pop("config", None)
        (self.dir / f"{uid}.json").write_text(json.dumps({**meta, "active": False}))
        self._say(EventKind.SESSION, f"session {uid} finished ({exit_status})")

    def list(self) -> list[SessionInfo]:
        out = []
        for meta_path in sorted(self.dir.glob("*.json"), reverse=True):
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
                    or (None if uid == self.uid else "unfinished"),
                    reason=meta.get("reason"),
                    size_bytes=f.stat().st_size if f.exists() else 0,
                    active=uid == self.uid,
                    run_summary=self._open_summary if uid == self.uid else _summary(meta),
                )
            )
        return out

    def file(self, uid: str) -> Path:
        if not ID_PATTERN.fullmatch(uid):
            raise Refused(f"no session {uid[:64]!r}", 404)
        f = self.dir / f"{uid}.mcap"
        if not f.exists():
            raise Refused(f"no session {uid!r}", 404)
        return f

    def download_file(self, uid: str) -> tuple[Path, bool]:
        """The file to send for ``uid``: the session file itself, or, for the session still
        recording, a finished snapshot of it (``True``: a temporary file, the caller deletes
        it). Either way an indexed file every viewer opens."""
        f = self.file(uid)
        if uid == self.uid:
            try:
                return snapshot(f), True
            except RecoverError as e:
                raise Refused(f"session {uid} is recording and cannot be copied now: {e}") from e
        return f, False

    def delete(self, uid: str) -> None:
        f = self.file(uid)
        if uid == self.uid:
            raise Refused("the session being recorded cannot be deleted")
        f.unlink()
        f.with_suffix(".json").unlink(missing_ok=True)

    def replay(self, uid: str, hz: float = 30.0) -> Replay:
        """A recorded session at display rate (the last one asked for is cached)."""
        f = self.file(uid)
        key = (uid, hz, f.stat().st_mtime_ns)
        with self._lock:
            if self._replay_cache is not None and self._replay_cache[0] == key:
                return self._replay_cache[1]
        rep = replay_frames(f, hz)
        with self._lock:
            self._replay_cache = (key, rep)
        return rep

    def record(self, topic: str, stamp_ns: int, message: Any) -> None:
        """A message into the open session, if any."""
        rec = self.recorder  # once: a closing thread may let go of it meanwhile
        if rec is not None:
            rec.put(topic, stamp_ns, message)

    def record_command(self, op: str, client_id: str, args: Mapping[str, object]) -> None:
        """An operator command into the open session (its plain-data arguments)."""
        plain = {
            k: v for k, v in args.items() if isinstance(v, str | int | float | bool | list | dict)
        }
        self.record("/commands", time.monotonic_ns(), (op, client_id, plain))

    def record_event(self, ev: Event) -> None:
        """An event into the open session: on ``/events`` and as Foxglove's log."""
        rec = self.recorder
        if rec is not None:
            rec.put("/events", ev["stamp_ns"], ev)
            rec.put("/log", ev["stamp_ns"], ev)

    def record_stats(self, rows: Sequence[StatsRow]) -> None:
        """Every tick's StatsRow into the open session (``/loop/stats``, full rate)."""
        rec = self.recorder
        if rec is None:
            return
        for row in rows:
            self._count_ticks(row["tick"], row.get("dropped_messages"))
            rec.put("/loop/stats", row["stamp_ns"], row)

    def _reset_counts(self) -> None:
        self._last_tick: int | None = None
        self.ticks_recorded = 0
        self.ticks_missing = 0
        self._dropped_first: int | None = None
        self._dropped_last = 0

    def _count_ticks(self, tick: int, dropped: int | None) -> None:
        """The ticks the session has on /loop/stats, and those it misses (a gap in the tick
        numbers: the loop's pipe to the server was full); both go into the closing
        metadata."""
        last = self._last_tick
        if last is not None and tick > last + 1:
            self.ticks_missing += tick - last - 1
        self._last_tick = tick
        self.ticks_recorded += 1
        if dropped is not None:
            if self._dropped_first is None:
                self._dropped_first = dropped
            self._dropped_last = dropped

    def record_tick(self, snap: Snapshot, obstacles: Mapping[str, ObstacleTable]) -> None:
        """A tick into the open session (if any): the snapshot, its timing, and at the
        scene's rate the 3-D scene, the backbones and the tip."""
        rec = self.recorder
        if rec is None:
            return
        t = snap["stamp_ns"]
        rec.put("/loop/tick", t, snap)
        if snap.get("decimation", 1) == 1:  # else its rows come on their own (record_stats)
            self._count_ticks(snap["tick"], None)  # the pipe's drops come on the stats rows
            rec.put("/loop/stats", t, snap)
        if t - self._last_scene_ns >= self._scene_period_ns:
            self._last_scene_ns = t
            obs = [(o["center_mm"], o["radius_mm"]) for o in obstacles.values()]
            scene = Scene(
                snap.get("measured_xz"),
                snap.get("model_xz"),
                obs,
                snap.get("reference_mm"),
                force_arrow(snap),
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


#: the tip-force arrow's length per newton (the recording's and the 3-D view's), mm/N
FORCE_MM_PER_N = 50.0


def force_arrow(snap: Snapshot) -> tuple[list[float], list[float], bool] | None:
    """The tip-force estimate of a snapshot as an arrow (tail, head at the load's point on the
    measured backbone: the tip, or the located side contact; x–z mm) and whether the contact
    alarm is up; ``FORCE_MM_PER_N`` long. The recording's ``/scene`` and the 3-D view draw it."""
    f, pts = snap.get("tip_force_N"), snap.get("measured_xz")
    if f is None or not pts:
        return None
    s_load = snap.get("contact_s_mm")
    k = len(pts) - 1
    if s_load is not None:
        L = _backbone_length(pts)
        k = min(round(float(s_load) / L * (len(pts) - 1)), len(pts) - 1) if L > 0 else k
    head = [float(pts[k][0]), float(pts[k][1])]
    tail = [head[0] - FORCE_MM_PER_N * float(f[0]), head[1] - FORCE_MM_PER_N * float(f[1])]
    return tail, head, bool(snap.get("contact"))


def _backbone_length(pts: list[list[float]]) -> float:
    return float(sum(math.dist(a, b) for a, b in itertools.pairwise(pts)))


def interlock_limits(manip: Manipulator, limits: LoopLimits) -> JsonObject:
    """Every bound the loop stops motion at (recorded with each session)."""
    c, ins = manip.control, manip.insertion
    return {
        **asdict(limits),
        "max_tension_N": c.max_tension_N,
        "max_bend_deg": c.max_bend_deg,
        "min_clearance_mm": c.min_clearance_mm,
        "insertion_mm": [ins.min_mm, ins.max_mm],
    }


def session_start(
    manip: Manipulator,
    devices: DeviceSettings,
    limits: LoopLimits,
    plan: Plan,
    operator: str,
    config_text: str,
    device_info: JsonObject | None = None,
) -> tuple[dict[str, str], Callable[[str], _Attachments]]:
    """A session's opening metadata (the whole configuration, the loop's limits, the plan, the
    software) and its attachments (the configuration as TOML, and the file given, if any)."""
    meta = {
        "operator": operator,
        "start_time": datetime.now(UTC).isoformat(timespec="milliseconds"),
        **software_metadata(),
        "host": platform.node(),
        "rate_hz": str(manip.control.rate_hz),
        "config": json.dumps({"manipulator": manip.to_dict(), "devices": asdict(devices)}),
        "interlock_limits": json.dumps(interlock_limits(manip, limits)),
        "plan": json.dumps(plan),
        # what the devices said at open: the interrogator's protocol and handshake
        "devices_info": json.dumps(device_info or {}),
    }

    def attachments(uid: str) -> _Attachments:
        header = (
            f"Tendril session {uid}: the whole configuration (manipulator and\n"
            "devices); `tendril serve --config config.toml` runs with it again.\n"
            "The loop's interlock limits are in the metadata (interlock_limits)."
        )
        out = [("config.toml", "application/toml", config_toml(manip, devices, header).encode())]
        if config_text:
            out.append(("config-given.toml", "application/toml", config_text.encode()))
        return out

    return meta, attachments


def _summary(meta: Mapping[str, Any]) -> RunSummary | None:
    """A finished session's run summary from its index (None: no run, or unreadable)."""
    text = meta.get("run_summary")
    if not text:
        return None
    try:
        return _SUMMARY.validate_json(text)
    except ValidationError:
        return None


_SUMMARY = TypeAdapter(RunSummary)
