"""Drives on more than one CAN bus, as one network: each bus has its own
:class:`~drivers.cia402.master.DriveNetwork` (its own SYNC, supervision and notifier thread);
:class:`DriveBuses` presents them to the roles (:class:`~drivers.cia402.roles.CanopenAxes`) as
the one network they expect, by the configured axis order. A tick's set-points go out bus by
bus, each bus's RPDOs then its SYNC (microseconds apart: the drives of every bus latch the same
tick's set-points). Power (enable, disable, home, fault reset) acts on every bus, as one enable
chain would."""

from __future__ import annotations

from collections.abc import Sequence

from drivers.base import Device
from drivers.cia402.master import DriveNetwork, _Axis
from drivers.config import CanSettings
from drivers.types import AxisFeedback

__all__ = ["DriveBuses"]


class DriveBuses(Device):
    """``networks[b]`` carries the axes ``members[b]`` (indices into the configured axes);
    every network is owned (closed with this)."""

    def __init__(self, networks: Sequence[DriveNetwork], members: Sequence[Sequence[int]]) -> None:
        super().__init__("drives")
        self.networks = list(networks)
        n = sum(len(m) for m in members)
        self._where: list[tuple[int, int]] = [(0, 0)] * n
        for b, m in enumerate(members):
            for local, i in enumerate(m):
                self._where[i] = (b, local)
        self.axes: list[_Axis] = [self.networks[b].axes[k] for b, k in self._where]
        self.settings: CanSettings = self.networks[0].settings
        self._views: list[object] = []

    @property
    def sync_count(self) -> int:
        """SYNCs sent on the bus that sent fewest (each bus sends one per drive cycle)."""
        return min(net.sync_count for net in self.networks)

    def _by_bus(self, indices: Sequence[int]) -> dict[int, list[tuple[int, int]]]:
        """``indices`` grouped by bus: bus → [(position in ``indices``, local index)]."""
        out: dict[int, list[tuple[int, int]]] = {}
        for pos, i in enumerate(indices):
            b, k = self._where[i]
            out.setdefault(b, []).append((pos, k))
        return out

    def configure(self) -> None:
        for net in self.networks:
            net.configure()

    def enable(self, timeout_s: float = 1.0) -> None:
        for net in self.networks:
            net.enable(timeout_s)

    def disable(self, timeout_s: float = 1.0) -> None:
        for net in self.networks:
            if not net.closed:
                net.disable(timeout_s)

    def reset_faults(self, timeout_s: float = 1.0) -> None:
        for net in self.networks:
            net.reset_faults(timeout_s)

    def home(self, method: int = 37, timeout_s: float = 2.0) -> None:
        for net in self.networks:
            net.home(method, timeout_s)

    def attach(self, view: object) -> None:
        self._views.append(view)

    def detach(self, view: object) -> bool:
        if view in self._views:
            self._views.remove(view)
        return not self._views

    def stage(self, indices: Sequence[int], targets_mm: Sequence[float]) -> None:
        """Each bus's share of the set-points (a bus sends once all its axes have one)."""
        self.check()
        for b, items in self._by_bus(indices).items():
            self.networks[b].stage([k for _, k in items], [targets_mm[p] for p, _ in items])

    def flush(self) -> None:
        for net in self.networks:
            net.flush()

    def raise_fault(self) -> None:
        for net in self.networks:
            net.raise_fault()

    def feedback(self, indices: Sequence[int] | None = None) -> list[AxisFeedback]:
        """The newest TPDO1 of the drives ``indices`` (default: all), in that order; raises
        on a fault of any drive of any bus."""
        self.check()
        self.raise_fault()
        idx = list(range(len(self.axes))) if indices is None else list(indices)
        out: list[AxisFeedback | None] = [None] * len(idx)
        for b, items in self._by_bus(idx).items():
            fb = self.networks[b].feedback([k for _, k in items])
            for (p, _), f in zip(items, fb, strict=True):
                out[p] = f
        return [f for f in out if f is not None]

    def _shutdown(self) -> None:
        errors = []
        for net in self.networks:
            try:
                net.close()
            except Exception as e:  # close the others all the same
                errors.append(e)
        if errors:
            raise errors[0]
