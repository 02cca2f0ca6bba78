"""Backends chosen by configuration, as python-can's ``BACKENDS``: a name → (module, class),
imported only when it is chosen. The code that opens the production devices names the
simulated testbed here and never imports it (``pyproject.toml``'s import-linter contracts), so
a real rig's process loads no simulator.

* :data:`SIMULATORS`: the simulated testbed behind the devices (``[devices] simulate = true``),
  in a process of its own (``sim_process = true``) or in this one;
* :data:`PREVIEW_ORACLES`: what predicts a run before it moves (the plan checker's oracle,
  ``control.preview_on_testbed``).

A simulator is anything with the :class:`Simulator` surface.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from core.contact import ExternalLoads
from drivers.errors import DeviceFaultError

__all__ = ["PREVIEW_ORACLES", "SIMULATORS", "Simulator", "backend"]

#: the simulated testbed by ``[devices] sim_process`` (True: "process", False: "in_process")
SIMULATORS: dict[str, tuple[str, str]] = {
    "process": ("drivers.sim.process", "SimProcess"),
    "in_process": ("drivers.sim.rig", "SimRig"),
}

#: the oracle that runs a path on the testbed's physics before Apply takes it
PREVIEW_ORACLES: dict[str, tuple[str, str]] = {
    "testbed": ("drivers.sim.closed_loop", "testbed_preview"),
}


def backend(table: Mapping[str, tuple[str, str]], name: str) -> Any:
    """The object ``name`` names in ``table``, its module imported now."""
    try:
        module, attr = table[name]
    except KeyError:
        known = ", ".join(table)
        raise DeviceFaultError("backends", f"no backend {name!r} (known: {known})") from None
    return getattr(importlib.import_module(module), attr)


class Simulator(Protocol):
    """What the devices ask of a simulated testbed (``drivers/sim/rig.py`` in this process,
    ``drivers/sim/process.py`` the handle on its own process)."""

    #: in this process (its interrogator started on demand, its strains readable directly)
    in_process: bool

    def close(self) -> None: ...

    def set_world(self, loads: ExternalLoads) -> None:
        """Environments and probe loads in the simulated world (their time starts now)."""

    def strains_ue(self) -> np.ndarray:
        """The true shape's strains (µε); in this process only."""
        ...

    def serve_interrogator(self, port: int, host: str, rate_hz: float, source_port: int) -> None:
        """Send Tendril datagrams to ``(host, port)`` from ``source_port`` (a simulator in
        its own process was told its ports when it started: nothing to do)."""

    def hyperion_ports(self, host: str, rate_hz: float, channels: Sequence[int]) -> tuple[int, int]:
        """The simulated Hyperion's (command, stream) ports (started now if in this process)."""
        ...

    def inject_drive(self, name: str, fault: str, code: int = 0x2310) -> None: ...

    def inject_fbg(self, fault: str, index: int = 0, scans: int = 1) -> None: ...

    def status(self) -> dict[str, Any]: ...
