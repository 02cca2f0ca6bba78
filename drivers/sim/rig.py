"""The simulated testbed with its devices, speaking the real protocols.

* the physics (:class:`~drivers.sim.testbed.SimTestbed`) in a thread of its own: it reads the
  drives' shaft positions, solves the true shape (at most ``physics_rate_hz``), and feeds the
  tendon tensions back to the drives as torque actual;
* simulated CiA 402 drives (:class:`~drivers.cia402.sim_drive.SimDrive`) on a python-can bus,
  one per configured axis, or none when the drives are the ``ideal`` backend (then the rig reads
  the :class:`~drivers.roles.IdealAxes` positions directly);
* the simulated interrogator (:class:`~drivers.interrogator.SimInterrogator`) sending Tendril
  datagrams of the true shape's strains, with noise, to the receiver's UDP port.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import can
import canopen
import numpy as np

from core.contact import ExternalLoads
from core.params import Manipulator
from core.so3 import Array
from drivers.base import Device
from drivers.cia402.sim_drive import SimDrive
from drivers.config import AxisSettings
from drivers.interrogator.sim import SimInterrogator
from drivers.interrogator.sim_hyperion import SimHyperion
from drivers.sim.testbed import SimTestbed

__all__ = ["SimRig"]

log = logging.getLogger(__name__)


class SimRig(Device):
    """``axes`` in the configured order; ``bus`` (owned) carries the simulated drives (a bus,
    or the buses by name, each axis on its ``bus``), or None
    with ``shafts_mm`` giving the axis positions (mm, ``axes`` order) directly."""

    in_process = True

    def __init__(
        self,
        manip: Manipulator,
        axes: Sequence[AxisSettings],
        bus: can.BusABC | Mapping[str, can.BusABC] | None = None,
        shafts_mm: Callable[[], Array] | None = None,
        seed: int = 0,
        physics_rate_hz: float = 500.0,
        name: str = "sim-testbed",
    ) -> None:
        super().__init__(name)
        if (bus is None) == (shafts_mm is None):
            raise ValueError("give exactly one of bus (simulated CiA 402 drives) or shafts_mm")
        self.manip = manip
        self.axes = tuple(axes)
        self.testbed = SimTestbed(manip, seed=seed)
        self.tendon_axes = [i for i, a in enumerate(self.axes) if a.role == "tendon"]
        self.tendon_axes.sort(key=lambda i: self.axes[i].tendon)
        self.stage_axis = next(i for i, a in enumerate(self.axes) if a.role == "insertion")
        self.networks: list[canopen.Network] = []
        self.drives: list[SimDrive] = []
        if bus is not None:
            buses = bus if isinstance(bus, Mapping) else {"": bus}
            by_axis: dict[int, SimDrive] = {}
            for name, b in buses.items():
                mine = [i for i, a in enumerate(self.axes) if a.bus == name]
                for i, d in zip(
                    mine, self._drives_on(b, [self.axes[i] for i in mine]), strict=True
                ):
                    by_axis[i] = d
            self.drives = [by_axis[i] for i in range(len(self.axes))]
        self._shafts = shafts_mm
        self.interrogator: SimInterrogator | SimHyperion | None = None
        self.physics_period_s = 1.0 / physics_rate_hz
        self.steps = 0  # physics solves
        self._t0 = time.monotonic()  # the external loads' time zero (set_loads)
        self._last_shafts: Array | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"{name}-physics", daemon=True)
        self._thread.start()

    def _drives_on(self, bus: can.BusABC, axes: Sequence[AxisSettings]) -> list[SimDrive]:
        """Simulated drives for ``axes`` on one bus (its own canopen network)."""
        network = canopen.Network(bus)
        network.NOTIFIER_CYCLE = 0.1  # prompt shutdown
        network.connect()
        self.networks.append(network)
        batch = getattr(bus, "send_batch", None)
        tpdos: list[can.Message] = []
        send = None
        if batch is not None:  # all answers to one SYNC in one datagram (UdpPairBus)

            def send(cob: int, data: bytes) -> None:
                tpdos.append(can.Message(arbitration_id=cob, data=data, is_extended_id=False))

            def flush(can_id: int, data: bytearray, timestamp: float) -> None:
                if tpdos:
                    frames = list(tpdos)
                    tpdos.clear()
                    batch(frames)

        drives = [SimDrive(network, a.sim_node_id or a.node_id, send_tpdo=send) for a in axes]
        if batch is not None:
            network.subscribe(0x080, flush)  # after every drive's SYNC handler
        return drives

    def drive(self, name: str) -> SimDrive:
        """The simulated drive of the axis called ``name`` (for fault injection)."""
        for a, d in zip(self.axes, self.drives, strict=True):
            if a.name == name:
                return d
        raise KeyError(
            f"no simulated drive {name!r} (have: {', '.join(a.name for a in self.axes)})"
        )

    def shafts_mm(self) -> Array:
        """Each axis's true shaft position (mm; homing offsets do not move the shaft)."""
        if self._shafts is not None:
            return np.asarray(self._shafts(), dtype=float)
        return np.array(
            [a.to_mm(round(d.actual)) for a, d in zip(self.axes, self.drives, strict=True)]
        )

    def _step(self) -> None:
        x = self.shafts_mm()
        # Quasi-static: the true shape is a function of the shafts (and the friction state,
        # which moves only with them), so unchanged shafts leave it as it is. The drives move
        # on SYNC, so this solves at most at the loop's rate (at 100 Hz, a fifth of the steps).
        # Under time-varying loads the shape moves with time too (a moving body, a probe).
        timed = self.testbed.time_varying
        if not timed and self._last_shafts is not None and np.array_equal(x, self._last_shafts):
            return
        self._last_shafts = x
        pull = x[self.tendon_axes]
        t_s = time.monotonic() - self._t0 if self.testbed.loaded else None
        shape = self.testbed.apply(pull, float(x[self.stage_axis]), t_s)
        for k, i in enumerate(self.tendon_axes):
            if self.drives:
                self.drives[i].torque_permille = self.axes[i].tension_to_torque(
                    float(shape.tension_motor_N[k])
                )
        self.steps += 1

    def _run(self) -> None:
        try:
            t_next = time.monotonic()
            while not self._stop.is_set():
                self._step()
                t_next = max(t_next + self.physics_period_s, time.monotonic())
                self._stop.wait(max(0.0, t_next - time.monotonic()))
        except BaseException as e:  # stored, raised by check(): never swallowed
            log.exception("simulated testbed physics failed")
            self._fail(e)

    def set_loads(self, loads: ExternalLoads | None) -> None:
        """Put environments and probe loads into the simulated world (their time starts now)."""
        self._t0 = time.monotonic()
        self.testbed.set_loads(loads, solve=False)
        self._last_shafts = None  # solve again at the next step

    def strains_ue(self) -> Array:
        """The true shape's strains (µε), fresh noise each call (the interrogator's source)."""
        return self.testbed.strains_ue()

    def start_interrogator(
        self, port: int, host: str = "127.0.0.1", rate_hz: float = 1000.0, source_port: int = 0
    ) -> SimInterrogator:
        """Send to ``(host, port)`` from ``source_port`` (0: any; the receiver trusts only the
        port it was told)."""
        self.interrogator = SimInterrogator(
            self.manip.fbg,
            self.strains_ue,
            port,
            host=host,
            rate_hz=rate_hz,
            source_port=source_port,
        )
        return self.interrogator

    def start_hyperion(
        self, host: str = "127.0.0.1", rate_hz: float = 1000.0, channels: Sequence[int] = ()
    ) -> SimHyperion:
        """A simulated Hyperion instrument serving this testbed's gratings on free ports of
        ``host`` (:attr:`SimHyperion.ports`)."""
        self.interrogator = SimHyperion(
            self.manip.fbg,
            self.strains_ue,
            host=host,
            rate_hz=int(min(5000, max(100, round(rate_hz)))),
            channels=channels,
        )
        return self.interrogator

    # --- drivers.backends.Simulator -------------------------------------------------------------
    def set_world(self, loads: ExternalLoads) -> None:
        self.set_loads(loads)

    def serve_interrogator(self, port: int, host: str, rate_hz: float, source_port: int) -> None:
        self.start_interrogator(port, host, rate_hz, source_port=source_port)

    def hyperion_ports(self, host: str, rate_hz: float, channels: Sequence[int]) -> tuple[int, int]:
        return self.start_hyperion(host, rate_hz, channels).ports

    # --- the same small control surface as the simulated devices' own process ------------------
    def inject_drive(self, name: str, fault: str, code: int = 0x2310) -> None:
        self.drive(name).inject(fault, code)

    def inject_fbg(self, fault: str, index: int = 0, scans: int = 1) -> None:
        """A datagram fault (``drop``, ``duplicate``, ``reorder``) of the simulated UDP
        interrogator, or an instrument's (``dropout`` of grating ``index``, a ``spurious`` peak
        on channel ``index``, for ``scans`` scans; ``disconnect``) of the simulated Hyperion."""
        if self.interrogator is None:
            raise KeyError("no simulated interrogator running")
        if isinstance(self.interrogator, SimHyperion):
            self.interrogator.inject(fault, index, scans)
        else:
            self.interrogator.inject(fault)

    def status(self) -> dict[str, Any]:
        """True tip (mm), physics steps, per-drive RPDO and SYNC counts, FBG injections, and
        the contact forces (the force sensor's truth)."""
        self.check()
        return {
            "tip_mm": self.testbed.shape.p_tip_mm.tolist(),
            "physics_steps": self.steps,
            "drives": {
                a.name: {"rpdo": d.rpdo_count, "sync": d.sync_count, "state": d.state.value}
                for a, d in zip(self.axes, self.drives, strict=True)
            },
            "fbg_sent": self.interrogator.sent if self.interrogator else 0,
            # the simulated force sensor: each body's force on the shaft and where (base frame)
            "contacts": [
                {
                    "name": c.name,
                    "s_mm": c.s_mm,
                    "point_mm": list(c.point_mm),
                    "force_N": list(c.force_N),
                    "depth_mm": c.depth_mm,
                }
                for c in self.testbed.shape.contacts
            ],
            "fbg_injected": dict(self.interrogator.injected) if self.interrogator else {},
        }

    def _shutdown(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        if self.interrogator is not None:
            self.interrogator.close()
        for d in self.drives:
            d.stop()
        for network in self.networks:
            network.disconnect()
