"""Replay of a session at display rate: the ``/loop/tick`` snapshots of a recording, thinned
to at most ``hz`` frames a second, for the browser's scrubber (plots, x–z canvas, 3-D view).

Only the kept messages are decoded (a 10-minute 1 kHz session holds 600 000 snapshots), so
thinning costs a pass over the file, not a JSON decode per tick. A tick whose lifecycle state
differs from the last kept frame's is always kept (found by a byte search, not a decode), so a
short state (``armed`` for a few ticks before ``start``, a fault) is never thinned away. The
model backbone is
published at ≤ 100 Hz, so a kept frame without it takes the next one that has it. Files a
crash left unfinished are read up to their last whole chunk (as :func:`read_session`).
"""

from __future__ import annotations

import bisect
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message, Metadata, Schema

from recordings.reader import READ_ERRORS, point_fields, records
from recordings.viewer_schema import points_from_objects

__all__ = ["REPLAY_KEYS", "Replay", "replay_frames"]

#: the lifecycle state in a recorded tick (the writer's compact JSON: ``"state":"running"``)
_STATE = re.compile(rb'"state":\s*"([a-z_]+)"')

#: what a replay frame keeps of a snapshot (the browser's plots and drawings)
REPLAY_KEYS = (
    "tick",
    "stamp_ns",
    "state",
    "reason",
    "mode",
    "t_run_s",
    "period_ms",
    "busy_ms",
    "exec_ms",
    "error_mm",
    "obstacle_distance_mm",
    "bend_deg",
    "axial_force_N",
    "tip_force_N",
    "tip_force_axial_N",
    "tip_force_axial_sigma_N",
    "tip_force_lateral_N",
    "tip_force_lateral_sigma_N",
    "contact",
    "contact_s_mm",
    "strain_ue",
    "measured_xz",
    "model_xz",
    "reference_mm",
    "tip_mm",
    "critical_mm",
    "d0_mm",
    "tension_N",
    "tension_feedback_N",
    "bend_measured_deg",
    "insertion_mm",
    "phase",
    "duration_s",
)

#: what a replay keeps of each ``/events`` message (the scrubber's markers)
EVENT_KEYS = ("kind", "message", "severity", "stamp_ns", "utc")


@dataclass
class Replay:
    frames: list[dict[str, Any]] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    #: the session's ``/events`` (lifecycle, commands, faults), each with ``frame``: the index
    #: of the first frame at or after it (or the last frame)
    events: list[dict[str, Any]] = field(default_factory=list)
    ticks: int = 0
    complete: bool = False
    error: str | None = None


def replay_frames(path: str | Path, hz: float = 30.0) -> Replay:
    """Frames at most ``hz`` a second (by log time) from ``/loop/tick``; ``ticks`` counts all."""
    if not 0.01 <= hz <= 1000:
        raise ValueError("replay hz must be within 0.01 … 1000")
    step_ns = int(1e9 / hz)
    out = Replay()
    tick_channel: int | None = None
    event_channel: int | None = None
    next_ns = 0
    waiting_model: dict[str, Any] | None = None
    last_state: bytes | None = None
    schemas: dict[int, Schema] = {}
    pts: tuple[str, ...] = ()
    try:
        for rec in records(Path(path)):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel) and rec.topic == "/events":
                event_channel = rec.id
            elif isinstance(rec, Message) and rec.channel_id == event_channel:
                ev = json.loads(rec.data)
                out.events.append({k: ev.get(k) for k in EVENT_KEYS})
            elif isinstance(rec, Channel) and rec.topic == "/loop/tick":
                tick_channel = rec.id
                sch = schemas.get(rec.schema_id)
                pts = point_fields(json.loads(sch.data or b"{}")) if sch is not None else ()
            elif isinstance(rec, Message) and rec.channel_id == tick_channel:
                out.ticks += 1
                keep = rec.log_time >= next_ns
                if not keep:
                    st = _STATE.search(rec.data)
                    keep = st is not None and st.group(1) != last_state
                if waiting_model is None and not keep:
                    continue  # the common case: not decoded at all
                m = points_from_objects(json.loads(rec.data), pts)
                if waiting_model is not None and m.get("model_xz") is not None:
                    waiting_model["model_xz"] = m["model_xz"]
                    waiting_model = None
                if not keep:
                    continue
                next_ns = rec.log_time + step_ns
                frame = {k: m.get(k) for k in REPLAY_KEYS}
                last_state = str(frame["state"]).encode()
                if frame["model_xz"] is None and frame["bend_deg"] is not None:
                    # a controller runs: its backbone is published at ≤ 100 Hz (none while
                    # armed before the run: no stale backbone carried over then)
                    if out.frames and out.frames[-1].get("model_xz") is not None:
                        frame["model_xz"] = out.frames[-1]["model_xz"]
                    waiting_model = frame
                out.frames.append(frame)
            elif isinstance(rec, Metadata):
                out.metadata[rec.name] = dict(rec.metadata)
        out.complete = True
    except READ_ERRORS as e:
        out.error = f"{type(e).__name__}: {e}"
    _place_events(out)
    return out


def _place_events(rep: Replay) -> None:
    """Each event's ``frame``: the first frame stamped at or after it (both monotonic ns)."""
    stamps = [int(f.get("stamp_ns") or 0) for f in rep.frames]
    last = max(len(stamps) - 1, 0)
    for ev in rep.events:
        ev["frame"] = min(bisect.bisect_left(stamps, int(ev.get("stamp_ns") or 0)), last)
