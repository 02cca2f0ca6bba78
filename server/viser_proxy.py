"""The 3-D view through the API's own port: ``GET /viser/`` serves viser's client page and the
WebSocket ``/viser/ws`` bridges to the viser server, which listens on loopback only.

viser has no access control of its own (no token, no ``Origin`` check). Through this bridge
the 3-D view is behind the same checks as ``/ws``: the ``Host`` among the bound names, a
browser's ``Origin`` the console's own, and ``?token=`` when the console has a token. The page
opens viser's client as ``/viser/?websocket=<this socket's URL>`` (viser's own parameter for
the server to connect to).

The viser port itself stays open on 127.0.0.1 (for tools on this machine). A hostile page in
the operator's browser can still reach it there: it sees the scene, and it cannot edit,
because gizmo edits (``viser_edits``, off by default) are honoured only while every viser
client came through this bridge (:attr:`ViserBridge.count` against viser's client count).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re
import urllib.error
import urllib.request
from collections.abc import Awaitable, Callable
from typing import Any

from fastapi import FastAPI, HTTPException, WebSocket
from fastapi.responses import Response
from starlette.websockets import WebSocketDisconnect

from server.edge import CLIENT_ID_PATTERN

__all__ = ["ViserBridge"]

log = logging.getLogger(__name__)

#: what viser's client page may fetch from its server besides the page (no directory walks)
_MAX_PATH = 200


class ViserBridge:
    """Routes ``/viser/`` (the client page) and ``/viser/ws`` (the bridged socket) on ``app``
    to the viser server on ``127.0.0.1:port``. ``refuse(websocket, token)`` closes a socket
    that may not open (the console's own check for ``/ws``: Host, Origin, token) and says so."""

    def __init__(
        self,
        app: FastAPI,
        port: int,
        refuse: Callable[[WebSocket, str | None], Awaitable[bool]],
    ) -> None:
        self.port = port
        self.refuse = refuse
        #: bridged sockets open now (counted before the upstream connects: never fewer than
        #: the viser clients that came through here)
        self.count = 0
        #: the console page (its client id, the socket's ``?page=``) of each bridged socket,
        #: by the local port of its connection to viser (a viser client's remote end: the
        #: 3-D scene finds which page a viser client belongs to by it)
        self.pages: dict[int, str] = {}
        self._page: dict[str, tuple[bytes, str]] = {}
        app.add_api_route("/viser/", self.page, methods=["GET"], include_in_schema=False)
        app.add_api_route("/viser/{path:path}", self.page, methods=["GET"], include_in_schema=False)
        app.add_api_websocket_route("/viser/ws", self.socket)

    def page_at(self, port: int) -> str | None:
        """The page whose bridged socket reaches viser from local ``port`` (None: not one)."""
        return self.pages.get(port)

    def open_count(self) -> int:
        """How many bridged sockets are open (for the 3-D view's edit rule)."""
        return self.count

    async def page(self, path: str = "") -> Response:
        """viser's static client files, fetched once from its server (they are the same for
        every viser of this version: no secret in them)."""
        if len(path) > _MAX_PATH or ".." in path.split("/"):
            raise HTTPException(404, "no such file of the 3-D view")
        got = self._page.get(path)
        if got is None:
            got = await asyncio.to_thread(self._fetch, path)
            self._page[path] = got
        body, kind = got
        return Response(body, media_type=kind, headers={"Cache-Control": "no-cache"})

    def _fetch(self, path: str) -> tuple[bytes, str]:
        url = f"http://127.0.0.1:{self.port}/{path}"
        req = urllib.request.Request(url, headers={"Accept-Encoding": "identity"})
        try:
            with urllib.request.urlopen(req, timeout=5.0) as r:
                return r.read(), r.headers.get("Content-Type", "application/octet-stream")
        except urllib.error.HTTPError as e:
            raise HTTPException(404 if e.code == 404 else 502, f"3-D view: {e.reason}") from e
        except OSError as e:
            raise HTTPException(502, f"the 3-D view (viser) does not answer: {e}") from e

    async def socket(
        self, websocket: WebSocket, token: str | None = None, page: str | None = None
    ) -> None:
        if await self.refuse(websocket, token):
            return
        if page is not None and not re.fullmatch(CLIENT_ID_PATTERN, page):
            page = None  # not a client id: the view is a live one, as a page without one
        wanted = [p for p in websocket.scope.get("subprotocols", []) if p.startswith("viser-v")]
        if not wanted:
            await websocket.close(code=4400, reason="not a viser client (no viser-v… protocol)")
            return
        from websockets.asyncio.client import connect
        from websockets.typing import Subprotocol

        self.count += 1
        try:
            async with connect(
                f"ws://127.0.0.1:{self.port}",
                subprotocols=[Subprotocol(wanted[0])],
                max_size=None,
                compression=None,
                open_timeout=5.0,
            ) as up:
                port = int(up.local_address[1])
                if page is not None:
                    self.pages[port] = page
                try:
                    await websocket.accept(subprotocol=wanted[0])
                    await _pump(websocket, up)
                finally:
                    self.pages.pop(port, None)
        except (OSError, TimeoutError) as e:
            log.warning("3-D view bridge: viser does not answer: %s", e)
            with contextlib.suppress(RuntimeError):
                await websocket.close(code=1011, reason="the 3-D view (viser) does not answer")
        finally:
            self.count -= 1


async def _pump(websocket: WebSocket, up: Any) -> None:
    """Both directions until either side closes."""

    async def down() -> None:
        async for m in up:
            if isinstance(m, bytes):
                await websocket.send_bytes(m)
            else:
                await websocket.send_text(m)

    async def upward() -> None:
        while True:
            m = await websocket.receive()
            if m["type"] == "websocket.disconnect":
                return
            if m.get("bytes") is not None:
                await up.send(m["bytes"])
            elif m.get("text") is not None:
                await up.send(m["text"])

    tasks = [asyncio.create_task(down()), asyncio.create_task(upward())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, Exception):
                await t
        with contextlib.suppress(Exception):
            await up.close()
        with contextlib.suppress(RuntimeError, WebSocketDisconnect):
            await websocket.close()
