"""The simulated testbed: physics (this package) and, in the drivers issue, the simulated
devices that speak the real protocols on top of it."""

from drivers.sim.testbed import SimTestbed as SimTestbed
from drivers.sim.testbed import TrueShape as TrueShape

__all__ = ["SimTestbed", "TrueShape"]
