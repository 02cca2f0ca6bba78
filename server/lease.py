"""Who may command the console (docs/architecture.md "Who may command"): every client's public
id and the secret issued to it, the names operators gave, and the one client that holds
control, with the grace a dropped client keeps for its reconnect."""

from __future__ import annotations

import hmac
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from server.errors import Forbidden, Refused
from server.rt.protocol import EventKind

__all__ = ["Caller", "ControlLease", "Forbidden"]


@dataclass(frozen=True)
class Caller:
    """Who sends a command: the client's public id (shown to everyone) and the secret issued
    to it (never shown). A command needs both, and control."""

    id: str
    secret: str | None = None


class ControlLease:
    """The clients and the control lease. ``say(kind, message, severity)`` logs an event (a
    change of control, a drop) to the console's event log."""

    def __init__(self, say: Callable[..., None]) -> None:
        self._say = say
        self._lock = threading.RLock()
        self.controller: str | None = None
        #: every known client's secret (issued at hello or first control), and given names
        self._secrets: dict[str, str] = {}
        self.names: dict[str, str] = {}
        #: clients whose socket dropped, kept (with control, if they held it) until this
        #: monotonic deadline for a reconnect to resume them (:meth:`resume`)
        self._away: dict[str, float] = {}

    def known(self, client_id: str) -> bool:
        """Whether ``client_id`` is registered (issued a secret, not forgotten)."""
        return client_id in self._secrets

    def register(self, client_id: str, name: str = "") -> Caller:
        """A new client (a WebSocket at its ``hello``, a REST client at its first ``POST
        /api/control``): its public id and an unguessable secret issued to it; ``name``, the
        operator's name if given, is what the others see."""
        with self._lock:
            if client_id in self._secrets:
                raise Forbidden(f"client id {client_id!r} is taken; use its secret")
            secret = secrets.token_urlsafe(24)
            self._secrets[client_id] = secret
            if name:
                self.names[client_id] = name
        return Caller(client_id, secret)

    def forget(self, client_id: str) -> None:
        with self._lock:
            self._secrets.pop(client_id, None)
            self.names.pop(client_id, None)

    def authentic(self, client: Caller | None) -> bool:
        """Whether ``client`` is a registered id with its own secret."""
        if client is None or client.secret is None:
            return False
        known = self._secrets.get(client.id)
        return known is not None and hmac.compare_digest(known, client.secret)

    def display_name(self, client_id: str | None) -> str:
        if client_id is None:
            return "nobody"
        name = self.names.get(client_id)
        return f"{name} ({client_id})" if name else client_id

    def stop_reason(self, client: Caller | None) -> str:
        """Who pressed stop, for its reason (the event, the session, the page's alarm): stop
        needs no identity, so one not proven is said to be so."""
        if client is not None and self.authentic(client):
            who = self.display_name(client.id)
        elif client is not None:
            who = f"unverified client {client.id!r}"
        else:
            who = "a client without identity"
        return f"operator stop by {who}"

    def holder(self) -> Caller | None:
        """The controlling client with its secret, for the server's own edits on its behalf
        (the 3-D view's gizmos when enabled); never sent to anyone."""
        with self._lock:
            cid = self.controller
            return None if cid is None else Caller(cid, self._secrets.get(cid))

    def require(self, client: Caller | None) -> None:
        if self.controller is None or client is None or client.id != self.controller:
            holder = self.display_name(self.controller)
            raise Forbidden(
                f"this client does not hold control ({holder} does); observers cannot command"
            )
        if not self.authentic(client):
            raise Forbidden(f"wrong or missing secret for client {client.id!r}")

    def take(self, client: Caller, force: bool = False, name: str = "") -> Caller:
        """``client`` takes control (``force``: from whoever holds it). A client id seen for
        the first time without a secret is registered and its secret returned; a known id
        needs its secret."""
        with self._lock:
            known = client.id in self._secrets
            if known and not self.authentic(client):
                raise Forbidden(f"wrong or missing secret for client {client.id!r}")
            if not known and client.secret is not None:
                raise Forbidden(f"client {client.id!r} is not known here; send no secret")
            if self.controller not in (None, client.id) and not force:
                raise Refused(
                    f"control is held by {self.display_name(self.controller)}; it must be "
                    "released or handed over"
                )
            if not known:
                client = self.register(client.id, name)
            elif name:
                self.names[client.id] = name
            before = self.controller
            self.controller = client.id
        taken = (
            f" (taken from {self.display_name(before)})" if before not in (None, client.id) else ""
        )
        self._say(EventKind.CONTROL, f"{self.display_name(client.id)} holds control{taken}")
        return client

    def release(self, client: Caller) -> None:
        with self._lock:
            if self.controller == client.id and self.authentic(client):
                self.controller = None
                self._say(EventKind.CONTROL, f"{self.display_name(client.id)} released control")

    def drop(self, client: Caller, grace_s: float) -> None:
        """A client went away (its socket closed): it is kept ``grace_s`` for a reconnect to
        resume it (control too: the loop's heartbeat interlock still stops motion after 2 s
        without the operator); then :meth:`expire_client` releases and forgets it."""
        with self._lock:
            if not self.authentic(client):
                return
            self._away[client.id] = time.monotonic() + grace_s
            held = self.controller == client.id
        if held:
            self._say(
                EventKind.CONTROL,
                f"{self.display_name(client.id)}'s connection dropped: control kept for "
                f"{grace_s:g} s for it to reconnect",
                "warning",
            )

    def expire(self, client: Caller) -> None:
        """The grace of a dropped client ran out without a reconnect: control released (an
        alarm: the operator's page lost it), the client forgotten."""
        with self._lock:
            due = self._away.get(client.id)
            if due is None or time.monotonic() < due:
                return  # resumed meanwhile (or a newer drop with its own deadline)
            del self._away[client.id]
            held = self.controller == client.id and self.authentic(client)
            if held:
                self.controller = None
        if held:
            self._say(
                EventKind.CONTROL,
                f"{self.display_name(client.id)} did not reconnect in time: control released",
                "warning",
            )
        self.forget(client.id)

    def resume(self, fresh: Caller, old: Caller) -> Caller:
        """A reconnected socket (``fresh``, its new identity) takes up ``old`` (id and secret
        from before the drop) while its grace lasts; ``fresh`` is forgotten."""
        with self._lock:
            if not self.authentic(old) or old.id not in self._away:
                raise Forbidden(
                    f"client {old.id!r} cannot be resumed (its grace ran out, it is still "
                    "connected, or the secret is wrong)"
                )
            del self._away[old.id]
            held = self.controller == old.id
        self.forget(fresh.id)
        if held:
            self._say(EventKind.CONTROL, f"{self.display_name(old.id)} reconnected: control kept")
        return old
