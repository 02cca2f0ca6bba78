"""What the WebSocket ``/ws`` sends a page, one TypedDict per ``type`` (docs/protocols.md,
"The console's API"). ``server/ws.py`` builds them (mypy checks the keys); the page's JSDoc
types of them (``ServerMessage`` in ``web/js/telemetry.js``) are generated from these by
``python -m server.typedefs``, and ``tests/test_typedefs.py`` fails when the two drift.

==========  ===================================================================================
type        when
==========  ===================================================================================
hello       the socket opened: the page's client id and secret, who holds control
resumed     a ``resume`` took up the identity the page had before its connection dropped
telemetry   the newest tick's snapshot (display rate, latest wins), with who holds control and
            the commands taken now
event       an event (lifecycle, command, fault), as the log keeps it
reply       a command's or a control request's answer
error       a message refused: its HTTP-like ``code``, why, the loop's ``refusal`` code
==========  ===================================================================================
"""

from typing import Literal, NotRequired, get_args, get_type_hints

from typing_extensions import TypedDict

from server.rt.envelope import Event
from server.rt.protocol import JsonObject, Snapshot

__all__ = [
    "WS_BY_TYPE",
    "WS_MESSAGES",
    "WsError",
    "WsEvent",
    "WsHello",
    "WsReply",
    "WsResumed",
    "WsTelemetry",
    "ws_type",
]


class WsHello(TypedDict):
    """The socket opened: this page's identity (send ``secret`` with every command)."""

    type: Literal["hello"]
    client_id: str
    secret: str
    controller: str | None


class WsResumed(TypedDict):
    """A ``resume`` took: the page is its old client again (control kept if it held it)."""

    type: Literal["resumed"]
    client_id: str
    secret: str
    controller: str | None


class WsTelemetry(Snapshot):
    """The newest snapshot (``Telemetry``), with who holds control and what is taken now."""

    type: Literal["telemetry"]
    controller: str | None
    controller_name: str | None
    allowed_ops: list[str]


class WsEvent(Event):
    """An event as the log keeps it (``GET /api/events``)."""

    type: Literal["event"]


class WsReply(TypedDict):
    """A command's (``data``) or a control request's (``controller``) answer to ``id``."""

    type: Literal["reply"]
    id: object
    ok: bool
    controller: NotRequired[str | None]
    data: NotRequired[JsonObject]


class WsError(TypedDict):
    """A message refused: 403 not allowed, 409 refused by the loop or the console (``refusal``:
    its code; ``kind``: a plan failure's or a bad field's), 422 malformed."""

    type: Literal["error"]
    code: int
    error: str
    request: str
    refusal: NotRequired[str]
    kind: NotRequired[str]


#: every message the socket sends
WS_MESSAGES: tuple[type, ...] = (WsHello, WsResumed, WsTelemetry, WsEvent, WsReply, WsError)


def ws_type(td: type) -> str:
    """A message's ``type`` (the value of its ``Literal``)."""
    (value,) = get_args(get_type_hints(td)["type"])
    return str(value)


#: every message the socket sends, by its ``type``
WS_BY_TYPE: dict[str, type] = {ws_type(td): td for td in WS_MESSAGES}
