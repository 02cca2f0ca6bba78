"""The shared work of every hardware role (python-can's ``BusABC`` is the model).

A :class:`Device` is a context manager whose ``close()`` is safe to call twice. A background
thread never fails silently: :meth:`Device._fail` stores its exception, and the next call that
checks (:meth:`Device.check`) raises it as a :class:`DeviceFaultError` naming the device.
"""

from __future__ import annotations

import threading
from types import TracebackType
from typing import Self

from drivers.errors import DeviceFaultError

__all__ = ["Device"]


class Device:
    """Base of every backend: a name, a stored background failure, an idempotent close."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._failure: BaseException | None = None
        self._closed = False
        self._lock = threading.Lock()

    def _fail(self, exc: BaseException) -> None:
        """Called from a background thread: remember the first failure."""
        with self._lock:
            if self._failure is None:
                self._failure = exc

    def check(self) -> None:
        """Raise the stored background failure, if any, as a :class:`DeviceFaultError`."""
        exc = self._failure
        if exc is not None:
            if isinstance(exc, DeviceFaultError):
                raise exc
            raise DeviceFaultError(self.name, f"background thread failed: {exc!r}") from exc
        if self._closed:
            raise DeviceFaultError(self.name, "closed")

    def _shutdown(self) -> None:
        """Backends release their resources here (called once)."""

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._shutdown()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
