"""Exceptions raised by ``drivers``.

Tree::

    TendrilError (core.errors)
    └── DriverError                 a device or its link failed
        ├── DeviceFaultError        a device is in fault (names the device and the reason)
        └── MalformedDatagramError  a datagram could not be parsed (``reason``: a short key)
"""

from __future__ import annotations

from core.errors import TendrilError

__all__ = ["DeviceFaultError", "DriverError", "MalformedDatagramError"]


class DriverError(TendrilError):
    """A device or its link failed."""


class DeviceFaultError(DriverError):
    """``device`` is in fault for ``reason``; motion must stop."""

    def __init__(self, device: str, reason: str) -> None:
        self.device = device
        self.reason = reason
        super().__init__(f"{device}: {reason}")


class MalformedDatagramError(DriverError):
    """A datagram that cannot be a sample; ``reason`` is one of the parser's keys."""

    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}")
