"""Exceptions raised by ``core``.

Tree::

    TendrilError
    ├── ParameterError        a manipulator description or load is invalid (names the field)
    │   ├── StrainInputError  a strain / wavelength sample is malformed (names row, station, fibre)
    │   └── PlanError         no joint motion follows a path (core/planner.py; its code a
    │                         :class:`PlanFailure`)
    └── SolverError           a numerical solve failed
        └── ConvergenceError  Newton / shooting did not reach its tolerance

Every message names the offending field or quantity so that the CLI and the API can show it to
the operator as one line. Software decides on the codes (``ParameterError.code``,
:class:`PlanFailure`), never on the text: the text is for people.
"""

from __future__ import annotations

from enum import StrEnum


class TendrilError(Exception):
    """Base of every error raised by Tendril's own code."""


class PlanFailure(StrEnum):
    """Why a path cannot be run (a :class:`ParameterError`'s ``code``, a preview's ``code``):
    what the operator can change."""

    UNREACHABLE = "unreachable"  # a point of the path no joint values reach
    JOINT_LIMIT = "joint_limit"  # no continuous motion within the joints' ranges and rates
    COLLISION = "collision"  # the obstacles leave no way (or sit over the start pose)
    SPEED = "speed"  # faster than control.max_reference_speed_mm_per_s
    PREDICTED_ERROR = "predicted_error"  # the model's preview: tracking error over the bound
    FRICTION = "friction"  # the testbed's friction model: tracking error over the bound
    CONTACT = "contact"  # the testbed's friction model: the shaft touches an obstacle


class ParameterError(TendrilError, ValueError):
    """An input value (parameter, load, configuration field) is invalid.

    ``field`` is the dotted path of the offending value, e.g. ``segments[1].length_mm``;
    ``message`` what is wrong with it (for people); ``code`` the kind, for software
    (``invalid`` unless a more precise one is given, e.g. a :class:`PlanFailure`).
    """

    def __init__(self, field: str, message: str, code: str = "invalid") -> None:
        self.field = field
        self.message = message
        self.code = code
        super().__init__(f"{field}: {message}")

    def under(self, prefix: str) -> ParameterError:
        """The same error, its field inside ``prefix`` (``controller`` + ``gain_per_s``:
        ``controller.gain_per_s``)."""
        return ParameterError(
            f"{prefix}.{self.field}" if prefix else self.field, self.message, self.code
        )


class SolverError(TendrilError, RuntimeError):
    """A numerical method failed."""


class ConvergenceError(SolverError):
    """An iterative solve stopped without meeting its tolerance."""

    def __init__(self, what: str, iterations: int, residual: float) -> None:
        self.iterations = iterations
        self.residual = residual
        super().__init__(
            f"{what} did not converge after {iterations} iterations "
            f"(residual {residual:.3g}); the load may be too large for the model"
        )


class StrainInputError(ParameterError):
    """A strain or wavelength sample is unusable: wrong count, NaN or ±inf.

    ``row`` (0-based sample index within the batch, or None), ``station`` (1-based) and
    ``fibre`` (its name) say where; the message says it too.
    """

    def __init__(
        self, message: str, row: int | None = None, station: int | None = None, fibre: str = ""
    ) -> None:
        self.row = row
        self.station = station
        self.fibre = fibre
        where = []
        if row is not None:
            where.append(f"row {row + 1}")
        if station is not None:
            where.append(f"station {station}")
        if fibre:
            where.append(f"fibre {fibre}")
        super().__init__(", ".join(where) or "strains", message)
