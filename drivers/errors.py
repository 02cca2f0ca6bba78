"""Exceptions raised by ``drivers``.

Tree::

    TendrilError (core.errors)
    └── DriverError                 a device or its link failed
        ├── DeviceFaultError        a device is in fault (names the device and the reason)
        │   └── SimStartError       the simulated devices' process ended before it was ready
        └── MalformedDatagramError  a datagram could not be parsed (``reason``: a short key)
"""

from __future__ import annotations

from core.errors import TendrilError

__all__ = ["DeviceFaultError", "DriverError", "MalformedDatagramError", "SimStartError"]


class DriverError(TendrilError):
    """A device or its link failed."""


class DeviceFaultError(DriverError):
    """``device`` is in fault for ``reason`` (for people); ``code`` what kind, for software
    (a drive's: ``drivers.cia402.protocol.DriveFaultKind``; "" when not classified), with the
    drive's EMCY error code when it was one; motion must stop."""

    def __init__(
        self, device: str, reason: str, code: str = "", emcy_code: int | None = None
    ) -> None:
        self.device = device
        self.reason = reason
        self.code = code
        self.emcy_code = emcy_code
        super().__init__(f"{device}: {reason}")


class SimStartError(DeviceFaultError):
    """The simulated devices' process ended before it was ready (``exit_code``): e.g. a port
    it was told to bind was taken meanwhile. Starting again may succeed."""

    def __init__(self, device: str, reason: str, exit_code: int | None) -> None:
        super().__init__(device, reason)
        self.exit_code = exit_code


class MalformedDatagramError(DriverError):
    """A datagram that cannot be a sample; ``reason`` is one of the parser's keys."""

    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}")
