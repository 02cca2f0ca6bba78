"""The console's one command router: every operator command, once, with its body and the
console call it makes. The REST routes are made from this table (:func:`add_command_routes`)
and a WebSocket ``{"type": "command", "op": …}`` is dispatched through it (:func:`run`), so
the two cannot drift apart (docs/protocols.md "The console's API").
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from fastapi import APIRouter
from pydantic import BaseModel

from server.console import Caller, Console
from server.edge import C, Client
from server.errors import Refused
from server.messages import (
    CommandReply,
    ControllerBody,
    InsertionBody,
    ModeBody,
    ObstacleBody,
    TrajectoryBody,
)
from server.plan_tables import ObstacleTable
from server.rt.protocol import COMMANDS, OP_STATES, JsonObject, Refusal

__all__ = ["OPERATIONS", "Operation", "add_command_routes", "allowed", "reply", "run"]

#: a command's console call: (console, client, the validated body or None, the path
#: parameter or "") → its reply's data
Run = Callable[[Console, Caller | None, Any, str], JsonObject]


@dataclass(frozen=True)
class Operation:
    """One operator command: its WebSocket ``op``, its REST ``method`` and ``path``, its body
    model (None: no body), a path parameter's name (``param``: a string field on the
    WebSocket), and whether its answer is a :class:`CommandReply` (else the data as is)."""

    op: str
    method: str
    path: str
    run: Run
    body: type[BaseModel] | None = None
    param: str | None = None
    status: int = 200
    command_reply: bool = True
    doc: str = ""
    #: the loop commands it issues: it is allowed in the states that take them all
    loop_ops: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.loop_ops and self.op in COMMANDS:
            object.__setattr__(self, "loop_ops", (self.op,))


def _loop(op: str) -> Run:
    """A lifecycle command passed to the loop as it is."""
    return lambda console, client, body, param: console.command(client, op)


def _mode(console: Console, client: Caller | None, body: ModeBody, param: str) -> JsonObject:
    return console.command(client, "mode", mode=body.mode)


def _insertion(
    console: Console, client: Caller | None, body: InsertionBody, param: str
) -> JsonObject:
    return console.command(client, "insertion", insertion_mm=body.insertion_mm)


def _jog(console: Console, client: Caller | None, body: InsertionBody, param: str) -> JsonObject:
    return console.command(client, "jog", insertion_mm=body.insertion_mm)


def _trajectory(
    console: Console, client: Caller | None, body: TrajectoryBody, param: str
) -> JsonObject:
    return console.set_trajectory(client, body.model_dump())


def _controller(
    console: Console, client: Caller | None, body: ControllerBody, param: str
) -> JsonObject:
    return console.set_controller(client, body.model_dump())


def _add_obstacle(
    console: Console, client: Caller | None, body: ObstacleBody, param: str
) -> JsonObject:
    return {"id": console.add_obstacle(client, _obstacle(body))}


def _obstacle(body: ObstacleBody) -> ObstacleTable:
    return ObstacleTable(
        shape=body.shape,
        center_mm=list(body.center_mm),
        radius_mm=body.radius_mm,
        velocity_mm_per_s=list(body.velocity_mm_per_s),
        name=body.name,
    )


def _move_obstacle(
    console: Console, client: Caller | None, body: ObstacleBody, param: str
) -> JsonObject:
    console.move_obstacle(client, param, _obstacle(body))
    return {"id": param}


def _delete_obstacle(console: Console, client: Caller | None, body: None, param: str) -> JsonObject:
    console.delete_obstacle(client, param)
    return {"deleted": param}


def _cancel_check(console: Console, client: Caller | None, body: None, param: str) -> JsonObject:
    return console.cancel_check(client)


def _scenario(console: Console, client: Caller | None, body: None, param: str) -> JsonObject:
    return console.load_scenario(client, param)


_OPS = (
    Operation("mode", "POST", "/mode", _mode, ModeBody),
    Operation("trajectory", "PUT", "/trajectory", _trajectory, TrajectoryBody),
    Operation(
        "controller",
        "PUT",
        "/controller",
        _controller,
        ControllerBody,
        doc="Gain K, v_m and ε (idle or stopped); recorded as a command.",
        loop_ops=("control",),
    ),
    Operation("insertion", "PUT", "/insertion", _insertion, InsertionBody),
    Operation(
        "add_obstacle",
        "POST",
        "/obstacles",
        _add_obstacle,
        ObstacleBody,
        status=201,
        command_reply=False,
    ),
    Operation(
        "move_obstacle",
        "PUT",
        "/obstacles/{oid}",
        _move_obstacle,
        ObstacleBody,
        param="oid",
        command_reply=False,
    ),
    Operation(
        "delete_obstacle",
        "DELETE",
        "/obstacles/{oid}",
        _delete_obstacle,
        param="oid",
        command_reply=False,
    ),
    *(Operation(op, "POST", f"/{op}", _loop(op)) for op in ("arm", "start", "pause", "stop")),
    Operation("reset", "POST", "/reset", _loop("reset")),
    Operation("tare", "POST", "/calibration/tare", _loop("tare")),
    Operation("home", "POST", "/calibration/home", _loop("home")),
    Operation(
        "straighten",
        "POST",
        "/straighten",
        _loop("straighten"),
        doc="Idle: drives enabled, the bends read off the FBG driven to straight, then idle "
        "again with the drives off (what Home needs first).",
    ),
    Operation(
        "relax",
        "POST",
        "/relax",
        _loop("relax"),
        doc="Idle, stopped or done: every tendon's set-point to its pretension at the approach "
        "speed, the insertion held (from idle: the drives on for it, then off again); refused "
        "when the way back to straight would sweep the backbone through an obstacle.",
    ),
    Operation(
        "jog",
        "POST",
        "/jog",
        _jog,
        InsertionBody,
        doc="Idle: the insertion stage to insertion_mm at the approach speed, the tendons "
        "held, then idle again with the drives off; refused out of range or into an obstacle.",
    ),
    Operation(
        "cancel_check",
        "DELETE",
        "/trajectory/check",
        _cancel_check,
        command_reply=False,
        doc="Cancel the testbed preview under way (Apply's, or Arm's): its Apply or Arm "
        "answers 409 cancelled and applies nothing.",
    ),
    Operation(
        "scenario",
        "POST",
        "/scenarios/{name}/load",
        _scenario,
        param="name",
        loop_ops=("control", "insertion", "trajectory"),
    ),
)
#: every operator command, by its WebSocket ``op``
OPERATIONS: dict[str, Operation] = {o.op: o for o in _OPS}
assert all(op in COMMANDS for o in _OPS for op in o.loop_ops)


def allowed(console: Console, state: str) -> list[str]:
    """The operations taken now (the state's ``allowed_ops``): those whose loop commands the
    loop takes in ``state`` (``OP_STATES``), and arm only with a path the plan accepted. The
    page enables its controls by this list; it keeps no copy of the rules."""
    return list(_allowed(str(state), console.plan_error is None and console.has_path()))


@functools.cache
def _allowed(state: str, can_arm: bool) -> tuple[str, ...]:
    """:func:`allowed` by what it depends on (every telemetry message asks)."""
    out = []
    for o in _OPS:
        if not all(op not in OP_STATES or state in OP_STATES[op] for op in o.loop_ops):
            continue
        if o.op == "arm" and not can_arm:
            continue
        out.append(o.op)
    return tuple(out)


def reply(console: Console, data: JsonObject | None = None) -> CommandReply:
    """A command's answer: the loop's state after it, and its data."""
    data = dict(data or {})
    st = str(data.pop("state", None) or console.state())
    return CommandReply(ok=True, state=st, data=data, allowed_ops=allowed(console, st))


def run(console: Console, client: Caller | None, op: object, args: JsonObject) -> JsonObject:
    """A WebSocket command: ``args`` validated by the operation's body model (a path
    parameter is a string field of the message); ``ValueError`` / ``ValidationError`` when
    they are not right."""
    o = OPERATIONS.get(op) if isinstance(op, str) else None
    if o is None:
        # as the loop refuses a command it does not know: 409 with the code, not a bad field
        raise Refused(f"unknown command {op!r}", refusal=Refusal.UNKNOWN_COMMAND)
    param = ""
    if o.param is not None:
        value = args.pop(o.param, "")
        if not isinstance(value, str):
            raise ValueError(f"{op}: {o.param} must be a string")
        param = value
    body = o.body.model_validate(args) if o.body is not None else None
    if body is None and args:
        raise ValueError(f"{op}: takes no fields besides {o.param or 'type, id and op'}")
    return o.run(console, client, body, param)


def _endpoint(o: Operation) -> Callable[..., Any]:
    """The REST endpoint of ``o``, its signature spelled for FastAPI (a body model, a path
    parameter, the console and the caller)."""

    def endpoint(**kw: Any) -> Any:
        console = kw["console"]
        data = o.run(console, kw["client"], kw.get("body"), kw.get(o.param or "", ""))
        return reply(console, data) if o.command_reply else data

    params = [
        inspect.Parameter("console", inspect.Parameter.KEYWORD_ONLY, annotation=C),
        inspect.Parameter("client", inspect.Parameter.KEYWORD_ONLY, annotation=Client),
    ]
    if o.param is not None:
        params.insert(0, inspect.Parameter(o.param, inspect.Parameter.KEYWORD_ONLY, annotation=str))
    if o.body is not None:
        params.insert(
            0, inspect.Parameter("body", inspect.Parameter.KEYWORD_ONLY, annotation=o.body)
        )
    ret = CommandReply if o.command_reply else JsonObject
    endpoint.__signature__ = inspect.Signature(params, return_annotation=ret)  # type: ignore[attr-defined]
    endpoint.__name__ = o.op
    endpoint.__doc__ = o.doc or None
    return endpoint


def add_command_routes(api: APIRouter) -> None:
    """The REST routes of :data:`OPERATIONS`."""
    for o in OPERATIONS.values():
        api.add_api_route(
            o.path,
            _endpoint(o),
            methods=[o.method],
            response_model=CommandReply if o.command_reply else None,
            status_code=o.status,
            name=o.op,
        )
