"""The ``canopen`` backend of the tendon-drive and insertion-stage roles: views of one
:class:`~drivers.cia402.master.DriveNetwork`.

The roles on one bus share its SYNC: each role's :meth:`command` stages its axes' set-points
and the RPDOs + SYNC go out at the tick's :meth:`commit` (``Devices.command``; or as soon as
every axis of the network has one), so a tick's tendon and insertion set-points are latched by
the same SYNC whatever the order the roles were given them in. They also share the power state
(enable, disable, home and fault reset act on every drive of the bus, as one enable chain
would).
"""

from __future__ import annotations

from collections.abc import Sequence

from drivers.cia402.buses import DriveBuses
from drivers.cia402.master import DriveNetwork
from drivers.roles import InsertionStage, TendonDrives
from drivers.types import AxisFeedback

__all__ = ["CanopenAxes"]


class CanopenAxes(TendonDrives, InsertionStage):
    """The axes ``indices`` of ``network``. The last view closed closes the network."""

    def __init__(
        self, network: DriveNetwork | DriveBuses, indices: Sequence[int], name: str
    ) -> None:
        super().__init__(name)
        self.network = network
        self.indices = tuple(indices)
        self.names = tuple(network.axes[i].s.name for i in self.indices)
        network.attach(self)

    def enable(self) -> None:
        self.check()
        self.network.enable()

    def disable(self) -> None:
        if not self.network.closed:
            self.network.disable()

    def home(self) -> None:
        self.check()
        self.network.home()

    def reset_faults(self) -> None:
        self.check()
        self.network.reset_faults()

    def command(self, targets_mm: Sequence[float]) -> None:
        self.check()
        if len(targets_mm) != len(self.indices):
            raise ValueError(
                f"{self.name}: need {len(self.indices)} targets, got {len(targets_mm)}"
            )
        self.network.stage(self.indices, targets_mm)

    def commit(self) -> None:
        self.check()
        self.network.flush()

    def feedback(self) -> list[AxisFeedback]:
        self.check()
        return self.network.feedback(self.indices)

    def _shutdown(self) -> None:
        if self.network.detach(self):
            self.network.close()
