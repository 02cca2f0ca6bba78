"""Exceptions raised by ``core``.

Tree::

    TendrilError
    ├── ParameterError        a manipulator description or load is invalid (names the field)
    │   └── StrainInputError  a strain / wavelength sample is malformed (names row, station, fibre)
    └── SolverError           a numerical solve failed
        └── ConvergenceError  Newton / shooting did not reach its tolerance

Every message names the offending field or quantity so that the CLI and the API can show it to
the operator as one line.
"""

from __future__ import annotations


class TendrilError(Exception):
    """Base of every error raised by Tendril's own code."""


class ParameterError(TendrilError, ValueError):
    """An input value (parameter, load, configuration field) is invalid.

    ``field`` is the dotted path of the offending value, e.g. ``segments[1].length_mm``.
    """

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(f"{field}: {message}")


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
