"""The recorded sessions over REST: the list, a download, a deletion, a replay and the replay's
frame shown in the 3-D view.
"""

from __future__ import annotations

import json
from typing import Annotated, cast

from fastapi import APIRouter, HTTPException, Query
from fastapi.responses import FileResponse
from starlette.background import BackgroundTask

from recordings.replay import Replay
from server.console import ReplayFrame
from server.edge import (
    C,
    Client,
)
from server.messages import (
    REPLAY_HZ_MIN,
    ReplayFrameBody,
    SessionInfo,
)
from server.plan_tables import Plan
from server.rt.protocol import JsonObject, Snapshot

__all__ = ["add_session_routes"]


def add_session_routes(api: APIRouter) -> None:
    """Register this area's routes on ``api`` (the guarded ``/api`` router)."""

    @api.get("/sessions/{uid}/replay")
    def replay(
        uid: str,
        console: C,
        hz: Annotated[float, Query(ge=REPLAY_HZ_MIN, le=100, description="frames a second")] = 30.0,
    ) -> JsonObject:
        """The session's snapshots thinned to ``hz`` frames a second, with its plan."""
        rep = console.store.replay(uid, hz)
        plan = _recorded_plan(rep)
        return {
            "uid": uid,
            "ticks": rep.ticks,
            "complete": rep.complete,
            "error": rep.error,
            "plan": plan,
            "frames": rep.frames,
            "events": rep.events,
        }

    @api.put("/replay/frame")
    def replay_frame(body: ReplayFrameBody, console: C, client: Client) -> JsonObject:
        """Show a frame of a loaded replay in the asking page's own 3-D view (its
        ``X-Tendril-Client``; ``index`` null: back to live). The other pages stay live."""
        if client is None:
            raise HTTPException(
                422, "X-Tendril-Client header required: the page whose 3-D view shows the frame"
            )
        if body.index is None:
            console.show_replay_frame(client.id, None)
            return {"showing": "live"}
        rep = console.store.replay(body.uid, body.hz)
        if not 0 <= body.index < len(rep.frames):
            raise HTTPException(422, f"index must be within 0 … {len(rep.frames) - 1}")
        frame = rep.frames[body.index]
        # the session's time, as the page's replay bar shows it (one clock for both)
        session_t_s = (frame["stamp_ns"] - rep.frames[0]["stamp_ns"]) / 1e9
        # the recorded obstacles, drawn where they were at the frame's run time
        plan = _recorded_plan(rep)
        console.show_replay_frame(
            client.id,
            ReplayFrame(
                frame=cast(Snapshot, frame),  # recorded through the Telemetry model
                session_t_s=session_t_s,
                obstacles=plan["obstacles"] if plan is not None else {},
            ),
        )
        return {"showing": body.index}

    @api.get("/sessions", response_model=list[SessionInfo])
    def sessions(console: C) -> list[SessionInfo]:
        return console.store.list()

    @api.get(
        "/sessions/{uid}/download",
        response_class=FileResponse,
        responses={
            200: {
                "description": "the session's MCAP file",
                "content": {
                    "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}
                },
            }
        },
    )
    def download(uid: str, console: C) -> FileResponse:
        """The session's MCAP file, always finished and indexed (the session still
        recording: a snapshot of what it holds so far)."""
        f, temporary = console.store.download_file(uid)
        cleanup = BackgroundTask(f.unlink, missing_ok=True) if temporary else None
        return FileResponse(
            f,
            media_type="application/octet-stream",
            filename=f"{uid}.mcap",
            background=cleanup,
        )

    @api.delete("/sessions/{uid}")
    def delete(uid: str, console: C, client: Client) -> JsonObject:
        console.delete_session(client, uid)
        return {"deleted": uid}


def _recorded_plan(rep: Replay) -> Plan | None:
    """The plan a session recorded: in its closing metadata, or (a session still open, or one a
    crash ended before its recovery) the opening one; None if neither holds one that parses."""
    session = rep.metadata.get("session") or rep.metadata.get("session_start", {})
    try:
        plan = json.loads(session.get("plan", "null"))
    except json.JSONDecodeError:
        return None
    # as the console recorded it (server.plan_tables.Plan, through json.dumps)
    ok = isinstance(plan, dict) and isinstance(plan.get("obstacles"), dict)
    return cast(Plan, plan) if ok else None
