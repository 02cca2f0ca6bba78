"""Exceptions raised by ``core``.

Tree::

    TendrilError
    ├── ParameterError        a manipulator description or load is invalid (names the field)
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
