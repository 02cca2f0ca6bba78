"""The console's edge: who may reach it and what it takes (docs/architecture.md "Who may command").

Every request's ``Host`` must be one of the names the server is bound to (DNS rebinding), and a
state-changing request or a WebSocket that carries an ``Origin`` must come from the console's
own origin (or one configured in ``origins``); a browser always sends it, so another web page
the operator opens gets 403. A client has a public id (shown to everyone) and a secret issued to
it: the WebSocket's at its ``hello`` (the socket itself then carries it), a REST client's
(``X-Tendril-Client``) at its first ``POST /api/control``, sent back as ``X-Tendril-Secret``.
Exactly one client holds control; the others observe: their commands get 403. ``stop`` is
accepted from anyone, with no identity (a safety command). With a ``token`` configured, every
request needs ``Authorization: Bearer <token>`` (or ``?token=`` on the WebSocket); binding to a
non-loopback address without one is refused at start-up.
"""

from __future__ import annotations

import ipaddress
import re
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Depends, FastAPI, Header, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from fastapi.routing import APIRoute
from pydantic import BaseModel, Field
from starlette.routing import Match

from recordings.jsonenc import json_text
from server.console import Caller, Console, Forbidden, Refused
from server.hostnames import machine_names
from server.rt.protocol import JsonObject

__all__ = [
    "CLIENT_ID_PATTERN",
    "MAX_WS_BYTES",
    "MAX_WS_DEPTH",
    "NAME_PATTERN",
    "RESUME_GRACE_S",
    "C",
    "Client",
    "ServeSettings",
    "api_router",
    "origin_problem",
]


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
    #: more names the ``Host`` header may carry (besides the bound host and loopback's)
    hosts: tuple[str, ...] = ()
    #: more origins a browser may command from (besides the console's own)
    origins: tuple[str, ...] = ()
    #: obstacle gizmos in the 3-D view that move obstacles (off: the viser port has no
    #: identity, so an edit there would act with the controlling operator's authority)
    viser_edits: bool = False
    #: what runs a path on the testbed's physics at Apply and Arm: a name in
    #: ``drivers.backends.PREVIEW_ORACLES`` ("": none, the model's preview alone)
    preview_oracle: str = "testbed"
    #: run it in a worker process of its own (server/preview_worker.py; False: in the
    #: console's process, as before)
    preview_process: bool = True

    def host_names(self) -> set[str]:
        """What the ``Host`` header may name (lower case, no port): loopback's names and the
        bound host; bound off loopback (an address, or ``0.0.0.0`` / ``::``), also this
        machine's host names and addresses (:func:`server.hostnames.machine_names`: another
        computer reaches it by one of them); and the names of ``hosts`` (``--allow-host``: a
        reverse proxy's, a DNS alias)."""
        names = {"127.0.0.1", "localhost", "::1", self.host.lower()}
        if not self.loopback:
            names |= machine_names()
        return names | {h.lower() for h in self.hosts}

    @property
    def loopback(self) -> bool:
        """Bound to loopback only (127.0.0.0/8, ::1, ``localhost``)."""
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return self.host == "localhost"

    def allowed_origins(self) -> set[str]:
        own = {
            f"{scheme}://{_bracket(h)}:{self.port}"
            for h in self.host_names()
            for scheme in ("http", "https")
        }
        # a reverse proxy's name (``--allow-host``) is reached on its own port, often the
        # scheme's default: its origin has none
        proxied = {
            f"{scheme}://{_bracket(h.lower())}" for h in self.hosts for scheme in ("http", "https")
        }
        return own | proxied | {o.rstrip("/").lower() for o in self.origins}

    def check(self) -> None:
        loopback = self.loopback
        for h in self.hosts:
            if not _HOST_NAME.fullmatch(h):
                raise ValueError(
                    f"--allow-host: {h[:80]!r} is not a host name or address (letters, digits, "
                    "'.', '-', ':' ; no port, no scheme)"
                )
        if not loopback and not self.token:
            raise ValueError(
                f"--host: refusing to bind {self.host} without an access token "
                "(set --token or TENDRIL_TOKEN)"
            )
        if not 1 <= self.telemetry_hz <= 60:
            raise ValueError("telemetry_hz: must be within 1 … 60")
        if self.rate_hz is not None and not 10 <= self.rate_hz <= 2000:
            raise ValueError(f"--rate: must be within 10 … 2000 Hz, got {self.rate_hz:g}")
        if self.viser_edits and (self.token or not loopback):
            raise ValueError(
                "viser_edits: the 3-D view's port has no access token; obstacle edits there are "
                "for a console on loopback without one"
            )


#: a host name or address as ``--allow-host`` takes it (no port, no scheme, no path)
_HOST_NAME = re.compile(r"[A-Za-z0-9]([A-Za-z0-9.:-]{0,252})")


def _bracket(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def _host_name(value: str) -> str:
    """``Host`` header → the name alone (``[::1]:8000`` → ``::1``)."""
    v = value.strip().lower()
    if v.startswith("["):
        return v[1 : v.find("]")] if "]" in v else v
    return v.rsplit(":", 1)[0] if v.count(":") == 1 else v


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
        description="a refusal's kind, for software (server.rt.protocol.Refusal): 409 "
        "wrong_state, still_moving, settling (a tare while the readings drift), "
        "unknown_command, refused, no_loop, no_answer; 404 not_found",
    )
    fail_s_mm: float | None = Field(
        None, description="a refused path: how far along it (mm) it fails, the page draws it red"
    )
    kind: str | None = Field(
        None,
        description="a 422's kind, for software: invalid, or why a path cannot be run "
        "(core.errors.PlanFailure: unreachable, joint_limit, collision, speed, predicted_error, "
        "friction, contact)",
    )


ERRORS: dict[int | str, dict[str, Any]] = {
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


def origin_problem(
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


def api_router(settings: ServeSettings) -> APIRouter:
    """``/api``, behind the access token when one is set."""

    def auth(authorization: Annotated[str | None, Header()] = None) -> None:
        if settings.token and not (
            authorization and secrets.compare_digest(authorization, f"Bearer {settings.token}")
        ):
            raise HTTPException(401, "missing or wrong access token")

    return APIRouter(prefix="/api", dependencies=[Depends(auth)], responses=ERRORS)


def install_guards(app: FastAPI, api: APIRouter, settings: ServeSettings) -> None:
    """The HTTP middleware (methods, body size, Host and Origin) and the error bodies."""
    host_names, origins = settings.host_names(), settings.allowed_origins()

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
        problem = origin_problem(request.headers, host_names, origins, request.method)
        if problem is not None:
            return JSONResponse({"detail": problem[1]}, status_code=problem[0])
        return await call_next(request)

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
        body: JsonObject = {"detail": str(exc)}
        if exc.refusal:
            body["refusal"] = exc.refusal
        if exc.fail_s_mm is not None:
            body["fail_s_mm"] = exc.fail_s_mm
        if exc.kind is not None:
            body["kind"] = exc.kind
        return JSONResponse(body, status_code=exc.status)

    @app.exception_handler(Forbidden)
    async def _forbidden(request: Request, exc: Forbidden) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=403)
