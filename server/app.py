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
import logging
import secrets
from collections.abc import AsyncIterator
from dataclasses import replace
from pathlib import Path
from typing import Any

from fastapi import FastAPI, WebSocket
from fastapi.staticfiles import StaticFiles

from core.preview import TestbedOracle
from recordings.jsonenc import json_text
from server.api_plan import add_plan_routes
from server.api_sessions import add_session_routes
from server.api_state import add_state_routes
from server.console import Console, ConsoleSettings, check_runnable
from server.edge import (
    ServeSettings,
    api_router,
    install_guards,
    origin_problem,
)
from server.routes import add_command_routes
from server.rt.envelope import Event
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
        oracle = _oracle(settings.preview_oracle)
        worker = None
        if oracle is not None and settings.preview_process:
            from server.preview_worker import ProcessOracle

            oracle = worker = ProcessOracle(oracle)
        console = await asyncio.to_thread(
            Console,
            manip,
            devices,
            ConsoleSettings(
                Path(settings.data_dir),
                settings.operator,
                config_text=config_text,
                testbed=oracle,
            ),
        )
        app.state.console = console
        if worker is not None:
            worker.warm(console.manip)

        def push(ev: Event) -> None:
            msg = json_text({"type": "event", **ev})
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
                page_at=bridge.page_at,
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
            if worker is not None:
                await asyncio.to_thread(worker.close)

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

    add_state_routes(api)
    add_plan_routes(api, settings)
    add_session_routes(api)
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
