"""The console's state over REST: lifecycle, configuration, statistics, control ownership and
heartbeat, the event log (``/api/state``, ``/config``, ``/stats``, ``/control``, ``/heartbeat``,
``/events``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated

from fastapi import APIRouter, HTTPException, Query

from server.channels import STATS_KEYS
from server.edge import (
    NAME_PATTERN,
    C,
    Client,
)
from server.messages import (
    StateResponse,
)
from server.routes import allowed
from server.rt.envelope import Event
from server.rt.protocol import InterlockCause, JsonObject

__all__ = ["add_state_routes"]


def add_state_routes(api: APIRouter) -> None:
    """Register this area's routes on ``api`` (the guarded ``/api`` router)."""

    @api.get("/state", response_model=StateResponse)
    def get_state(console: C) -> StateResponse:
        snap = console.latest
        down = (
            (console.loop_error or "the real-time loop is not running")
            if not console.loop.alive
            else None
        )
        return StateResponse(
            state="fault" if down else snap["state"] if snap else "idle",
            reason=down or (snap.get("reason", "") if snap else ""),
            cause=InterlockCause.LOOP_EXIT if down else snap.get("cause") if snap else None,
            mode=snap["mode"] if snap else "cl",
            loop_alive=console.loop.alive,
            controller=console.controller,
            controller_name=console.lease.display_name(console.controller)
            if console.controller
            else None,
            session=console.session_uid,
            rate_hz=console.manip.control.rate_hz,
            # the loop gone: reset starts a new one (and stop is always taken)
            allowed_ops=allowed(console, "fault" if down else snap["state"] if snap else "idle"),
            telemetry=snap,
        )

    @api.get("/config")
    def get_config(console: C) -> JsonObject:
        from dataclasses import asdict

        return {"manipulator": console.manip.to_dict(), "devices": asdict(console.devices)}

    @api.put("/config")
    def put_config(patch: JsonObject, console: C, client: Client) -> JsonObject:
        """A partial manipulator configuration (the tables of the TOML, as JSON); applied
        only when idle (the loop restarts with it)."""
        return console.apply_config(client, patch)

    @api.get("/stats")
    def get_stats(console: C) -> JsonObject:
        s: Mapping[str, object] = console.latest or {}
        rec = console.store.recorder
        # the newest tick's loop statistics, the fields /loop/stats records (one definition)
        return {k: s[k] for k in STATS_KEYS if k in s} | {
            "recording_drops": rec.drops if rec else 0,
            "trust": console.trust or {},
            "devices": getattr(console.loop, "device_info", {}),
        }

    @api.post("/control")
    def take_control(
        console: C,
        client: Client,
        force: Annotated[bool, Query(description="take it from whoever holds it")] = False,
        name: Annotated[str, Query(max_length=64, pattern=NAME_PATTERN)] = "",
    ) -> JsonObject:
        """Take control. A client id used for the first time (``X-Tendril-Client``, no
        ``X-Tendril-Secret``) is registered and its secret returned: send it with every
        command. ``name``: the operator's name, shown to the others."""
        if client is None:
            raise HTTPException(422, "X-Tendril-Client header required")
        who = console.take_control(client, force, name)
        return {"controller": console.controller, "secret": who.secret}

    @api.delete("/control")
    def release_control(console: C, client: Client) -> JsonObject:
        if client is not None:
            console.lease.release(client)
        return {"controller": console.controller}

    @api.post("/heartbeat")
    def heartbeat(console: C, client: Client) -> JsonObject:
        console.lease.require(client)
        assert client is not None
        console.heartbeat(client)
        return {"ok": True}

    @api.get("/events")
    def events(console: C, limit: Annotated[int, Query(ge=1, le=500)] = 100) -> list[Event]:
        return list(console.events)[-limit:]
