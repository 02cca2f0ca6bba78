"""One small abstract class per hardware role; backends implement a few hooks.

* :class:`StrainSource` — the FBG interrogator: the newest sample for the loop (never blocks),
  every sample for recording, the stream's statistics. Backends: ``udp``
  (:class:`~drivers.interrogator.UdpInterrogator`, datagrams from a real or simulated
  interrogator) and ``synthetic`` (:class:`SyntheticStrainSource`, in-process, no socket).
* :class:`TendonDrives` — one position axis per tendon, set-points as tendon pull-in (mm),
  feedback with the tension from the drive's torque. :class:`InsertionStage` — one axis, base
  position q1 (mm). Backends: ``canopen`` (CiA 402 drives, :mod:`drivers.cia402`) and ``ideal``
  (:class:`IdealAxes`, a speed-limited follower in-process).

Every role: ``close()`` safe twice, a context manager, a background failure raised on the next
call as :class:`~drivers.errors.DeviceFaultError` naming the device and the reason.
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Sequence
from itertools import count
from typing import TYPE_CHECKING, Any

import numpy as np

from core.fbg import strain_to_wavelengths_nm, wavelengths_to_strain_ue
from core.params import FBGLayout
from core.so3 import Array
from drivers.base import Device
from drivers.errors import DeviceFaultError
from drivers.types import AxisFeedback, State

if TYPE_CHECKING:  # the interrogator package imports this module
    from drivers.interrogator.datagram import Sample

__all__ = [
    "AxisFeedback",
    "IdealAxes",
    "InsertionStage",
    "PositionAxes",
    "StrainSource",
    "SyntheticStrainSource",
    "TendonDrives",
]


class StrainSource(Device, ABC):
    """The FBG interrogator role."""

    layout: FBGLayout

    @abstractmethod
    def latest(self) -> Sample | None:
        """The newest sample, or None before the first; never blocks."""

    @abstractmethod
    def drain(self) -> list[Sample]:
        """Every sample since the last drain, oldest first (for recording)."""

    @abstractmethod
    def statistics(self) -> dict[str, Any]:
        """Counts of the stream: received, gaps, duplicates, reordering, malformed by reason."""

    def latest_strain_ue(self) -> tuple[Sample, Array] | None:
        """The newest sample and its strains (µε, station-major) via the layout's λ₀,
        photo-elastic coefficient and temperature compensation (:mod:`core.fbg.strain`). A
        grating the receiver held back (NaN) gives NaN strain: its station is dropped."""
        s = self.latest()
        if s is None:
            return None
        lam = np.array(s.wavelengths_nm)
        return s, wavelengths_to_strain_ue(lam, self.layout, missing_ok=True)[0]


class PositionAxes(Device, ABC):
    """A group of position axes commanded once per tick (targets in mm)."""

    names: tuple[str, ...]

    @abstractmethod
    def enable(self) -> None:
        """Power the axes and hold their present positions (CiA 402: operation enabled)."""

    @abstractmethod
    def disable(self) -> None:
        """Power off (safe in fault)."""

    @abstractmethod
    def home(self) -> None:
        """Make the present positions zero (axes disabled)."""

    @abstractmethod
    def reset_faults(self) -> None:
        """Clear drive faults (motion stays disabled)."""

    @abstractmethod
    def command(self, targets_mm: Sequence[float]) -> None:
        """This tick's set-points; raises :class:`DeviceFaultError` (sending nothing) in fault.
        A backend may hold them until :meth:`commit` (one SYNC for every role of a bus)."""

    def commit(self) -> None:
        """Send what :meth:`command` staged, if the backend holds it (the tick's end)."""

    @abstractmethod
    def feedback(self) -> list[AxisFeedback]:
        """The newest feedback of every axis; raises :class:`DeviceFaultError` in fault."""

    def positions_mm(self) -> Array:
        return np.array([f.position_mm for f in self.feedback()])


class TendonDrives(PositionAxes, ABC):
    """One axis per tendon (the manipulator's tendon order); targets are pull-ins in mm."""


class InsertionStage(PositionAxes, ABC):
    """The insertion stage: one axis, the base position q1 in mm."""


class SyntheticStrainSource(StrainSource):
    """In-process strain source: each :meth:`latest` call is a fresh sample of ``strain_ue()``
    (µε), encoded to wavelengths exactly as the simulated interrogator does."""

    def __init__(
        self, layout: FBGLayout, strain_ue: Callable[[], Array], name: str = "interrogator"
    ) -> None:
        super().__init__(name)
        self.layout = layout
        self._strain = strain_ue
        self._seq = count()
        self._buffer: deque[Sample] = deque(maxlen=100_000)
        self._received = 0

    def latest(self) -> Sample | None:
        from drivers.interrogator.datagram import Sample

        self.check()
        eps = np.asarray(self._strain(), dtype=float)
        lam = strain_to_wavelengths_nm(eps[None, :], self.layout)[0]
        now = time.monotonic_ns()
        s = Sample(next(self._seq), now, tuple(float(x) for x in lam), now)
        self._buffer.append(s)
        self._received += 1
        return s

    def drain(self) -> list[Sample]:
        self.check()
        out = list(self._buffer)
        self._buffer.clear()
        return out

    def statistics(self) -> dict[str, Any]:
        return {
            "received": self._received,
            "missing": 0,
            "duplicates": 0,
            "reordered": 0,
            "malformed_total": 0,
        }


class IdealAxes(TendonDrives, InsertionStage):
    """In-process axes: each follows its set-point at most ``max_speed_mm_per_s``; no bus.

    ``inject(axis, reason)`` puts an axis in fault (for tests and demos)."""

    def __init__(
        self, names: Sequence[str], max_speed_mm_per_s: Sequence[float], name: str = "axes"
    ) -> None:
        super().__init__(name)
        self.names = tuple(names)
        self.vmax = np.asarray(max_speed_mm_per_s, dtype=float)
        self.pos = np.zeros(len(self.names))
        self.target = np.zeros(len(self.names))
        self.tension_N = np.zeros(len(self.names))
        self.enabled = False
        self._fault: tuple[str, str, str] | None = None  # (axis, reason, kind)
        self._t = time.monotonic()
        self._lock = threading.Lock()

    def _advance(self) -> None:
        now = time.monotonic()
        dt, self._t = min(0.05, now - self._t), now
        if self.enabled and self._fault is None:
            step = np.clip(self.target - self.pos, -self.vmax * dt, self.vmax * dt)
            self.pos = self.pos + step

    def _raise(self) -> None:
        self.check()
        if self._fault is not None:
            raise DeviceFaultError(*self._fault)

    def inject(self, axis: int, reason: str, code: str = "") -> None:
        """Put ``axis`` in fault for ``reason`` (for people), of kind ``code`` (a
        ``DriveFaultKind``'s value, as the CiA 402 backend reports it)."""
        with self._lock:
            self._fault = (self.names[axis], reason, code)
            self.enabled = False

    def enable(self) -> None:
        with self._lock:
            self._raise()
            self._advance()
            self.target = self.pos.copy()
            self.enabled = True

    def disable(self) -> None:
        with self._lock:
            self._advance()
            self.enabled = False

    def home(self) -> None:
        with self._lock:
            self._raise()
            if self.enabled:
                raise DeviceFaultError(self.name, "home needs the axes disabled")
            self.pos = np.zeros_like(self.pos)
            self.target = self.pos.copy()

    def reset_faults(self) -> None:
        with self._lock:
            self._fault = None

    def command(self, targets_mm: Sequence[float]) -> None:
        with self._lock:
            self._raise()
            t = np.asarray(targets_mm, dtype=float)
            if t.shape != self.pos.shape or not np.all(np.isfinite(t)):
                raise ValueError(f"need {self.pos.size} finite targets (mm), got {t.tolist()}")
            self._advance()
            self.target = t.copy()

    def feedback(self) -> list[AxisFeedback]:
        with self._lock:
            self._raise()
            self._advance()
            st = State.OPERATION_ENABLED if self.enabled else State.SWITCH_ON_DISABLED
            now = time.monotonic_ns()
            return [
                AxisFeedback(n, st, 0, float(p), float(t), now)
                for n, p, t in zip(self.names, self.pos, self.tension_N, strict=True)
            ]
