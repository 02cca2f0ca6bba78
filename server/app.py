"""The FastAPI application: REST under ``/api`` (OpenAPI at ``/docs``), telemetry and control
over ``/ws``, the static console at ``/``. The real-time loop runs in its own process, started
and stopped in the lifespan (:class:`server.console.Console`).

Who may command (README "Who may command"): every request's ``Host`` must be one of the names
the server is bound to (DNS rebinding), and a state-changing request or a WebSocket that carries
an ``Origin`` must come from the console's own origin (or one configured in ``origins``); a
browser always sends it, so another web page the operator opens gets 403. A client has a public
id (shown to everyone) and a secret issued to it: the WebSocket's at its ``hello`` (the socket
itself then carries it), a REST client's (``X-Tendril-Client``) at its first ``POST
/api/control``, sent back as ``X-Tendril-Secret``. Exactly one client holds control; the others
observe: their commands get 403. ``stop`` is accepted from anyone, with no identity (a safety
command). With a ``token`` configured, every request needs ``Authorization: Bearer <token>`` (or
``?token=`` on the WebSocket); binding to a non-loopback address without one is refused at
start-up.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import ipaddress
import json
import logging
import re
import secrets
from collections.abc import AsyncIterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any, cast

from fastapi import (
    APIRouter,
    Depends,
    FastAPI,
    Header,
    HTTPException,
    Query,
    Request,
    WebSocket,
    WebSocketDisconnect,
)
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, Field, ValidationError
from starlette.background import BackgroundTask
from starlette.routing import Match

from core.scenario import list_scenarios
from recordings.jsonenc import json_text
from recordings.replay import Replay
from server.channels import STATS_KEYS
from server.console import Caller, Console, ConsoleSettings, Forbidden, Refused
from server.messages import (
    CommandReply,
    ControllerBody,
    InsertionBody,
    ModeBody,
    ObstacleBody,
    ReplayFrameBody,
    SessionInfo,
    StateResponse,
    TrajectoryBody,
)
from server.rt.protocol import OP_STATES, Snapshot
from server.viser_proxy import ViserBridge

__all__ = ["ServeSettings", "create_app"]

log = logging.getLogger(__name__)
WEB_DIR = Path(__file__).resolve().parent.parent / "web"


@dataclass(frozen=True)
class ServeSettings:
    host: str = "127.0.0.1"
    port: int = 8000
    viser_port: int | None = 8080
    config: Path | None = None
    data_dir: Path = Path("recordings/data")
    token: str | None = None
    operator: str = "operator"
    telemetry_hz: float = 60.0
    rate_hz: float | None = None  # the loop's rate, over the config's
    extra: dict[str, Any] = field(default_factory=dict)
    #: more names the ``Host`` header may carry (besides the bound host and loopback's)
    hosts: tuple[str, ...] = ()
    #: more origins a browser may command from (besides the console's own)
    origins: tuple[str, ...] = ()
    #: obstacle gizmos in the 3-D view that move obstacles (off: the viser port has no
    #: identity, so an edit there would act with the controlling operator's authority)
    viser_edits: bool = False

    def host_names(self) -> set[str]:
        """What the ``Host`` header may name (lower case, no port)."""
        names = {"127.0.0.1", "localhost", "::1", self.host.lower()}
        return names | {h.lower() for h in self.hosts}

    def allowed_origins(self) -> set[str]:
        own = {
            f"{scheme}://{_bracket(h)}:{self.port}"
            for h in self.host_names()
            for scheme in ("http", "https")
        }
        return own | {o.rstrip("/").lower() for o in self.origins}

    def check(self) -> None:
        try:
            loopback = ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            loopback = self.host == "localhost"
        if not loopback and not self.token:
            raise ValueError(
                f"refusing to bind {self.host} without an access token "
                "(set --token or TENDRIL_TOKEN)"
            )
        if not 1 <= self.telemetry_hz <= 60:
            raise ValueError("telemetry_hz must be within 1 … 60")
        if self.rate_hz is not None and not 10 <= self.rate_hz <= 2000:
            raise ValueError(f"--rate: must be within 10 … 2000 Hz, got {self.rate_hz:g}")
        if self.viser_edits and (self.token or not loopback):
            raise ValueError(
                "viser_edits: the 3-D view's port has no access token; obstacle edits there are "
                "for a console on loopback without one"
            )


def _bracket(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def _host_name(value: str) -> str:
    """``Host`` header → the name alone (``[::1]:8000`` → ``::1``)."""
    v = value.strip().lower()
    if v.startswith("["):
        return v[1 : v.find("]")] if "]" in v else v
    return v.rsplit(":", 1)[0] if v.count(":") == 1 else v


def create_app(settings: ServeSettings, manip: Any = None, devices: Any = None) -> FastAPI:
    settings.check()
    from drivers.config import load_config

    if manip is None:
        manip, devices = load_config(settings.config)
    if settings.rate_hz is not None:
        manip = replace(manip, control=replace(manip.control, rate_hz=float(settings.rate_hz)))
    from drivers.devices import check_bus_budget

    check_bus_budget(manip, devices)  # refused here, with the figure, not in the worker
    config_text = settings.config.read_text() if settings.config else ""
    clients: dict[str, asyncio.Queue[str]] = {}

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        loop = asyncio.get_running_loop()
        console = await asyncio.to_thread(
            Console,
            manip,
            devices,
            ConsoleSettings(Path(settings.data_dir), settings.operator, config_text=config_text),
        )
        app.state.console = console

        def push(kind: str, payload: dict[str, Any]) -> None:
            msg = json_text({"type": kind, **payload})
            for q in list(clients.values()):
                loop.call_soon_threadsafe(_offer, q, msg)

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
        task = asyncio.create_task(_broadcast(console, clients, settings.telemetry_hz))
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
        problem = _origin_problem(websocket.headers, host_names, origins, "WEBSOCKET")
        if problem is not None:
            await websocket.close(code=4403, reason=problem[1][:120])
            return True
        if settings.token and not (token and secrets.compare_digest(token, settings.token)):
            await websocket.close(code=4401)
            return True
        return False

    bridge = ViserBridge(app, settings.viser_port, refuse_socket) if settings.viser_port else None

    @app.middleware("http")
    async def api_methods(request: Request, call_next: Any) -> Any:
        """A method an API path does not have: 405 naming the ones it has (the page's static
        mount at ``/`` would otherwise answer for every path, ``Allow: GET, HEAD``)."""
        if request.url.path.startswith("/api/"):
            allowed: set[str] = set()
            for route in api.routes:  # the API's own routes (their paths carry /api)
                if not isinstance(route, APIRoute):
                    continue
                match, _ = route.matches(request.scope)
                if match == Match.FULL:
                    return await call_next(request)
                if match == Match.PARTIAL:
                    allowed |= set(route.methods or ())
            if allowed:
                allow = ", ".join(sorted(allowed))
                return JSONResponse(
                    {"detail": f"{request.method} not allowed here (allowed: {allow})"},
                    status_code=405,
                    headers={"Allow": allow},
                )
        return await call_next(request)

    @app.middleware("http")
    async def bounded_body(request: Request, call_next: Any) -> Any:
        """A request body over ``MAX_BODY_BYTES`` is refused before any of it is read."""
        length = request.headers.get("content-length")
        if length is not None and (not length.isdigit() or int(length) > MAX_BODY_BYTES):
            return JSONResponse(
                {"detail": f"request body over {MAX_BODY_BYTES // 1024} KiB"}, status_code=413
            )
        if length is None and request.method in ("POST", "PUT", "PATCH"):
            chunked = request.headers.get("transfer-encoding", "").lower() == "chunked"
            if chunked:
                return JSONResponse(
                    {"detail": "a request body needs its Content-Length"}, status_code=411
                )
        return await call_next(request)

    @app.middleware("http")
    async def same_origin(request: Request, call_next: Any) -> Any:
        """``Host`` among the bound names; a state-changing request from a browser page of
        the console's own origin only."""
        problem = _origin_problem(request.headers, host_names, origins, request.method)
        if problem is not None:
            return JSONResponse({"detail": problem[1]}, status_code=problem[0])
        return await call_next(request)

    def auth(request: Request, authorization: Annotated[str | None, Header()] = None) -> None:
        if settings.token and not (
            authorization and secrets.compare_digest(authorization, f"Bearer {settings.token}")
        ):
            raise HTTPException(401, "missing or wrong access token")

    api = APIRouter(prefix="/api", dependencies=[Depends(auth)], responses=_ERRORS)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> Response:
        """422 naming the field; the offending input is echoed as JSON can hold it (a NaN or
        an Infinity as null: FastAPI's own handler failed to encode it, a 500)."""
        errors = [
            {k: v for k, v in e.items() if k in ("loc", "msg", "type", "input")}
            for e in exc.errors()
        ]
        try:
            body = json_text({"detail": errors})
        except TypeError:  # an input JSON cannot hold (bytes): named without it
            body = json_text(
                {"detail": [{k: v for k, v in e.items() if k != "input"} for e in errors]}
            )
        return Response(body, status_code=422, media_type="application/json")

    @app.exception_handler(Refused)
    async def _refused(request: Request, exc: Refused) -> JSONResponse:
        body: dict[str, Any] = {"detail": str(exc)}
        if exc.refusal:
            body["refusal"] = exc.refusal
        return JSONResponse(body, status_code=exc.status)

    @app.exception_handler(Forbidden)
    async def _forbidden(request: Request, exc: Forbidden) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=403)

    def reply(console: Console, data: dict[str, Any] | None = None) -> CommandReply:
        data = dict(data or {})
        st = data.pop("state", None) or (console.latest["state"] if console.latest else "idle")
        return CommandReply(ok=True, state=st, data=data)

    @api.get("/state", response_model=StateResponse)
    def get_state(console: C) -> StateResponse:
        snap = console.latest
        down = console.loop_error if not console.loop.alive else None
        return StateResponse(
            state="fault" if down else snap["state"] if snap else "idle",
            reason=down or (snap.get("reason", "") if snap else ""),
            mode=snap["mode"] if snap else "cl",
            loop_alive=console.loop.alive,
            controller=console.controller,
            controller_name=console.display_name(console.controller)
            if console.controller
            else None,
            session=console.session_uid,
            rate_hz=console.manip.control.rate_hz,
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
        rec = console.recorder
        # the newest tick's loop statistics, the fields /loop/stats records (one definition)
        return {k: s.get(k) for k in STATS_KEYS} | {
            "recording_drops": rec.drops if rec else 0,
            "trust": console.trust,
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
            console.release_control(client)
        return {"controller": console.controller}

    @api.post("/heartbeat")
    def heartbeat(console: C, client: Client) -> dict[str, Any]:
        console.require_control(client)
        assert client is not None
        console.heartbeat(client)
        return {"ok": True}

    @api.post("/mode", response_model=CommandReply)
    def set_mode(body: ModeBody, console: C, client: Client) -> CommandReply:
        return reply(console, console.command(client, "mode", mode=body.mode))

    @api.put("/trajectory", response_model=CommandReply)
    def put_trajectory(body: TrajectoryBody, console: C, client: Client) -> CommandReply:
        return reply(console, console.set_trajectory(client, body.model_dump()))

    @api.get("/trajectory")
    def get_trajectory(console: C) -> dict[str, Any]:
        return {
            "trajectory": console.plan["trajectory"],
            "insertion_mm": console.plan["insertion_mm"],
        }

    @api.get("/controller")
    def get_controller(console: C) -> dict[str, Any]:
        return console.controller_settings()

    @api.put("/controller", response_model=CommandReply)
    def put_controller(body: ControllerBody, console: C, client: Client) -> CommandReply:
        """Gain K, v_m and ε (idle or stopped); recorded as a command."""
        return reply(console, console.set_controller(client, body.model_dump()))

    @api.put("/insertion", response_model=CommandReply)
    def put_insertion(body: InsertionBody, console: C, client: Client) -> CommandReply:
        return reply(console, console.command(client, "insertion", insertion_mm=body.insertion_mm))

    @api.get("/obstacles")
    def get_obstacles(console: C) -> dict[str, Any]:
        return {"obstacles": console.plan["obstacles"]}

    @api.post("/obstacles", status_code=201)
    def add_obstacle(body: ObstacleBody, console: C, client: Client) -> dict[str, Any]:
        return {"id": console.add_obstacle(client, body.model_dump())}

    @api.put("/obstacles/{oid}")
    def move_obstacle(oid: str, body: ObstacleBody, console: C, client: Client) -> dict[str, Any]:
        console.move_obstacle(client, oid, body.model_dump())
        return {"id": oid}

    @api.delete("/obstacles/{oid}")
    def delete_obstacle(oid: str, console: C, client: Client) -> dict[str, Any]:
        console.delete_obstacle(client, oid)
        return {"deleted": oid}

    for op in ("arm", "start", "pause", "stop", "reset"):

        def lifecycle(console: C, client: Client, _op: str = op) -> CommandReply:
            return reply(console, console.command(client, _op))

        api.post(f"/{op}", response_model=CommandReply, name=op)(lifecycle)

    @api.post("/calibration/tare", response_model=CommandReply)
    def tare(console: C, client: Client) -> CommandReply:
        return reply(console, console.command(client, "tare"))

    @api.post("/calibration/home", response_model=CommandReply)
    def home(console: C, client: Client) -> CommandReply:
        return reply(console, console.command(client, "home"))

    @api.get("/scenarios")
    def scenarios() -> dict[str, list[str]]:
        return {"scenarios": list_scenarios()}

    @api.post("/scenarios/{name}/load", response_model=CommandReply)
    def load(name: str, console: C, client: Client) -> CommandReply:
        return reply(console, console.load_scenario(client, name))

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
        uid: str, console: C, hz: Annotated[float, Query(gt=0, le=100)] = 30.0
    ) -> dict[str, Any]:
        """The session's snapshots thinned to ``hz`` frames a second, with its plan."""
        rep = console.replay(uid, hz)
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
        rep = console.replay(body.uid, body.hz)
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
        return console.sessions()

    @api.get("/sessions/{uid}/download")
    def download(uid: str, console: C) -> FileResponse:
        """The session's MCAP file, always finished and indexed (the session still
        recording: a snapshot of what it holds so far)."""
        f, temporary = console.download_file(uid)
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

    app.include_router(api)

    @app.websocket("/ws")
    async def ws(websocket: WebSocket, token: str | None = None, name: str = "") -> None:
        if await refuse_socket(websocket, token):
            return
        await websocket.accept()
        console: Console = websocket.app.state.console
        if len(name) > 64 or not re.fullmatch(NAME_PATTERN, name):
            name = ""
        me = console.register_client("c-" + secrets.token_hex(4), name)
        cid = me.id
        q: asyncio.Queue[str] = asyncio.Queue(maxsize=8)
        clients[cid] = q
        await websocket.send_text(
            json.dumps(
                {
                    "type": "hello",
                    "client_id": cid,
                    "secret": me.secret,
                    "controller": console.controller,
                }
            )
        )

        async def sender() -> None:
            while True:
                await websocket.send_text(await q.get())

        send_task = asyncio.create_task(sender())
        try:
            while True:
                frame = await websocket.receive()
                if frame["type"] == "websocket.disconnect":
                    break
                raw = frame.get("text")
                if raw is None:
                    out: dict[str, Any] | None = _ws_error(
                        422, "binary frames are not accepted", ""
                    )
                elif len(raw) > MAX_WS_BYTES:
                    out = _ws_error(422, f"message over {MAX_WS_BYTES // 1024} KiB", raw)
                elif (resumed := _ws_resume(console, me, raw)) is not None:
                    me, out = resumed
                    if me.id != cid:  # this socket is the old client again
                        clients.pop(cid, None)
                        cid = me.id
                        clients[cid] = q
                else:
                    out = await asyncio.to_thread(_ws_message, console, me, raw)
                if out is not None:
                    _offer(q, json_text(out))
        except WebSocketDisconnect:
            pass
        finally:
            send_task.cancel()
            if clients.get(cid) is q:
                clients.pop(cid, None)
            # kept for a reconnect to resume it (with control); released after the grace
            gone = me
            console.drop_client(gone, RESUME_GRACE_S)
            asyncio.get_running_loop().call_later(
                RESUME_GRACE_S + 0.05, console.expire_client, gone
            )

    if WEB_DIR.is_dir() and (WEB_DIR / "index.html").exists():
        app.mount("/", StaticFiles(directory=WEB_DIR, html=True), name="web")
    return app


def console_of(request: Request) -> Console:
    return request.app.state.console  # type: ignore[no-any-return]


#: the largest request body accepted (a scenario file with 200 waypoints is ~10 KiB)
MAX_BODY_BYTES = 256 * 1024
#: the largest WebSocket message and its deepest nesting accepted (a reply says why, the
#: socket stays)
MAX_WS_BYTES = 64 * 1024
MAX_WS_DEPTH = 16
#: a dropped socket's client is kept this long (s) for its reconnect to resume it, control too
#: (motion stops anyway after the loop's 2 s heartbeat timeout)
RESUME_GRACE_S = 5.0


class _Detail(BaseModel):
    detail: Any
    refusal: str | None = Field(
        None,
        description="a refused command's kind, for software (409): wrong_state, still_moving, "
        "settling (a tare while the readings drift), unknown_command, refused, no_loop, "
        "no_answer",
    )


_ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"model": _Detail, "description": "a Host this console is not bound to"},
    401: {"model": _Detail, "description": "missing or wrong access token"},
    403: {"model": _Detail, "description": "another origin, or not the controlling client"},
    404: {"model": _Detail, "description": "no such session, scenario or obstacle"},
    409: {"model": _Detail, "description": "the state does not allow it"},
    411: {"model": _Detail, "description": "a body without its Content-Length"},
    413: {"model": _Detail, "description": "request body too large"},
    422: {"model": _Detail, "description": "invalid input, naming the field"},
}

#: a client id (``X-Tendril-Client``, a socket's resume): ASCII letters, digits and _.@- (≤ 64).
#: Spelled out, not ``\w``: the OpenAPI reader's regex dialect (ECMA) takes ``\w`` as ASCII
#: while Python's takes every Unicode letter, and the schema must say what the server takes
#: (schemathesis: a name ``à`` was accepted against the declared pattern).
CLIENT_ID_PATTERN = r"^[A-Za-z0-9_.@-]+$"

#: an operator's name as shown to the others (ASCII letters, digits, space and _.@- only)
NAME_PATTERN = r"^[A-Za-z0-9_ .@-]*$"


def caller_of(
    client_id: Annotated[
        str | None, Header(alias="X-Tendril-Client", max_length=64, pattern=CLIENT_ID_PATTERN)
    ] = None,
    secret: Annotated[str | None, Header(alias="X-Tendril-Secret", max_length=128)] = None,
) -> Caller | None:
    return Caller(client_id, secret) if client_id else None


def _origin_problem(
    headers: Any, host_names: set[str], origins: set[str], method: str
) -> tuple[int, str] | None:
    """(status, reason) when the request must be refused: a ``Host`` the server is not bound
    to (400), or a cross-origin state-changing request or socket (403)."""
    host = headers.get("host")
    if host is not None and _host_name(host) not in host_names:
        return 400, f"Host {host!r} is not a name this console serves (DNS rebinding?)"
    origin = headers.get("origin")
    if method in ("GET", "HEAD", "OPTIONS") or origin is None:
        return None
    if origin.rstrip("/").lower() not in origins:
        return 403, f"Origin {origin!r} may not command this console (not its own page)"
    return None


# Module level: FastAPI resolves the (postponed) annotations in the module's namespace.
Client = Annotated[Caller | None, Depends(caller_of)]
C = Annotated[Console, Depends(console_of)]


def _offer(q: asyncio.Queue[str], msg: str) -> None:
    """Latest wins: a full queue drops its oldest message, never blocks the sender."""
    if q.full():
        with contextlib.suppress(asyncio.QueueEmpty):
            q.get_nowait()
    q.put_nowait(msg)


async def _broadcast(console: Console, clients: dict[str, asyncio.Queue[str]], hz: float) -> None:
    last = -1
    while True:
        await asyncio.sleep(1.0 / hz)
        snap = console.latest
        if snap is None or snap["tick"] == last or not clients:
            continue
        last = snap["tick"]
        who = console.controller
        msg = json_text(
            {
                "type": "telemetry",
                "controller": who,
                "controller_name": console.display_name(who) if who else None,
                **snap,
            }
        )
        for q in list(clients.values()):
            _offer(q, msg)


def _ws_error(code: int, text: str, raw: str) -> dict[str, Any]:
    return {"type": "error", "code": code, "error": text, "request": raw[:200]}


def _nesting(raw: str) -> int:
    """The deepest bracket nesting of a JSON text (strings' brackets counted too: a bound,
    not a parse)."""
    depth = deepest = 0
    for ch in raw:
        if ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def _ws_resume(console: Console, me: Caller, raw: str) -> tuple[Caller, dict[str, Any]] | None:
    """``{"type": "resume", "client_id", "secret"}``: the socket takes up the identity it had
    before its connection dropped (within ``RESUME_GRACE_S``; control kept if it held it). The
    new identity from this socket's ``hello`` is forgotten. None: not a resume message."""
    if '"resume"' not in raw or _nesting(raw) > MAX_WS_DEPTH:
        return None
    try:
        msg = json.loads(raw)
    except ValueError:
        return None
    if not isinstance(msg, dict) or msg.get("type") != "resume":
        return None
    old_id, secret = msg.get("client_id"), msg.get("secret")
    if not (
        isinstance(old_id, str)
        and len(old_id) <= 64
        and re.fullmatch(CLIENT_ID_PATTERN, old_id)
        and isinstance(secret, str)
        and len(secret) <= 128
    ):
        return me, _ws_error(422, "resume: client_id and secret must be strings", raw)
    try:
        old = console.resume_client(me, Caller(old_id, secret))
    except Forbidden as e:
        return me, {"type": "error", "code": 403, "error": str(e), "request": "resume"}
    return old, {
        "type": "resumed",
        "client_id": old.id,
        "secret": old.secret,
        "controller": console.controller,
    }


def _ws_message(console: Console, cid: Caller, raw: str) -> dict[str, Any] | None:
    """One client message → a reply (or None). Malformed input gets an error reply."""
    if _nesting(raw) > MAX_WS_DEPTH:
        return _ws_error(422, f"message nested deeper than {MAX_WS_DEPTH}", raw)
    try:
        msg = json.loads(raw)
        if not isinstance(msg, dict):
            raise ValueError("a message must be a JSON object")
        kind = msg.get("type")
        rid = msg.get("id")
        if kind == "heartbeat":
            console.heartbeat(cid)
            return None
        if kind == "request_control":
            force = msg.get("force", False)
            if not isinstance(force, bool):
                raise ValueError(f"force: must be true or false, got {force!r}")
            console.take_control(cid, force)
            return {"type": "reply", "id": rid, "ok": True, "controller": console.controller}
        if kind == "release_control":
            console.release_control(cid)
            return {"type": "reply", "id": rid, "ok": True, "controller": console.controller}
        if kind == "command":
            op = msg.get("op")
            args = {k: v for k, v in msg.items() if k not in ("type", "id", "op")}
            if op in ("arm", "start", "pause", "stop", "reset", "tare", "home"):
                data = console.command(cid, op)
            elif op == "mode":
                data = console.command(cid, "mode", mode=ModeBody.model_validate(args).mode)
            elif op == "trajectory":
                data = console.set_trajectory(cid, TrajectoryBody.model_validate(args).model_dump())
            elif op == "add_obstacle":
                data = {
                    "id": console.add_obstacle(cid, ObstacleBody.model_validate(args).model_dump())
                }
            elif op == "scenario":
                data = console.load_scenario(cid, str(args.get("name", "")))
            else:
                raise ValueError(f"unknown command {op!r}")
            return {"type": "reply", "id": rid, "ok": True, "data": data}
        raise ValueError(f"unknown message type {kind!r}")
    except (ValueError, ValidationError, Refused, Forbidden) as e:
        code = 403 if isinstance(e, Forbidden) else 409 if isinstance(e, Refused) else 422
        text = (
            str(e) if not isinstance(e, ValidationError) else e.errors(include_url=False).__repr__()
        )
        out = {"type": "error", "code": code, "error": text, "request": raw[:200]}
        if isinstance(e, Refused) and e.refusal:
            out["refusal"] = e.refusal
        return out


def _recorded_plan(rep: Replay) -> dict[str, Any] | None:
    """The plan a session recorded: in its closing metadata, or (a session still open, or one a
    crash ended before its recovery) the opening one; None if neither holds one that parses."""
    session = rep.metadata.get("session") or rep.metadata.get("session_start", {})
    try:
        plan = json.loads(session.get("plan", "null"))
    except json.JSONDecodeError:
        return None
    return plan if isinstance(plan, dict) else None
