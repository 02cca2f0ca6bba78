"""Open every hardware role from the device settings: the backends by name, the CAN bus by
python-can interface, and (``simulate = true``) the simulated testbed behind them, named in
``drivers/backends.py`` (this module never imports the simulator: a rig's process loads none)."""

from __future__ import annotations

import logging
import socket
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from core.contact import ExternalLoads
from core.errors import ParameterError
from core.params import Manipulator
from drivers.backends import SIMULATORS, Simulator, backend
from drivers.canbus import UdpPairBus
from drivers.canbus.budget import BusLoad, bus_load
from drivers.cia402.buses import DriveBuses
from drivers.cia402.master import DriveNetwork
from drivers.cia402.roles import CanopenAxes
from drivers.config import (
    DRIVE_BACKENDS,
    STRAIN_BACKENDS,
    AxisSettings,
    CanSettings,
    DeviceSettings,
)
from drivers.errors import DeviceFaultError, SimStartError
from drivers.interrogator.hyperion import HyperionInterrogator
from drivers.interrogator.peaks import PeakAssigner
from drivers.interrogator.udp import UdpInterrogator
from drivers.roles import (
    IdealAxes,
    InsertionStage,
    StrainSource,
    SyntheticStrainSource,
    TendonDrives,
)
from drivers.types import TrustCounters

log = logging.getLogger(__name__)


def _free_udp_port(host: str) -> int:
    """A UDP port free on ``host`` now (the simulated interrogator sends from it; the
    receiver trusts that one sender)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


__all__ = ["Devices", "make_bus", "open_devices"]

#: starts of the simulated devices' process tried before giving up (see _start_sim_process)
SIM_START_ATTEMPTS = 3


def _start_sim_process(
    manip: Manipulator, settings: DeviceSettings, rx: UdpInterrogator | None, trust_fbg: bool
) -> tuple[dict[str, UdpPairBus], Simulator]:
    """The simulated devices' process and this end of each CAN bus to it (a pair bus per
    configured bus). The ports it sends from (the only senders the receivers trust) are
    picked free here and bound there; another socket can take one in between (seen on CI:
    'Address already in use', the process ended), so such a start is tried again with new
    ports."""
    ic = settings.interrogator
    trusting = rx if trust_fbg else None  # the receiver that takes the sim's port as its source
    failed: SimStartError | None = None
    names = settings.bus_names(manip)
    for _ in range(SIM_START_ATTEMPTS):
        fbg_port = _free_udp_port(ic.host) if trusting is not None else 0
        can_ports = {n: _free_udp_port("127.0.0.1") for n in names}
        if trusting is not None:
            trusting.accept_from(ic.host, fbg_port)
        # frames from the simulated drives alone, at each bus's bit rate
        pairs = {
            n: UdpPairBus(expect_peer_port=can_ports[n], bitrate=settings.bus_settings(n).bitrate)
            for n in names
        }
        try:
            proc: Simulator = backend(SIMULATORS, "process")(
                manip,
                settings,
                {n: p.address[1] for n, p in pairs.items()},
                rx.address[1] if rx else 0,
                fbg_port,
                can_ports,
            )
        except SimStartError as e:
            for p in pairs.values():
                p.shutdown()
            if trusting is not None:
                trusting.stop_accepting(ic.host, fbg_port)
            log.warning("simulated devices: %s; starting again with new ports", e)
            failed = e
            continue
        except BaseException:
            for p in pairs.values():
                p.shutdown()
            raise
        return pairs, proc
    assert failed is not None
    raise failed


def make_bus(settings: CanSettings, channel: str | None = None) -> can.BusABC:
    """A python-can bus for ``settings.interface`` (``virtual``: in-process; any other
    python-can interface, e.g. socketcan / pcan / kvaser, with ``bitrate``)."""
    ch = channel or settings.channel
    kwargs: dict[str, object] = {"interface": settings.interface, "channel": ch}
    if settings.interface == "virtual":
        kwargs["receive_own_messages"] = False
    else:
        kwargs["bitrate"] = settings.bitrate
    try:
        return can.Bus(**kwargs)  # type: ignore[arg-type]
    except (can.CanError, ImportError, ValueError, OSError, NotImplementedError) as e:
        raise DeviceFaultError(
            "can bus", f"cannot open interface {settings.interface!r} channel {ch!r}: {e}"
        ) from e


@dataclass
class Devices:
    """The open roles (and the simulated testbed behind them, if simulated)."""

    strain: StrainSource
    tendons: TendonDrives
    stage: InsertionStage
    rig: Simulator | None
    #: the CAN buses by name ("": ``[devices.can]``)
    buses: dict[str, can.BusABC] = field(default_factory=dict)
    #: set-points (RPDOs + SYNC) every this many loop ticks (``can.cycle_divider``)
    cycle_every: int = 1

    def command(self, pull_in_mm: Sequence[float], insertion_mm: float) -> None:
        """One tick's set-points, for every drive, sent together (one SYNC on a CAN bus)."""
        self.tendons.command(pull_in_mm)
        self.stage.command([insertion_mm])
        self.tendons.commit()
        self.stage.commit()

    def set_sim_loads(self, loads: ExternalLoads) -> bool:
        """Put environments and probe loads into the simulated testbed (their time starts
        now); False on hardware (nothing to do: the world is real)."""
        if self.rig is None:
            return False
        self.rig.set_world(loads)
        return True

    def trust_counters(self) -> TrustCounters:
        """What the receivers dropped as not to be trusted, since they opened: FBG datagrams
        from another sender, samples with implausible gratings (and of them those not used at
        all), sequence resynchronisations, malformed datagrams, a Hyperion's peaks missing,
        extra or ambiguous and its reconnections (the strain source's ``statistics``; a
        source without a counter reports 0); CAN frames from another sender than the bus's
        peer."""
        st = self.strain.statistics()

        def n(key: str) -> int:
            return int(st.get(key, 0))

        return TrustCounters(
            fbg_foreign=n("foreign"),
            fbg_implausible=n("implausible"),
            fbg_unused=n("unused"),
            fbg_resyncs=n("resyncs"),
            fbg_malformed=n("malformed_total"),
            fbg_peaks_missing=n("peaks_missing"),
            fbg_peaks_extra=n("peaks_extra"),
            fbg_peaks_ambiguous=n("peaks_ambiguous"),
            fbg_reconnects=n("reconnects"),
            can_foreign=sum(int(getattr(b, "foreign", 0)) for b in self.buses.values()),
        )

    def info(self) -> dict[str, Any]:
        """What the devices said of themselves at open (plain data, for the status and the
        recording's metadata): the interrogator's protocol and handshake (a Hyperion's ready,
        serial number, channel count, scan speed, firmware), the drive buses."""
        ic: dict[str, Any] = dict(getattr(self.strain, "info", None) or {})
        if not ic:
            ic = {"protocol": "tendril" if hasattr(self.strain, "address") else "synthetic"}
            addr = getattr(self.strain, "address", None)
            if addr is not None:
                ic["address"] = f"{addr[0]}:{addr[1]}"
        buses = {
            name or "can": {
                "interface": type(bus).__name__,
                "channel": str(getattr(bus, "channel_info", "")),
            }
            for name, bus in self.buses.items()
        }
        return {"interrogator": ic, "buses": buses, "simulated": self.rig is not None}

    def close(self) -> None:
        """Disable and close everything (safe twice, safe after a fault)."""
        errors = []
        for dev in (self.tendons, self.stage):
            try:
                dev.disable()
            except Exception as e:
                errors.append(e)
        for d in (self.tendons, self.stage, self.strain, self.rig):
            if d is not None:
                d.close()
        if errors:
            raise errors[0]

    def __enter__(self) -> Devices:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def bus_budgets(manip: Manipulator, settings: DeviceSettings) -> dict[str, BusLoad]:
    """The CAN load each bus's axes need at the loop's rate, by bus name ("": ``can``)."""
    c = settings.can
    cycle_hz = manip.control.rate_hz / c.cycle_divider  # the drives' cycle
    axes = settings.axes_for(manip)
    out = {}
    for name in settings.bus_names(manip):
        n = sum(a.bus == name for a in axes)
        out[name] = bus_load(n, cycle_hz, settings.bus_settings(name).bitrate, c.heartbeat_ms)
    return out


def check_bus_budget(manip: Manipulator, settings: DeviceSettings) -> None:
    """Refuse (``ParameterError`` on ``can``, or the bus by name) a configuration whose cyclic
    traffic would take more than ``can.max_load`` of a bus: on hardware its frames would not
    fit the tick. Each bus has its own budget."""
    if settings.drives != "canopen":
        return
    limit = settings.can.max_load
    for name, load in bus_budgets(manip, settings).items():
        if load.fraction <= limit:
            continue
        top = load.max_rate_hz(limit, settings.can.heartbeat_ms)
        div = settings.can.cycle_divider
        cycle = f" (the drives' cycle: the loop's {manip.control.rate_hz:g} Hz / {div})"
        where = f"bus {name!r}: " if name else ""
        raise ParameterError(
            "can",
            f"{where}{load.describe()}{cycle if div > 1 else ''} (limit {100 * limit:.0f} %, "
            f"can.max_load): at most {top:.0f} Hz of drive cycle with these axes on this bus; "
            "fewer axes per bus (devices.buses), a lower rate, or a can.cycle_divider",
        )


@dataclass
class _Opening:
    """What the backends of one :func:`open_devices` share while they open: the settings,
    the axes by role, the FBG receiver, the simulated testbed and the bus they made, and
    every device opened so far (closed again, newest first, when a later one fails)."""

    manip: Manipulator
    settings: DeviceSettings
    axes: tuple[AxisSettings, ...]
    tendon_idx: list[int]
    stage_idx: list[int]
    rx: UdpInterrogator | None = None
    #: the simulated interrogator's source port: 0 any, -1 picked with the simulated devices
    sim_source_port: int = 0
    rig: Simulator | None = None
    buses: dict[str, can.BusABC] = field(default_factory=dict)
    opened: list[Any] = field(default_factory=list)
    #: the interrogator is a Hyperion (TCP, connected to after the drives)
    hyperion: bool = False
    #: configure the drives (SDO, PDO mapping, NMT start); off for ``tendril doctor``
    configure: bool = True


def _canopen_drives(o: _Opening) -> tuple[TendonDrives, InsertionStage]:
    """CiA 402 drives on a CAN bus (python-can + canopen): real ones, or the simulated
    testbed's, in its own process (``sim_process``) or in this one."""
    settings, manip = o.settings, o.manip
    names = settings.bus_names(manip)
    if settings.simulate and settings.sim_process:
        pairs, proc = _start_sim_process(manip, settings, o.rx, o.sim_source_port < 0)
        o.sim_source_port = 0
        o.buses = dict(pairs)
        o.opened.append(proc)
        o.rig = proc
        for name, pair in pairs.items():
            if not pair.wait_for_peer(5.0):
                raise DeviceFaultError(
                    "can bus", f"the simulated drives did not connect{_on_bus(name)}"
                )
    else:
        channels = {n: settings.bus_settings(n).channel for n in names}
        if settings.simulate:
            for n in names:
                if settings.bus_settings(n).interface == "virtual":  # a private in-process bus
                    channels[n] = f"{channels[n]}-{uuid.uuid4().hex[:8]}"
            sim_buses = {n: make_bus(settings.bus_settings(n), channels[n]) for n in names}
            o.rig = backend(SIMULATORS, "in_process")(
                manip,
                list(o.axes),
                bus=sim_buses,
                seed=settings.seed,
                physics_rate_hz=settings.physics_rate_hz,
            )
            o.opened.append(o.rig)
        for n in names:
            o.buses[n] = make_bus(settings.bus_settings(n), channels[n])
    timing = settings.drive_timing()
    members = [[i for i, a in enumerate(o.axes) if a.bus == n] for n in names]
    nets = []
    for n, m in zip(names, members, strict=True):
        # each network owns its bus from here on (closed with it)
        nets.append(DriveNetwork(o.buses[n], [o.axes[i] for i in m], timing, name=_net_name(n)))
        o.opened.append(nets[-1])
    net: DriveNetwork | DriveBuses = nets[0] if len(nets) == 1 else DriveBuses(nets, members)
    if o.configure:
        net.configure()
    return CanopenAxes(net, o.tendon_idx, "tendon drives"), CanopenAxes(
        net, o.stage_idx, "insertion stage"
    )


def _on_bus(name: str) -> str:
    return f" on bus {name!r}" if name else ""


def _net_name(name: str) -> str:
    return f"drives ({name})" if name else "drives"


def _ideal_drives(o: _Opening) -> tuple[TendonDrives, InsertionStage]:
    """Drives that go where they are told at their speed limit (no bus); with ``simulate``,
    the simulated testbed's physics follows their shafts."""
    axes = o.axes
    t = IdealAxes(
        [axes[i].name for i in o.tendon_idx],
        [axes[i].max_speed_mm_per_s for i in o.tendon_idx],
        "tendon drives",
    )
    st = IdealAxes(
        [axes[i].name for i in o.stage_idx],
        [axes[i].max_speed_mm_per_s for i in o.stage_idx],
        "insertion stage",
    )
    if o.settings.simulate:
        order = np.argsort(o.tendon_idx + o.stage_idx)

        def shafts() -> np.ndarray:
            return np.concatenate([t.pos, st.pos])[order]

        o.rig = backend(SIMULATORS, "in_process")(
            o.manip,
            list(axes),
            shafts_mm=shafts,
            seed=o.settings.seed,
            physics_rate_hz=o.settings.physics_rate_hz,
        )
        o.opened.append(o.rig)
    return t, st


#: the drive backends by ``[devices] drives`` (each opens the tendon drives and the stage)
DRIVES: dict[str, Callable[[_Opening], tuple[TendonDrives, InsertionStage]]] = {
    "canopen": _canopen_drives,
    "ideal": _ideal_drives,
}
assert set(DRIVES) == set(DRIVE_BACKENDS)


def _assigner(o: _Opening) -> PeakAssigner:
    ic = o.settings.interrogator
    try:
        return PeakAssigner(
            o.manip.fbg, ic.channels, ic.reference_channel, ic.peak_window_nm, ic.plausible_nm
        )
    except ParameterError as e:
        raise DeviceFaultError("interrogator", f"devices.interrogator.{e}") from e


def _udp_receiver(o: _Opening) -> None:
    """The interrogator's datagrams on UDP (opened before the drives: the simulated devices
    send to its port). A Hyperion is a TCP server: it is connected to after the drives
    (:func:`_hyperion_strain`)."""
    ic = o.settings.interrogator
    if ic.protocol == "hyperion":
        o.hyperion = True
        return
    src = ic.source_address()
    o.rx = UdpInterrogator(
        o.manip.fbg,
        ic.host,
        ic.port,
        sources=[src] if src is not None else None,
        plausible_nm=ic.plausible_nm,
        assigner=_assigner(o),
    )
    o.opened.append(o.rx)
    if o.settings.simulate and src is None:
        o.sim_source_port = -1  # picked with the simulated devices
    elif src is None:
        log.warning(
            "devices.interrogator.source is not set: FBG datagrams are accepted from "
            "any sender; set it to the interrogator's address"
        )


def _hyperion_strain(o: _Opening) -> StrainSource:
    """A Hyperion instrument: the simulated testbed's (started with the simulated devices,
    on free ports) or the configured one."""
    ic = o.settings.interrogator
    host, ports = ic.host, (ic.command_port, ic.stream_port)
    if o.rig is not None:
        ports = o.rig.hyperion_ports(ic.host, ic.sim_rate_hz, ic.channels)
    rx = HyperionInterrogator(o.manip.fbg, host, ports[0], ports[1], _assigner(o), ic.plausible_nm)
    o.opened.append(rx)
    return rx


def _udp_strain(o: _Opening) -> StrainSource:
    """The receiver, and the in-process simulated interrogator sending to it."""
    if o.hyperion:
        return _hyperion_strain(o)
    assert o.rx is not None
    ic = o.settings.interrogator
    if o.rig is not None and o.rig.in_process:
        if o.sim_source_port < 0:  # in this process, bound right away (no second process)
            o.sim_source_port = _free_udp_port(ic.host)
            o.rx.accept_from(ic.host, o.sim_source_port)
        o.rig.serve_interrogator(
            o.rx.address[1], ic.host, ic.sim_rate_hz, source_port=max(o.sim_source_port, 0)
        )
    return o.rx


def _synthetic_strain(o: _Opening) -> StrainSource:
    """The simulated testbed's strains read directly (no datagrams)."""
    if o.rig is None or not o.rig.in_process:
        raise DeviceFaultError(
            "interrogator", "the synthetic strain source needs in-process simulation"
        )
    return SyntheticStrainSource(o.manip.fbg, o.rig.strains_ue)


#: the strain sources by ``[devices] strain_source``: (opened before the drives, after them)
STRAIN_SOURCES: dict[
    str, tuple[Callable[[_Opening], None] | None, Callable[[_Opening], StrainSource]]
] = {
    "udp": (_udp_receiver, _udp_strain),
    "synthetic": (None, _synthetic_strain),
}
assert set(STRAIN_SOURCES) == set(STRAIN_BACKENDS)


def open_devices(manip: Manipulator, settings: DeviceSettings, configure: bool = True) -> Devices:
    """Open the configured backends (:data:`STRAIN_SOURCES`, :data:`DRIVES`). The drives are
    configured (SDO, PDO mapping, NMT start; not with ``configure=False``, for the bring-up
    check to do step by step) but not enabled; the strain source is receiving."""
    axes = settings.axes_for(manip)
    try:
        check_bus_budget(manip, settings)
    except ParameterError as e:
        raise DeviceFaultError("can bus", str(e)) from e
    tendon_idx = sorted(
        (i for i, a in enumerate(axes) if a.role == "tendon"), key=lambda i: axes[i].tendon
    )
    stage_idx = [i for i, a in enumerate(axes) if a.role == "insertion"]
    if not settings.simulate and settings.strain_source == "synthetic":
        raise DeviceFaultError("interrogator", "the synthetic strain source needs simulate = true")
    o = _Opening(manip, settings, tuple(axes), tendon_idx, stage_idx, configure=configure)
    before, source = STRAIN_SOURCES[settings.strain_source]
    try:
        if before is not None:
            before(o)
        tendons, stage = DRIVES[settings.drives](o)
        strain = source(o)
    except BaseException:
        for dev in reversed(o.opened):
            dev.close()
        raise
    every = settings.can.cycle_divider if settings.drives == "canopen" else 1
    return Devices(strain, tendons, stage, o.rig, o.buses, every)
