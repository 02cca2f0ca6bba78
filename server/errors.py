"""The server's refusals, as the edge maps them: :class:`Refused` (409 / 422 / 404, with its
code) and :class:`Forbidden` (403). One refusal for the loop, its supervisor and the console:
the loop raises it with its :class:`~server.rt.protocol.Refusal` code, the reply carries the
code across the pipe, the supervisor raises it again, the edge answers it."""

from __future__ import annotations

from server.rt.protocol import Refusal

__all__ = ["Forbidden", "Refused"]


class Refused(Exception):  # noqa: N818 - maps to HTTP 409 / 422
    """A command the console or the loop refused; ``status`` 409 (state) or 422 (input)."""

    def __init__(
        self,
        message: str,
        status: int = 409,
        fail_s_mm: float | None = None,
        refusal: Refusal | str | None = None,
        kind: str | None = None,
    ) -> None:
        super().__init__(message)
        self.status = status
        #: a 422's kind, for software: the ``ParameterError``'s code (``invalid``, or a path's
        #: ``core.errors.PlanFailure``: unreachable, joint_limit, collision, speed, …)
        self.kind = kind
        #: a path's refusal: how far along it the plan broke (the page draws it red from there)
        self.fail_s_mm = fail_s_mm
        #: what kind of refusal, for software (``server.rt.protocol.Refusal``: the loop's
        #: codes, ``no_loop`` / ``no_answer``, and ``not_found`` for every 404), in the
        #: answer's ``refusal``
        self.refusal: Refusal | None = (
            Refusal(refusal)
            if refusal
            else Refusal.NOT_FOUND
            if status == 404
            else Refusal.REFUSED
            if status == 409
            else None
        )


class Forbidden(Exception):  # noqa: N818 - maps to HTTP 403
    """Not this client's to do: it does not hold control, or its secret is wrong."""
