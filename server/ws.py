"""The WebSocket ``/ws``: telemetry out (latest wins), a client's identity, control and
commands in (dispatched through :mod:`server.routes`, as the REST routes are), a dropped
client's resume (docs/protocols.md "The console's API")."""

from __future__ import annotations

import asyncio
import contextlib
import json
import re
import secrets

from fastapi import WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from recordings.jsonenc import json_text
from server.console import Caller, Console, Forbidden, Refused
from server.edge import CLIENT_ID_PATTERN, MAX_WS_BYTES, MAX_WS_DEPTH, NAME_PATTERN, RESUME_GRACE_S
from server.routes import allowed, run
from server.rt.protocol import JsonObject
from server.ws_messages import WsError, WsHello, WsReply, WsResumed, WsTelemetry

__all__ = ["broadcast", "offer", "serve_socket"]


async def serve_socket(
    websocket: WebSocket, clients: dict[str, asyncio.Queue[str]], name: str
) -> None:
    """One accepted socket, until it closes (its client kept ``RESUME_GRACE_S`` for a
    reconnect to resume it)."""
    console: Console = websocket.app.state.console
    if len(name) > 64 or not re.fullmatch(NAME_PATTERN, name):
        name = ""
    me = console.lease.register("c-" + secrets.token_hex(4), name)
    cid = me.id
    q: asyncio.Queue[str] = asyncio.Queue(maxsize=8)
    clients[cid] = q
    assert me.secret is not None  # registered: it has one
    hello = WsHello(type="hello", client_id=cid, secret=me.secret, controller=console.controller)
    await websocket.send_text(json.dumps(hello))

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
                out: WsReply | WsError | WsResumed | None = _ws_error(
                    422, "binary frames are not accepted", ""
                )
            elif len(raw) > MAX_WS_BYTES:
                out = _ws_error(422, f"message over {MAX_WS_BYTES // 1024} KiB", raw)
            elif isinstance(msg := _parse(raw), str):  # not a JSON object: why
                out = _ws_error(422, msg, raw)
            elif msg.get("type") == "resume":
                me, out = _ws_resume(console, me, msg, raw)
                if me.id != cid:  # this socket is the old client again
                    clients.pop(cid, None)
                    cid = me.id
                    clients[cid] = q
            else:
                out = await asyncio.to_thread(_ws_message, console, me, msg, raw)
            if out is not None:
                offer(q, json_text(out))
    except WebSocketDisconnect:
        pass
    finally:
        send_task.cancel()
        if clients.get(cid) is q:
            clients.pop(cid, None)
        # kept for a reconnect to resume it (with control); released after the grace
        gone = me
        console.lease.drop(gone, RESUME_GRACE_S)
        asyncio.get_running_loop().call_later(RESUME_GRACE_S + 0.05, console.lease.expire, gone)


def offer(q: asyncio.Queue[str], msg: str) -> None:
    """Latest wins: a full queue drops its oldest message, never blocks the sender."""
    if q.full():
        with contextlib.suppress(asyncio.QueueEmpty):
            q.get_nowait()
    q.put_nowait(msg)


async def broadcast(console: Console, clients: dict[str, asyncio.Queue[str]], hz: float) -> None:
    last = -1
    while True:
        await asyncio.sleep(1.0 / hz)
        snap = console.latest
        if snap is None or snap["tick"] == last or not clients:
            continue
        last = snap["tick"]
        who = console.controller
        out = WsTelemetry(
            **snap,
            type="telemetry",
            controller=who,
            controller_name=console.lease.display_name(who) if who else None,
            allowed_ops=list(allowed(console, snap["state"])),
        )
        msg = json_text(out)
        for q in list(clients.values()):
            offer(q, msg)


def _ws_error(code: int, text: str, raw: str) -> WsError:
    return WsError(type="error", code=code, error=text, request=raw[:200])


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


def _parse(raw: str) -> JsonObject | str:
    """A client message as a JSON object, or why it is not one (nested too deep, not JSON, not
    an object): parsed once, then dispatched on its ``type``."""
    if _nesting(raw) > MAX_WS_DEPTH:
        return f"message nested deeper than {MAX_WS_DEPTH}"
    try:
        msg = json.loads(raw)
    except ValueError as e:
        return str(e)
    if not isinstance(msg, dict):
        return "a message must be a JSON object"
    return msg


def _ws_resume(
    console: Console, me: Caller, msg: JsonObject, raw: str
) -> tuple[Caller, WsResumed | WsError]:
    """``{"type": "resume", "client_id", "secret"}``: the socket takes up the identity it had
    before its connection dropped (within ``RESUME_GRACE_S``; control kept if it held it). The
    new identity from this socket's ``hello`` is forgotten."""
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
        old = console.lease.resume(me, Caller(old_id, secret))
    except Forbidden as e:
        return me, WsError(type="error", code=403, error=str(e), request="resume")
    assert old.secret is not None  # resumed with it
    return old, WsResumed(
        type="resumed", client_id=old.id, secret=old.secret, controller=console.controller
    )


def _ws_message(
    console: Console, cid: Caller, msg: JsonObject, raw: str
) -> WsReply | WsError | None:
    """One client message (a JSON object) → a reply (or None). Malformed input gets an error
    reply quoting ``raw``."""
    try:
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
            return WsReply(type="reply", id=rid, ok=True, controller=console.controller)
        if kind == "release_control":
            console.lease.release(cid)
            return WsReply(type="reply", id=rid, ok=True, controller=console.controller)
        if kind == "command":
            args = {k: v for k, v in msg.items() if k not in ("type", "id", "op")}
            data = run(console, cid, msg.get("op"), args)
            return WsReply(type="reply", id=rid, ok=True, data=data)
        raise ValueError(f"unknown message type {kind!r}")
    except (ValueError, ValidationError, Refused, Forbidden) as e:
        code = 403 if isinstance(e, Forbidden) else 409 if isinstance(e, Refused) else 422
        text = (
            str(e) if not isinstance(e, ValidationError) else e.errors(include_url=False).__repr__()
        )
        out = _ws_error(code, text, raw)
        if isinstance(e, Refused) and e.refusal:
            out["refusal"] = e.refusal
        if isinstance(e, Refused) and e.kind:
            out["kind"] = e.kind
        return out
