"""The FastAPI application: REST under ``/api`` (OpenAPI at ``/docs``), telemetry and control
over ``/ws``, the static console at ``/``. The real-time loop runs in its own process, started
and stopped in the lifespan (:class:`server.console.Console`). Who may reach it and what it
takes: :mod:`server.edge`; the operator's commands: :mod:`server.routes` (one table for REST and
the WebSocket); the socket: :mod:`server.ws`.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import json
import logging
import secrets
from collections.abc import AsyncIterator
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any, cast

from fastapi import FastAPI, HTTPException, Query, WebSocket
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from starlette.background import BackgroundTask

from core.preview import TestbedOracle
from core.scenario import list_scenarios
from recordings.jsonenc import json_text
from recordings.replay import Replay
from server.channels import STATS_KEYS
from server.console import Console, ConsoleSettings, check_runnable
from server.edge import (
    NAME_PATTERN,
    C,
    Client,
    ServeSettings,
    api_router,
    install_guards,
    origin_problem,
)
from server.messages import (
    REPLAY_HZ_MIN,
    CommandReply,
    ReplayFrameBody,
    SessionInfo,
    StateResponse,
    TrajectoryBody,
)
from server.routes import add_command_routes, allowed, reply
from server.rt.protocol import OP_STATES, Snapshot
from server.viser_proxy import ViserBridge
from server.ws import broadcast, offer, serve_socket

__all__ = ["ServeSettings", "create_app"]

log = logging.getLogger(__name__)
WEB_DIR = Path(__file__).resolve().parent.parent / "web"


def _oracle(name: str) -> TestbedOracle | None:
    """The plan checker's testbed, chosen by name (``drivers/backends.py``: the server imports
    no simulator; the oracle is given to the console)."""
    from drivers.backends import PREVIEW_ORACLES, backend

    oracle: TestbedOracle | None = backend(PREVIEW_ORACLES, name) if name else None
    return oracle


def create_app(settings: ServeSettings, manip: Any = None, devices: Any = None) -> FastAPI:
    settings.check()
    from drivers.config import load_config

    if manip is None:
        manip, devices = load_config(settings.config)
    if settings.rate_hz is not None:
        manip = replace(manip, control=replace(manip.control, rate_hz=float(settings.rate_hz)))
    # refused here (the rate, the bus budget with its figure), as a configuration change is
    check_runnable(manip, devices)
    config_text = settings.config.read_text() if settings.config else ""
    clients: dict[str, asyncio.Queue[str]] = {}

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        loop = asyncio.get_running_loop()
        console = await asyncio.to_thread(
            Console,
            manip,
            devices,
            ConsoleSettings(
                Path(settings.data_dir),
                settings.operator,
                config_text=config_text,
                testbed=_oracle(settings.preview_oracle),
            ),
        )
        app.state.console = console

        def push(kind: str, payload: dict[str, Any]) -> None:
            msg = json_text({"type": kind, **payload})
            for q in list(clients.values()):
                loop.call_soon_threadsafe(offer, q, msg)

        console.listeners.append(push)
        scene = None
        if settings.viser_port:
            from server.scene import Scene3D

            # viser has no access control: its port stays on this machine, and the page
            # reaches it through the API's port (``/viser/``, behind the API's checks)
            assert bridge is not None
            scene = Scene3D(
                console,
                "127.0.0.1",
                settings.viser_port,
                edits=settings.viser_edits,
                bridged=bridge.open_count,
            )
        app.state.scene = scene
        task = asyncio.create_task(broadcast(console, clients, settings.telemetry_hz))
        # Everything the start-up made (modules, the app, viser, numpy) goes to the permanent
        # generation: the collector's full passes, which the recorder's and the telemetry's
        # short-lived objects trigger, then walk only what is new, not the whole heap.
        gc.collect()
        gc.freeze()
        try:
            yield
        finally:
            task.cancel()
            if scene is not None:
                scene.close()
            await asyncio.to_thread(console.close)

    app = FastAPI(
        title="Tendril",
        version="0.1.0",
        lifespan=lifespan,
        description=(
            "Steering console for tendon-driven continuum manipulators with FBG shape sensing."
        ),
    )

    host_names, origins = settings.host_names(), settings.allowed_origins()

    async def refuse_socket(websocket: WebSocket, token: str | None) -> bool:
        """Close a socket that may not open (``/ws`` and the 3-D view's ``/viser/ws``): a
        foreign Host or Origin (4403), a missing or wrong token (4401). Refused before the
        handshake completes: the page sees the socket fail."""
        problem = origin_problem(websocket.headers, host_names, origins, "WEBSOCKET")
        if problem is not None:
            await websocket.close(code=4403, reason=problem[1][:120])
            return True
        if settings.token and not (token and secrets.compare_digest(token, settings.token)):
            await websocket.close(code=4401)
            return True
        return False

    bridge = ViserBridge(app, settings.viser_port, refuse_socket) if settings.viser_port else None

    api = api_router(settings)
    install_guards(app, api, settings)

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
            telemetry=cast(Snapshot, snap) if snap else None,
        )

    @api.get("/config")
    def get_config(console: C) -> dict[str, Any]:
        from dataclasses import asdict

        return {"manipulator": console.manip.to_dict(), "devices": asdict(console.devices)}

    @api.put("/config")
    def put_config(patch: dict[str, Any], console: C, client: Client) -> dict[str, Any]:
        """A partial manipulator configuration (the tables of the TOML, as JSON); applied
        only when idle (the loop restarts with it)."""
        return console.apply_config(client, patch)

    @api.get("/stats")
    def get_stats(console: C) -> dict[str, Any]:
        s = console.latest or {}
        rec = console.store.recorder
        # the newest tick's loop statistics, the fields /loop/stats records (one definition)
        return {k: s.get(k) for k in STATS_KEYS if k in s} | {
            "recording_drops": rec.drops if rec else 0,
            "trust": console.trust,
            "devices": getattr(console.loop, "device_info", {}),
        }

    @api.post("/control")
    def take_control(
        console: C,
        client: Client,
        force: Annotated[bool, Query(description="take it from whoever holds it")] = False,
        name: Annotated[str, Query(max_length=64, pattern=NAME_PATTERN)] = "",
    ) -> dict[str, Any]:
        """Take control. A client id used for the first time (``X-Tendril-Client``, no
        ``X-Tendril-Secret``) is registered and its secret returned: send it with every
        command. ``name``: the operator's name, shown to the others."""
        if client is None:
            raise HTTPException(422, "X-Tendril-Client header required")
        who = console.take_control(client, force, name)
        return {"controller": console.controller, "secret": who.secret}

    @api.delete("/control")
    def release_control(console: C, client: Client) -> dict[str, Any]:
        if client is not None:
            console.lease.release(client)
        return {"controller": console.controller}

    @api.post("/heartbeat")
    def heartbeat(console: C, client: Client) -> dict[str, Any]:
        console.lease.require(client)
        assert client is not None
        console.heartbeat(client)
        return {"ok": True}

    @api.get("/trajectory")
    def get_trajectory(console: C) -> dict[str, Any]:
        return {
            "trajectory": console.plan["trajectory"],
            "insertion_mm": console.plan["insertion_mm"],
        }

    @api.get("/controller")
    def get_controller(console: C) -> dict[str, Any]:
        return console.controller_settings()

    @api.get("/obstacles")
    def get_obstacles(console: C) -> dict[str, Any]:
        """The plan's obstacles, and the compliant bodies a loaded scenario put in the
        simulated testbed's world (``environment``: planes and circles, core/contact.py)."""
        env = (console.plan.get("environment") or {}).get("environment", [])
        return {"obstacles": console.plan["obstacles"], "environment": env}

    @api.get("/scenarios")
    def scenarios() -> dict[str, list[str]]:
        return {"scenarios": list_scenarios()}

    @api.post("/scenarios/upload", response_model=CommandReply)
    def upload(body: dict[str, Any], console: C, client: Client) -> CommandReply:
        """A scenario file's content (JSON, the format of ``core/scenarios``), validated and
        checked for feasibility like a shipped one."""
        return reply(console, console.load_scenario_data(client, body))

    @api.get("/scenario")
    def current_scenario(console: C) -> dict[str, Any]:
        """The plan as a scenario file (loads back through ``/scenarios/upload``)."""
        return console.scenario_data()

    @api.post("/trajectory/preview")
    def preview(body: TrajectoryBody, console: C) -> dict[str, Any]:
        """The sampled path of a trajectory and whether it is feasible; applies nothing."""
        return console.preview_trajectory(body.model_dump())

    @api.get("/ui")
    def ui_settings() -> dict[str, Any]:
        """What the page needs to know about this server: where the 3-D view is (``viser_path``
        on this port; null: no 3-D view), viser's own port (on loopback), and the states the
        loop takes each command in (``op_states``; a command not listed: every state)."""
        return {
            "viser_port": settings.viser_port,
            "viser_path": "/viser/" if settings.viser_port else None,
            "telemetry_hz": settings.telemetry_hz,
            "op_states": {op: list(states) for op, states in OP_STATES.items()},
        }

    @api.get("/workspace")
    def workspace(console: C) -> dict[str, Any]:
        """Reachable tip points in x–z (mm) and the figures the drawing canvas needs."""
        return console.workspace()

    @api.get("/sessions/{uid}/replay")
    def replay(
        uid: str,
        console: C,
        hz: Annotated[float, Query(ge=REPLAY_HZ_MIN, le=100, description="frames a second")] = 30.0,
    ) -> dict[str, Any]:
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
    def replay_frame(body: ReplayFrameBody, console: C) -> dict[str, Any]:
        """Show a frame of a loaded replay in the 3-D view (``index`` null: back to live)."""
        if body.index is None:
            console.show_replay_frame(None)
            return {"showing": "live"}
        rep = console.store.replay(body.uid, body.hz)
        if not 0 <= body.index < len(rep.frames):
            raise HTTPException(422, f"index must be within 0 … {len(rep.frames) - 1}")
        frame = rep.frames[body.index]
        # the session's time, as the page's replay bar shows it (one clock for both)
        session_t_s = (frame["stamp_ns"] - rep.frames[0]["stamp_ns"]) / 1e9
        # the recorded obstacles, drawn where they were at the frame's run time
        obstacles = (_recorded_plan(rep) or {}).get("obstacles") or {}
        console.show_replay_frame({**frame, "session_t_s": session_t_s, "obstacles": obstacles})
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
    def delete(uid: str, console: C, client: Client) -> dict[str, Any]:
        console.delete_session(client, uid)
        return {"deleted": uid}

    @api.get("/events")
    def events(
        console: C, limit: Annotated[int, Query(ge=1, le=500)] = 100
    ) -> list[dict[str, Any]]:
        return list(console.events)[-limit:]

    add_command_routes(api)
    app.include_router(api)

    @app.websocket("/ws")
    async def ws(websocket: WebSocket, token: str | None = None, name: str = "") -> None:
        if await refuse_socket(websocket, token):
            return
        await websocket.accept()
        await serve_socket(websocket, clients, name)

    if WEB_DIR.is_dir() and (WEB_DIR / "index.html").exists():
        app.mount("/", StaticFiles(directory=WEB_DIR, html=True), name="web")
    return app


def _recorded_plan(rep: Replay) -> dict[str, Any] | None:
    """The plan a session recorded: in its closing metadata, or (a session still open, or one a
    crash ended before its recovery) the opening one; None if neither holds one that parses."""
    session = rep.metadata.get("session") or rep.metadata.get("session_start", {})
    try:
        plan = json.loads(session.get("plan", "null"))
    except json.JSONDecodeError:
        return None
    return plan if isinstance(plan, dict) else None
